"""Rigid-body contacts between robots, and between robots and walls, with pymunk (Chipmunk 2-D).

Robots move on exact arcs while nothing touches (:mod:`testbed.robots.kinematics`); only the
robots close to a contact are handed to a pymunk space for as long as they stay close, and are
given back to their arcs when they part. A run in which no robot comes near another is therefore
the same, to the last bit, as one without this module.

Model of one robot in the space (the top-down "tank" model of the Chipmunk demos):

- a disc of the body's radius and ``mass`` (E-puck: 70-75 mm across, about 0.2 kg), inelastic,
  with ``body_friction`` against other bodies and walls;
- a kinematic *drive* body that moves at the velocity the wheels command (forward speed ``v``
  along the heading, turn rate ``w``), joined to the disc by a pivot and a gear joint whose
  forces are capped by Coulomb friction of the wheels on the floor: a force of at most
  ``floor_friction * mass * g`` and a torque of at most that force times half the axle. While the
  wheels' grip holds, the disc moves as commanded; a robot pushed harder than its grip slides,
  and one pushing against something that does not give stalls while its wheels keep turning.

The space works in millimetres (pymunk's default tolerances are tuned for sizes of order 1 to
100 units), with masses in kg; positions and speeds go in and out in SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from testbed.errors import ConfigurationError

#: metres -> the space's millimetres
_MM = 1000.0
GRAVITY = 9.81


@dataclass(frozen=True)
class ContactParameters:
    """Physical constants of the contact model (SI).

    mass: kg per robot (E-puck about 0.2 kg).
    floor_friction: Coulomb coefficient of the wheels on the floor (rubber tyres on a smooth
        board: about 0.5); caps the force the wheels can push or resist with.
    body_friction: coefficient between two bodies' shells, and between a shell and a wall.
    axle_length: m, lever of the wheels' friction torque (E-puck 53 mm).
    step: s, the physics step while robots are in contact; short enough that robots closing at
        the E-puck's top speed (2 x 0.13 m/s) overlap by well under a millimetre in one step.
    margin: m, robots closer than two radii plus this (allowing for how far they can move in
        one step) are handed to the physics.
    """

    mass: float = 0.2
    floor_friction: float = 0.5
    body_friction: float = 0.3
    axle_length: float = 0.053
    step: float = 0.004
    margin: float = 0.001

    def __post_init__(self) -> None:
        for name in ("mass", "axle_length", "step"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigurationError(f"contact physics: {name} must be > 0, got {value!r}")
        for name in ("floor_friction", "body_friction", "margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigurationError(f"contact physics: {name} must be >= 0, got {value!r}")


def near_pairs(xy: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs of points closer than ``distance``: (i (P,), j (P,), d (P,)) with i < j.

    xy: (N, 2) positions. A k-d tree for many robots, a dense distance matrix for few (cheaper
    below about a hundred).
    """
    n = len(xy)
    if n < 2:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty, np.zeros(0)
    if n <= 96:
        d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
        i, j = np.nonzero(np.triu(d < distance, 1))
        return i, j, d[i, j]
    from scipy.spatial import cKDTree

    pairs = cKDTree(xy).query_pairs(distance, output_type="ndarray")
    if len(pairs) == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty, np.zeros(0)
    i, j = pairs[:, 0], pairs[:, 1]
    return i, j, np.hypot(*(xy[i] - xy[j]).T)


def smallest_gap(xy: np.ndarray, diameter: float, within: float) -> float:
    """Smallest surface gap ``|x_i - x_j| - diameter`` (m) over all pairs; ``within`` if none is
    below it (pairs further apart than ``diameter + within`` are not looked at)."""
    _, _, d = near_pairs(xy, diameter + within)
    return float(d.min()) - diameter if len(d) else within


