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
    robot: int
    what: str       # "lost" or "back"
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
                robots.append(EPuck(url, clock=clock, name=str(i), **driver_options))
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

    def _check(self, speeds) -> np.ndarray:
        speeds = np.asarray(speeds, dtype=float)
        if speeds.shape != (self.n_robots, 2):
            raise ConfigurationError(
                f"wheel speeds must be an (N, 2) array [left, right] in steps/s with N = "
                f"{self.n_robots}, got shape {speeds.shape}"
            )
        if not np.all(np.isfinite(speeds)):
            raise ConfigurationError("wheel speeds contain NaN or infinite values")
        return speeds

    def _each(self, action):
        """Run ``action(i, robot)`` for every robot in turn, handling lost robots."""
        n = self.n_robots
        results = [None] * n
        sent_at = np.full(n, math.nan)
        answered = np.zeros(n, dtype=bool)
        for i, robot in enumerate(self.robots):
            now = self.clock.now()
            lost = i in self._lost_since
            if lost and now < self._next_try[i]:
                continue
            saved_retries = robot.retries
            try:
                if lost:
                    robot.retries = 0
                    if not robot.is_open:
                        robot.connect()
                results[i] = action(i, robot)
            except EPuckError as error:
                sent_at[i] = robot.last_sent_at
                self._mark_lost(i, error)
                continue
            finally:
                robot.retries = saved_retries
            sent_at[i] = robot.last_sent_at
            answered[i] = True
            if lost:
                del self._lost_since[i], self._next_try[i]
                self._event(i, "back", f"robot {robot.name} answers again")
        return results, sent_at, answered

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
        (log.warning if what == "lost" else log.info)("fleet robot %d %s: %s", i, what, detail)

    def command(self, speeds) -> FleetReply:
        """Send (N, 2) wheel speeds (steps/s) one robot after another, reading each one's counters."""
        speeds = self._check(speeds)
        results, sent_at, answered = self._each(
            lambda i, robot: robot.set_speeds_and_read_steps(speeds[i, 0], speeds[i, 1]))
        steps = np.full((self.n_robots, 2), math.nan)
        for i, r in enumerate(results):
            if r is not None:
                steps[i] = r
        return FleetReply(steps, sent_at, answered)

    def set_speeds(self, speeds) -> FleetReply:
        """Send (N, 2) wheel speeds (steps/s) one after another without reading anything back."""
        speeds = self._check(speeds)
        _, sent_at, answered = self._each(lambda i, robot: robot.set_speeds(speeds[i, 0], speeds[i, 1]))
        return FleetReply(np.full((self.n_robots, 2), math.nan), sent_at, answered)

    def read_steps(self) -> FleetReply:
        """Step counters (N, 2) of every robot, one after another."""
        results, sent_at, answered = self._each(lambda i, robot: robot.read_steps())
        steps = np.full((self.n_robots, 2), math.nan)
        for i, r in enumerate(results):
            if r is not None:
                steps[i] = r
        return FleetReply(steps, sent_at, answered)

    def stop(self) -> None:
        """Zero speeds to every robot that can be reached (lost ones are tried too)."""
        for i, robot in enumerate(self.robots):
            try:
                if robot.is_open:
                    robot.set_speeds(0, 0)
            except EPuckError as error:
                log.warning("fleet robot %d: could not stop: %s", i, error)

    def close(self) -> None:
        """Stop and close every robot."""
        for robot in self.robots:
            robot.close()

    def __enter__(self) -> "Fleet":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["Fleet", "FleetReply", "FleetEvent", "EPuckDisconnected"]
