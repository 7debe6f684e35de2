"""Peer marker families on the independent generator's scenes: ArUco 4x4_50 and AprilTag 36h11.

For scripts/compare_markers.py: the scene of a condition and seed is drawn as in
:func:`imagegen.conditions.draw` (same camera, light, sensor and robot poses), but with robot
bodies 90 mm across so that a 60 mm square card fits on them, and each robot carries either the
project's printed card or a tag: a 54 mm black square (the project's black disc is 54 mm across)
with the family's cells, on a 60 mm white square card. The textures here are made from OpenCV's
own tag images, so the peers are read from exactly what their detectors expect.

(Kept out of :func:`imagegen.evaluate.generator_version`: these frames are not cached.)
"""

from __future__ import annotations

import contextlib
import dataclasses

import cv2
import numpy as np

from imagegen import conditions as cond, render, sheets

BODY_RADIUS = 0.045
CARD = 0.060
BLACK = 0.054
FAMILIES = {"aruco": (cv2.aruco.DICT_4X4_50, 6), "apriltag": (cv2.aruco.DICT_APRILTAG_36h11, 8)}


class TagTexture:
    """A square tag card with the :class:`imagegen.sheets.CardTexture` interface (``radius``,
    ``sample``); outside the square (but inside ``radius``) it shows the robot's top."""

    def __init__(self, family: str, marker_id: int, top_fraction: float):
        dictionary_id, cells = FAMILIES[family]
        dictionary = cv2.aruco.getPredefinedDictionary(dictionary_id)
        self.cells = (cv2.aruco.generateImageMarker(dictionary, int(marker_id), cells) > 127).astype(np.float32)
        self.n = cells
        self.radius = BODY_RADIUS
        self.top_fraction = top_fraction

    def sample(self, local: np.ndarray) -> np.ndarray:
        """Fraction (0 ink .. 1 paper) at points (..., 2) m of the card's frame (x forward)."""
        x, y = local[..., 0], local[..., 1]
        out = np.full(x.shape, self.top_fraction, np.float32)
        card = (np.abs(x) <= CARD / 2) & (np.abs(y) <= CARD / 2)
        out[card] = 1.0
        half = BLACK / 2
        tag = (np.abs(x) < half) & (np.abs(y) < half)
        # image row r runs against marker y, column c along marker x (the heading)
        c = np.clip(((x[tag] + half) / BLACK * self.n).astype(int), 0, self.n - 1)
        r = np.clip(((half - y[tag]) / BLACK * self.n).astype(int), 0, self.n - 1)
        out[tag] = self.cells[r, c]
        return out


@contextlib.contextmanager
def drawn_as(family: str, robots: list[render.Robot], scene: render.Scene):
    """Render with the robots' cards replaced by tags of ``family`` ("ours": the printed cards
    within the larger top)."""
    if family == "ours":
        yield
        return
    original = sheets.card
    textures = {r.marker_id: TagTexture(family, r.marker_id, (r.top_reflectance - scene.ink) / (scene.paper - scene.ink))
                for r in robots}

    def card(kind, marker_id):
        return textures[int(marker_id)] if kind == "robot" else original(kind, marker_id)

    sheets.card = card
    try:
        yield
    finally:
        sheets.card = original


def _place(rng, count):
    lms = np.array([(x, y) for _, x, y in cond.LANDMARKS])
    poses = []
    limit = 0.5 - 0.055
    for _ in range(count * 2000):
        p = rng.uniform(-limit, limit, 2)
        if any(np.hypot(*(p - q[:2])) < 2 * BODY_RADIUS + 0.012 for q in poses):
            continue
        if np.min(np.hypot(*(lms - p).T)) < BODY_RADIUS + cond.LANDMARK_RADIUS + 0.01:
            continue
        poses.append((p[0], p[1], rng.uniform(-np.pi, np.pi)))
        if len(poses) == count:
            return np.array(poses)
    raise RuntimeError(f"cannot place {count} robots apart")


