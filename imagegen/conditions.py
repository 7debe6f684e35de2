"""Named benchmark conditions and random scenes drawn from them.

A condition fixes the image size and the ranges of the camera (height 1.2-2.0 m, tilt, lens
distortion), of the optics and sensor (blur, light level, noise, JPEG) and of the scene (robot
count, special cases: one marker motion-blurred, one crossed by a cable). :func:`draw` turns a
condition and a seed into a :class:`Sample`: the frame and its truth.

The focal length is chosen per scene so that the arena (a 1 m square) with a 10 cm margin fills
the image's shorter side, as a lab would mount a camera: the black disc of a robot marker is
then about 21 px across at 640x480, 32 px at 1280x720 and 48 px at 1920x1080 (less on the far
side of a tilted view).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from imagegen import render

#: The floor landmarks (id, x, y) m: corners and the middle of two walls.
LANDMARKS = ((0, 0.45, 0.45), (1, -0.45, 0.45), (2, -0.45, -0.45), (3, 0.45, -0.45), (4, 0.0, 0.45), (5, 0.0, -0.45))
ROBOT_IDS = tuple(range(20))
BODY_RADIUS = 0.035
MARKER_HEIGHT = 0.053
LANDMARK_RADIUS = 0.040


@dataclass(frozen=True)
class Condition:
    """Ranges of one benchmark condition (each range (lo, hi) is drawn uniformly per scene)."""

    name: str
    size: tuple[int, int] = (1280, 720)
    robots: tuple[int, int] = (4, 12)
    height: tuple[float, float] = (1.2, 2.0)
    tilt_deg: tuple[float, float] = (0.0, 20.0)
    k1: tuple[float, float] = (-0.12, 0.0)
    k2: tuple[float, float] = (0.0, 0.05)
    tangential: float = 0.001
    blur: tuple[float, float] = (0.6, 1.0)
    light: tuple[float, float] = (0.8, 1.0)
    gradient: float = 0.3  # largest light change per metre
    vignetting: tuple[float, float] = (0.1, 0.35)
    full_well: float = 6000.0
    read_noise: float = 5.0
    jpeg: int = 90
    intrinsics_given: bool = True
    motion_px: tuple[float, float] = (0.0, 0.0)  # one robot moved this far during the exposure
    cable: bool = False  # one marker crossed by a 3 mm cable
    description: str = ""

    def with_(self, **changes) -> "Condition":
        return replace(self, **changes)


_NOMINAL = Condition("720p-nominal", description="1280x720, k1 -0.12..0, tilt 0-20 deg, blur 0.6-1.0 px, JPEG 90")
_HARD = dict(k1=(-0.25, -0.25), k2=(0.0, 0.0), tilt_deg=(20.0, 20.0), blur=(1.5, 1.5), jpeg=70, light=(0.4, 0.4))

#: The conditions of the benchmark, by name, in table order.
CONDITIONS = {c.name: c for c in [
    Condition("720p-mild", k1=(0.0, 0.0), k2=(0.0, 0.0), tangential=0.0, tilt_deg=(0.0, 5.0), blur=(0.5, 0.7),
              full_well=20000.0, read_noise=2.0, jpeg=0, gradient=0.1, vignetting=(0.0, 0.1),
              description="1280x720, no distortion, mild noise, no JPEG"),
    _NOMINAL,
    _NOMINAL.with_(name="720p-distortion", k1=(-0.3, -0.15), k2=(0.0, 0.1),
                   description="nominal with strong barrel distortion, k1 -0.3..-0.15"),
    _NOMINAL.with_(name="1080p-20", size=(1920, 1080), robots=(20, 20), description="1920x1080, 20 robots"),
    _NOMINAL.with_(name="vga-4", size=(640, 480), robots=(4, 4), description="640x480, 4 robots"),
    _NOMINAL.with_(name="vga-20", size=(640, 480), robots=(20, 20), description="640x480, 20 robots"),
    _NOMINAL.with_(name="720p-blur1.5", blur=(1.5, 1.5), description="nominal, lens blur sigma 1.5 px"),
    _NOMINAL.with_(name="720p-light40", light=(0.4, 0.4), description="nominal, 40 % light"),
    _NOMINAL.with_(name="vga-light40", size=(640, 480), light=(0.4, 0.4), description="640x480, 40 % light"),
    _NOMINAL.with_(name="vga-blur1.5", size=(640, 480), blur=(1.5, 1.5), description="640x480, blur 1.5 px"),
    _NOMINAL.with_(name="vga-hard", size=(640, 480), **_HARD,
                   description="640x480, k1 -0.25, tilt 20 deg, blur 1.5, JPEG 70, 40 % light"),
    _NOMINAL.with_(name="720p-hard", **_HARD, description="1280x720, k1 -0.25, tilt 20 deg, blur 1.5, JPEG 70, 40 % light"),
    _NOMINAL.with_(name="720p-tilt-noK", tilt_deg=(5.0, 15.0), intrinsics_given=False,
                   description="tilt 5-15 deg, intrinsics not given (estimated)"),
    _NOMINAL.with_(name="720p-nominal-noK", intrinsics_given=False, description="nominal, intrinsics not given"),
    _NOMINAL.with_(name="720p-motion", motion_px=(3.0, 6.0), description="nominal, one robot motion-blurred 3-6 px"),
    _NOMINAL.with_(name="720p-cable", cable=True, description="nominal, a 3 mm cable across one marker"),
]}


@dataclass
class Sample:
    """One generated frame and its truth.

    Attributes:
        image: (H, W) uint8 grey frame.
        ids: (N,) robot IDs; poses: (N, 3) x, y, heading (marker plane, mid-exposure).
        top_reflectance: (N,) of the robots' top rings.
        special: (N,) bool, the robot that is motion-blurred or crossed by the cable.
        camera_matrix (3, 3), distortion (5,): the true lens; rotation (3, 3), centre (3,): the
            true camera pose (columns of rotation: camera axes in the world).
        layout: {landmark id: (x, y)}.
        disc_radius_px: (N,) the black disc's mean radius in the image (px).
    """

    condition: str
    seed: int
    image: np.ndarray
    ids: np.ndarray
    poses: np.ndarray
    top_reflectance: np.ndarray
    special: np.ndarray
    camera_matrix: np.ndarray
    distortion: np.ndarray
    rotation: np.ndarray
    centre: np.ndarray
    layout: dict = field(default_factory=dict)
    disc_radius_px: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def project(self, points: np.ndarray) -> np.ndarray:
        """True pixels (..., 2) of world points (..., 3)."""
        k = self.camera_matrix
        lens = render.Lens(0, 0, k[0, 0], k[1, 1], k[0, 2], k[1, 2], self.distortion)
        return render.project(lens, render.Pose(self.rotation, self.centre), points)


def _top_reflectance(rng: np.random.Generator) -> float:
    # half of the robots grey (the hard case of a dark disc merging with its surround), the
    # rest dark or light
    u = rng.uniform()
    if u < 0.5:
        return float(rng.uniform(0.3, 0.5))
    if u < 0.75:
        return float(rng.uniform(0.05, 0.25))
    return float(rng.uniform(0.6, 0.9))


def _place_robots(rng: np.random.Generator, count: int) -> np.ndarray:
    poses = []
    lms = np.array([(x, y) for _, x, y in LANDMARKS])
    limit = 0.5 - 0.045
    for _ in range(count * 1000):
        p = rng.uniform(-limit, limit, 2)
        if any(np.hypot(*(p - q[:2])) < 2 * BODY_RADIUS + 0.012 for q in poses):
            continue
        if np.min(np.hypot(*(lms - p).T)) < BODY_RADIUS + LANDMARK_RADIUS + 0.01:
            continue
        poses.append((p[0], p[1], rng.uniform(-np.pi, np.pi)))
        if len(poses) == count:
            return np.array(poses)
    raise RuntimeError(f"cannot place {count} robots apart")


def camera_for(condition: Condition, rng: np.random.Generator) -> tuple[render.Lens, render.Pose]:
    """A random lens and pose of the condition, the focal length fitting the arena in view."""
    w, h = condition.size
    height = rng.uniform(*condition.height)
    tilt = rng.uniform(*condition.tilt_deg)
    pose = render.Pose.looking_at(rng.uniform(-0.03, 0.03, 2), height, tilt, rng.uniform(0, 360),
                                  rng.uniform(-4, 4))
    cx = (w - 1) / 2 + rng.uniform(-0.02, 0.02) * w
    cy = (h - 1) / 2 + rng.uniform(-0.02, 0.02) * h
    k1 = rng.uniform(*condition.k1)
    k2 = rng.uniform(*condition.k2)
    p1, p2 = rng.uniform(-condition.tangential, condition.tangential, 2)
    dist = np.array([k1, k2, p1, p2, 0.0])
    # the arena with a 10 cm margin must fit: scale f so that its distorted corners land inside
    e = 0.6
    corners = np.array([[x, y, 0.0] for x in np.linspace(-e, e, 7) for y in np.linspace(-e, e, 7)
                        if abs(x) == e or abs(y) == e])
    pc = pose.world_to_camera(corners)
    xn, yn = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
    lens = render.Lens(w, h, 1.0, 1.0, 0.0, 0.0, dist)
    f = 1.0
    for _ in range(30):  # (the distorted extent depends on f only through the fitting; iterate)
        xd, yd = lens.distort(xn, yn)
        room_x = np.where(xd > 0, w - 1 - cx, cx) * 0.97
        room_y = np.where(yd > 0, h - 1 - cy, cy) * 0.97
        f_new = float(np.min(np.minimum(room_x / np.maximum(np.abs(xd), 1e-9), room_y / np.maximum(np.abs(yd), 1e-9))))
        if abs(f_new - f) < 1e-6:
            break
        f = f_new
    fy = f * (1.0 + rng.uniform(-0.002, 0.002))
    return render.Lens(w, h, f, fy, cx, cy, dist), pose


def draw(condition: Condition | str, seed: int, supersample: int = 0, ids: tuple = ROBOT_IDS) -> Sample:
    """The frame and truth of scene ``seed`` of ``condition`` (``supersample`` rays per pixel
    side near objects; 0: 4, or 3 from 1920 px width where a pixel is under 1 mm); robot IDs
    drawn from ``ids`` (any printed on the sheets; by default the one-ring IDs 0-19)."""
    if isinstance(condition, str):
        condition = CONDITIONS[condition]
    rng = np.random.default_rng([seed, sum(map(ord, condition.name))])
    lens, pose = camera_for(condition, rng)
    count = int(rng.integers(condition.robots[0], condition.robots[1] + 1))
    poses = _place_robots(rng, count)
    ids = rng.choice(ids, count, replace=False)
    tops = np.array([_top_reflectance(rng) for _ in range(count)])
    sides = rng.uniform(0.15, 0.6, count)
    special = np.zeros(count, bool)
    robots = [render.Robot(poses[i:i + 1], int(ids[i]), float(tops[i]), float(sides[i])) for i in range(count)]
    cables = []
    z = MARKER_HEIGHT
    if condition.motion_px[1] > 0 or condition.cable:
        j = int(rng.integers(count))
        special[j] = True
        if condition.motion_px[1] > 0:
            length_px = rng.uniform(*condition.motion_px)
            depth = pose.world_to_camera(np.array([poses[j, 0], poses[j, 1], z]))[2]
            length = length_px * depth / lens.fx
            a = rng.uniform(0, 2 * np.pi)
            turn = rng.uniform(-0.1, 0.1)  # rad over the exposure
            s = np.linspace(-0.5, 0.5, 12)
            robots[j].poses = np.column_stack([poses[j, 0] + s * length * np.cos(a), poses[j, 1] + s * length * np.sin(a),
                                               poses[j, 2] + s * turn])
        if condition.cable:
            a = rng.uniform(0, np.pi)
            off = rng.uniform(-0.012, 0.012)
            n = np.array([-np.sin(a), np.cos(a)])
            mid = poses[j, :2] + off * n
            u = np.array([np.cos(a), np.sin(a)])
            cables.append(render.Cable(np.array([*(mid - 0.06 * u), z + 0.002]), np.array([*(mid + 0.06 * u), z + 0.002])))
    g = rng.uniform(-1, 1, 2)
    g = g / max(1e-9, np.hypot(*g)) * rng.uniform(0, condition.gradient)
    scene = render.Scene(
        robots=robots, landmarks=[(lid, x, y, float(rng.uniform(-np.pi, np.pi))) for lid, x, y in LANDMARKS],
        cables=cables, floor_reflectance=float(rng.uniform(0.3, 0.6)), floor_texture=float(rng.uniform(0.02, 0.06)),
        floor_seed=int(rng.integers(1 << 30)), paper=float(rng.uniform(0.82, 0.92)), ink=float(rng.uniform(0.03, 0.07)),
        side_light=float(rng.uniform(0.3, 0.6)), shadow=float(rng.uniform(0.15, 0.4)), light_gradient=(float(g[0]), float(g[1])))
    sensor = render.Sensor(blur_sigma=float(rng.uniform(*condition.blur)), vignetting=float(rng.uniform(*condition.vignetting)),
                           light=float(rng.uniform(*condition.light)), full_well=condition.full_well,
                           read_noise=condition.read_noise, jpeg_quality=condition.jpeg)
    supersample = supersample or (3 if condition.size[0] >= 1920 else 4)
    image = render.Renderer(lens, pose, supersample).render(scene, sensor, rng)
    # disc radius in the image: mean distance of the projected outer black edge from its centre
    a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ring = np.stack([poses[:, 0, None] + 0.027 * np.cos(a), poses[:, 1, None] + 0.027 * np.sin(a),
                     np.full((count, 16), z)], axis=-1)
    proj = render.project(lens, pose, ring)
    radius = np.linalg.norm(proj - proj.mean(axis=1, keepdims=True), axis=2).mean(axis=1)
    return Sample(condition.name, seed, image, ids.astype(int), poses, tops, special, lens.camera_matrix,
                  dist_copy(lens.distortion), pose.rotation, pose.centre,
                  {lid: (x, y) for lid, x, y in LANDMARKS}, radius)


def dist_copy(d: np.ndarray) -> np.ndarray:
    return np.array(d, float).copy()
