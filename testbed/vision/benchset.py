"""The localiser's accuracy benchmark: generated frames with ground truth, and their scoring.

Frames come from the synthetic camera (:mod:`testbed.camera`) in a deliberately hard setup: a
camera tilted 20 deg with the C525 lens distortion, noise, lens blur, an illumination gradient,
vignetting and motion blur of moving robots; 4 to 12 robots at random poses over the whole
arena (bodies not overlapping each other or the landmarks) and six floor landmarks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.camera.timing import Exposure
from testbed.vision import markers

#: Camera settings of the benchmark (keys of testbed.camera.SETTINGS_KEYS).
BENCH_CAMERA = {
    "height_above_floor": 1.6,
    "tilt_deg": 20.0,
    "yaw_deg": 3.0,
    "noise": 3.0,
    "psf_sigma": 0.9,
    "illumination_gradient": [0.35, -0.25],
    "vignetting": 0.35,
    "landmarks": [
        {"id": 0, "x": 0.45, "y": 0.45}, {"id": 1, "x": -0.45, "y": 0.45},
        {"id": 2, "x": -0.45, "y": -0.45}, {"id": 3, "x": 0.45, "y": -0.45},
        {"id": 4, "x": 0.0, "y": 0.45}, {"id": 5, "x": 0.0, "y": -0.45},
    ],
}

#: E-puck body radius (m) and clearances used to place robots.
BODY_RADIUS = 0.035
WALL_CLEARANCE = 0.04


def bench_camera(seed: int = 0, settings: dict | None = None):
    """The benchmark's SyntheticCamera (``settings`` override BENCH_CAMERA keys)."""
    from testbed.camera import camera_from_settings

    merged = dict(BENCH_CAMERA)
    merged.update(settings or {})
    return camera_from_settings(merged, seed=seed)


def random_poses(rng: np.random.Generator, count: int, obstacles: np.ndarray, half: float = 0.5,
                 min_gap: float = 0.03, obstacle_radius: float = markers.LANDMARK_DIAMETER / 2) -> np.ndarray:
    """Poses (count, 3) uniformly over the arena, bodies apart from each other and from obstacles (K, 2)."""
    poses = []
    limit = half - WALL_CLEARANCE
    for _ in range(count * 500):
        p = rng.uniform(-limit, limit, 2)
        if any(np.hypot(*(p - q[:2])) < 2 * BODY_RADIUS + min_gap for q in poses):
            continue
        if len(obstacles) and np.min(np.hypot(*(obstacles - p).T)) < BODY_RADIUS + obstacle_radius + min_gap:
            continue
        poses.append(np.array([p[0], p[1], rng.uniform(-np.pi, np.pi)]))
        if len(poses) == count:
            return np.array(poses)
    raise RuntimeError(f"could not place {count} robots apart; ask for fewer")


def generate(n_frames: int, seed: int = 0, robots: tuple[int, int] = (4, 12), camera=None,
             max_speed: float = 0.13, max_turn: float = 2.0, ids: tuple[int, ...] = markers.LEGACY_ROBOT_IDS):
    """Yield ``(frame, truth)`` for ``n_frames`` independent random scenes.

    Each robot moves at up to ``max_speed`` m/s and turns at up to ``max_turn`` rad/s during
    the exposure (motion blur); IDs are drawn at random from ``ids`` (by default the one-ring
    IDs 0-19, so the scenes and the figures measured on them stay those of earlier versions).
    """
    camera = camera or bench_camera(seed)
    rng = np.random.default_rng(seed)
    obstacles = np.array([[lm.x, lm.y] for lm in camera.scene.landmarks]).reshape(-1, 2)
    exposure = camera.timing.exposure
    for index in range(n_frames):
        count = int(rng.integers(robots[0], robots[1] + 1))
        mid = random_poses(rng, count, obstacles)
        speed = rng.uniform(0, max_speed, count)
        turn = rng.uniform(-max_turn, max_turn, count)
        half = 0.5 * exposure
        delta = np.column_stack([speed * np.cos(mid[:, 2]) * half, speed * np.sin(mid[:, 2]) * half, turn * half])
        drawn = rng.choice(ids, count, replace=False)
        t = index / camera.timing.fps
        exp = Exposure(index, t - half, t + half, t + half + camera.timing.latency, False)
        frame, truth = camera.capture(exp, mid - delta, mid + delta, drawn)
        yield frame, truth


