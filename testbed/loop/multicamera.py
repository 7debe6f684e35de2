"""Several overhead cameras over one arena: each renders and localises its own frames, and one
observation per frame slot gives every robot one pose, from the camera that sees it best.

Cameras expose together (one frame rate and exposure, see ``Scenario.cameras``) and each
delivers its frames with its own latency, jitter and drops; the slot is processed when the last
delivered frame of it is ready. Each camera's localiser uses the calibration of that camera's
own model to the one floor frame (a perfect landmark calibration; `testbed snapshot --camera K`
then `testbed calibrate` calibrates a camera of the scenario from the landmarks it sees).

Merging (:func:`merge_observations`): where views overlap a robot is found by two cameras; the
pose kept is the one of higher confidence (code margin, edge residual, misread sectors), which
favours the view where the marker is whole and sharp, e.g. away from an image border.
"""

from __future__ import annotations

import time

import numpy as np

from testbed.errors import ConfigurationError
from testbed.loop.observations import Observation, rows_from_detections
from testbed.loop.rendered import (LOOP_FULL_SEARCH_INTERVAL, LOOP_LANDMARK_INTERVAL, LOOP_MISSING_RETRY_FRAMES,
                                   calibration_of, camera_settings)
from testbed.loop.scenario import Scenario

#: Each camera searches its whole image at least every this many frames (1 s at 30 fps), so a
#: robot driving into its view is found while the camera it leaves still tracks it: an overlap
#: of 10 cm takes a robot at 10 cm/s a second to cross. (A full 720p search costs 2-3 ms.)
MULTI_FULL_SEARCH_INTERVAL = 30


def merge_observations(observations: list[Observation]) -> Observation:
    """One observation (N rows) from C cameras' (N rows each, same t_exposure): each robot's row
    from the camera that saw it with the highest confidence; image of the first camera."""
    first = observations[0]
    if len(observations) == 1:
        return first
    conf = np.stack([np.where(o.seen, o.confidence if o.confidence is not None else 1.0, -1.0)
                     for o in observations])  # (C, N)
    best = np.argmax(conf, axis=0)  # (N,)
    rows = np.arange(conf.shape[1])
    poses = np.stack([o.poses for o in observations])[best, rows]
    seen = conf[best, rows] >= 0.0
    return Observation(t_exposure=first.t_exposure, poses=poses, seen=seen, image=first.image,
                       confidence=np.where(seen, conf[best, rows], 0.0))


class SlotTiming:
    """``frame(k)`` -> (t_start, t_end, t_ready, dropped) of frame slot k over C cameras: the
    common exposure, the latest delivered frame's ready time, dropped when every camera dropped."""

    def __init__(self, cameras) -> None:
        self.cameras = cameras
        self.exposures: dict[int, list] = {}  # slot -> per camera Exposure or None (dropped)

    def frame(self, k: int) -> tuple[float, float, float, bool]:
        exposures = [camera.next_exposure() for camera in self.cameras]
        delivered = [e for e in exposures if not e.dropped]
        first = exposures[0]
        if not delivered:
            return first.t_start, first.t_end, first.t_ready, True
        self.exposures[first.index] = [None if e.dropped else e for e in exposures]
        return first.t_start, first.t_end, max(e.t_ready for e in delivered), False


def coverage_gaps(models, arena_width: float, arena_depth: float, height: float, margin: float,
                  step: float = 0.05) -> np.ndarray:
    """Points (K, 2) m of the arena that no camera sees whole: a ``step`` grid ``margin`` m in
    from the walls, at the marker plane ``height``, where the points ``margin`` m either side
    (a robot's radius) must all fall inside one camera's image."""
    xs = np.arange(-arena_width / 2 + margin, arena_width / 2 - margin + 1e-9, step)
    ys = np.arange(-arena_depth / 2 + margin, arena_depth / 2 - margin + 1e-9, step)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    seen = np.zeros(len(pts), bool)
    for model in models:
        inside = np.ones(len(pts), bool)
        for dx, dy in ((margin, 0), (-margin, 0), (0, margin), (0, -margin)):
            px = model.project(np.column_stack([pts[:, 0] + dx, pts[:, 1] + dy, np.full(len(pts), height)]))
            inside &= (px[:, 0] >= 0) & (px[:, 0] <= model.width - 1) & (px[:, 1] >= 0) & (px[:, 1] <= model.height - 1)
        seen |= inside
    return pts[~seen]


