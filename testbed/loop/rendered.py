"""The full vision stage in emulation: the synthetic camera renders each frame from the robots'
true poses at exposure start and end, and the localiser finds the markers in the image.

The localiser is given the calibration of the synthetic camera's own model (intrinsics,
distortion, the exact floor homography and where the landmarks are in the image), as a perfect
landmark calibration would give it.
"""

from __future__ import annotations

import time

import numpy as np

from testbed.loop.observations import rows_from_detections
from testbed.loop.scenario import Scenario
from testbed.loop.standins import CameraTiming


def vision_available() -> bool:
    try:
        import testbed.camera.synthetic  # noqa: F401
        import testbed.vision.localiser  # noqa: F401
    except ImportError:
        return False
    return True


def camera_settings(scenario: Scenario, camera=None) -> dict:
    """Synthetic-camera settings of ``camera`` (a CameraSpec; default the scenario's first)."""
    c = scenario.camera if camera is None else camera
    settings = {"width": c.width, "height": c.height, "height_above_floor": c.height_above_floor, "fps": c.fps,
                "exposure": c.exposure, "latency": c.latency, "latency_jitter": c.latency_jitter,
                "drop_rate": c.drop_rate, "noise": c.noise, "arena_width": scenario.arena.width,
                "arena_depth": scenario.arena.height}
    if c.x or c.y:
        settings["target"] = [c.x, c.y]
    if c.yaw_deg:
        settings["yaw_deg"] = c.yaw_deg
    if c.gamma != 1.0:
        settings["gamma"] = c.gamma
    if c.phase:
        settings["start_time"] = c.phase
    if c.preset:
        settings["preset"] = c.preset  # (its image size, mount height and noise are c's already)
    if scenario.arena.landmarks:
        settings["landmarks"] = [{"id": i, "x": x, "y": y} for i, x, y in scenario.arena.landmarks]
    return settings


def calibration_of(model, marker_height: float | None = None, landmarks=(), gamma: float = 1.0):
    """A :class:`testbed.vision.calibration.Calibration` of a known camera model: the floor
    homography is ``inv(K [r1 r2 t])`` on undistorted pixels; with the ``landmarks`` (objects
    with ``landmark_id``, ``x``, ``y``, m) in view at their true pixels, as a faultless
    calibration from them would hold them (the localiser's white-centre search leaves them out),
    and the camera's output ``gamma`` (its effects' gamma)."""
    from testbed.vision.calibration import Calibration, LandmarkResidual

    rotation = model.rotation
    floor_to_pixels = model.camera_matrix @ np.column_stack((rotation[:, 0], rotation[:, 1], model.tvec))
    kwargs = {} if marker_height is None else {"marker_height": marker_height}
    seen = []
    if len(landmarks):
        points = np.array([(lm.x, lm.y, 0.0) for lm in landmarks], float)
        ahead = model.to_camera(points)[:, 2] > 0.0  # (a camera of several may not face every landmark)
        for lm, (u, v), z_ok in zip(landmarks, model.project(points), ahead):
            if z_ok and 0 <= u < model.width and 0 <= v < model.height:
                seen.append(LandmarkResidual(int(lm.landmark_id), float(lm.x), float(lm.y), float(u), float(v), 0.0))
    return Calibration(image_width=model.width, image_height=model.height, camera_matrix=model.camera_matrix,
                       distortion=np.asarray(model.distortion, dtype=float),
                       image_to_floor=np.linalg.inv(floor_to_pixels), intrinsics_source="given",
                       landmarks=seen, note="from the synthetic camera's model", gamma=float(gamma), **kwargs)


#: The loop's localiser searches the whole image every this many frames (5 s at 30 fps). A
#: tracked marker that is not found again triggers a full search at once anyway; the periodic
#: one only picks up markers that came into view, and in the arena every robot stays in view.
LOOP_FULL_SEARCH_INTERVAL = 150

#: Landmarks are read again every this many full searches (about once a minute at the interval
#: above). The loop's calibration is fixed (the camera's own model), so the landmarks are only
#: read to be reported; re-reading them on every full search would cost a marker decode each.
LOOP_LANDMARK_INTERVAL = 12

#: The loop knows which markers to expect: when one is missing, the next frame is searched in
#: full, at most every this many frames (a tracked-only localiser would not look for a marker
#: it never found, e.g. one missed in the first frame, until its next periodic full search).
LOOP_MISSING_RETRY_FRAMES = 10


