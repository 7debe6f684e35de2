"""The closed loop: one event loop for emulation (virtual clock) and real robots (wall clock).

Events, in the order they happen for one frame: exposure start and end (the true poses are
taken there, in emulation), frame ready, localisation and control step (charged the scenario's
processing time in emulation, real time on hardware), the command held back by
``delays.added`` on purpose, then sent to each robot one after another (each waits for the
previous robot's exchange, as the paper's host did), and applied by each robot's firmware when the radio delivers it. The loop delay of every
robot therefore *emerges* from camera latency, processing, the added hold, its place in the send
order and the link; it is logged per command (``t_apply - t_exposure``).

The controller sees only detections; a robot whose marker is missing is placed where its last
pose and the commands sent since put it (:class:`PoseEstimator`) and is stopped once unseen for
``delays.lost_timeout``. If no frame arrives for ``delays.stale_limit`` every robot is stopped.
Every way out of :meth:`ClosedLoop.run` (end, Ctrl-C, exception) stops every robot.

Parts the loop drives (duck-typed, so stand-ins and real parts mix):

* ``robots``: ``send_all(steps (N, 2))`` sends every robot its wheel speeds one after another
  and returns ``(sent (N,), applied (N,))`` times (applied NaN where unknown, as on hardware);
  ``stop_all(t)``; in emulation also ``poses_at(t)`` -> (N, 3) true poses and ``collisions``.
* ``feed``: ``start(loop)`` and ``wait(until)`` -> list of :class:`Observation` that arrived
  (emulation feeds schedule their own exposure events and return ``[]``).
"""

from __future__ import annotations

import heapq
import math
from collections import deque
import itertools
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from testbed.loop.log_rows import fill_command_rows, fill_detection_row
from testbed.loop.controllers import ControlStep, EndRun
from testbed.loop.drive import DriveMapper, inverse_h_mapping
from testbed.loop.estimator import PoseEstimator
from testbed.loop.observations import Observation
from testbed.loop.runlog import COMMAND_COLUMNS, RunLog
from testbed.loop.scenario import Scenario, link_latencies
from testbed.loop.shutdown import RunTerminated, ending_of, shielded, signal_behind
from testbed.loop.wheel_commands import control_point_poses
from testbed import startup_gc
from testbed.robots.firmware import quantised_per_robot


#: How long a command row waits for its apply time before it is logged without one (s): short,
#: so that a process killed outright loses at most about a second of rows (on hardware apply
#: times never come; in emulation a command not applied by then was lost on the link).
APPLY_WAIT = 0.5


class RunClock:
    """The run's time: a clock's time minus the moment the run started (``t0``).

    Connecting to robots takes time (seconds on hardware, jumps on the virtual clock); the loop,
    its log and the formation's F(t) count from the start of the run instead.
    """

    def __init__(self, base) -> None:
        self.base = base
        self.t0 = base.now()
        self.realtime = getattr(base, "realtime", False)

    def now(self) -> float:
        return self.base.now() - self.t0

    def advance_to(self, t: float) -> None:
        self.base.advance_to(t + self.t0)

    def sleep_until(self, t: float) -> None:
        self.base.sleep_until(t + self.t0)

    def sleep(self, dt: float) -> None:
        self.base.sleep(dt)


class EventQueue:
    """Timed callbacks, earliest first; equal times run in the order they were scheduled."""

    def __init__(self) -> None:
        self._heap: list = []
        self._order = itertools.count()

    def call_at(self, t: float, callback: Callable, *args: Any) -> None:
        heapq.heappush(self._heap, (t, next(self._order), callback, args))

    def run_until(self, end: float, wait: Callable[[float], list], on_arrival: Callable[[Any], None]) -> None:
        """Run the callbacks in time order up to ``end``. Before each, ``wait(t)`` lets the clock
        reach its time t (at most ``end``) and returns what arrived meanwhile (frames on
        hardware), which goes to ``on_arrival`` first."""
        heap = self._heap  # the loop's hottest lines: no method call per event
        pop = heapq.heappop
        while True:
            t_next = heap[0][0] if heap else math.inf
            arrived = wait(t_next if t_next < end else end)
            if arrived:
                for item in arrived:
                    on_arrival(item)
                continue
            if t_next > end:
                return
            _, _, callback, args = pop(heap)
            callback(*args)

    def __len__(self) -> int:
        return len(self._heap)


