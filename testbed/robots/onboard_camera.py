"""The robot's own camera: what an emulated E-puck sees, for the firmware's ``-I`` image.

The e-puck's camera (PO3030 / PO8030, a 640 x 480 array) looks straight ahead from the front
of the body. The firmware's ``J`` command picks a window of ``width * zoom`` by ``height * zoom``
array pixels (centred unless ``x1, y1`` are given) sub-sampled by ``zoom``; this module renders
exactly that window from the robot's pose in the :class:`~testbed.robots.world.World`:

- the floor (light grey, a little darker with distance, so range is visible);
- the arena walls (white, ``WALL_HEIGHT`` high);
- the other robots as upright cylinders of ``BODY_HEIGHT`` in their body colours
  (:data:`ROBOT_COLOURS`, by robot index), nearer ones hiding farther ones and the walls;
- above the walls the room (dark grey).

It is a column ray caster (one ray per image column, exact per pixel row), done with numpy over
at most a few thousand pixels; nothing is computed unless a client asks for an image, so the
main loop pays nothing for it.

Pixels leave as the firmware sends them: greyscale one byte per pixel, or RGB565 two bytes
per pixel, high byte first (the camera's own byte order, which GCtronic's monitor and pyePuck
decode).
"""

from __future__ import annotations

import math

import numpy as np

#: Full array of the camera (the firmware's ARRAY_WIDTH / ARRAY_HEIGHT).
ARRAY_WIDTH = 640
ARRAY_HEIGHT = 480
#: Horizontal field of view of the full array (rad), as in the Webots e-puck model (0.84 rad).
FIELD_OF_VIEW = 0.84
#: Height of the lens above the floor and its distance ahead of the body's centre (m).
CAMERA_HEIGHT = 0.030
CAMERA_FORWARD = 0.035
WALL_HEIGHT = 0.05
BODY_HEIGHT = 0.05
GREY_SCALE_MODE = 0
RGB_565_MODE = 1

FLOOR_RGB = (200, 200, 190)
WALL_RGB = (250, 250, 250)
ROOM_RGB = (60, 60, 70)
#: Body colours of robots 1, 2, 3, ... (list index k - 1, repeating): red, green, blue, yellow, magenta, cyan.
ROBOT_COLOURS = ((220, 40, 40), (40, 180, 60), (40, 80, 220), (230, 200, 40), (200, 60, 200),
                 (40, 200, 200))


