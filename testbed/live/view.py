"""The live view's observer: what the loop hands over, and the thread that turns it into messages.

The loop's thread calls :meth:`LiveView.frame` after every control step and
:meth:`LiveView.commands` with every block of command rows it logs. Both only copy a few small
arrays into a queue (and, a few times a wall-clock second and only while a page is open, the
frame's image), so the run does what it does without the view: the view never writes to
anything the loop reads. A worker thread wakes :data:`STATE_RATE` times a second, computes the
formation errors (as the report does: :func:`testbed.loop.report.formation_errors`, on the true
poses in emulation and on the detections on hardware), the loop delays, saturation and link
states, encodes the newest image as a reduced JPEG, and hands the messages to the server.

Every position goes to the page in the camera image's pixels (through the calibration, so a bad
calibration shows as markers, landmarks and floor grid off the printed ones); without an image
(ideal vision) a top view of the arena stands in for the camera.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections import deque

import numpy as np

from testbed import jsonout

#: Worker wake-ups (state messages) per wall-clock second.
STATE_RATE = 10.0
#: Camera images encoded per wall-clock second (at most; only while a page is connected).
IMAGE_RATE = 5.0
#: Width (px) the JPEG is scaled down to (overlays stay in the camera's pixels).
IMAGE_WIDTH = 960
JPEG_QUALITY = 70
#: The charts keep one point per this much run time (s) at most.
HISTORY_STEP = 0.05
#: Floor grid spacing (m).
GRID_STEP = 0.1
#: Size (px) of the top view that stands in for the camera image without one.
TOP_VIEW_PX = 720
#: Seconds a stop request waits for the loop's next frame before SIGINT is sent instead.
SIGNAL_AFTER = 0.5
#: Seconds at most the server stays up after the run ended, so open pages receive the ending.
LINGER = 1.5


def _finite(value: float):
    return value if math.isfinite(value) else None


def _first_in_each_step(t: np.ndarray, last: float) -> tuple[np.ndarray, float]:
    """Indices of the first of the times ``t`` (ascending) in each :data:`HISTORY_STEP` not yet
    charted (after step number ``last``), and the last step number now charted."""
    bucket = np.floor(np.asarray(t, dtype=float) / HISTORY_STEP + 1e-9)
    new = bucket > last
    new[1:] &= bucket[1:] != bucket[:-1]
    keep = np.flatnonzero(new)
    return keep, (float(bucket[keep[-1]]) if keep.size else last)


class LiveView:
    """Observer of one run (or a camera preview) and the server that shows it.

    ``with LiveView(host, port) as live: emulate(..., live=live)``: the server starts on entry
    (:attr:`url`), the session calls :meth:`setup`, :meth:`attach`, :meth:`frame`,
    :meth:`commands` and :meth:`finish`; on exit the server lingers :data:`LINGER` s for open
    pages to learn how the run ended, then closes.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, *, image_rate: float = IMAGE_RATE,
                 state_rate: float = STATE_RATE, image_width: int = IMAGE_WIDTH, stream=None) -> None:
        self.host, self.port = host, port
        self.image_period = 1.0 / image_rate
        self.state_period = 1.0 / state_rate
        self.image_width = image_width
        self.stream = stream if stream is not None else sys.stderr
        self.server = None
        self.url = ""
        self.loop = None
        self.calibration = None
        self.stop_requested = ""   # who asked, once the stop button was pressed
        self._stop_in_loop = False  # the loop's thread raises StopRequested at its next frame
        self._stop_raised = False
        self._samples: deque = deque()
        self._blocks: deque = deque()
        self._image = None         # newest (sample, image) taken for encoding
        self._image_due = 0.0
        self._wake = threading.Event()
        self._closing = threading.Event()
        self._worker = None
        self._lock = threading.Lock()
        self._setup: dict | None = None
        self._ended: dict | None = None
        self._reset_history(0)
        self.clients = 0           # pages connected (set by the server)
        self.encoded = 0           # JPEG frames encoded
        self.worker_seconds = 0.0  # processor time of the worker, for the cost benchmark

    # -- life ----------------------------------------------------------------------------------

    def start(self) -> str:
        from testbed.live.server import LiveServer

        self.server = LiveServer(self, self.host, self.port)
        self.url = self.server.url
        self._worker = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._worker.start()
        print(f"live view: {self.url}  (the page's stop button stops every robot, as Ctrl-C does)",
              file=self.stream, flush=True)
        return self.url

    def __enter__(self) -> "LiveView":
        self.start()
        return self

    def __exit__(self, kind, error, trace) -> None:
        if error is not None and self._ended is None:  # ended before the session could say how
            from testbed.loop.shutdown import ending_of

            self.finish(ending_of(error))
        self.close()

    def close(self, linger: float | None = None) -> None:
        """Send what is left, give open pages :data:`LINGER` s to read the ending, stop the server."""
        if self._worker is None:
            return
        if self._ended is None:
            self.finish("ended")
        self._wake.set()
        deadline = time.monotonic() + (LINGER if linger is None else linger)
        while self.clients and not self._ended_sent and time.monotonic() < deadline:
            time.sleep(0.02)
        if self.clients:
            time.sleep(min(0.3, max(0.0, deadline - time.monotonic())))  # the servers' threads write it out
        self._closing.set()
        self._wake.set()
        self._worker.join(timeout=2.0)
        self._worker = None
        if self.server is not None:
            self.server.close()

    # -- what the session tells ---------------------------------------------------------------------

    def setup(self, scenario, formation, *, adjacency=None, calibration=None, landmarks=(), mode: str = "",
              image_size: tuple[int, int] | None = None, title: str = "") -> None:
        """What does not change during the run: robots, the camera's geometry, landmarks, bound.

        calibration: a :class:`testbed.vision.calibration.Calibration` (None: a top view is drawn);
        landmarks: ``[(id, x, y)]`` in arena metres, drawn where the calibration puts them.
        """
        n = scenario.n_robots
        self.scenario, self.formation, self.calibration = scenario, formation, calibration
        self.marker_height = getattr(calibration, "marker_height", 0.053) if calibration is not None else 0.0
        width, height = scenario.arena.width, scenario.arena.height
        if calibration is not None:
            size = image_size or (calibration.image_width, calibration.image_height)
        else:
            size = (TOP_VIEW_PX, int(round(TOP_VIEW_PX * height / width)))
        self._size = size
        bound = None
        tolerance = scenario.report.tolerance
        if adjacency is not None and n > 1 and scenario.controller.law in ("fixed-time", "baseline"):
            from testbed.loop.report import bounds_for

            bound = bounds_for(scenario, adjacency).get("bound")
        self._reset_history(n)
        lines = []
        for x in np.arange(-width / 2, width / 2 + 1e-9, GRID_STEP):
            lines.append(np.column_stack((np.full(21, x), np.linspace(-height / 2, height / 2, 21))))
        for y in np.arange(-height / 2, height / 2 + 1e-9, GRID_STEP):
            lines.append(np.column_stack((np.linspace(-width / 2, width / 2, 21), np.full(21, y))))
        grid = [self._round(self._to_px(line, 0.0)) for line in lines]
        axes = {"x": self._round(self._to_px(np.array([[0.0, 0.0], [0.1, 0.0]]), 0.0)),
                "y": self._round(self._to_px(np.array([[0.0, 0.0], [0.0, 0.1]]), 0.0))}
        marks = [{"id": int(i), "xy": [float(x), float(y)], "px": self._round(self._to_px(np.array([[x, y]]), 0.0))[0]}
                 for i, x, y in landmarks]
        setup = {"scenario": scenario.name, "title": title or scenario.name, "description": scenario.description,
                 "mode": mode, "robots": n, "marker_ids": list(scenario.marker_ids), "duration": scenario.duration,
                 "image": {"width": int(size[0]), "height": int(size[1]), "camera": calibration is not None},
                 "grid": grid, "grid_step": GRID_STEP, "axes": axes, "landmarks": marks,
                 "bound": bound, "tolerance": tolerance, "h": scenario.controller.h,
                 "fps": scenario.camera.fps, "added_delay": scenario.delays.added}
        with self._lock:
            self._setup = setup
        self._publish("setup", setup)

    def attach(self, loop) -> None:
        """The loop whose counts (frames, dropped, lost robots, saturation, link events) are shown."""
        self.loop = loop

    def frame(self, now: float, obs, true_poses=None) -> None:
        """After every control step (the loop's thread): copy what the worker needs, nothing else."""
        if self._stop_in_loop:
            from testbed.loop.shutdown import StopRequested

            self._stop_in_loop = False
            self._stop_raised = True
            raise StopRequested(self.stop_requested)  # Ctrl-C's exception, at a safe point of the loop
        loop = self.loop
        lost = loop.lost.copy() if loop is not None else None
        sample = (now, obs.t_exposure, obs.frame_index, obs.poses.copy(), obs.seen.copy(),
                  None if true_poses is None else np.array(true_poses, dtype=float), lost, time.monotonic())
        self._samples.append(sample)
        if self.clients and sample[7] >= self._image_due and (obs.image is not None or self.calibration is None):
            # a copy: the camera may reuse its buffer for the next frame (no image: the top view)
            self._image_due = sample[7] + self.image_period
            self._image = (sample, None if obs.image is None else obs.image.copy())

    def commands(self, rows: np.ndarray) -> None:
        """Each block of command rows (N, 16) as logged (the loop's thread); kept as given."""
        self._blocks.append(rows)

    def finish(self, ending: str, report: dict | None = None) -> None:
        """The run ended (``ending`` in words); ``report`` adds the verdict to the page."""
        ended = {"ending": ending}
        if report:
            ended.update({"verdict": report.get("verdict", ""), "settling_time": report.get("settling_time_s"),
                          "reached": report.get("reached")})
        with self._lock:
            self._ended = ended
        self._wake.set()

    def request_stop(self) -> bool:
        """The stop button (the server's thread): end the run as Ctrl-C does. False if already asked.

        The loop's thread raises :class:`~testbed.loop.shutdown.StopRequested` (Ctrl-C's
        ``KeyboardInterrupt``, with the reason) at its next frame, between two control steps: a
        signal raised at any bytecode can land inside a compiled kernel's dispatch, which then
        fails with a SystemError instead. If no frame comes within :data:`SIGNAL_AFTER` s (the
        run still starting, a camera that stalled), SIGINT goes to the main thread as from the
        terminal (:func:`testbed.loop.shutdown.request_stop`).
        """
        if self.stop_requested:
            return False
        self.stop_requested = "stopped from the live view"
        self._stop_in_loop = True
        timer = threading.Timer(SIGNAL_AFTER, self._signal_if_still_running)
        timer.daemon = True
        timer.start()
        print(f"live view: stop requested from {self.url}", file=self.stream, flush=True)
        return True

    def _signal_if_still_running(self) -> None:
        from testbed.loop.shutdown import request_stop

        if self._stop_in_loop and not self._stop_raised and self._ended is None:
            if request_stop(self.stop_requested):
                self._stop_in_loop = False

    # -- the server's questions ---------------------------------------------------------------------

    def greeting(self) -> list[tuple[str, str]]:
        """Messages (event, JSON) a newly connected page gets first: setup, the history so far, the
        last state and frame, the ending if it was sent."""
        with self._lock:
            out = []
            if self._setup is not None:
                out.append(("setup", self._setup))
                out.append(("history", self._history_message()))
            if self._last_state is not None:
                out.append(("state", self._last_state))
            if self._last_frame is not None:
                out.append(("frame", self._last_frame))
            if self._ended is not None and self._ended_sent:
                out.append(("ended", self._ended))
            return [(event, jsonout.dumps(data)) for event, data in out]

    # -- worker --------------------------------------------------------------------------------------

    def _reset_history(self, n: int) -> None:
        self.n = n
        self._hist_t: list[float] = []
        self._hist_worst: list[float] = []
        self._hist_robot: list[list[float]] = [[] for _ in range(n)]
        self._delay_t: list[list[float]] = [[] for _ in range(n)]
        self._delay_v: list[list[float]] = [[] for _ in range(n)]
        self._delay_last = [math.nan] * n
        self._hist_bucket = -math.inf             # the last HISTORY_STEP of run time charted
        self._delay_bucket = -math.inf
        self._delay_kind = "apply"
        self._sat_total = np.zeros(n)
        self._sat_count = 0
        self._sat_recent: deque = deque(maxlen=30)
        self._link = ["connected"] * n
        self._resyncs = [0] * n
        self._events_seen = 0
        self._last_seen = np.full((n, 3), np.nan)
        self._last_sample = None
        self._last_state = None
        self._last_frame = None
        self._ended_sent = False
        self._wall0 = time.monotonic()
        self._rate_window: deque = deque()
        self._frames_seen = 0
        self._index_gaps = 0
        self._last_index = -1

    def _run(self) -> None:
        cpu0 = time.thread_time()
        while True:
            self._wake.wait(self.state_period)
            self._wake.clear()
            closing = self._closing.is_set()
            try:
                self._tick()
            except Exception as error:  # noqa: BLE001 - the view must never end the run
                print(f"live view: {error!r}", file=self.stream, flush=True)
            self.worker_seconds = time.thread_time() - cpu0
            if closing:
                return

    def _tick(self) -> None:
        if self._setup is None:
            self._samples.clear()
            self._blocks.clear()
            return
        samples = []
        while self._samples:
            samples.append(self._samples.popleft())
        blocks = []
        while self._blocks:
            blocks.append(self._blocks.popleft())
        fresh = self._take_samples(samples)
        delays = self._take_commands(blocks)
        self._take_events()
        state = self._state(fresh, delays)
        with self._lock:
            self._last_state = state
        self._publish("state", state)
        image = self._image
        if image is not None:
            self._image = None
            self._send_image(*image)
        if self._ended is not None and not self._ended_sent:
            with self._lock:
                self._ended_sent = True
            self._publish("ended", self._ended)

    def _take_samples(self, samples: list) -> dict:
        """Formation errors of the new samples (the truth in emulation, else the detections), one
        per :data:`HISTORY_STEP` of run time; the counts and each robot's last seen pose."""
        n = self.n
        fresh = {"t": [], "worst": [], "robot": [[] for _ in range(n)]}
        if not samples:
            return fresh
        from testbed.loop.report import formation_errors

        index = np.array([s[2] for s in samples])
        steps = np.diff(np.concatenate(([self._last_index], index))) if self._last_index >= 0 else np.diff(index)
        self._index_gaps += int(np.sum(np.maximum(steps - 1, 0)))
        self._last_index = max(self._last_index, int(index.max()))
        need = np.ones(n, dtype=bool)
        for s in reversed(samples):  # the newest pose of each robot seen: usually the last sample
            take = need & s[4]
            if take.any():
                self._last_seen[take] = s[3][take]
                need &= ~take
                if not need.any():
                    break
        self._frames_seen += len(samples)
        now = time.monotonic()
        self._rate_window.append((now, self._frames_seen, samples[-1][0]))
        while len(self._rate_window) > 2 and now - self._rate_window[0][0] > 2.0:
            self._rate_window.popleft()
        self._last_sample = samples[-1]
        t = np.array([s[1] for s in samples])
        keep, self._hist_bucket = _first_in_each_step(t, self._hist_bucket)
        if not keep.size:
            return fresh
        kept = [samples[k] for k in keep]
        table = np.empty((len(kept), 1 + 3 * n))
        table[:, 0] = t[keep]
        table[:, 1:] = np.stack([s[5] if s[5] is not None else s[3] for s in kept]).reshape(len(kept), -1)
        errors = formation_errors(table, self.formation, self.scenario.controller.control_point)
        if n < 2:
            errors["worst_pair"] = np.full(len(kept), np.nan)
        t_kept = self._round(errors["t"], 3)
        worst = self._round(errors["worst_pair"], 5)
        robot = self._round(errors["deviation"].T, 5)
        with self._lock:  # a page connecting now gets the history whole
            self._hist_t += t_kept
            self._hist_worst += worst
            for i in range(n):
                self._hist_robot[i] += robot[i]
        return {"t": t_kept, "worst": worst, "robot": robot}

    def _take_commands(self, blocks: list) -> dict:
        """Per robot: the newest loop delay (t_apply - t_exposure; on hardware, where apply times
        are unknown, t_send - t_exposure) one per :data:`HISTORY_STEP` (None where a command was
        never applied), and saturation counts."""
        n = self.n
        fresh = {"t": [[] for _ in range(n)], "delay": [[] for _ in range(n)]}
        blocks = [b for b in blocks if b.shape[0] == n]
        if not blocks:
            return fresh
        rows = np.stack(blocks)                       # (B, N, 16), COMMAND_COLUMNS
        delay = rows[:, :, 15]
        if not np.isfinite(delay).any():              # no apply times (hardware): the delay to send
            delay = rows[:, :, 13] - rows[:, :, 2]
            self._delay_kind = "send"
        saturated = rows[:, :, 11] > 0
        self._sat_total += saturated.sum(axis=0)
        self._sat_count += len(rows)
        self._sat_recent.extend(saturated[-self._sat_recent.maxlen:])
        for i in np.flatnonzero(np.isfinite(delay).any(axis=0)):
            self._delay_last[i] = float(delay[np.flatnonzero(np.isfinite(delay[:, i]))[-1], i])
        t_exp = rows[:, 0, 2]                         # every robot's row of a block: the same frame
        keep, self._delay_bucket = _first_in_each_step(t_exp, self._delay_bucket)
        if keep.size:
            times = self._round(t_exp[keep], 3)
            values = self._round(delay[keep].T, 4)    # (N, kept)
            with self._lock:
                for i in range(n):
                    self._delay_t[i] += times
                    self._delay_v[i] += values[i]
            fresh = {"t": [times] * n, "delay": values}
        return fresh

    def _take_events(self) -> None:
        loop = self.loop
        events = getattr(getattr(loop, "summary", None), "robot_events", None)
        if not events:
            return
        new = events[self._events_seen:]
        self._events_seen += len(new)
        for e in new:
            i = int(e.get("robot", 0)) - 1
            if not 0 <= i < self.n:
                continue
            name = e.get("event", "")
            if name == "robot_unreachable":
                self._link[i] = "lost"
            elif name in ("robot_back", "robot_restarted"):
                self._link[i] = "connected"
            elif name == "robot_resync":
                self._resyncs[i] += 1

    def _state(self, fresh: dict, delays: dict) -> dict:
        loop = self.loop
        summary = getattr(loop, "summary", None)
        s = self._last_sample
        n = self.n
        robots_kind = getattr(getattr(loop, "robots", None), "name", "")
        has_link = robots_kind not in ("", "kinematic") and loop is not None and not getattr(loop, "dry_run", False)
        recent = np.mean(self._sat_recent, axis=0) if self._sat_recent else np.full(n, np.nan)
        total = self._sat_total / self._sat_count if self._sat_count else np.full(n, np.nan)
        robots = []
        for i in range(n):
            seen = bool(s[4][i]) if s is not None else False
            lost = bool(s[6][i]) if s is not None and s[6] is not None else False
            pose = s[3][i] if s is not None and seen else self._last_seen[i]
            robots.append({"robot": i + 1, "marker": int(self.scenario.marker_ids[i]), "seen": seen, "lost": lost,
                           "pose": self._round(pose, 4), "delay": _finite(self._delay_last[i]),
                           "saturated_recent": _finite(float(recent[i])), "saturated": _finite(float(total[i])),
                           "link": self._link[i] if has_link else ("dry run" if getattr(loop, "dry_run", False)
                                                                   else "no link"),
                           "resyncs": self._resyncs[i]})
        rate = self._rate_window
        fps_wall = fps_run = math.nan
        if len(rate) >= 2 and rate[-1][0] > rate[0][0]:
            fps_wall = (rate[-1][1] - rate[0][1]) / (rate[-1][0] - rate[0][0])
            if rate[-1][2] > rate[0][2]:
                fps_run = (rate[-1][1] - rate[0][1]) / (rate[-1][2] - rate[0][2])
        return {"t": float(s[0]) if s is not None else 0.0, "wall": time.monotonic() - self._wall0,
                "frames": self._frames_seen, "frames_exposed": int(getattr(summary, "frames", self._frames_seen)),
                "dropped": int(getattr(summary, "frames_dropped", 0)),
                # frame numbers the loop never saw, less those the camera dropped (emulation counts them)
                "skipped": max(self._index_gaps - int(getattr(summary, "frames_dropped", 0)), 0),
                "fps_wall": _finite(fps_wall), "fps_run": _finite(fps_run), "delay_kind": self._delay_kind,
                "stopping": self.stop_requested, "robots": robots,
                "errors": fresh, "delays": delays}

    def _send_image(self, sample, image: np.ndarray) -> None:
        import cv2

        if not self.clients:
            return
        index = int(sample[2])
        if image is None:  # the top view: markers only
            message = {"index": index, "t_exposure": sample[1], "jpeg": False, "markers": self._markers(sample)}
            with self._lock:
                self._last_frame = message
            self._publish("frame", message)
            return
        height, width = image.shape[:2]
        scale = min(1.0, self.image_width / width)
        # bilinear: INTER_AREA at a ratio that is not a whole number costs about three times more
        # (7 ms against 2.6 ms for 1280 x 720 to 960 px, encoding included), for a preview
        small = cv2.resize(image, (int(round(width * scale)), int(round(height * scale))),
                           interpolation=cv2.INTER_LINEAR) if scale < 1.0 else image
        ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            return
        self.encoded += 1
        self.server.put_frame(index, jpeg.tobytes())
        message = {"index": index, "t_exposure": sample[1], "jpeg": True, "markers": self._markers(sample)}
        with self._lock:
            self._last_frame = message
        self._publish("frame", message)

    def _markers(self, sample) -> list[dict]:
        """Each robot's outline, heading arrow and label position in the image (px)."""
        out = []
        poses, seen, lost = sample[3], sample[4], sample[6]
        radius = 0.03  # the robot marker's card (vision.markers.ROBOT_MARKER_DIAMETER / 2)
        ring = np.linspace(0.0, 2 * np.pi, 17)
        for i in range(self.n):
            is_seen = bool(seen[i])
            pose = poses[i] if is_seen else self._last_seen[i]
            if not np.all(np.isfinite(pose)):
                out.append({"robot": i + 1, "seen": False, "lost": bool(lost[i]) if lost is not None else False,
                            "known": False})
                continue
            x, y, heading = (float(v) for v in pose)
            outline = np.column_stack((x + radius * np.cos(ring), y + radius * np.sin(ring)))
            tip = [[x, y], [x + 2.2 * radius * math.cos(heading), y + 2.2 * radius * math.sin(heading)]]
            px = self._to_px(np.vstack((outline, tip)), self.marker_height)
            out.append({"robot": i + 1, "marker": int(self.scenario.marker_ids[i]), "seen": is_seen,
                        "lost": bool(lost[i]) if lost is not None else False, "known": True,
                        "outline": self._round(px[:17], 1), "arrow": self._round(px[17:], 1),
                        "xy": [round(x, 4), round(y, 4)], "heading_deg": round(math.degrees(heading), 1)})
        return out

    # -- helpers -------------------------------------------------------------------------------------

    def _to_px(self, xy: np.ndarray, z: float) -> np.ndarray:
        """Image pixels (M, 2) of arena points (M, 2) at height z (m): the calibration's, or the top view's."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        if self.calibration is not None:
            return np.asarray(self.calibration.plane_to_pixels(xy, z), dtype=float).reshape(-1, 2)
        w, h = self.scenario.arena.width, self.scenario.arena.height
        size = self._size
        return np.column_stack(((xy[:, 0] / w + 0.5) * size[0], (0.5 - xy[:, 1] / h) * size[1]))

    @staticmethod
    def _round(values, digits: int = 1) -> list:
        """Rounded values as (nested) lists, None where unknown (JSON has no NaN)."""
        values = np.round(np.asarray(values, dtype=float), digits)
        if values.ndim == 0:
            return _finite(float(values))
        if np.isfinite(values).all():
            return values.tolist()
        return np.where(np.isfinite(values), values, None).tolist()

    def _history_message(self) -> dict:
        return {"errors": {"t": self._hist_t, "worst": self._hist_worst, "robot": self._hist_robot},
                "delays": {"t": self._delay_t, "delay": self._delay_v}}

    def _publish(self, event: str, data: dict) -> None:
        if self.server is not None and self.clients:  # a page connecting later gets the greeting
            try:  # the messages are built without NaN (see _round, _finite): the plain encoder
                text = json.dumps(data, allow_nan=False)
            except ValueError:
                text = jsonout.dumps(data)
            self.server.broadcast(event, text)
