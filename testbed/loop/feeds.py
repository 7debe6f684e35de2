"""Frame feeds: where the loop's observations come from.

:class:`EmulatedFeed` (virtual clock) schedules each frame's exposure start, exposure end and
ready events on the loop, takes the true poses from the emulated robots at the exposure
times, and hands them to a vision stage (rendering + localiser, or the ideal stand-in) when the
frame is ready plus the processing time. :class:`HardwareFeed` (wall clock) grabs frames from a
real camera in a thread and localises them as they come.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from collections import deque

import numpy as np

from testbed.loop.shutdown import signal_behind
from testbed.loop.standins import CameraTiming

#: Thread switch interval (s) while frames are rendered on the worker thread (the interpreter's
#: default is 5 ms); the previous value is restored when the feed closes.
RENDER_SWITCH_INTERVAL = 0.0001


def _set_switch_interval(seconds: float) -> None:
    """``sys.setswitchinterval`` to the microsecond ``sys.getswitchinterval`` gave: the interpreter
    truncates ``1e6 * seconds`` to whole microseconds, and 49999 us read back as 0.049999 s would
    be set back as 49998 us."""
    sys.setswitchinterval((round(seconds * 1e6) + 0.5) * 1e-6)


class _RenderJob:
    """One render handed to a :class:`RenderWorker`: ``result()`` gives what the call returned
    (or raises what it raised)."""

    __slots__ = ("call", "args", "value", "error", "finished", "worker")

    def __init__(self, worker: "RenderWorker", call, args: tuple) -> None:
        self.worker = worker
        self.call = call
        self.args = args
        self.value = None
        self.error: BaseException | None = None
        self.finished = threading.Event()

    def run(self) -> None:
        try:
            self.value = self.call(*self.args)
        except BaseException as error:  # noqa: BLE001 - handed to whoever collects the result
            self.error = error
        finally:
            self.call = self.args = None
            self.finished.set()

    def done(self) -> bool:
        return self.finished.is_set()

    def result(self):
        if not self.finished.is_set():
            self.worker.run_or_wait(self)
        if self.error is not None:
            raise self.error
        return self.value


class RenderWorker:
    """Renders on one worker thread, one call at a time, in the order they were submitted; a
    call whose result is asked for before the worker has begun it runs on the asking thread.

    The loop collects a frame about the camera latency after handing it over, so the worker has
    normally finished it. On a busy machine, though, the woken worker can wait several
    milliseconds for a processor (measured at a load of 6 on 2 cores: a sixth of the frames not
    yet begun when needed, each waited for 4-5 ms, a second in all of a 60 s run), while the
    loop's thread, which would only wait, can render the frame in 0.3-0.4 ms. Such a call is
    taken back from the queue and run by the asking thread (with any submitted before it that
    have not begun either). Calls still start in queue order and
    never overlap: either thread takes only the head of the queue, and only while no call is
    running. What a call computes does not depend on the thread that runs it. Neither thread
    holds the queue's lock while it waits, so the loop's thread never waits for a worker that
    has no processor, except for a call that worker has begun.

    The interface is the part of ``concurrent.futures.ThreadPoolExecutor`` the feeds use:
    ``submit(call, *args)`` -> a job with ``result()`` and ``done()``; ``shutdown()``.
    """

    def __init__(self, name: str = "render") -> None:
        self._queue: deque = deque()
        self._cond = threading.Condition(threading.Lock())
        self._running: _RenderJob | None = None
        self._closed = False
        #: Calls run by the asking thread because the worker had not begun them (a count).
        self.taken_back = 0
        self._thread = threading.Thread(target=self._work, name=f"{name}_0", daemon=True)
        self._thread.start()

    def submit(self, call, *args) -> _RenderJob:
        job = _RenderJob(self, call, args)
        with self._cond:
            if self._closed:
                raise RuntimeError("the render worker has been shut down")
            self._queue.append(job)
            self._cond.notify_all()
        return job

    def _take(self) -> _RenderJob:
        """The head of the queue, as the running call (the queue's lock held, nothing running)."""
        job = self._queue.popleft()
        self._running = job
        return job

    def _finish(self, job: _RenderJob) -> None:
        try:
            job.run()
        finally:
            with self._cond:
                self._running = None
                self._cond.notify_all()

    def _work(self) -> None:
        while True:
            with self._cond:
                while not self._closed and (not self._queue or self._running is not None):
                    self._cond.wait()
                if self._closed:
                    return
                job = self._take()
            self._finish(job)

    def run_or_wait(self, job: _RenderJob) -> None:
        """Return once ``job`` has finished: while it waits in the queue and nothing runs, this
        thread runs the head of the queue (``job`` itself, or a call submitted before it, which
        must run first), unless the worker begins it first."""
        while True:
            with self._cond:
                while not job.finished.is_set():
                    if self._running is None and self._queue and job in self._queue:
                        head = self._take()
                        break
                    self._cond.wait()
                else:
                    return
            self.taken_back += 1
            self._finish(head)
            if head is not job and head.error is not None:
                interrupt = signal_behind(head.error)
                if isinstance(interrupt, KeyboardInterrupt):
                    # a signal's exception, raised in this thread while it rendered an earlier
                    # frame than the one asked for: the run ends now, not when (or if) that
                    # frame is collected
                    head.error = RuntimeError("the render was cut short by a signal")
                    raise interrupt

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        """Stop the worker once the call it is running has returned (a call the asking thread
        runs is not waited for: that thread is the one returning from it). Calls not begun are
        dropped (their ``result()`` then raises); ``cancel_futures`` is accepted for the
        executor's interface, the feeds always drop them."""
        with self._cond:
            self._closed = True
            while self._queue:
                job = self._queue.popleft()
                job.error = RuntimeError("the render was dropped: the render worker was shut down")
                job.call = job.args = None
                job.finished.set()
            self._cond.notify_all()
        if wait and self._thread is not threading.current_thread():
            self._thread.join()


class RenderWorkerFeed:
    """What a feed that renders on one worker thread needs (:class:`EmulatedFeed`, and
    :class:`testbed.loop.multicamera.MultiRateFeed`): the worker, the frames being rendered, and
    the interpreter's thread switch interval lowered while the worker runs."""

    def _init_render_worker(self, enabled: bool, server=None) -> None:
        """``server``: a worker with :class:`RenderWorker`'s interface to use instead (a
        :class:`~testbed.camera.render_server.RenderServer`), or None."""
        self._worker = None
        self._switch_interval: float | None = None  # the interpreter's, while the worker runs
        self._rendering: dict = {}  # frame key -> job of (frame, seconds) (RenderWorker.submit)
        if enabled:
            self._worker = server if server is not None else RenderWorker("render")

    @property
    def overlapped(self) -> bool:
        """Whether frames are rendered on the worker thread."""
        return self._worker is not None

    def _lower_switch_interval(self) -> None:
        # (a render server never takes the GIL: the interval stays the interpreter's)
        if isinstance(self._worker, RenderWorker) and self._switch_interval is None:
            # The renderer takes the GIL back after each of its compiled (GIL-free) stages; with
            # the default 5 ms switch interval it can wait that long behind the loop's Python
            # (measured: render_wait 0.3-0.4 ms per frame at 5 ms, 0.2 ms at 0.1 ms).
            self._switch_interval = sys.getswitchinterval()
            _set_switch_interval(min(self._switch_interval, RENDER_SWITCH_INTERVAL))

    def close(self) -> None:
        """Stop the render worker (frames not yet collected are dropped with it)."""
        if self._worker is not None:
            self._worker.shutdown(wait=True, cancel_futures=True)
            self._worker = None
            self._rendering.clear()
        if self._switch_interval is not None:
            _set_switch_interval(self._switch_interval)
            self._switch_interval = None


class EmulatedFeed(RenderWorkerFeed):
    """Synthetic frames on the loop's clock: ``vision.observe(k, t_exposure, poses_start, poses_end,
    stage_times)`` -> Observation.

    ``render_thread``: with a vision stage that can render and locate apart (``overlappable``),
    each frame is rendered on one worker thread as soon as its exposure ends (the poses are
    known then), while the loop's thread localises and controls the frames before it; the frame
    is collected when it is processed, about the camera latency later. Frames are rendered one
    at a time in frame order, and the render depends only on the poses and the frame index, so
    the run is the same with and without the worker. The worker is the render server
    (:class:`~testbed.camera.render_server.RenderServer`, a compiled loop that never takes the
    GIL) where it can draw the frames, else a :class:`RenderWorker`; while a RenderWorker runs,
    the interpreter's thread switch interval is lowered to :data:`RENDER_SWITCH_INTERVAL`
    (restored on close).
    """

    def __init__(self, scenario, clock, robots, vision, timing: CameraTiming, render_thread: bool = False) -> None:
        self.s = scenario
        self.clock = clock
        self.robots = robots
        self.vision = vision
        self.timing = timing
        self.loop = None
        self._fps = scenario.camera.fps
        enabled = render_thread and getattr(vision, "overlappable", False)
        server = None
        if enabled:
            from testbed.camera.render_server import RenderServer

            server = RenderServer.for_vision(vision)
        self._init_render_worker(enabled, server)
        # (the server measures the next frame's tracked markers ahead: RenderServer.measure)
        self._measures = server is not None and hasattr(vision, "tracking_request")

    def start(self, loop) -> None:
        self.loop = loop
        self._lower_switch_interval()
        loop.queue.call_at(0.0, self._exposure_start, 0)

    def wait(self, until: float) -> list:
        self.clock.advance_to(until)
        return []

    def _exposure_start(self, k: int) -> None:
        loop = self.loop
        start, end, ready, dropped = self.timing.frame(k)
        tick = time.perf_counter()
        poses_start = self.robots.poses_at(start)
        loop.timer.add("robots", time.perf_counter() - tick)
        truth = np.empty(1 + poses_start.size)
        truth[0] = start
        truth[1:] = poses_start.reshape(-1)
        loop.log.truth.add(truth)
        loop.summary.frames += 1
        loop.queue.call_at((k + 1) / self._fps, self._exposure_start, k + 1)
        loop.queue.call_at(end, self._exposure_end, k, start, end, ready, dropped, poses_start)

    def _exposure_end(self, k: int, start: float, end: float, ready: float, dropped: bool,
                      poses_start: np.ndarray) -> None:
        loop = self.loop
        tick = time.perf_counter()
        poses_end = self.robots.poses_at(end) if end > start else poses_start
        loop.timer.add("robots", time.perf_counter() - tick)
        if dropped:
            loop.summary.frames_dropped += 1
            loop.log.event(ready, 0, "frame_dropped")
            return
        if self._worker is not None:
            self._rendering[k] = self._worker.submit(self.vision.render, self.vision.take_exposure(k),
                                                     poses_start, poses_end)
        loop.queue.call_at(ready + self.s.delays.processing, self._processed, k, 0.5 * (start + end), ready,
                           poses_start, poses_end)

    def _processed(self, k: int, t_exposure: float, ready: float, poses_start: np.ndarray,
                   poses_end: np.ndarray) -> None:
        loop = self.loop
        tick = time.perf_counter()
        rendering = self._rendering.pop(k, None)
        if rendering is not None:
            frame, seconds = rendering.result()
            loop.timer.add("render", seconds)
            measured = self._worker.measured(rendering) if self._measures else None
            loop.timer.add("render_wait", time.perf_counter() - tick)
            if measured is not None:
                loop.timer.add("measure", measured.seconds)
            obs = (self.vision.locate(frame, loop.timer) if measured is None
                   else self.vision.locate(frame, loop.timer, measured))
            if self._measures and self._rendering:
                # The next frame's tracked markers are measured by the server while this thread
                # controls this frame's robots (the next frame was drawn a camera latency ago).
                request = self.vision.tracking_request()
                if request is not None:
                    self._worker.measure(next(iter(self._rendering.values())), request)
        else:
            obs = self.vision.observe(k, t_exposure, poses_start, poses_end, loop.timer)
        loop.timer.add("vision_total", time.perf_counter() - tick)
        obs.t_ready = ready
        obs.frame_index = k
        loop.handle_observation(obs, true_poses=poses_start)



#: How long closing a camera feed waits for its reading thread to leave ``source.read()`` (a live
#: camera's read returns within a frame period; a source is not closed under a read).
CAMERA_JOIN_TIMEOUT = 1.0


def join_camera_threads(threads) -> None:
    """Wait (at most CAMERA_JOIN_TIMEOUT s in all) for the started camera-reading threads to end."""
    deadline = time.monotonic() + CAMERA_JOIN_TIMEOUT
    for thread in threads:
        if thread.ident is not None and thread is not threading.current_thread():
            thread.join(max(0.0, deadline - time.monotonic()))


class HardwareFeed:
    """Frames from a real camera source, localised as they come (wall clock).

    ``source.read()`` -> Frame (image, t_exposure, t_ready, index) or None at the end;
    ``locate(frame)`` -> Observation. The grabbing thread keeps only the newest frame, so a slow
    localiser never works on stale images; but from a recording (a source with ``replay`` true)
    every frame is localised, in order, so a replay sees the frames the recording run saw.
    """

    def __init__(self, clock, source, locate) -> None:
        self.clock = clock
        self.source = source
        self.locate = locate
        self.keep_every_frame = bool(getattr(source, "replay", False))
        self._frames: queue.Queue = queue.Queue(maxsize=8 if self.keep_every_frame else 1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._grab, name="camera", daemon=True)
        self.error: BaseException | None = None
        self.loop = None

    def start(self, loop) -> None:
        self.loop = loop
        self._thread.start()

    def _grab(self) -> None:
        try:
            while not self._stop.is_set():
                frame = self.source.read()
                if frame is None:
                    break
                if self.keep_every_frame:
                    while not self._stop.is_set():
                        try:
                            self._frames.put(frame, timeout=0.1)
                            break
                        except queue.Full:
                            continue
                    continue
                try:
                    self._frames.get_nowait()
                except queue.Empty:
                    pass
                self._frames.put(frame)
        except BaseException as error:  # handed to the loop's thread, which stops the robots
            self.error = error

    def wait(self, until: float) -> list:
        if self.error is not None:
            raise self.error
        timeout = until - self.clock.now()
        try:
            frame = self._frames.get(timeout=max(0.0, timeout)) if timeout > 0 else self._frames.get_nowait()
        except queue.Empty:
            return []
        self.loop.summary.frames += 1
        tick = time.perf_counter()
        obs = self.locate(frame)
        self.loop.timer.add("vision", time.perf_counter() - tick)
        obs.t_ready = frame.t_ready
        obs.frame_index = frame.index
        return [obs]

    def close(self) -> None:
        self._stop.set()
        join_camera_threads([self._thread])
        closer = getattr(self.source, "close", None) or getattr(self.source, "release", None)
        if closer is not None:
            closer()
