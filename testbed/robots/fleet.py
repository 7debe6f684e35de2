"""N robots driven one after another, as the paper's host did, and kept going if one drops out.

The fleet sends each robot its command in turn and waits for that robot's reply before the
next, so the send times are staggered by the link's round trip (on the virtual clock this
emerges from the emulated link; on hardware it is what happens). It records when each command
left. A robot that stops answering is reported (log warning and :attr:`Fleet.events`), marked
lost, and only tried again every ``retry_interval`` seconds with a single attempt, so the others
keep their rate.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from testbed.clock import WallClock
from testbed.errors import ConfigurationError
from testbed.robots.driver import EPuck, EPuckDisconnected, EPuckError

log = logging.getLogger(__name__)


@dataclass
class FleetReply:
    """Result of one round over all robots.

    steps: (N, 2) unwrapped step counters [left, right] read with the command (NaN if none).
    sent_at: (N,) clock time each command started to leave the host (NaN if not sent).
    answered: (N,) bool, whether the robot answered this round.
    """

    steps: np.ndarray
    sent_at: np.ndarray
    answered: np.ndarray


@dataclass(frozen=True)
class FleetEvent:
    time: float
    robot: int      # index into Fleet.robots (0..N-1); robot.name is its number 1..N
    what: str       # "lost", "back", "resync", "restart" or "stop_unacknowledged"
    detail: str


class Fleet:
    """Drives ``robots`` (a sequence of :class:`EPuck`) one after another.

    clock: the run's clock (the same one the robots use).
    retry_interval: seconds between attempts to reach a lost robot.
    """

    def __init__(self, robots, clock=None, retry_interval: float = 1.0):
        self.robots: list[EPuck] = list(robots)
        if not self.robots:
            raise ConfigurationError("a fleet needs at least one robot")
        self.clock = clock if clock is not None else self.robots[0].clock
        self.retry_interval = float(retry_interval)
        self.events: list[FleetEvent] = []
        self._lost_since: dict[int, float] = {}
        self._next_try: dict[int, float] = {}

    @classmethod
    def connect(cls, urls, clock=None, retry_interval: float = 1.0, **driver_options) -> "Fleet":
        """Open an :class:`EPuck` per URL (all on ``clock``) and make a fleet of them."""
        clock = clock if clock is not None else WallClock()
        robots = []
        try:
            for i, url in enumerate(urls):
                robots.append(EPuck(url, clock=clock, name=str(i + 1), **driver_options))  # robots are 1..N
        except EPuckError:
            for robot in robots:
                robot.close()
            raise
        return cls(robots, clock=clock, retry_interval=retry_interval)

    @property
    def n_robots(self) -> int:
        return len(self.robots)

    @property
    def lost(self) -> list[int]:
        """Indices of robots that are not answering."""
        return sorted(self._lost_since)

    def _check(self, speeds) -> list:
        """(N, 2) speeds -> list of N [left, right] rows, or a ConfigurationError saying why not."""
        speeds = np.asarray(speeds, dtype=float)
        if speeds.shape != (len(self.robots), 2):
            raise ConfigurationError(
                f"wheel speeds must be an (N, 2) array [left, right] in steps/s with N = "
                f"{self.n_robots}, got shape {speeds.shape}"
            )
        rows = speeds.tolist()
        if not math.isfinite(sum(map(sum, rows))):  # any NaN or infinity makes the sum non-finite
            raise ConfigurationError("wheel speeds contain NaN or infinite values")
        return rows

    def _each(self, method: str, args=None):
        """Call ``robot.<method>(*args[i])`` on every robot in turn, handling lost robots."""
        n = self.n_robots
        results = [None] * n
        sent_at = [math.nan] * n
        answered = [False] * n
        lost = self._lost_since
        if not lost:
            # every robot answering (a run's usual round): the loop below without its branches
            # for lost robots; one that fails now is marked lost as there
            call_args = args if args is not None else [()] * n
            for i, robot in enumerate(self.robots):
                try:
                    results[i] = getattr(robot, method)(*call_args[i])
                    answered[i] = True
                except EPuckError as error:
                    self._mark_lost(i, error)
                sent_at[i] = robot.last_sent_at
            self._collect_robot_events()
            return results, np.array(sent_at), np.array(answered)
        for i, robot in enumerate(self.robots):
            arguments = args[i] if args is not None else ()
            if i in lost and getattr(robot, "heard_again", None) is not None and robot.heard_again():
                del self._lost_since[i], self._next_try[i]  # it answered the last retry: back now
                self._event(i, "back", f"robot {robot.name} answers again")
            if i not in lost:
                answered[i] = self._attempt(i, method, arguments, results)
            elif self.clock.now() >= self._next_try[i]:
                saved_retries = robot.retries
                robot.retries = 0  # a lost robot gets one attempt, so the others keep their rate
                try:
                    answered[i] = self._attempt(i, method, arguments, results, reopen=True)
                finally:
                    robot.retries = saved_retries
                if answered[i]:
                    del self._lost_since[i], self._next_try[i]
                    self._event(i, "back", f"robot {robot.name} answers again")
            else:
                continue
            sent_at[i] = robot.last_sent_at
        self._collect_robot_events()
        return results, np.array(sent_at), np.array(answered)

    def _collect_robot_events(self) -> None:
        """The drivers' own events (resynchronisations, restarts) into :attr:`events`."""
        for i, robot in enumerate(self.robots):
            events = getattr(robot, "events", None)
            if events:
                for t, what, detail in events:
                    self.events.append(FleetEvent(t, i, what, detail))
                events.clear()

    def _attempt(self, i: int, method: str, arguments, results: list, reopen: bool = False) -> bool:
        """One call on robot ``i`` (its result into ``results[i]``); False, and the robot marked
        lost, if it fails. ``reopen``: first reopen its port if that had failed."""
        robot = self.robots[i]
        try:
            if reopen and not robot.is_open:
                robot.connect()
            results[i] = getattr(robot, method)(*arguments)
        except EPuckError as error:
            self._mark_lost(i, error)
            return False
        return True

    def _steps(self, results) -> np.ndarray:
        return np.array([r if r is not None else (math.nan, math.nan) for r in results], dtype=float)

    def _mark_lost(self, i: int, error: Exception) -> None:
        now = self.clock.now()
        self._next_try[i] = now + self.retry_interval
        if i in self._lost_since:
            return
        self._lost_since[i] = now
        others = self.n_robots - len(self._lost_since)
        self._event(i, "lost", f"{error}; driving the other {others} robot(s), retrying every "
                               f"{self.retry_interval:g} s")

    def _event(self, i: int, what: str, detail: str) -> None:
        event = FleetEvent(self.clock.now(), i, what, detail)
        self.events.append(event)
        (log.warning if what == "lost" else log.info)("fleet robot %s %s: %s", self.robots[i].name, what, detail)

    def command(self, speeds) -> FleetReply:
        """Send (N, 2) wheel speeds (steps/s) one robot after another, reading each one's counters."""
        results, sent_at, answered = self._each("set_speeds_and_read_steps", self._check(speeds))
        return FleetReply(self._steps(results), sent_at, answered)

    def set_speeds(self, speeds) -> FleetReply:
        """Send (N, 2) wheel speeds (steps/s) one after another without reading anything back."""
        _, sent_at, answered = self._each("set_speeds", self._check(speeds))
        return FleetReply(np.full((self.n_robots, 2), math.nan), sent_at, answered)

    def read_steps(self) -> FleetReply:
        """Step counters (N, 2) of every robot, one after another."""
        results, sent_at, answered = self._each("read_steps")
        return FleetReply(self._steps(results), sent_at, answered)

    def stop(self, attempts: int = 3) -> list[int]:
        """Stop every robot (lost ones too), whatever each was in the middle of; returns the
        indices of the robots that acknowledged. Never raises for a port that fails or has
        gone: the stops go out to all robots first (a robot whose port had failed gets it
        reopened), then each acknowledgement is awaited (up to that robot's ``timeout``), so no
        robot waits for another's reply; robots that did not acknowledge get the stop again, up
        to ``attempts`` rounds in all. A robot that never acknowledged is an event
        ("stop_unacknowledged") and a log warning."""
        acknowledged: list[int] = []
        todo = list(range(self.n_robots))
        errors: dict[int, Exception] = {}
        for _ in range(max(1, attempts)):
            sent = []
            for i in todo:
                robot = self.robots[i]
                try:
                    if not robot.is_open:
                        robot.reopen_port()
                    robot.send_stop()
                    sent.append(i)
                except Exception as error:  # noqa: BLE001 - a stop goes on to the next robot whatever happens
                    errors[i] = error
            for i in sent:
                try:
                    self.robots[i].await_stop_acknowledgement()
                    acknowledged.append(i)
                    errors.pop(i, None)
                except Exception as error:  # noqa: BLE001
                    errors[i] = error
            todo = [i for i in todo if i not in acknowledged]
            if not todo:
                break
        for i in todo:
            self._stop_failed(i, errors.get(i, EPuckError("no acknowledgement")))
        self._collect_robot_events()
        return sorted(acknowledged)

    def _stop_failed(self, i: int, error: Exception) -> None:
        self.events.append(FleetEvent(self.clock.now(), i, "stop_unacknowledged", str(error)))
        log.warning("fleet robot %s: could not stop: %s", self.robots[i].name, error)

    def close(self) -> None:
        """Stop every robot (as :meth:`stop`) and close every port."""
        try:
            self.stop()
        finally:
            for robot in self.robots:
                try:
                    robot.close(stop=False)
                except Exception as error:  # noqa: BLE001 - close every port whatever one does
                    log.warning("fleet robot %s: closing its port failed: %s", robot.name, error)

    def __enter__(self) -> "Fleet":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["Fleet", "FleetReply", "FleetEvent", "EPuckDisconnected"]
