"""Several overhead cameras over one arena: each renders and localises its own frames, and every
robot gets one pose, from the camera that sees it best or saw it last.

Each camera's localiser uses the calibration of that camera's own model to the one floor frame
(a perfect landmark calibration; `testbed snapshot --camera K` then `testbed calibrate`
calibrates a camera of the scenario from the landmarks it sees).

Two timings:

* **Cameras that expose together** (every camera has the first one's ``fps``, ``exposure`` and
  ``phase``): one observation per frame slot (:class:`MultiCameraVision`, :class:`SlotTiming`).
  Each camera delivers its frames with its own latency, jitter and drops; the slot is processed
  when the last delivered frame of it is ready, and :func:`merge_observations` keeps, for each
  robot, the pose of higher confidence (code margin, edge residual, misread sectors), which
  favours the view where the marker is whole and sharp, e.g. away from an image border.
* **Cameras with their own timing** (any of ``fps``, ``exposure``, ``phase`` differs: a 30 fps and
  a 25 fps webcam, or two 30 fps cameras not in sync): each camera's frames are rendered at
  their own exposure times and localised when each is ready (:class:`MultiRateFeed`); the
  newest frame of every camera is kept (:class:`CameraViews`). The control period stays the
  first camera's frame period: each frame of the first camera makes one control step, with
  each robot's newest pose from any camera (:func:`merge_newest`; of two frames of one exposure
  time the more confident view, as above) and that pose's own exposure time
  (``Observation.t_seen``), so the loop's predictor carries an older pose to the step's time
  through the commands sent since (``PoseEstimator.observe_each``). `testbed run` with several
  ``--camera`` does the same with real cameras (:class:`MultiCameraHardwareFeed`).
"""

from __future__ import annotations

import queue
import threading
import time

import numpy as np

from testbed.errors import ConfigurationError
from testbed.loop.feeds import RenderWorkerFeed, join_camera_threads
from testbed.loop.observations import Observation, rows_from_detections
from testbed.loop.rendered import (LOOP_FULL_SEARCH_INTERVAL, LOOP_LANDMARK_INTERVAL, LOOP_MISSING_RETRY_FRAMES,
                                   calibration_of, camera_settings)
from testbed.loop.scenario import Scenario

#: Each camera searches its whole image at least every this many frames (1 s at 30 fps), so a
#: robot driving into its view is found while the camera it leaves still tracks it: an overlap
#: of 10 cm takes a robot at 10 cm/s a second to cross. (A full 720p search costs 2-3 ms.)
MULTI_FULL_SEARCH_INTERVAL = 30


def cameras_expose_together(scenario: Scenario) -> bool:
    """Whether every camera has the first one's fps, exposure and phase (one frame slot for all)."""
    first = scenario.camera
    return all((c.fps, c.exposure, c.phase) == (first.fps, first.exposure, first.phase)
               for c in scenario.extra_cameras)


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


