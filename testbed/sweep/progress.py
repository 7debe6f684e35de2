"""The sweep's one progress bar: points done, failed, running, skipped, and the time left.

On a terminal the line is redrawn in place at most five times a second; elsewhere (a log file,
CI) a line is printed every ``log_every_s`` seconds and at the end, so a log stays short.
"""

from __future__ import annotations

import sys
import time


def _duration(seconds: float) -> str:
    if seconds != seconds or seconds == float("inf"):
        return "?"
    seconds = int(round(seconds))
    if seconds >= 3600:
        return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
    if seconds >= 60:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds}s"


class SweepProgress:
    """``update(done=, failed=, running=)`` as results arrive; ``close()`` ends the line.

    ``total`` counts every point of the study, ``skipped`` those already in the table; the ETA
    is the rate of points finished in this session times the points still to run.
    """

    def __init__(self, total: int, skipped: int = 0, stream=None, width: int = 24, enabled: bool = True,
                 log_every_s: float = 10.0) -> None:
        self.total = total
        self.skipped = skipped
        self.stream = stream or sys.stderr
        self.width = width
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.log_every_s = log_every_s
        self.done = self.failed = self.running = 0
        self._t0 = time.perf_counter()
        self._last = -1e9
        self._written = 0

    def line(self) -> str:
        finished = self.done + self.failed
        todo = self.total - self.skipped
        elapsed = time.perf_counter() - self._t0
        rate = finished / elapsed if finished and elapsed > 0 else 0.0
        eta = (todo - finished) / rate if rate else float("nan")
        share = (self.skipped + finished) / self.total if self.total else 1.0
        filled = int(share * self.width)
        bar = "#" * filled + "." * (self.width - filled)
        skipped = f", {self.skipped} skipped" if self.skipped else ""
        return (f"sweep [{bar}] {self.skipped + finished}/{self.total}: {self.done} done, {self.failed} failed, "
                f"{self.running} running{skipped}; {_duration(elapsed)} elapsed, ETA {_duration(eta)}")

    def update(self, done: int | None = None, failed: int | None = None, running: int | None = None,
               force: bool = False) -> None:
        if done is not None:
            self.done = done
        if failed is not None:
            self.failed = failed
        if running is not None:
            self.running = running
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < (0.2 if self.tty else self.log_every_s):
            return
        self._last = now
        text = self.line()
        if self.tty:
            self.stream.write("\r" + text.ljust(self._written))
            self._written = max(self._written, len(text))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if not self.enabled:
            return
        self.update(force=True)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
