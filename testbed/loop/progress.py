"""A one-line progress bar on stderr (no dependency), refreshed at most ten times a second."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """``update(t)`` with the run's time in seconds; ``close()`` ends the line."""

    def __init__(self, total: float, label: str = "", stream=None, width: int = 30,
                 starting: str = "") -> None:
        self.total = max(total, 1e-9)
        self.label = label
        self.stream = stream or sys.stderr
        self.width = width
        self._wall0 = time.perf_counter()
        self._last = -1.0
        self._written = 0
        self.note = ""
        if starting:
            # Shown until the first update: the first frame can take long (kernels compiling).
            self._write(f"{label} {starting}")

    def update(self, t: float) -> None:
        now = time.perf_counter()
        if now - self._last < 0.1 and t < self.total:
            return
        self._last = now
        done = min(1.0, t / self.total)
        filled = int(done * self.width)
        wall = now - self._wall0
        speed = f"{t / wall:5.1f}x real time" if wall > 0 else ""
        bar = "#" * filled + "." * (self.width - filled)
        note = f"  {self.note}" if self.note else ""
        self._write(f"{self.label} [{bar}] {t:6.1f}/{self.total:.1f} s  {speed}{note}")

    def _write(self, line: str) -> None:
        # Padded to the longest line so far, so a shorter line leaves nothing of a longer one.
        self.stream.write("\r" + line.ljust(self._written))
        self._written = max(self._written, len(line))
        self.stream.flush()

    def close(self, t: float | None = None) -> None:
        self._last = -1.0
        self.update(self.total if t is None else t)
        self.stream.write("\n")
        self.stream.flush()
