"""When frames are exposed and when they arrive: frame rate, exposure, latency, jitter, drops.

Frame ``k`` starts its exposure at ``t0 + k / fps`` and ends ``exposure`` s later; its image shows
the scene at mid-exposure (``t_exposure``). It becomes available ``latency + jitter`` s after the
end of the exposure, where the jitter is normal with standard deviation ``latency_jitter``,
truncated at +-3 sigma and never making the latency negative; a webcam hands frames over in
order, so ``t_ready`` never decreases from one delivered frame to the next. Each frame is dropped
(never delivered) with probability ``drop_rate``, independently.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.errors import ConfigurationError


@dataclass(frozen=True)
class Exposure:
    """The schedule of one frame (s).

    Attributes:
        index: frame number.
        t_start, t_end: exposure start and end.
        t_exposure: mid-exposure (what a :class:`~testbed.camera.frame.Frame` carries).
        t_ready: when the frame is delivered (meaningless when dropped).
        dropped: the frame is lost and never delivered.
    """

    index: int
    t_start: float
    t_end: float
    t_ready: float
    dropped: bool

    @property
    def t_exposure(self) -> float:
        return 0.5 * (self.t_start + self.t_end)

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start


@dataclass(frozen=True)
class TimingModel:
    """Parameters of the camera's timing (s, 1/s, probability)."""

    fps: float = 30.0
    exposure: float = 0.008
    latency: float = 0.10
    latency_jitter: float = 0.005
    drop_rate: float = 0.0
    start: float = 0.0

    def __post_init__(self) -> None:
        if not self.fps > 0:
            raise ConfigurationError(f"camera fps must be > 0, got {self.fps}")
        if not 0 <= self.exposure <= 1.0 / self.fps:
            raise ConfigurationError(
                f"camera exposure {self.exposure} s must be within [0, 1/fps = {1.0 / self.fps:.4f}] s")
        if self.latency < 0 or self.latency_jitter < 0:
            raise ConfigurationError("camera latency and latency_jitter must be >= 0 s")
        if not 0 <= self.drop_rate < 1:
            raise ConfigurationError(f"camera drop_rate must be in [0, 1), got {self.drop_rate}")

    @property
    def period(self) -> float:
        return 1.0 / self.fps


class FrameSchedule:
    """Sequence of :class:`Exposure` of a :class:`TimingModel`, deterministic for a seed."""

    def __init__(self, timing: TimingModel, seed: int = 0) -> None:
        self.timing = timing
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7151]))
        self._next_index = 0
        self._last_ready = -np.inf

    def next(self) -> Exposure:
        """The next frame's schedule (dropped or not); frames come in index order."""
        t = self.timing
        k = self._next_index
        self._next_index += 1
        t_start = t.start + k * t.period
        t_end = t_start + t.exposure
        jitter = min(max(float(self._rng.standard_normal()), -3.0), 3.0) * t.latency_jitter
        dropped = bool(self._rng.random() < t.drop_rate)
        t_ready = t_end + max(0.0, t.latency + jitter)
        if not dropped:
            t_ready = max(t_ready, self._last_ready)
            self._last_ready = t_ready
        return Exposure(k, t_start, t_end, t_ready, dropped)

    def next_delivered(self) -> Exposure:
        """The next frame that is not dropped."""
        while True:
            exposure = self.next()
            if not exposure.dropped:
                return exposure

    def peek_index(self) -> int:
        return self._next_index