def request_full_searches(localisers: list, since_full_search: list[int]) -> None:
    """A robot no camera has: every camera that has not searched its whole image for
    LOOP_MISSING_RETRY_FRAMES frames does at its next frame (``since_full_search`` (C,) frames
    since each camera's last full search, reset here)."""
    for c, localiser in enumerate(localisers):
        if since_full_search[c] >= LOOP_MISSING_RETRY_FRAMES:
            localiser.request_full_search()
            since_full_search[c] = 0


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
        from testbed.vision.markers import ROBOT_GEOMETRY

        self.marker_ids = scenario.marker_ids
        self.cameras = []
        for k, spec in enumerate(scenario.cameras):
            settings = camera_settings(scenario, spec)
            settings["check_view"] = False  # each camera sees a part; the union is checked below
            camera = camera_from_settings(settings, seed=int(rng.integers(0, 2**31 - 1)), static_cache=True)
            # (as RenderedVision: the loop never writes into a frame, so one nothing holds is redrawn)
            camera.renderer.recycle_frames = True
            self.cameras.append(camera)
        self.models = [c.model for c in self.cameras]
        self.model = self.models[0]
        self.calibrations = [calibration_of(c.model, landmarks=c.scene.landmarks, gamma=c.effects.gamma)
                             for c in self.cameras]
        self.calibration = self.calibrations[0]
        self.localisers = [view_localiser(c) for c in self.calibrations]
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
        frames = [None if e is None else camera.capture(e, poses_start, poses_end, self.marker_ids, truth=False)[0]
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
            request_full_searches(self.localisers, since)
        if timer is not None:
            timer.add("locate", time.perf_counter() - tick)
        return observation

    def observe(self, k: int, t_exposure: float, poses_start: np.ndarray, poses_end: np.ndarray, timer=None):
        frames, seconds = self.render(self.take_exposure(k), poses_start, poses_end)
        if timer is not None:
            timer.add("render", seconds)
        return self.locate(frames, timer)


def merge_newest(observations: list[Observation]) -> Observation:
    """One observation (N rows) from C cameras' newest frames (N rows each, each frame at its own
    t_exposure): each robot's row from the newest frame that saw it, and of frames with one
    exposure time the most confident view (as :func:`merge_observations`). ``t_exposure`` is the
    newest frame's, ``t_seen`` (N,) each row's own exposure time (NaN where no frame saw the
    robot), ``image`` the first frame's."""
    first = observations[0]
    t = np.array([o.t_exposure for o in observations])  # (C,)
    seen = np.stack([o.seen for o in observations])  # (C, N)
    when = np.where(seen, t[:, None], -np.inf)
    newest = when.max(axis=0)  # (N,)
    conf = np.stack([o.confidence if o.confidence is not None else np.ones(len(o.seen)) for o in observations])
    score = np.where(seen & (when == newest), conf, -1.0)
    best = np.argmax(score, axis=0)
    rows = np.arange(seen.shape[1])
    found = seen.any(axis=0)
    poses = np.stack([o.poses for o in observations])[best, rows]
    poses[~found] = np.nan
    return Observation(t_exposure=float(t.max()), poses=poses, seen=found, image=first.image,
                       confidence=np.where(found, conf[best, rows], 0.0), t_seen=np.where(found, newest, np.nan))


def view_localiser(calibration):
    """The localiser of one camera among several, in emulation and on real cameras alike (a replay
    of an emulated run's recordings then finds what the run found): full searches every
    :data:`MULTI_FULL_SEARCH_INTERVAL` frames, landmarks as the single camera's."""
    from testbed.vision.localiser import Localiser

    return Localiser(calibration, full_search_interval=min(LOOP_FULL_SEARCH_INTERVAL, MULTI_FULL_SEARCH_INTERVAL),
                     landmark_interval=LOOP_LANDMARK_INTERVAL)


class CameraViews:
    """Each camera's newest localised frame, and the one pose per robot made from them.

    ``add(c, frame)`` localises camera c's frame (with camera c's localiser) and keeps it as that
    camera's newest; ``merged()`` -> :class:`Observation` over the newest frames
    (:func:`merge_newest`), leaving out a camera whose newest frame is more than
    ``stale_limit`` s older than the newest of all (a camera that stopped delivering: the robots
    only it saw are then unseen, and the loop stops them after ``delays.lost_timeout``).
    """

    def __init__(self, localisers: list, marker_ids: list[int], stale_limit: float) -> None:
        self.localisers = localisers
        self.marker_ids = marker_ids
        self.stale_limit = float(stale_limit)
        self.newest: list[Observation | None] = [None] * len(localisers)
        self.record = None  # optional ``record(c, frame)``: each camera's frames, raw (``--record``)
        self._since_full_search = [0] * len(localisers)

    def _current(self) -> list[Observation]:
        views = [o for o in self.newest if o is not None]
        if not views:
            return []
        t_newest = max(o.t_exposure for o in views)
        return [o for o in self.newest if o is not None and t_newest - o.t_exposure <= self.stale_limit]

    def add(self, c: int, frame, timer=None) -> Observation:
        """Localise camera c's frame (a :class:`~testbed.camera.frame.Frame`); -> its observation."""
        tick = time.perf_counter()
        if self.record is not None:
            self.record(c, frame)
        detections = self.localisers[c].locate(frame)
        since = self._since_full_search
        since[c] = 0 if detections.full_search else since[c] + 1
        obs = rows_from_detections(detections, self.marker_ids, image=frame.image)
        obs.t_ready, obs.frame_index = frame.t_ready, frame.index
        self.newest[c] = obs
        seen = np.zeros(len(self.marker_ids), bool)
        for view in self._current():
            seen |= view.seen
        if not seen.all():
            request_full_searches(self.localisers, since)
        if timer is not None:
            timer.add("locate", time.perf_counter() - tick)
        return obs

    def started(self, t_exposure: float) -> bool:
        """Whether steps may start, at the first camera's frame exposed at ``t_exposure``: once
        every camera has delivered a frame (a robot only a later camera sees is not taken for
        lost at the first step), or without the silent ones from ``stale_limit`` s of frame time
        on. Frame times, not the clock, decide, so a replay starts at the same frame."""
        return all(o is not None for o in self.newest) or t_exposure >= self.stale_limit

    def merged(self) -> Observation:
        """Each robot's newest pose over the cameras' current frames, with its exposure time;
        the image is the first camera's newest (snapshots and video show its view)."""
        views = self._current()
        obs = merge_newest(views)
        if self.newest[0] is not None:
            obs.image = self.newest[0].image
        return obs


class MultiRateVision(MultiCameraVision):
    """The rendered vision stage of cameras with their own timing (run by :class:`MultiRateFeed`):
    the cameras, their models, calibrations and coverage check as :class:`MultiCameraVision`;
    :meth:`render` renders one camera's frame (on the render worker), ``views`` localises them."""

    def __init__(self, scenario: Scenario, rng: np.random.Generator) -> None:
        super().__init__(scenario, rng)
        self.timing = None  # each camera keeps its own schedule
        self.views = CameraViews(self.localisers, self.marker_ids, scenario.delays.stale_limit)

    def render(self, c: int, exposure, poses_start: np.ndarray, poses_end: np.ndarray):
        """``(frame, seconds)``: camera c's frame of ``exposure``, and the processor time it took."""
        tick = time.perf_counter()
        frame = self.cameras[c].capture(exposure, poses_start, poses_end, self.marker_ids, truth=False)[0]
        return frame, time.perf_counter() - tick


class MultiRateFeed(RenderWorkerFeed):
    """Frames of cameras with their own fps, exposure and phase on the loop's (virtual) clock.

    Each camera's frame k is exposed from its own ``t_start`` (phase + k / fps) for its own
    exposure; the true poses are taken at its start and end, the frame is rendered (on one worker
    thread with ``render_thread``, as :class:`~testbed.loop.feeds.EmulatedFeed` does) and
    localised at its ready time plus ``delays.processing``. A frame of the first camera then
    makes one control step from every camera's newest frame (:meth:`CameraViews.merged`), from
    the first one after every camera has delivered a frame (:meth:`CameraViews.started`); a
    dropped frame of the first camera makes none (as with one camera), and frames of the others
    only update their camera's view. The truth table follows the first camera's exposures.
    """

    def __init__(self, scenario: Scenario, clock, robots, vision: MultiRateVision, render_thread: bool = False) -> None:
        self.s = scenario
        self.clock = clock
        self.robots = robots
        self.vision = vision
        self.loop = None
        self._init_render_worker(render_thread)  # frames keyed by (camera, frame index)

    def start(self, loop) -> None:
        self.loop = loop
        self._lower_switch_interval()
        for c in range(len(self.vision.cameras)):
            self._next_frame(c)

    def wait(self, until: float) -> list:
        self.clock.advance_to(until)
        return []

    def _next_frame(self, c: int) -> None:
        exposure = self.vision.cameras[c].next_exposure()
        self.loop.queue.call_at(exposure.t_start, self._exposure_start, c, exposure)

    def _exposure_start(self, c: int, exposure) -> None:
        loop = self.loop
        self._next_frame(c)
        tick = time.perf_counter()
        poses_start = self.robots.poses_at(exposure.t_start)
        loop.timer.add("robots", time.perf_counter() - tick)
        if c == 0:
            truth = np.empty(1 + poses_start.size)
            truth[0] = exposure.t_start
            truth[1:] = poses_start.reshape(-1)
            loop.log.truth.add(truth)
        loop.summary.frames += 1
        loop.queue.call_at(exposure.t_end, self._exposure_end, c, exposure, poses_start)

    def _exposure_end(self, c: int, exposure, poses_start: np.ndarray) -> None:
        loop = self.loop
        tick = time.perf_counter()
        poses_end = self.robots.poses_at(exposure.t_end) if exposure.t_end > exposure.t_start else poses_start
        loop.timer.add("robots", time.perf_counter() - tick)
        if exposure.dropped:
            loop.summary.frames_dropped += 1
            loop.log.event(exposure.t_ready, 0, "frame_dropped")
            return
        if self._worker is not None:
            self._rendering[c, exposure.index] = self._worker.submit(self.vision.render, c, exposure, poses_start,
                                                                     poses_end)
        loop.queue.call_at(exposure.t_ready + self.s.delays.processing, self._processed, c, exposure, poses_start,
                           poses_end)

    def _processed(self, c: int, exposure, poses_start: np.ndarray, poses_end: np.ndarray) -> None:
        loop = self.loop
        tick = time.perf_counter()
        rendering = self._rendering.pop((c, exposure.index), None)
        if rendering is not None:
            frame, seconds = rendering.result()
            loop.timer.add("render_wait", time.perf_counter() - tick)
        else:
            frame, seconds = self.vision.render(c, exposure, poses_start, poses_end)
        loop.timer.add("render", seconds)
        views = self.vision.views
        views.add(c, frame, loop.timer)
        loop.timer.add("vision_total", time.perf_counter() - tick)
        if c == 0 and views.started(frame.t_exposure):
            obs = views.merged()
            obs.t_ready, obs.frame_index = exposure.t_ready, exposure.index
            loop.handle_observation(obs, true_poses=poses_start)


#: Camera K's recording in a run folder (``--record`` with several cameras). Cameras are numbered
#: 1..C, in the order of the scenario's [[camera]] tables and of `testbed run`'s ``--camera``
#: options, as `testbed snapshot --camera K` numbers them.
CAMERA_FOLDER = "camera-{k}"


class CameraRecordings:
    """One raw recording per camera: ``RUN/camera-K/camera.mkv`` (+ its timestamps; a PNG folder
    where OpenCV has no lossless writer, see :class:`~testbed.camera.sources.RawRecorder`) and
    ``RUN/camera-K/calib.json``. A run replays with ``testbed run --camera RUN/camera-1 --calib
    RUN/camera-1/calib.json --camera RUN/camera-2 --calib RUN/camera-2/calib.json ...``.

    ``calibrations`` one per camera; ``sizes`` [(width, height)]; ``fps`` one per camera.
    ``write(c, frame)`` records camera c's frame; ``close()`` finishes every recording.
    """

    cameras = True  # (the emulated session then records through CameraViews, not per step)

    def __init__(self, folder, calibrations: list, sizes: list, fps: list) -> None:
        from pathlib import Path

        from testbed.camera.sources import RawRecorder
        from testbed.vision.calibration import save_calibration

        self.recorders = []
        try:
            for k, (calibration, (width, height), rate) in enumerate(zip(calibrations, sizes, fps)):
                inner = Path(folder) / CAMERA_FOLDER.format(k=k + 1)
                inner.mkdir(parents=True, exist_ok=True)
                save_calibration(calibration, str(inner / "calib.json"))
                self.recorders.append(RawRecorder(inner, width, height, rate))
        except BaseException:
            self.close()
            raise

    @classmethod
    def of_vision(cls, folder, vision: "MultiRateVision") -> "CameraRecordings":
        """The recordings of an emulated run's cameras, fed by ``vision.views`` as frames are localised."""
        recordings = cls(folder, vision.calibrations, [(m.width, m.height) for m in vision.models],
                         [camera.timing.fps for camera in vision.cameras])
        vision.views.record = recordings.write
        return recordings

    def write(self, c: int, frame) -> None:
        self.recorders[c].write(frame.image, frame.index, frame.t_exposure, frame.t_ready, frame.exposure)

    def close(self) -> None:
        first = None
        for recorder in self.recorders:
            try:
                recorder.close()
            except Exception as error:  # noqa: BLE001 - every recording is closed; the first error is raised
                first = first or error
        if first is not None:
            raise first


class MultiCameraHardwareFeed:
    """Frames from several real cameras, or recordings of them, on the wall clock (`testbed run`
    with ``--camera`` given once per camera).

    Each source is read on its own thread and carries its own timestamps; camera c's frames are
    localised with camera c's localiser (``views``, :class:`CameraViews`), and each frame of the
    first camera makes one control step from every camera's newest frame, as in emulation
    (:class:`MultiRateFeed`). From live cameras only each camera's newest frame is kept (a slow
    localiser never works on stale images). From recordings (every source ``replay``) every frame
    is taken, in the order of their ready times over all cameras (equal times: camera order),
    each when the run's clock reaches its ready time, so a replay localises the frames in the
    order the recording run did; give such sources no clock (they must not wait themselves).

    A camera whose source ends is logged (``camera_ended``) and reported; one silent for
    ``stale_limit`` s is logged once (``camera_stalled``). Robots only it saw are then unseen and
    stopped after ``delays.lost_timeout``; without the first camera no step is made, so every
    robot is stopped when localisation goes stale. A camera that fails (its read raises) ends
    the run with an error naming it; the loop stops every robot on the way out.
    """

    def __init__(self, clock, sources: list, names: list[str], views: CameraViews, stale_limit: float) -> None:
        self.clock = clock
        self.sources = sources
        self.names = names
        self.views = views
        self.stale_limit = float(stale_limit)
        self.replay = all(getattr(s, "replay", False) for s in sources)
        n = len(sources)
        self._queues = [queue.Queue(maxsize=8 if self.replay else 1) for _ in range(n)]
        self._heads: list = [None] * n
        self._ended = [False] * n
        self._errors: list = [None] * n
        self._reported = [False] * n
        self._stalled = [False] * n
        self._last_arrival = [0.0] * n  # run time each camera's thread last had a frame (set at start)
        self._arrived = threading.Event()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._grab, args=(c,), name=f"camera-{c}", daemon=True)
                         for c in range(n)]
        self.loop = None

    def start(self, loop) -> None:
        self.loop = loop
        self._last_arrival = [self.clock.now()] * len(self.sources)
        for thread in self._threads:
            thread.start()

    def _grab(self, c: int) -> None:
        source, frames = self.sources[c], self._queues[c]
        try:
            while not self._stop.is_set():
                frame = source.read()
                if frame is None:
                    break
                if self.replay:
                    while not self._stop.is_set():
                        try:
                            frames.put(frame, timeout=0.1)
                            break
                        except queue.Full:
                            continue
                else:
                    try:
                        frames.get_nowait()  # only the newest frame is worth localising
                    except queue.Empty:
                        pass
                    frames.put(frame)
                self._last_arrival[c] = self.clock.now()
                self._arrived.set()
        except BaseException as error:  # handed to the loop's thread, which stops the robots
            self._errors[c] = error
        finally:
            self._ended[c] = True
            self._arrived.set()

    def _check(self) -> None:
        from testbed.camera.sources import CameraOpenError

        now = self.clock.now()
        for c, error in enumerate(self._errors):
            if error is not None:
                raise CameraOpenError(f"camera {c + 1} ({self.names[c]}) failed: {error}") from error
        for c in range(len(self.sources)):
            event = None
            if self._ended[c] and not self._reported[c] and self._queues[c].empty() and self._heads[c] is None:
                self._reported[c] = True
                event = "camera_ended"
            elif not self._ended[c] and now - self._last_arrival[c] > self.stale_limit:
                if not self._stalled[c]:
                    self._stalled[c] = True
                    event = "camera_stalled"
            else:
                self._stalled[c] = False  # frames again: a later silence is reported again
            if event is not None:
                self.loop.log.event(now, c + 1, event)
                self.loop.summary.camera_events.append({"t": float(now), "camera": c + 1, "source": self.names[c],
                                                        "event": event})

    def _take_replay(self, until: float) -> list:
        for c, frames in enumerate(self._queues):
            while self._heads[c] is None and not (self._ended[c] and frames.empty()):
                try:
                    self._heads[c] = frames.get(timeout=0.05)
                except queue.Empty:
                    if self.clock.now() >= until:  # a source that hangs: the loop's stale check acts
                        return []
                    continue
        waiting = [(head.t_ready, c) for c, head in enumerate(self._heads) if head is not None]
        if not waiting or min(waiting)[0] > until:
            self.clock.sleep_until(until)
            return []
        t_ready, c = min(waiting)
        self.clock.sleep_until(t_ready)
        frame, self._heads[c] = self._heads[c], None
        return [(c, frame)]

    def _take_live(self, until: float) -> list:
        while True:
            self._arrived.clear()
            taken = []
            for c, frames in enumerate(self._queues):
                try:
                    taken.append((c, frames.get_nowait()))
                except queue.Empty:
                    pass
            if taken:
                return sorted(taken, key=lambda item: (item[1].t_ready, item[0]))
            if any(self._errors):
                return []
            timeout = until - self.clock.now()
            if timeout <= 0:
                return []
            self._arrived.wait(timeout)

    def wait(self, until: float) -> list:
        self._check()
        taken = self._take_replay(until) if self.replay else self._take_live(until)
        loop, out = self.loop, []
        for c, frame in taken:
            loop.summary.frames += 1
            tick = time.perf_counter()
            self.views.add(c, frame)
            loop.timer.add("vision", time.perf_counter() - tick)
            if c == 0 and self.views.started(frame.t_exposure):
                obs = self.views.merged()
                obs.t_ready, obs.frame_index = frame.t_ready, frame.index
                # no ground truth on hardware: the truth table holds the detections (NaN when unseen)
                loop.log.truth.add(np.concatenate(([obs.t_exposure], obs.poses.reshape(-1))))
                out.append(obs)
        return out[-1:]

    def close(self) -> None:
        self._stop.set()
        join_camera_threads(self._threads)
        for source in self.sources:
            closer = getattr(source, "close", None) or getattr(source, "release", None)
            if closer is not None:
                try:
                    closer()
                except Exception:  # noqa: BLE001 - every source is closed; the report still gets written
                    pass