@dataclass
class StageTimer:
    """Processor time spent per stage (s), to print a per-frame budget."""

    totals: dict = field(default_factory=dict)
    frames: int = 0

    def add(self, stage: str, seconds: float) -> None:
        self.totals[stage] = self.totals.get(stage, 0.0) + seconds

    def per_frame_ms(self) -> dict:
        n = max(self.frames, 1)
        return {stage: 1000.0 * total / n for stage, total in self.totals.items()}


@dataclass
class LoopSummary:
    """Counts the report needs that are not in the log tables."""

    frames: int = 0
    frames_dropped: int = 0
    control_steps: int = 0
    markers_lost: int = 0
    robot_stops: int = 0
    stale_stops: int = 0
    collisions: int = 0
    interrupted: str = ""       # how the run ended early ("terminated by SIGTERM at 12.4 s"), "" if it did not
    ended: str = "completed"    # "completed", "interrupted (Ctrl-C)", "terminated by SIGTERM", "stopped by an error: ..."
    ended_at: float = math.nan  # run time of the ending (s)
    wall_time: float = 0.0
    sim_time: float = 0.0
    stages_ms: dict = field(default_factory=dict)
    stop_failures: list = field(default_factory=list)   # stops that could not be sent, in words
    contacts: list = field(default_factory=list)        # {"t", "robots": [a, b]}: robot-robot contacts begun
    robot_events: list = field(default_factory=list)    # {"t", "robot", "event", "detail"} from the robots
    commands_superseded: int = 0                         # batches passed over for a newer one (slow rounds)
    robots_moving_after_stop: int = -1                   # emulation's ground truth at the end; -1 unknown
    read_backs: list = field(default_factory=list)       # per robot, from the driver (see FleetRobots)
    stops_acknowledged: int = -1                         # robots that acknowledged the final stop; -1 unknown
    overlapped: list = field(default_factory=list)   # stages run on a worker thread
    camera_events: list = field(default_factory=list)    # {"t", "camera", "source", "event"}: several real cameras