def loop_localiser(calibration, marker_ids):
    """The localiser as the loop uses it, in emulation and on real robots alike (so a replay of an
    emulated run's recording localises its frames as the run did): full searches every
    :data:`LOOP_FULL_SEARCH_INTERVAL` frames, landmarks read every :data:`LOOP_LANDMARK_INTERVAL`
    of them, and the scenario's marker IDs to end a full search early."""
    from testbed.vision.localiser import Localiser

    return Localiser(calibration, full_search_interval=LOOP_FULL_SEARCH_INTERVAL,
                     landmark_interval=LOOP_LANDMARK_INTERVAL, robot_ids=marker_ids)


class MissingMarkerRetry:
    """Asks the localiser for a full search of the next frame while a robot is missing, at most every
    :data:`LOOP_MISSING_RETRY_FRAMES` frames (the loop knows which markers to expect)."""

    def __init__(self) -> None:
        self.since_full_search = 0

    def after(self, localiser, detections, observation) -> None:
        """Called with each frame's detections and the observation made from them."""
        self.since_full_search = 0 if detections.full_search else self.since_full_search + 1
        if not observation.seen.all() and self.since_full_search >= LOOP_MISSING_RETRY_FRAMES:
            localiser.request_full_search()
            self.since_full_search = 0


class RenderedVision:
    """``observe(k, t_start, poses_start, poses_end, timer)`` -> Observation from a rendered image.

    The two halves can also run apart: :meth:`render` (safe on a worker thread, one frame at a
    time in frame order) and :meth:`locate` (on the loop's thread).
    """

    name = "localiser"
    overlappable = True

    def __init__(self, scenario: Scenario, rng: np.random.Generator) -> None:
        from testbed.camera.synthetic import camera_from_settings

        self.marker_ids = scenario.marker_ids
        self.camera = camera_from_settings(camera_settings(scenario), seed=int(rng.integers(0, 2**31 - 1)),
                                           static_cache=True)
        # The loop never writes into a frame (the localiser reads it; snapshots, video and the live
        # view copy it or hold it, which keeps it from being drawn into again).
        self.camera.renderer.recycle_frames = True
        self.model = self.camera.model
        self.calibration = calibration_of(self.model, landmarks=self.camera.scene.landmarks,
                                          gamma=self.camera.effects.gamma)
        # the scenario's marker IDs let a full search skip the local threshold's search once the white
        # centres have found them all, and judge readings against the arena's codes
        self.localiser = loop_localiser(self.calibration, self.marker_ids)
        self.timing = CameraTiming(self.camera.next_exposure, keep=True)
        self.marker_height = self.localiser.marker_height
        self._retry = MissingMarkerRetry()

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        points = np.column_stack((xy, np.full(len(xy), self.marker_height)))
        return self.model.project(points)

    def take_exposure(self, k: int):
        """The schedule entry of frame k (taken once, on the loop's thread)."""
        return self.timing.exposures.pop(k)

    def render(self, exposure, poses_start: np.ndarray, poses_end: np.ndarray):
        """``(frame, seconds)``: the rendered frame of ``exposure`` and the processor time it took."""
        tick = time.perf_counter()
        frame, _ = self.camera.capture(exposure, poses_start, poses_end, self.marker_ids, truth=False)
        return frame, time.perf_counter() - tick

    def locate(self, frame, timer=None, measured=None):
        """Observation from a rendered frame (``measured``: its tracked markers measured ahead, see
        :meth:`testbed.vision.localiser.Localiser.locate`)."""
        tick = time.perf_counter()
        detections = self.localiser.locate(frame) if measured is None else self.localiser.locate(frame, measured)
        observation = rows_from_detections(detections, self.marker_ids, image=frame.image)
        self._retry.after(self.localiser, detections, observation)
        if timer is not None:
            timer.add("locate", time.perf_counter() - tick)
        return observation

    def tracking_request(self):
        """What the next frame's localisation will measure if it tracks, or None
        (:meth:`testbed.vision.localiser.Localiser.tracking_request`)."""
        request = getattr(self.localiser, "tracking_request", None)
        return request() if request is not None else None

    def observe(self, k: int, t_exposure: float, poses_start: np.ndarray, poses_end: np.ndarray, timer=None):
        frame, seconds = self.render(self.take_exposure(k), poses_start, poses_end)
        if timer is not None:
            timer.add("render", seconds)
        return self.locate(frame, timer)
