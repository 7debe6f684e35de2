"""A simple model of the E-puck's infrared proximity sensors, from distances in the world.

Each of the eight sensors looks along a fixed direction of the body (the e-puck layout, sensor
0 front right, counting clockwise seen from above). Its reading falls off exponentially with
the free distance from the body's rim to the nearest arena wall or other robot along that
direction: about 3800 at contact, 1000 at 1 cm, under 100 at 3 cm, and near the ambient floor
beyond 6 cm, which is what the real sensors give against a white wall. It is meant for
plausible values a controller can read, not for a photometric simulation.
"""

from __future__ import annotations

import math

#: Sensor directions relative to the heading (rad, counter-clockwise), sensors 0..7.
PROXIMITY_ANGLES = (-0.30, -0.80, -1.5708, -2.64, 2.64, 1.5708, 0.80, 0.30)
CONTACT_VALUE = 3800.0
DECAY_LENGTH = 0.0075   # m
NOISE_FLOOR = 5         # reading of an open floor after offset calibration
RANGE = 0.08            # beyond this (m) a sensor sees nothing
AMBIENT_VALUE = 3900    # "O": high = little ambient infrared light (indoor, no sun)


def _ray_to_box(x, y, dx, dy, half_w, half_h):
    """Distance from inside an axis-aligned box centred at the origin to its wall along (dx, dy)."""
    best = math.inf
    if dx > 1e-12:
        best = min(best, (half_w - x) / dx)
    elif dx < -1e-12:
        best = min(best, (-half_w - x) / dx)
    if dy > 1e-12:
        best = min(best, (half_h - y) / dy)
    elif dy < -1e-12:
        best = min(best, (-half_h - y) / dy)
    return best


def _ray_to_circle(x, y, dx, dy, cx, cy, radius):
    """Distance along the unit ray (dx, dy) from (x, y) to a circle, inf if missed."""
    ox, oy = x - cx, y - cy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - radius * radius
    disc = b * b - c
    if disc < 0:
        return math.inf
    root = math.sqrt(disc)
    t = -b - root
    if t < 0:
        t = -b + root if c < 0 else math.inf
    return t if t >= 0 else math.inf


def _free_distance(world, x, y, dx, dy, robot, others) -> float:
    """Free distance along the unit ray from (x, y) to the arena walls or another robot."""
    free = math.inf
    arena = world.arena
    if arena is not None:
        free = _ray_to_box(x, y, dx, dy, 0.5 * arena.width, 0.5 * arena.height)
    r = world.geometry.body_radius
    for ox, oy, _ in others:
        free = min(free, _ray_to_circle(x, y, dx, dy, ox, oy, r))
    return max(free, 0.0)


def tof_distance_mm(world, robot: int, t: float, max_range_mm: int = 2000) -> int:
    """The e-puck2 front time-of-flight sensor: free distance ahead of the rim, mm (capped)."""
    x, y, th = world.pose_of(robot, t)
    r = world.geometry.body_radius
    others = [world.pose_of(j, t) for j in range(world.n_robots) if j != robot]
    dx, dy = math.cos(th), math.sin(th)
    free = _free_distance(world, x + r * dx, y + r * dy, dx, dy, robot, others)
    return int(min(free * 1000.0, max_range_mm))


def proximity_readings(world, robot: int, t: float) -> list[int]:
    """Eight proximity values (calibrated: raw minus offset, clipped at 0) of one robot at ``t``."""
    x, y, th = world.pose_of(robot, t)
    r = world.geometry.body_radius
    others = [world.pose_of(j, t) for j in range(world.n_robots) if j != robot]
    arena = world.arena
    values = []
    for angle in PROXIMITY_ANGLES:
        a = th + angle
        dx, dy = math.cos(a), math.sin(a)
        sx, sy = x + r * dx, y + r * dy  # the sensor sits on the rim
        free = math.inf
        if arena is not None:
            free = _ray_to_box(sx, sy, dx, dy, 0.5 * arena.width, 0.5 * arena.height)
        for ox, oy, _ in others:
            if (ox - sx) ** 2 + (oy - sy) ** 2 < (RANGE + r) ** 2:
                free = min(free, _ray_to_circle(sx, sy, dx, dy, ox, oy, r))
        free = max(free, 0.0)
        if free > RANGE:
            values.append(NOISE_FLOOR)
        else:
            values.append(int(NOISE_FLOOR + CONTACT_VALUE * math.exp(-free / DECAY_LENGTH)))
    return values


# -- floor (ground and cliff) sensors ------------------------------------------------------

#: Reading of a ground sensor over the arena's floor (a light floor reflects much infrared) and
#: over nothing (past the arena's edge, as off a table): calibrated delta values.
FLOOR_VALUE = 800
CLIFF_VALUE = 30
#: Where the five sensors look at the floor, in the body frame (m): ground left, centre, right
#: under the front of the body, then the two cliff sensors further out on the front corners.
FLOOR_SENSOR_POINTS = ((0.030, 0.010), (0.032, 0.0), (0.030, -0.010), (0.034, 0.018), (0.034, -0.018))


def floor_readings(world, robot: int, t: float) -> list[int]:
    """Five floor values (ground 0-2, cliff 0-1) of one robot at ``t``: the floor's value where
    a sensor's spot is inside the arena, the cliff value where it is past the edge."""
    x, y, th = world.pose_of(robot, t)
    arena = world.arena
    c, s = math.cos(th), math.sin(th)
    values = []
    for bx, by in FLOOR_SENSOR_POINTS:
        px, py = x + c * bx - s * by, y + s * bx + c * by
        inside = arena is None or (abs(px) <= 0.5 * arena.width and abs(py) <= 0.5 * arena.height)
        values.append(FLOOR_VALUE if inside else CLIFF_VALUE)
    return values