class ContactPhysics:
    """A pymunk space holding the robots that are in or near contact, keyed by robot index.

    Parameters
    ----------
    body_radius: m.
    half_extent: (half width, half height) of the arena in m (walls at +-these), or None.
    params: :class:`ContactParameters`.
    """

    def __init__(self, body_radius: float, half_extent: tuple[float, float] | None,
                 params: ContactParameters | None = None) -> None:
        import pymunk

        self._pymunk = pymunk
        self.params = params or ContactParameters()
        self.radius = float(body_radius)
        self.space = pymunk.Space()
        # overlap the solver tolerates, and how fast it removes more (fraction left after 1 s)
        self.space.collision_slop = 0.01  # mm
        self.space.collision_bias = 1e-9
        self.space.iterations = 10
        p = self.params
        self._grip = p.floor_friction * p.mass * GRAVITY * _MM           # kg mm / s^2
        self._grip_torque = self._grip * 0.5 * p.axle_length * _MM     # kg mm^2 / s^2
        self.members: dict[int, tuple] = {}  # robot -> (disc body, drive body, shape, joints)
        self._drive: dict[int, tuple[float, float]] = {}
        # the bodies' state is read and written for all at once (pymunk.batch), not body by body
        from pymunk import batch

        self._batch = batch
        f = batch.BodyFields
        self._all_fields = f.BODY_ID | f.ANGLE | f.POSITION | f.VELOCITY | f.ANGULAR_VELOCITY
        self._buffer = batch.Buffer()
        self._kind_of: dict[int, tuple[str, int]] = {}  # body id -> ("disc" or "drive", robot)
        self._layout_ids = None     # body ids in the space's order when the index below was made
        self._state: dict[int, np.ndarray] = {}  # robot -> [x, y, th, vx, vy, w] (SI) after the last step
        self.half_extent = half_extent
        if half_extent is not None:
            hx, hy = half_extent[0] * _MM, half_extent[1] * _MM
            corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
            for a, b in zip(corners, corners[1:] + corners[:1]):
                wall = pymunk.Segment(self.space.static_body, a, b, 0.0)
                wall.friction = p.body_friction
                wall.elasticity = 0.0
                self.space.add(wall)

    def __contains__(self, robot: int) -> bool:
        return robot in self.members

    def __len__(self) -> int:
        return len(self.members)

    def add(self, robot: int, pose, v: float, w: float) -> None:
        """Put robot ``robot`` at ``pose`` (x, y, heading) moving as its wheels command (v m/s, w rad/s)."""
        pm = self._pymunk
        p = self.params
        x, y, th = pose
        disc = pm.Body(p.mass, pm.moment_for_circle(p.mass, 0.0, self.radius * _MM))
        disc.position = (x * _MM, y * _MM)
        disc.angle = th
        disc.velocity = (v * math.cos(th) * _MM, v * math.sin(th) * _MM)
        disc.angular_velocity = w
        shape = pm.Circle(disc, self.radius * _MM)
        shape.friction = p.body_friction
        shape.elasticity = 0.0
        drive = pm.Body(body_type=pm.Body.KINEMATIC)
        drive.position = disc.position
        pivot = pm.PivotJoint(drive, disc, (0.0, 0.0), (0.0, 0.0))
        pivot.max_bias = 0.0  # a velocity-level grip: no spring pulling the disc to a place
        pivot.max_force = self._grip
        gear = pm.GearJoint(drive, disc, 0.0, 1.0)
        gear.max_bias = 0.0
        gear.max_force = self._grip_torque
        self.space.add(disc, shape, drive, pivot, gear)
        self.members[robot] = (disc, drive, shape, pivot, gear)
        self._drive[robot] = (float(v), float(w))
        self._kind_of[disc.id] = ("disc", robot)
        self._kind_of[drive.id] = ("drive", robot)
        self._state[robot] = np.array([x, y, th, v * math.cos(th), v * math.sin(th), w])

    def remove(self, robot: int) -> tuple[float, float, float]:
        """Take robot ``robot`` out of the space; returns its pose (x, y, heading)."""
        pose = self.pose(robot)
        parts = self.members.pop(robot)
        self.space.remove(*parts)
        del self._drive[robot]
        del self._kind_of[parts[0].id], self._kind_of[parts[1].id]
        del self._state[robot]
        return pose

    def drive(self, robot: int, v: float, w: float) -> None:
        """The wheels now command forward speed ``v`` (m/s) and turn rate ``w`` (rad/s)."""
        self._drive[robot] = (float(v), float(w))

    def step(self, dt: float) -> None:
        """Advance every member by ``dt`` s (one pymunk step; keep ``dt`` <= ``params.step``)."""
        if dt <= 0 or not self.members:
            return
        f = self._batch.BodyFields
        rows = self._read()
        ids, state = rows
        if self._layout_ids is None or not np.array_equal(ids, self._layout_ids):
            self._index(ids)
        # each drive body moves as its wheels command, along its disc's heading
        v = np.array([self._drive[r][0] for r in self._drive_robots])
        w = np.array([self._drive[r][1] for r in self._drive_robots])
        th = state[self._drive_disc_rows, 0]
        motion = np.ascontiguousarray(state[:, 3:6])
        motion[self._drive_rows, 0] = v * np.cos(th) * _MM
        motion[self._drive_rows, 1] = v * np.sin(th) * _MM
        motion[self._drive_rows, 2] = w
        self._write(f.VELOCITY | f.ANGULAR_VELOCITY, motion)
        self.space.step(dt)
        ids, state = self._read()
        discs = self._disc_rows
        if self.half_extent is not None:
            # the body's centre stays where a body touching the wall has it, as on the arcs
            limit = np.array(self.half_extent) * _MM - self.radius * _MM
            xy = state[discs, 1:3]
            clipped = np.clip(xy, -limit, limit)
            if np.any(clipped != xy):
                state[discs, 1:3] = clipped
                self._write(f.POSITION, np.ascontiguousarray(state[:, 1:3]))
        out = np.empty((len(discs), 6))
        out[:, 0:2] = state[discs, 1:3] / _MM
        out[:, 2] = state[discs, 0]
        out[:, 3:5] = state[discs, 3:5] / _MM
        out[:, 5] = state[discs, 5]
        self._state = dict(zip(self._disc_robots, out))

    def _read(self) -> tuple[np.ndarray, np.ndarray]:
        """Every body's id (B,) and [angle, x, y, vx, vy, w] (B, 6), in the space's units."""
        buffer = self._buffer
        buffer.clear()
        self._batch.get_space_bodies(self.space, self._all_fields, buffer)
        ids = np.frombuffer(buffer.int_buf(), dtype=np.int64).copy()
        return ids, np.frombuffer(buffer.float_buf(), dtype=np.float64).reshape(len(ids), 6).copy()

    def _write(self, fields, values: np.ndarray) -> None:
        buffer = self._batch.Buffer()
        buffer.set_float_buf(values.ravel())
        self._batch.set_space_bodies(self.space, fields, buffer)

    def _index(self, ids: np.ndarray) -> None:
        """Rows of the discs and drives in the space's order (it changes only when bodies come and go)."""
        kinds = [self._kind_of.get(int(i), ("other", -1)) for i in ids]  # the static body too
        disc_row = {robot: k for k, (kind, robot) in enumerate(kinds) if kind == "disc"}
        self._disc_robots = [robot for kind, robot in kinds if kind == "disc"]
        self._disc_rows = np.array([disc_row[r] for r in self._disc_robots], dtype=np.intp)
        self._drive_robots = [robot for kind, robot in kinds if kind == "drive"]
        self._drive_rows = np.array([k for k, (kind, _) in enumerate(kinds) if kind == "drive"], dtype=np.intp)
        self._drive_disc_rows = np.array([disc_row[r] for r in self._drive_robots], dtype=np.intp)
        self._layout_ids = ids

    def pose(self, robot: int) -> tuple[float, float, float]:
        x, y, th = self._state[robot][:3]
        return float(x), float(y), float(th)

    def speed(self, robot: int) -> float:
        """Ground speed of the robot's centre (m/s)."""
        s = self._state[robot]
        return math.hypot(s[3], s[4])

    def velocity(self, robot: int) -> tuple[float, float, float]:
        """(vx m/s, vy m/s, turn rate rad/s) of the robot's body."""
        s = self._state[robot]
        return float(s[3]), float(s[4]), float(s[5])

    def states(self, robots) -> np.ndarray:
        """[x, y, heading, vx, vy, w] (K, 6) of ``robots`` (SI), as after the last step."""
        return np.array([self._state[r] for r in robots]).reshape(-1, 6)
