"""Clocks handed to every timed component: no component reads the time itself.

In emulation a :class:`VirtualClock` jumps from event to event, so runs are deterministic and
much faster than real time; on hardware a :class:`WallClock` follows real time. Both count
seconds from the start of the run.
"""

from __future__ import annotations

import time


class VirtualClock:
    """Simulated time in seconds; advances only when told to.

    ``sleep_until`` and ``sleep`` jump at once, so code written against the wall clock
    (a driver waiting for a reply, a loop waiting for the next frame) runs unchanged.
    """

    realtime = False

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)

    def now(self) -> float:
        return self._now

    def advance_to(self, t: float) -> None:
        """Move time forward to ``t`` (never backwards: an earlier ``t`` is ignored)."""
        if t > self._now:
            self._now = float(t)

    def sleep_until(self, t: float) -> None:
        self.advance_to(t)

    def sleep(self, dt: float) -> None:
        self.advance_to(self._now + max(0.0, dt))


class WallClock:
    """Real time in seconds since construction (monotonic)."""

    realtime = True

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def advance_to(self, t: float) -> None:
        """On the wall clock time cannot be moved: wait until ``t`` instead."""
        self.sleep_until(t)

    def sleep_until(self, t: float) -> None:
        dt = t - self.now()
        if dt > 0:
            time.sleep(dt)

    def sleep(self, dt: float) -> None:
        if dt > 0:
            time.sleep(dt)