def _scene_of(condition: str, seed: int, robots: int):
    """The camera, robots and light of a scene of ``condition`` and ``seed`` (the draws of
    :func:`draw_families`, in its order), with the noise seed of its sensor."""
    c = cond.CONDITIONS[condition]
    rng = np.random.default_rng([seed, 7, sum(map(ord, condition))])
    lens, pose = cond.camera_for(c, rng)
    count = min(robots, c.robots[1])
    poses = _place(rng, count)
    ids = rng.choice(cond.ROBOT_IDS, count, replace=False)
    tops = np.array([cond._top_reflectance(rng) for _ in range(count)])
    sides = rng.uniform(0.15, 0.6, count)
    bots = [render.Robot(poses[i:i + 1], int(ids[i]), float(tops[i]), float(sides[i])) for i in range(count)]
    g = rng.uniform(-1, 1, 2)
    g = g / max(1e-9, np.hypot(*g)) * rng.uniform(0, c.gradient)
    scene = render.Scene(
        robots=bots, landmarks=[(lid, x, y, float(rng.uniform(-np.pi, np.pi))) for lid, x, y in cond.LANDMARKS],
        floor_reflectance=float(rng.uniform(0.3, 0.6)), floor_texture=float(rng.uniform(0.02, 0.06)),
        floor_seed=int(rng.integers(1 << 30)), paper=float(rng.uniform(0.82, 0.92)), ink=float(rng.uniform(0.03, 0.07)),
        side_light=float(rng.uniform(0.3, 0.6)), shadow=float(rng.uniform(0.15, 0.4)),
        light_gradient=(float(g[0]), float(g[1])), body_radius=BODY_RADIUS)
    sensor = render.Sensor(blur_sigma=float(rng.uniform(*c.blur)), vignetting=float(rng.uniform(*c.vignetting)),
                           light=float(rng.uniform(*c.light)), full_well=c.full_well, read_noise=c.read_noise,
                           jpeg_quality=c.jpeg)
    noise_seed = int(rng.integers(1 << 30))
    renderer = render.Renderer(lens, pose, 3 if c.size[0] >= 1920 else 4)
    return lens, pose, ids, poses, tops, bots, scene, sensor, noise_seed, renderer


def _truth(condition, seed, image, ids, poses, tops, lens, pose) -> cond.Sample:
    return cond.Sample(condition, seed, image, ids.astype(int), poses, tops, np.zeros(len(ids), bool),
                       lens.camera_matrix, lens.distortion.copy(), pose.rotation, pose.centre,
                       {lid: (x, y) for lid, x, y in cond.LANDMARKS})


def draw_families(condition: str, seed: int, families=("ours", "aruco", "apriltag"), robots: int = 8):
    """{family: image} of one scene of ``condition`` and its truth (a Sample whose image is ours)."""
    lens, pose, ids, poses, tops, bots, scene, sensor, noise_seed, renderer = _scene_of(condition, seed, robots)
    images = {}
    for family in families:
        with drawn_as(family, bots, scene):
            images[family] = renderer.render(scene, sensor, np.random.default_rng(noise_seed))
    return images, _truth(condition, seed, images[families[0]], ids, poses, tops, lens, pose)


#: The motion between two frames of :func:`draw_next_frame`: an E-puck at its top speed
#: (0.129 m/s; 4.9 rad/s turning on the spot, its wheels 53 mm apart) seen at 30 frames/s moves
#: 4.3 mm or turns 0.16 rad a frame; a formation's robots move and turn together at a fraction
#: of that.
NEXT_FRAME_STEP = 0.004
NEXT_FRAME_TURN = float(np.radians(3.0))
#: The share of the frame interval the exposure takes (the motion blur of the next frame).
NEXT_FRAME_EXPOSURE = 0.3


def draw_next_frame(condition: str, seed: int, step: float = NEXT_FRAME_STEP, turn: float = NEXT_FRAME_TURN,
                    exposure: float = NEXT_FRAME_EXPOSURE, robots: int = 8, frames: int = 1):
    """The scene of :func:`draw_families` (the project's cards), ``frames`` frames later: each
    robot driving ``step`` m a frame forward or backward and turning ``turn`` rad a frame either
    way (both signs drawn per robot, kept over the frames; each frame's step along the mean of its
    headings), blurred over the last ``exposure`` of the last frame's motion, with new sensor
    noise. The robots are not kept apart: a few frames' motion does not bring them together.

    Returns the image and its truth (a Sample; poses at mid-exposure)."""
    if frames < 1:
        raise ValueError(f"frames must be at least 1, not {frames}")
    lens, pose, ids, poses, tops, bots, scene, sensor, noise_seed, renderer = _scene_of(condition, seed, robots)
    rng = np.random.default_rng([seed, 11, sum(map(ord, condition))])
    signs = rng.choice([-1.0, 1.0], (len(ids), 2))

    def after(fraction):
        """(N, 3) poses ``frames - 1 + fraction`` frames on."""
        out = poses.copy()
        for k in range(frames):
            share = fraction if k == frames - 1 else 1.0
            heading = out[:, 2] + signs[:, 1] * turn * share
            mean = 0.5 * (out[:, 2] + heading)  # (a turn while driving: along the mean heading)
            out[:, 0] += signs[:, 0] * step * share * np.cos(mean)
            out[:, 1] += signs[:, 0] * step * share * np.sin(mean)
            out[:, 2] = heading
        return out

    shares = np.linspace(1.0 - exposure, 1.0, 5)  # (the exposure ends at the frame's time)
    path = np.stack([after(f) for f in shares], axis=1)  # (N, 5, 3)
    moved = [render.Robot(path[i], robot.marker_id, robot.top_reflectance, robot.side_reflectance)
             for i, robot in enumerate(bots)]
    scene = dataclasses.replace(scene, robots=moved)
    image = renderer.render(scene, sensor, np.random.default_rng([noise_seed, frames]))
    return image, _truth(condition, seed, image, ids, after(1.0 - 0.5 * exposure), tops, lens, pose)
