"""Plant of eq. 1: single integrators with heterogeneous, time-varying input delays.

``dx_i/dt = u_i(t - h_i(t))`` with ``h_i(t) = h + dh_i(t)`` (paper Assumption 1). Inputs are held
over control steps of ``dt``; the plant reads, for each robot, the input that was being applied
at ``t - h_i(t)`` (zero before the start).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.errors import ConfigurationError


@dataclass(frozen=True)
class DelayModel:
    """Input delay of every robot: ``h_i(t) = h + amplitude * sin(frequency_i * t + phase_i)``.

    ``frequency`` defaults to the robot number, giving the paper's ``dh_i = 0.05 sin(i t)``
    (Section IV) with ``amplitude = 0.05``. ``offsets`` (N,) adds a constant per-robot part.
    """

    h: float
    amplitude: float = 0.0
    frequency: tuple | None = None
    phase: tuple | None = None
    offsets: tuple | None = None

    def delays(self, t, n_robots: int) -> np.ndarray:
        """h_i(t) for times ``t`` (K,) -> (K, N) in seconds."""
        t = np.atleast_1d(np.asarray(t, dtype=float))[:, None]
        numbers = np.arange(1, n_robots + 1, dtype=float)
        freq = numbers if self.frequency is None else np.broadcast_to(np.asarray(self.frequency, float), (n_robots,))
        phase = 0.0 if self.phase is None else np.broadcast_to(np.asarray(self.phase, float), (n_robots,))
        offsets = 0.0 if self.offsets is None else np.broadcast_to(np.asarray(self.offsets, float), (n_robots,))
        return self.h + offsets + self.amplitude * np.sin(freq * t + phase)

    def bound(self, n_robots: int) -> float:
        """R1 of Assumption 1: a bound on |h_i(t) - h|."""
        offsets = 0.0 if self.offsets is None else float(np.max(np.abs(self.offsets)))
        return abs(self.amplitude) + offsets

    def check_causal(self, t, n_robots: int) -> np.ndarray:
        """Delays (K, N) at ``t``; raises if any is negative (the plant would need future inputs)."""
        h = self.delays(t, n_robots)
        bad = np.argwhere(h < 0)
        if len(bad):
            k, i = bad[0]
            t0 = float(np.atleast_1d(t)[k])
            raise ConfigurationError(
                f"input delay of robot {i + 1} is negative at t = {t0:.4g} s "
                f"(h + dh = {h[k, i]:.4g} s): the plant would use inputs from the future. "
                f"Keep |dh_i| <= h (here amplitude {self.amplitude} with h = {self.h}); "
                "the paper's Section IV uses dh_i = 0.05 sin(i t) with h = 0.3"
            )
        return h


class DelayedIntegratorPlant:
    """Single integrators x (N, d) driven by the held input history with per-robot delays.

    Step ``k`` covers ``[k dt, (k+1) dt)``: :meth:`step` stores the input computed at ``k dt`` and
    advances x with the input each robot actually receives then (explicit Euler on x; the
    received input is piecewise constant, so the only error is where a delay boundary falls
    inside a step).
    """

    def __init__(self, x0, dt: float, delay: DelayModel, t_end: float) -> None:
        self.x = np.array(x0, dtype=float)
        if self.x.ndim == 1:
            self.x = self.x[:, None]
        self.n_robots = self.x.shape[0]
        self.dt = float(dt)
        steps = int(round(t_end / dt))
        times = np.arange(steps) * dt
        delays = delay.check_causal(times, self.n_robots)
        # index of the input sample each robot receives at each step; negative = before the start
        self.received_index = np.floor((times[:, None] - delays) / dt + 1e-9).astype(np.int64)
        self.history_length = int(np.max(np.arange(steps)[:, None] - self.received_index, initial=0)) + 2
        # History of dt * u, one extra row that stays zero for inputs from before the start.
        self.history = np.zeros((self.history_length + 1,) + self.x.shape)
        robots = np.arange(self.n_robots)
        rows = np.where(self.received_index < 0, self.history_length, self.received_index % self.history_length)
        self._gather = rows * self.n_robots + robots  # flat (row, robot) index per step, (steps, N)
        self._flat = self.history.reshape(-1, self.x.shape[1])
        self.k = 0

    def received_input(self) -> np.ndarray:
        """The input (N, d) each robot applies during the current step."""
        return self._flat[self._gather[self.k]] / self.dt

    def step(self, u) -> np.ndarray:
        """Store input ``u`` (N, d) computed at the current step, advance x by dt, return x."""
        np.multiply(u, self.dt, out=self.history[self.k % self.history_length])
        self.x += self._flat[self._gather[self.k]]
        self.k += 1
        return self.x