def _ray_box(px, py, dx, dy, hw, hh):
    """(C,) distance from inside the box |x|<=hw, |y|<=hh to its wall along unit rays (dx, dy)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(dx > 1e-12, (hw - px) / dx, np.where(dx < -1e-12, (-hw - px) / dx, np.inf))
        ty = np.where(dy > 1e-12, (hh - py) / dy, np.where(dy < -1e-12, (-hh - py) / dy, np.inf))
    return np.maximum(np.minimum(tx, ty), 0.0)


def _ray_circle(px, py, dx, dy, cx, cy, r):
    """(C,) distance along unit rays to a circle's near side (inf where missed or behind)."""
    ox, oy = px - cx, py - cy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - r * r
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0.0))
    t = -b - root
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def render_rgb(world, robot: int, t: float, width: int, height: int, zoom: int = 1,
               x1: int | None = None, y1: int | None = None) -> np.ndarray:
    """(height, width, 3) uint8 image robot ``robot`` sees at time ``t``."""
    width, height, zoom = max(int(width), 0), max(int(height), 0), max(int(zoom), 1)
    image = np.empty((height, width, 3), np.uint8)
    if width == 0 or height == 0:
        return image
    if x1 is None:
        x1 = (ARRAY_WIDTH - width * zoom) // 2
    if y1 is None:
        y1 = (ARRAY_HEIGHT - height * zoom) // 2
    focal = 0.5 * ARRAY_WIDTH / math.tan(0.5 * FIELD_OF_VIEW)     # pixels
    cols = x1 + (np.arange(width) + 0.5) * zoom - 0.5 * ARRAY_WIDTH
    rows = y1 + (np.arange(height) + 0.5) * zoom - 0.5 * ARRAY_HEIGHT
    x, y, th = world.pose_of(robot, t)
    cx, cy = x + CAMERA_FORWARD * math.cos(th), y + CAMERA_FORWARD * math.sin(th)
    angles = th - np.arctan2(cols, focal)            # image x to the right = clockwise
    dx, dy = np.cos(angles), np.sin(angles)
    cos_off = np.cos(angles - th)                    # ray length -> depth along the optical axis
    arena = world.arena
    wall = (_ray_box(cx, cy, dx, dy, 0.5 * arena.width, 0.5 * arena.height)
            if arena is not None else np.full(width, np.inf))
    nearest = np.full(width, np.inf)
    who = np.full(width, -1)
    radius = world.geometry.body_radius
    for j in range(world.n_robots):
        if j == robot:
            continue
        ox, oy, _ = world.pose_of(j, t)
        d = _ray_circle(cx, cy, dx, dy, ox, oy, radius)
        closer = d < nearest
        nearest = np.where(closer, d, nearest)
        who = np.where(closer, j, who)
    # Row r looks at elevation tan(e) = -rows[r] / focal (image y down); a surface at depth z
    # spans tan(e) from -CAMERA_HEIGHT / z (its foot) to (top - CAMERA_HEIGHT) / z.
    tan_e = (-rows / focal)[:, None]                               # (H, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        z_wall = (wall * cos_off)[None, :]
        z_body = (nearest * cos_off)[None, :]
        on_wall = tan_e * z_wall <= WALL_HEIGHT - CAMERA_HEIGHT
        on_body = (tan_e * z_body <= BODY_HEIGHT - CAMERA_HEIGHT) & (tan_e * z_body >= -CAMERA_HEIGHT)
        floor_depth = np.where(tan_e < 0, CAMERA_HEIGHT / -tan_e, np.inf)   # (H, 1)
    image[:] = ROOM_RGB
    image[np.broadcast_to(on_wall, (height, width))] = WALL_RGB
    floor = np.broadcast_to(floor_depth < z_wall, (height, width))
    shade = np.clip(1.0 - 0.35 * np.broadcast_to(floor_depth, (height, width)), 0.55, 1.0)
    for k in range(3):
        channel = image[..., k]
        channel[floor] = (FLOOR_RGB[k] * shade[floor]).astype(np.uint8)
    body = on_body & np.isfinite(z_body)
    for j in set(who[who >= 0].tolist()):
        mask = body & (who == j)[None, :]
        image[mask] = ROBOT_COLOURS[j % len(ROBOT_COLOURS)]
    return image


def encode(image: np.ndarray, mode: int) -> bytes:
    """Pixels as the firmware sends them: greyscale bytes (mode 0) or RGB565 high byte first."""
    rgb = image.astype(np.uint16)
    if mode == GREY_SCALE_MODE:
        grey = (rgb[..., 0] * 77 + rgb[..., 1] * 150 + rgb[..., 2] * 29) >> 8
        return grey.astype(np.uint8).tobytes()
    value = ((rgb[..., 0] >> 3) << 11) | ((rgb[..., 1] >> 2) << 5) | (rgb[..., 2] >> 3)
    return value.astype(">u2").tobytes()


def decode_rgb565(data: bytes, width: int, height: int) -> np.ndarray:
    """(height, width, 3) uint8 from RGB565 high-byte-first pixels (the inverse of :func:`encode`)."""
    value = np.frombuffer(data, ">u2", width * height).reshape(height, width).astype(np.uint16)
    r = ((value >> 11) & 0x1F) << 3
    g = ((value >> 5) & 0x3F) << 2
    b = (value & 0x1F) << 3
    return np.stack([r, g, b], axis=-1).astype(np.uint8)


def image_bytes(world, robot: int, t: float, mode: int, width: int, height: int, zoom: int,
                x1: int | None = None, y1: int | None = None, size: int | None = None) -> bytes:
    """The ``size`` image bytes of ``-I`` (padded or cut to ``size`` if given)."""
    data = encode(render_rgb(world, robot, t, width, height, zoom, x1, y1), mode)
    if size is not None:
        data = data[:size] + bytes(max(size - len(data), 0))
    return data