class ClosedLoop:
    """Runs one scenario's loop: ``run()`` -> :class:`LoopSummary`.

    ``on_frame(t, observation, true_poses)`` is called after every control step (snapshots,
    video, progress, the live view); ``true_poses`` is None on hardware. ``on_commands(rows)``
    (optional) is handed each block of command rows (N, 16), :data:`COMMAND_COLUMNS`, as it is
    logged (the live view's loop delays); neither may change what it is given.
    """

    def __init__(self, scenario: Scenario, clock, robots, feed, controller: ControlStep, log: RunLog,
                 on_frame: Callable | None = None, progress: Callable[[float], None] | None = None,
                 dry_run: bool = False, on_commands: Callable | None = None) -> None:
        self.s = scenario
        self.clock = clock
        self.robots = robots
        self.feed = feed
        self.controller = controller
        self._unicycle = bool(getattr(controller, "unicycle", False))  # see testbed.loop.controllers
        self.log = log
        self.on_frame = on_frame
        self.on_commands = on_commands
        self.progress = progress
        self.dry_run = dry_run
        n = scenario.n_robots
        self.n = n
        self.queue = EventQueue()
        self.timer = StageTimer()
        self.summary = LoopSummary()
        self.drive = DriveMapper(n, scenario.limits, scenario.controller.control_point,
                                 quantised=quantised_per_robot(scenario.link.flavour, n))
        self.estimator = PoseEstimator(n)
        self.dt = 1.0 / scenario.camera.fps
        self.latencies = np.array(link_latencies(scenario.link, n))
        self.lost = np.zeros(n, dtype=bool)
        self.never_seen = np.ones(n, dtype=bool)
        self.prev_seen = np.zeros(n, dtype=bool)
        self._prev_seen_flags = self.prev_seen.tolist()
        self._any_never_seen = True
        self.last_t_exposure = -np.inf
        self.last_u_applied = np.zeros((n, 2))
        self.last_observation_at = 0.0
        self.stale = False
        self.finished = False
        self._unlogged: deque = deque()
        self.last_command = None
        self._stops = 0  # commands computed before a stop are never sent after it
        # apply times come back from emulated firmware only; on hardware a NaN is no loss
        self._knows_apply = bool(getattr(robots, "knows_apply_times", False)) and not dry_run
        self._losing = np.zeros(n, dtype=bool)
        self._send_times: deque = deque()  # scheduled times of the batches not yet sent, in order
        self._last_tick = -1  # the first camera's frame of the last step (cameras with their own timing)

    # -- public ---------------------------------------------------------------------------------

    def run(self) -> LoopSummary:
        startup_gc.resume()  # the start-up is over (if the command line paused the collector)
        wall0 = time.perf_counter()
        end = self.s.duration
        try:
            self.log.event(0.0, 0, "run_started")
            self.feed.start(self)
            self.queue.call_at(self.s.delays.stale_limit, self._watchdog)
            self.queue.run_until(end, self.feed.wait, self.handle_observation)
        except EndRun:  # the controller ended the run (a script that finished): a normal end
            pass
        except BaseException as error:
            interrupt = signal_behind(error)
            self._note_ending(interrupt)
            if interrupt is not error:
                raise interrupt from None  # the signal, as if it had arrived between two calls
            raise
        finally:
            with shielded():  # a second signal must not cut the stops or the log short
                self._finish(wall0)
        return self.summary

    def _note_ending(self, error: BaseException) -> None:
        t = self.clock.now()
        self.summary.ended = ending_of(error)
        self.summary.ended_at = t
        self.summary.interrupted = f"{self.summary.ended} at {t:.1f} s"
        code = ("run_terminated" if isinstance(error, RunTerminated) else
                "run_interrupted" if isinstance(error, KeyboardInterrupt) else "run_failed")
        try:
            self.log.event(t, 0, code)
        except Exception:
            pass  # the log itself may be what failed; the report still says how the run ended

    # -- frames ---------------------------------------------------------------------------------

    def handle_observation(self, obs: Observation, true_poses: np.ndarray | None = None) -> None:
        """One control step from one frame's detections (called at the time the frame is processed)."""
        tick = time.perf_counter()
        s = self.s
        t_seen = obs.t_seen
        if t_seen is None:
            if obs.t_exposure <= self.last_t_exposure:
                return  # a frame overtaken by a newer one carries nothing new
        elif obs.frame_index <= self._last_tick or obs.t_exposure < self.last_t_exposure:
            return  # cameras with their own timing: one step per frame of the first camera
        self.summary.control_steps += 1
        self.last_observation_at = self.clock.now()
        if self.stale:
            self.stale = False
        t_exp = obs.t_exposure
        seen = obs.seen
        was_lost = self.lost
        seen_flags = seen.tolist()
        if seen_flags != self._prev_seen_flags:  # markers lost or found: rare, so checked in NumPy
            for i in np.flatnonzero(self.prev_seen & ~seen):
                self.log.event(t_exp, i + 1, "marker_lost")
                self.summary.markers_lost += 1
            for i in np.flatnonzero(~self.prev_seen & seen & ~self.never_seen):
                self.log.event(t_exp, i + 1, "marker_found")
            self.prev_seen = seen.copy()
            self._prev_seen_flags = seen_flags
        all_seen = all(seen_flags)
        if t_seen is None:
            self.estimator.observe(t_exp, obs.poses, seen)
        else:
            self.estimator.observe_each(t_seen, obs.poses, seen)
        if self._any_never_seen:
            self.never_seen &= ~seen
            self._any_never_seen = bool(self.never_seen.any())
        self.lost = self.estimator.age(t_exp) > s.delays.lost_timeout
        if self._any_never_seen:
            self.lost |= self.never_seen
        if self.lost.any():
            for i in np.flatnonzero(self.lost & ~was_lost):
                self.log.event(t_exp, i + 1, "robot_stopped")
                self.summary.robot_stops += 1
        poses = obs.poses
        if t_seen is not None:
            # each row from its own exposure: a pose older than t_exp is carried to it through
            # the commands sent since (as an unseen robot's is), so every row is at t_exp
            current = seen & (t_seen >= t_exp)
            if not current.all():
                poses = np.where(current[:, None], obs.poses, self.estimator.predict(t_exp, ~current))
        elif not all_seen:
            poses = np.where(seen[:, None], obs.poses, self.estimator.predict(t_exp, ~seen))
        cp = np.empty((self.n, 3))
        control_point_poses(poses, s.controller.control_point, cp)  # robots never seen: at 0, stopped anyway
        u = self.controller.step(t_exp, cp)

        now = self.clock.now()
        send_time = now + s.delays.added
        expected_apply = send_time + self.latencies
        headings = self.estimator.predict_heading(expected_apply)  # NaN where never seen: 0 rad
        if self._unicycle:  # [v, w] given: mapped so that H(headings) gives it back exactly
            u = inverse_h_mapping(u, headings, s.controller.control_point)
        first_step = self.last_t_exposure == -np.inf
        if t_seen is None:
            elapsed = self.dt if first_step else t_exp - self.last_t_exposure
        else:  # steps follow the first camera's frames, whatever exposure the newest row had
            elapsed = self.dt if first_step else self.dt * (obs.frame_index - self._last_tick)
            self._last_tick = obs.frame_index
        command = self.drive.map(u, headings, elapsed, stopped=self.lost)
        # The predictor's integral counts what the robots executed: with dropped frames the
        # previous command was held for the missed periods too (capped at 30 periods; with the
        # default delays.stale_limit the watchdog has stopped the robots well before that).
        missed = 0 if first_step else min(max(int(round(elapsed / self.dt)) - 1, 0), 30)
        if missed:
            self.controller.applied(self.last_u_applied, missed * self.dt, self.dt)
        self.controller.applied(command.u_applied)
        self.last_u_applied = command.u_applied
        self.last_command = command
        self.last_t_exposure = t_exp
        self.estimator.command(expected_apply, command.vw)
        frame_index = obs.frame_index if obs.frame_index >= 0 else self.summary.control_steps - 1
        pending = {"frame": frame_index, "t_exposure": t_exp, "u": u, "command": command,
                   "stopped": self.lost.copy(), "stops": self._stops}
        self._send_times.append(send_time)
        self.queue.call_at(send_time, self._send_batch, pending)
        tock = time.perf_counter()
        self.timer.add("control", tock - tick)

        det_row = np.empty(4 + 4 * self.n)
        fill_detection_row(det_row, float(frame_index), float(t_exp), float(obs.t_ready), float(now), seen,
                           obs.poses)
        self.log.detections.add(det_row)
        if self.on_frame is not None:
            self.on_frame(now, obs, true_poses)
        if self.progress is not None:
            self.progress(now)
        self.timer.add("log", time.perf_counter() - tock)

    # -- commands -------------------------------------------------------------------------------

    def _send_batch(self, pending: dict) -> None:
        tick = time.perf_counter()
        command = pending["command"]
        self._send_times.popleft()
        if pending["stops"] != self._stops:
            return  # held back across a stop (stale localisation): it would restart the robots
        if self._send_times and self._send_times[0] <= self.clock.now():
            # A round over the robots outlasted the frame period (send-and-read waits for every
            # reply): a newer command is already due, so this one is passed over instead of
            # queueing behind it; the delay then stays bounded by one round.
            self.summary.commands_superseded += 1
            return
        if self.dry_run:
            sent = np.full(self.n, self.clock.now())
            applied = np.full(self.n, np.nan)
        else:
            sent, applied = self.robots.send_all(command.steps)
        t_exp = pending["t_exposure"]
        rows = np.empty((self.n, len(COMMAND_COLUMNS)))
        fill_command_rows(rows, float(pending["frame"]), float(t_exp), pending["u"], command.u_applied, command.vw,
                          command.steps, command.saturated, pending["stopped"], np.asarray(sent, dtype=float))
        self._unlogged.append((rows, applied, t_exp))
        self._log_commands(force=False)
        self._collect_robot_events()
        self.timer.add("send", time.perf_counter() - tick)

    def _log_commands(self, force: bool) -> None:
        """Log command rows once their apply times are known (emulated firmware reports them as
        the bytes arrive; on hardware they stay unknown), or at the latest :data:`APPLY_WAIT` after
        sending."""
        now = self.clock.now()
        while self._unlogged:
            rows, applied, t_exp = self._unlogged[0]
            if not (force or all(map(math.isfinite, applied.tolist())) or now - rows[0, 13] > APPLY_WAIT):
                break
            self._unlogged.popleft()
            rows[:, 14] = applied
            rows[:, 15] = applied - t_exp
            self.log.commands.add(rows)
            if self.on_commands is not None:
                self.on_commands(rows)
            if self._knows_apply:
                # a command the firmware never applied: an event at the start of each streak
                lost = ~np.isfinite(applied)
                if lost.any() or self._losing.any():
                    for i in np.flatnonzero(lost & ~self._losing):
                        self.log.event(rows[i, 13], i + 1, "command_lost")
                    for i in np.flatnonzero(~lost & self._losing):
                        self.log.event(applied[i], i + 1, "command_applied_again")
                    self._losing = lost

    def _collect_robot_events(self) -> None:
        """The robots' own fault events (unreachable, back, resynchronised) and the contacts
        between their bodies into the log."""
        contacts = getattr(self.robots, "new_contacts", None)
        if contacts is not None:
            for t, a, b in contacts():
                self.log.event(t, a, "robot_contact")
                self.log.event(t, b, "robot_contact")
                self.summary.contacts.append({"t": float(t), "robots": [int(a), int(b)]})
        take = getattr(self.robots, "new_events", None)
        if take is None:
            return
        for t, robot, name, detail in take():
            self.log.event(t, robot, name)
            self.summary.robot_events.append({"t": float(t), "robot": int(robot), "event": name, "detail": detail})

    def stop_all(self, reason: str) -> None:
        t = self.clock.now()
        if not self.dry_run:
            self.robots.stop_all(t)
        self._stops += 1
        self.drive.reset()
        self.log.event(t, 0, reason)

    def _watchdog(self) -> None:
        t = self.clock.now()
        if not self.stale and t - self.last_observation_at > self.s.delays.stale_limit:
            self.stale = True
            self.summary.stale_stops += 1
            self.stop_all("localisation_stale")
        self.queue.call_at(t + min(0.1, self.s.delays.stale_limit / 2), self._watchdog)

    def _finish(self, wall0: float) -> None:
        if self.finished:
            return
        self.finished = True
        self.summary.sim_time = self.clock.now()
        if not math.isfinite(self.summary.ended_at):
            self.summary.ended_at = self.summary.sim_time
        try:
            try:
                self.stop_all("all_stopped")
            except Exception as error:  # the stop goes on to every robot whatever one port does
                self.summary.stop_failures.append(f"{error}")
                self.log.event(self.clock.now(), 0, "stop_failed")
            self._collect_robot_events()
            counts = getattr(self.robots, "read_back_counts", None)
            if counts is not None:
                self.summary.read_backs = counts()
        finally:
            try:
                self._log_commands(force=True)
                self.summary.wall_time = time.perf_counter() - wall0
                self.summary.collisions = int(getattr(self.robots, "collisions", 0))
                self.timer.frames = max(self.summary.frames, self.summary.control_steps, 1)
                self.summary.stages_ms = self.timer.per_frame_ms()
                if getattr(self.feed, "overlapped", False):
                    self.summary.overlapped = ["render"] + (["measure"] if "measure" in self.timer.totals else [])
                self.log.close()
            finally:
                # The render worker and the interpreter's switch interval go back however this ends.
                closer = getattr(self.feed, "close", None)
                if closer is not None:
                    closer()