class MultiCameraVision:
    """The rendered vision stage of several cameras (same interface as RenderedVision).

    ``observe(k, t_start, poses_start, poses_end, timer)`` -> Observation; apart: :meth:`render`
    (all cameras' frames of a slot, on a worker thread) and :meth:`locate` (on the loop's thread).
    """

    name = "localiser"
    overlappable = True

    def __init__(self, scenario: Scenario, rng: np.random.Generator) -> None:
        from testbed.camera.synthetic import camera_from_settings
        from testbed.vision.localiser import Localiser
        from testbed.vision.markers import ROBOT_GEOMETRY

        self.marker_ids = scenario.marker_ids
        self.cameras = []
        for k, spec in enumerate(scenario.cameras):
            settings = camera_settings(scenario, spec)
            settings["check_view"] = False  # each camera sees a part; the union is checked below
            self.cameras.append(camera_from_settings(settings, seed=int(rng.integers(0, 2**31 - 1)),
                                                     static_cache=True))
        self.models = [c.model for c in self.cameras]
        self.model = self.models[0]
        self.calibrations = [calibration_of(m) for m in self.models]
        self.calibration = self.calibrations[0]
        self.localisers = [Localiser(c, full_search_interval=min(LOOP_FULL_SEARCH_INTERVAL, MULTI_FULL_SEARCH_INTERVAL),
                                     landmark_interval=LOOP_LANDMARK_INTERVAL) for c in self.calibrations]
        self.marker_height = self.localisers[0].marker_height
        gaps = coverage_gaps(self.models, scenario.arena.width, scenario.arena.height, self.marker_height,
                             margin=max(scenario.robots.body_radius, ROBOT_GEOMETRY.card))
        if len(gaps):
            x, y = gaps[len(gaps) // 2]
            raise ConfigurationError(
                f"{len(gaps)} points of the arena are in no camera's view (e.g. x = {x:.2f}, y = {y:.2f} m): "
                "move the cameras ([[camera]] x, y), raise them (height_above_floor) or add one")
        self.timing = SlotTiming(self.cameras)
        self._since_full_search = [0] * len(self.cameras)

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Pixels of the first camera (snapshots and video show its view)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return self.model.project(np.column_stack((xy, np.full(len(xy), self.marker_height))))

    def take_exposure(self, k: int) -> list:
        """The per-camera schedule entries of slot k (None for a camera that dropped it)."""
        return self.timing.exposures.pop(k)

    def render(self, exposures: list, poses_start: np.ndarray, poses_end: np.ndarray):
        """``(frames, seconds)``: each camera's frame of the slot (None where dropped), and the time."""
        tick = time.perf_counter()
        frames = [None if e is None else camera.capture(e, poses_start, poses_end, self.marker_ids)[0]
                  for camera, e in zip(self.cameras, exposures)]
        return frames, time.perf_counter() - tick

    def locate(self, frames: list, timer=None) -> Observation:
        """One merged observation from the slot's frames."""
        tick = time.perf_counter()
        observations = []
        since = self._since_full_search
        for c, (frame, localiser) in enumerate(zip(frames, self.localisers)):
            if frame is None:
                continue
            detections = localiser.locate(frame)
            since[c] = 0 if detections.full_search else since[c] + 1
            observations.append(rows_from_detections(detections, self.marker_ids, image=frame.image))
        observation = merge_observations(observations)
        if not observation.seen.all():
            # a robot no camera found: every camera that has not searched in full lately does
            for c, localiser in enumerate(self.localisers):
                if since[c] >= LOOP_MISSING_RETRY_FRAMES:
                    localiser.request_full_search()
                    since[c] = 0
        if timer is not None:
            timer.add("locate", time.perf_counter() - tick)
        return observation

    def observe(self, k: int, t_exposure: float, poses_start: np.ndarray, poses_end: np.ndarray, timer=None):
        frames, seconds = self.render(self.take_exposure(k), poses_start, poses_end)
        if timer is not None:
            timer.add("render", seconds)
        return self.locate(frames, timer)
