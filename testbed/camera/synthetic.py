"""The synthetic overhead camera: camera model + scene + renderer + effects + timing.

The loop drives it exposure by exposure (times in seconds on the run's clock)::

    camera = camera_from_settings({"height_above_floor": 1.5, "fps": 30}, seed=1)
    exposure = camera.next_exposure()            # index, t_start, t_end, t_ready, dropped
    # ... advance the world to exposure.t_start, read poses (N,3); to t_end, read poses (N,3)
    if not exposure.dropped:
        frame, truth = camera.capture(exposure, poses_start, poses_end, marker_ids)
        # deliver `frame` to the localiser at frame.t_ready; keep `truth` for evaluation only
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from testbed.camera.effects import Effects
from testbed.camera.frame import Frame, FrameTruth
from testbed.camera.model import (C525_DIAGONAL_FOV_DEG, C525_DISTORTION, DEFAULT_HEIGHT, DEFAULT_MOUNT_HEIGHT,
                                  DEFAULT_WIDTH, CameraModel, ViewError, focal_from_diagonal_fov,
                                  overhead_pose, required_height)
from testbed.camera.presets import PRESETS
from testbed.camera.render import Renderer
from testbed.camera.robot_geometry import mid_exposure_markers
from testbed.camera.scene import Landmark, MarkerShapes, RobotBody, Scene, default_landmarks, place
from testbed.camera.timing import Exposure, FrameSchedule, TimingModel
from testbed.errors import ConfigurationError


class SyntheticCamera:
    """A rendered overhead camera with webcam effects and timing, deterministic for a seed.

    Args:
        model: camera intrinsics, distortion and pose.
        scene: arena, landmarks and robot appearance (default: 1 m x 1 m, landmarks 0-3 in the
            corners).
        effects: image effects (default: a typical webcam, grey, no JPEG).
        timing: frame rate, exposure, latency, jitter, drops.
        seed: seed of noise, fixed-pattern noise, latency jitter and drops.
        check_view: raise :class:`~testbed.camera.model.ViewError` unless the arena, the robots'
            tops over it and the landmarks are all in view.
        background_pool: prepared noisy backgrounds (see
            :attr:`~testbed.camera.render.Renderer.background_pool_size`); default: as many as
            fit in 4 MB, 2-16.
        static_cache: read the renderer's static images back from
            :mod:`testbed.camera.static_cache` when an earlier camera drew the same ones.
    """

    def __init__(self, model: CameraModel, scene: Scene | None = None, effects: Effects | None = None,
                 timing: TimingModel | None = None, seed: int = 0, check_view: bool = True,
                 shapes: MarkerShapes | None = None, background_pool: int | None = None,
                 static_cache: bool = False) -> None:
        self.model = model
        self.scene = scene or Scene()
        self.effects = effects or Effects()
        self.timing = timing or TimingModel()
        self.seed = int(seed)
        self.shapes = shapes or MarkerShapes()
        self.scene.check(self.shapes)
        if check_view:
            self.check_view()
        if background_pool is None and not static_cache:
            self.renderer = Renderer(model, self.scene, self.effects, self.seed, self.shapes)
        else:
            self.renderer = Renderer(model, self.scene, self.effects, self.seed, self.shapes,
                                     background_pool=background_pool, static_cache=static_cache)
        self._schedule = FrameSchedule(self.timing, self.seed)
        # The landmarks' truth is the same in every frame (arrays shared by all frames, read-only).
        lms = self.scene.landmarks
        lm_poses = np.array([[lm.x, lm.y, lm.heading] for lm in lms], dtype=float).reshape(-1, 3)
        lm_px = (model.project(np.column_stack([lm_poses[:, :2], np.zeros(len(lms))])) if lms
                 else np.zeros((0, 2)))
        lm_ids = np.array([lm.landmark_id for lm in lms], dtype=int)
        for array in (lm_poses, lm_px, lm_ids):
            array.flags.writeable = False
        self._landmark_truth = (lm_ids, lm_poses, lm_px)
        self._camera_arrays = self.renderer.camera_arrays
        robot_ids = np.asarray(self.shapes.robot_ids, dtype=int)
        self._known_ids = np.zeros(int(robot_ids.max()) + 1 if len(robot_ids) else 0, dtype=bool)
        self._known_ids[robot_ids[robot_ids >= 0]] = True
        self._known_ids = self._known_ids.tolist()

    @property
    def width(self) -> int:
        return self.model.width

    @property
    def height(self) -> int:
        return self.model.height

    # ------------------------------------------------------------------ geometry checks
    def check_view(self, margin: float = 1.0, robot_tops: bool = False) -> None:
        """Raise ViewError naming the first point out of view (arena floor, landmarks; with
        ``robot_tops`` also the tops of robots touching the walls)."""
        check_scene_in_view(self.model, self.scene, self.shapes, margin, robot_tops)

    # ------------------------------------------------------------------ frames
    def next_exposure(self) -> Exposure:
        """Schedule of the next frame (dropped frames included; their ``dropped`` is True)."""
        return self._schedule.next()

    def next_delivered_exposure(self) -> Exposure:
        """Schedule of the next frame that is not dropped."""
        return self._schedule.next_delivered()

    def capture(self, exposure: Exposure, poses_start: np.ndarray, poses_end: np.ndarray,
                ids, truth: bool = True) -> tuple[Frame, FrameTruth | None]:
        """Render the frame of ``exposure`` and its ground truth.

        Args:
            exposure: from :meth:`next_exposure` (a dropped one renders too, but is never
                delivered by a camera source).
            poses_start, poses_end: the robots' true poses (N,3) [x m, y m, heading rad] in the
                arena frame at ``exposure.t_start`` and ``exposure.t_end``.
            ids: their marker IDs (N,).
            truth: False for a caller that needs only the frame (the truth is then None; its
                record costs about a tenth of a small frame's rendering).

        Returns:
            ``(Frame, FrameTruth)``; hand only the frame to the vision side.
        """
        start, end, ids = self._check_robots(poses_start, poses_end, ids)
        image, truth = self._render(exposure.index, exposure.t_exposure, start, end, ids, truth)
        return Frame(image, exposure.t_exposure, exposure.t_ready, exposure.index, exposure.duration), truth

    def snapshot(self, poses: np.ndarray, ids, t: float = 0.0, index: int = 0) -> tuple[Frame, FrameTruth]:
        """One frame of robots standing still at poses (N,3), exposed at ``t`` (no schedule used)."""
        start, end, ids = self._check_robots(poses, poses, ids)
        image, truth = self._render(index, t, start, end, ids)
        latency = self.timing.latency
        half = self.timing.exposure / 2
        return Frame(image, t, t + half + latency, index, self.timing.exposure), truth

    def _render(self, index: int, t_exposure: float, start: np.ndarray, end: np.ndarray, ids: np.ndarray,
                with_truth: bool = True):
        """The image and its truth (None without ``with_truth``); the renderer computes the
        markers' truth in its own pass."""
        with_markers = getattr(self.renderer, "render_with_markers", None)
        if with_markers is None:  # a renderer without it (e.g. an earlier version, for comparisons)
            image = self.renderer.render(start, end, ids, index)
            return image, self.truth(index, t_exposure, start, end, ids) if with_truth else None
        image, mid, centres, in_view = with_markers(start, end, ids, index)
        if not with_truth:
            return image, None
        lm_ids, lm_poses, lm_px = self._landmark_truth
        # start and end are this call's own arrays (copies made by _check_robots).
        return image, FrameTruth(
            index=int(index), t_exposure=float(t_exposure), ids=ids.copy(), poses=mid, poses_start=start,
            poses_end=end, marker_centres_px=centres, in_view=in_view, landmark_ids=lm_ids,
            landmark_poses=lm_poses, landmark_centres_px=lm_px)

    def truth(self, index: int, t_exposure: float, start: np.ndarray, end: np.ndarray, ids) -> FrameTruth:
        """Ground truth for robots moving from ``start`` to ``end`` (N,3) during an exposure."""
        start = np.ascontiguousarray(start, dtype=float).reshape(-1, 3)
        end = np.ascontiguousarray(end, dtype=float).reshape(-1, 3)
        mid, centres, in_view = mid_exposure_markers(start, end, *self._camera_arrays,
                                                     self.renderer.marker_height, self.model.width, self.model.height)
        lm_ids, lm_poses, lm_px = self._landmark_truth
        return FrameTruth(
            index=int(index), t_exposure=float(t_exposure), ids=np.array(ids, dtype=int),
            poses=mid, poses_start=start.copy(), poses_end=end.copy(), marker_centres_px=centres,
            in_view=in_view, landmark_ids=lm_ids, landmark_poses=lm_poses, landmark_centres_px=lm_px)

    def _check_robots(self, poses_start, poses_end, ids):
        start = np.array(poses_start, dtype=float)
        end = np.array(poses_end, dtype=float)
        start = start.reshape(-1, 3) if start.size else np.zeros((0, 3))
        end = end.reshape(-1, 3) if end.size else np.zeros((0, 3))
        ids = np.asarray(ids if ids is not None else [], dtype=int).reshape(-1)
        if not (len(start) == len(end) == len(ids)):
            raise ConfigurationError(
                f"poses_start ({len(start)} rows), poses_end ({len(end)} rows) and ids ({len(ids)}) "
                "must describe the same robots: pass (N,3) poses and N marker IDs")
        known = self._known_ids
        listed = ids.tolist()
        if any(not (0 <= i < len(known) and known[i]) for i in listed):
            bad = [i for i in listed if not (0 <= i < len(known) and known[i])]
            raise ConfigurationError(f"robot marker ID(s) {bad} do not exist; use IDs "
                                     f"{self.shapes.robot_ids[0]}-{self.shapes.robot_ids[-1]}")
        if len(set(listed)) != len(listed):
            raise ConfigurationError(f"robot marker IDs {listed} repeat; each robot needs its own marker")
        # One sum is NaN or infinite if any pose is (or, harmlessly, if it overflows: then check each).
        if not math.isfinite(float(start.sum() + end.sum())) and not (np.isfinite(start).all()
                                                                       and np.isfinite(end).all()):
            raise ConfigurationError("robot poses contain NaN or infinity")
        return start, end, ids

    def describe(self) -> dict:
        """JSON-ready description of the camera (model, timing, effects, scene)."""
        import dataclasses

        return {
            "model": self.model.to_dict(),
            "timing": dataclasses.asdict(self.timing),
            "effects": dataclasses.asdict(self.effects),
            "arena": [self.scene.arena_width, self.scene.arena_depth],
            "marker_height": self.renderer.marker_height,
            "seed": self.seed,
        }


def view_points(scene: Scene, shapes: MarkerShapes, robot_tops: bool = False) -> list[tuple[str, np.ndarray]]:
    """What a camera must see, as (description, world points (M,3)): the arena's floor outline and
    every landmark; with ``robot_tops`` also the outline at the height of the robots' tops (the
    top of a robot touching a wall reaches it, and it sits closer to the camera)."""
    top = scene.body.top_height if scene.body.top_height is not None else shapes.robot_marker_height
    items = [("arena floor", scene.arena_outline(0.0))]
    if robot_tops:
        items.append(("robot tops at the arena walls", scene.arena_outline(top)))
    for lm in scene.landmarks:
        pts = np.vstack([place(np.asarray(p, dtype=float), lm.x, lm.y, lm.heading, 0.0)
                         for p, _ in shapes.landmark(lm.landmark_id)])
        items.append((f"landmark {lm.landmark_id} at ({lm.x:.3f}, {lm.y:.3f}) m", pts))
    return items


def check_scene_in_view(model: CameraModel, scene: Scene, shapes: MarkerShapes, margin: float = 1.0,
                        robot_tops: bool = False) -> None:
    """Raise :class:`ViewError` naming the first point of :func:`view_points` out of view."""
    for what, pts in view_points(scene, shapes, robot_tops):
        model.check_view(pts, what, margin)


# ---------------------------------------------------------------------------- settings
#: Keys accepted by :func:`camera_from_settings`, with their meaning (SI units, px, grey levels).
SETTINGS_KEYS: dict[str, str] = {
    "width": "image width (px), default 1280",
    "height": "image height (px), default 720",
    "focal_length": "focal length fx = fy (px); default from a 69 deg diagonal field of view",
    "diagonal_fov_deg": "diagonal field of view (deg) used when focal_length is not given",
    "principal_point": "[cx, cy] (px); default the image centre",
    "distortion": "[k1, k2, p1, p2, k3] (OpenCV order)",
    "height_above_floor": "camera height above the floor (m), default 1.5",
    "tilt_deg": "tilt of the optical axis from vertical (deg), camera behind -y",
    "yaw_deg": "rotation of the image about the optical axis (deg)",
    "target": "[x, y] floor point on the optical axis (m)",
    "fps": "frame rate (1/s)",
    "exposure": "exposure time (s)",
    "latency": "time from the end of exposure to the frame being ready (s)",
    "latency_jitter": "standard deviation of the latency (s)",
    "drop_rate": "probability that a frame is lost",
    "start_time": "exposure start of frame 0 (s)",
    "noise": "noise standard deviation at mid-grey (grey levels); sets read_noise and shot_noise",
    "read_noise": "signal-independent noise (grey levels)",
    "shot_noise": "signal-dependent noise at full scale (grey levels)",
    "white_level": "grey level of perfect white at the brightest point",
    "illumination_gradient": "[g_x, g_y] relative brightness change per metre",
    "vignetting": "relative darkening in the corners",
    "fixed_pattern": "per-pixel gain non-uniformity (s.d.)",
    "psf_sigma": "lens blur (px)",
    "gamma": "output gamma",
    "motion_blur": "true/false",
    "jpeg_quality": "0 (off) or 1-100",
    "colour": "true for BGR images, false for grey",
    "effects": "'webcam' (default) or 'ideal' (no noise, blur or shading) as the starting point",
    "arena_width": "arena size along x (m)",
    "arena_depth": "arena size along y (m)",
    "floor_reflectance": "arena floor grey level (0-1)",
    "surround_reflectance": "grey level outside the arena (0-1)",
    "landmarks": "list of {id, x, y, heading} (m, rad), or 'corners' (IDs 0-3, 5 cm in from the walls)",
    "body_radius": "robot body radius (m)",
    "top_reflectance": "grey level (0-1) of the robot's top around the marker card; default 0.30",
    "side_reflectance": "grey level (0-1) of the robot's side; default 0.22",
    "preset": "a named set of the settings above, overridden by any given with it: "
              + ", ".join(f"'{k}'" for k in ("webcam-vga", "webcam-720p-hard")),
    "seed": "seed of noise, jitter and drops",
    "check_view": "true (default): arena and landmarks must be in view; 'strict': also the tops of "
                  "robots touching the walls; false: no check",
    "background_pool": "prepared noisy backgrounds cycled by frame index (1-256); the bare floor's noise "
                       "repeats with this period; default as many as fit in 4 MB (4 at 720p grey)",
}

_EFFECT_KEYS = ("read_noise", "shot_noise", "white_level", "illumination_gradient", "vignetting",
                "fixed_pattern", "psf_sigma", "gamma", "motion_blur", "jpeg_quality", "colour")


def _number(settings: dict, key: str, default: float, kind=float) -> Any:
    value = settings.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigurationError(f"camera setting '{key}' must be a number ({SETTINGS_KEYS[key]}), got {value!r}")
    if kind is int and float(value) != int(value):
        raise ConfigurationError(f"camera setting '{key}' must be an integer, got {value!r}")
    return kind(value)


def _reflectance(settings: dict, key: str, default: float) -> float:
    value = _number(settings, key, default)
    if not 0.0 <= value <= 1.0:
        raise ConfigurationError(f"camera setting '{key}' must be a reflectance in [0, 1], got {value}")
    return value


def _numbers(settings: dict, key: str, default, count: int) -> tuple:
    value = settings.get(key, default)
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        out = ()
    if len(out) != count:
        raise ConfigurationError(f"camera setting '{key}' must be a list of {count} numbers "
                                 f"({SETTINGS_KEYS[key]}), got {value!r}")
    return out


def _landmarks(value, arena_width: float, arena_depth: float) -> tuple[Landmark, ...]:
    if value is None or value == "corners":
        return default_landmarks(arena_width, arena_depth)
    if not isinstance(value, (list, tuple)):
        raise ConfigurationError("camera setting 'landmarks' must be 'corners' or a list of "
                                 "{id = ..., x = ..., y = ..., heading = ...}")
    out = []
    for k, item in enumerate(value):
        if isinstance(item, dict):
            unknown = set(item) - {"id", "x", "y", "heading"}
            if unknown or not {"id", "x", "y"} <= set(item):
                raise ConfigurationError(f"camera setting 'landmarks' entry {k}: use keys id, x, y and "
                                         f"optional heading, got {sorted(item)}")
            out.append(Landmark(int(item["id"]), float(item["x"]), float(item["y"]), float(item.get("heading", 0.0))))
        elif isinstance(item, (list, tuple)) and len(item) in (3, 4):
            out.append(Landmark(int(item[0]), float(item[1]), float(item[2]),
                                float(item[3]) if len(item) == 4 else 0.0))
        else:
            raise ConfigurationError(f"camera setting 'landmarks' entry {k} must be "
                                     f"{{id, x, y, heading}} or [id, x, y, heading], got {item!r}")
    return tuple(out)


def camera_from_settings(settings: dict | None = None, seed: int | None = None,
                         static_cache: bool = False) -> SyntheticCamera:
    """Build a :class:`SyntheticCamera` from a flat dictionary of settings (see ``SETTINGS_KEYS``).

    Every key is optional; defaults give a C525-class 1280x720 webcam 1.5 m above a 1 m x 1 m
    arena at 30 fps. ``seed`` overrides ``settings['seed']``. Unknown keys and bad values raise
    :class:`~testbed.errors.ConfigurationError` naming the key; a camera that cannot see the
    arena raises :class:`~testbed.camera.model.ViewError` with the height that would.
    ``static_cache``: read the renderer's static images from :mod:`testbed.camera.static_cache`
    (the loop's cameras: the same scenario draws the same background at every run).
    """
    settings = dict(settings or {})
    unknown = sorted(set(settings) - set(SETTINGS_KEYS))
    if unknown:
        raise ConfigurationError(f"unknown camera setting(s) {unknown}; allowed: {', '.join(SETTINGS_KEYS)}")
    if "preset" in settings:
        name = settings.pop("preset")
        if name not in PRESETS:
            raise ConfigurationError(f"camera setting 'preset' must be one of {sorted(PRESETS)}, got {name!r}")
        settings = {**PRESETS[name], **settings}
    width = _number(settings, "width", DEFAULT_WIDTH, int)
    height = _number(settings, "height", DEFAULT_HEIGHT, int)
    if "focal_length" in settings:
        focal = _number(settings, "focal_length", 0.0)
    else:
        fov = _number(settings, "diagonal_fov_deg", C525_DIAGONAL_FOV_DEG)
        if not 1.0 < fov < 170.0:
            raise ConfigurationError(f"camera setting 'diagonal_fov_deg' must be in (1, 170) deg, got {fov}")
        focal = focal_from_diagonal_fov(width, height, fov)
    cx, cy = _numbers(settings, "principal_point", ((width - 1) / 2.0, (height - 1) / 2.0), 2)
    distortion = _numbers(settings, "distortion", C525_DISTORTION, 5)
    mount = _number(settings, "height_above_floor", DEFAULT_MOUNT_HEIGHT)
    tilt = _number(settings, "tilt_deg", 0.0)
    yaw = _number(settings, "yaw_deg", 0.0)
    target = _numbers(settings, "target", (0.0, 0.0), 2)
    k = np.array([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]])

    def model_at(h: float) -> CameraModel:
        rvec, tvec = overhead_pose(h, tilt, yaw, target)
        return CameraModel(k, np.array(distortion), rvec, tvec, width, height)

    model = model_at(mount)
    timing = TimingModel(
        fps=_number(settings, "fps", 30.0), exposure=_number(settings, "exposure", 0.008),
        latency=_number(settings, "latency", 0.10), latency_jitter=_number(settings, "latency_jitter", 0.005),
        drop_rate=_number(settings, "drop_rate", 0.0), start=_number(settings, "start_time", 0.0))

    preset = settings.get("effects", "webcam")
    if preset not in ("webcam", "ideal"):
        raise ConfigurationError(f"camera setting 'effects' must be 'webcam' or 'ideal', got {preset!r}")
    base = Effects() if preset == "webcam" else Effects.ideal()
    values = {f: getattr(base, f) for f in _EFFECT_KEYS}
    if "noise" in settings:
        sigma = _number(settings, "noise", 2.0)
        if sigma < 0:
            raise ConfigurationError(f"camera setting 'noise' must be >= 0 grey levels, got {sigma}")
        values["read_noise"] = 0.5 * sigma
        values["shot_noise"] = math.sqrt(0.75 * sigma * sigma * 255.0 / 128.0)
    for key in ("read_noise", "shot_noise", "white_level", "vignetting", "fixed_pattern", "psf_sigma", "gamma"):
        if key in settings:
            values[key] = _number(settings, key, 0.0)
    if "jpeg_quality" in settings:
        values["jpeg_quality"] = _number(settings, "jpeg_quality", 0, int)
    if "illumination_gradient" in settings:
        values["illumination_gradient"] = _numbers(settings, "illumination_gradient", (0, 0), 2)
    for key in ("motion_blur", "colour"):
        if key in settings:
            if not isinstance(settings[key], bool):
                raise ConfigurationError(f"camera setting '{key}' must be true or false, got {settings[key]!r}")
            values[key] = settings[key]
    effects = Effects(**values)

    arena_w = _number(settings, "arena_width", 1.0)
    arena_d = _number(settings, "arena_depth", 1.0)
    body = RobotBody(radius=_number(settings, "body_radius", RobotBody.radius),
                     top_reflectance=_reflectance(settings, "top_reflectance", RobotBody.top_reflectance),
                     side_reflectance=_reflectance(settings, "side_reflectance", RobotBody.side_reflectance))
    scene = Scene(arena_width=arena_w, arena_depth=arena_d,
                  floor_reflectance=_number(settings, "floor_reflectance", Scene.floor_reflectance),
                  surround_reflectance=_number(settings, "surround_reflectance", Scene.surround_reflectance),
                  landmarks=_landmarks(settings.get("landmarks"), arena_w, arena_d), body=body)
    check = settings.get("check_view", True)
    if check not in (True, False, "strict"):
        raise ConfigurationError(f"camera setting 'check_view' must be true, false or 'strict', got {check!r}")
    strict = check == "strict"
    seed_value = seed if seed is not None else _number(settings, "seed", 0, int)
    shapes = MarkerShapes()
    if check:
        try:
            check_scene_in_view(model, scene, shapes, robot_tops=strict)
        except ViewError as error:
            def sees(h: float) -> bool:
                try:
                    check_scene_in_view(model_at(h), scene, shapes, robot_tops=strict)
                    return True
                except ViewError:
                    return False

            needed = required_height(sees)
            hint = (f"; with this tilt and field of view the camera must be at least {needed:.3f} m above "
                    "the floor (setting height_above_floor)") if needed is not None else ""
            raise ViewError(f"{error}{hint}") from None
    pool = None
    if "background_pool" in settings:
        pool = _number(settings, "background_pool", 4, int)
        if not 1 <= pool <= 256:
            raise ConfigurationError(f"camera setting 'background_pool' must be 1-256 frames, got {pool}")
    return SyntheticCamera(model, scene, effects, timing, seed_value, check_view=False, shapes=shapes,
                           background_pool=pool, static_cache=static_cache)