@dataclass
class Score:
    """Accuracy over a benchmark set (positions m, headings rad)."""

    visible: int = 0
    detected: int = 0
    id_errors: int = 0
    false_detections: int = 0
    position_errors: list = None
    heading_errors: list = None

    def __post_init__(self):
        self.position_errors = [] if self.position_errors is None else self.position_errors
        self.heading_errors = [] if self.heading_errors is None else self.heading_errors

    def add(self, detections, truth, match_radius: float = 0.02) -> None:
        """Score one frame: each detection is matched to the true robot nearest to it."""
        true_xy = truth.poses[:, :2]
        self.visible += int(np.count_nonzero(truth.in_view))
        for marker_id, pose in zip(detections.ids, detections.poses):
            d = np.hypot(*(true_xy - pose[:2]).T) if len(true_xy) else np.zeros(0)
            if not len(d) or d.min() > match_radius:
                self.false_detections += 1
                continue
            k = int(np.argmin(d))
            if int(truth.ids[k]) != int(marker_id):
                self.id_errors += 1
                continue
            self.detected += 1
            self.position_errors.append(float(d[k]))
            self.heading_errors.append(float(np.angle(np.exp(1j * (pose[2] - truth.poses[k, 2])))))

    def summary(self) -> dict:
        pos = np.array(self.position_errors) * 1e3
        head = np.degrees(np.array(self.heading_errors))
        return {
            "visible": self.visible, "detected": self.detected,
            "detection_rate": self.detected / self.visible if self.visible else float("nan"),
            "id_errors": self.id_errors, "false_detections": self.false_detections,
            "position_rms_mm": float(np.sqrt(np.mean(pos ** 2))) if len(pos) else float("nan"),
            "position_max_mm": float(pos.max()) if len(pos) else float("nan"),
            "heading_rms_deg": float(np.sqrt(np.mean(head ** 2))) if len(head) else float("nan"),
            "heading_max_deg": float(np.abs(head).max()) if len(head) else float("nan"),
        }


def calibrate_bench_camera(camera):
    """Floor calibration of ``camera`` from a frame of its landmarks (lens model as intrinsics)."""
    from testbed.vision.calibrate import calibrate_floor, layout_from_scene

    frame, _ = camera.snapshot([], [], t=0.0)
    return calibrate_floor(frame.image, layout_from_scene(camera.scene), camera.model.camera_matrix,
                           camera.model.distortion, marker_height=camera.renderer.marker_height,
                           note="benchmark camera", gamma=camera.effects.gamma)


def hundred_robot_scene():
    """(camera, calibration, poses (100, 3)) of the 100-robot benchmark scene: a 1920x1080 camera
    2.6 m over a 1.6 m x 1.6 m arena (4 corner landmarks), robots on a jittered 10 x 10 grid."""
    settings = {"width": 1920, "height": 1080, "arena_width": 1.6, "arena_depth": 1.6, "height_above_floor": 2.6,
                "tilt_deg": 10.0, "landmarks": "corners"}
    camera = bench_camera(4, settings)
    calibration = calibrate_bench_camera(camera)
    rng = np.random.default_rng(9)
    g = (np.arange(10) - 4.5) * 0.132
    xy = np.array([(x, y) for x in g for y in g]) + rng.uniform(-0.012, 0.012, (100, 2))
    return camera, calibration, np.column_stack([xy, rng.uniform(-np.pi, np.pi, 100)])
