"""The predictor of eq. 3 and interchangeable implementations of its integral term.

Eq. 3, rewritten with the closed-form formation part:

    y_i(t) = x_i(t) - F_i(t + h) + integral_{t-h}^{t} u_i(s) ds

The only distributed delay is ``Z(s) = (1 - e^{-hs}) / s`` acting on u. Implementations of
``integral_{t-h}^{t} u(s) ds`` for a sampled input held over steps of ``dt``:

* :class:`ExactSampledIntegral` - the sum of the held input history (exact for held inputs);
* :class:`ZhongRationalIntegral` - Zhong's rational approximation (Robust Control of Time-Delay
  Systems, 2006): ``e^{-tau s} -> 1/(1 + tau s)``, ``tau = h/N``, giving
  ``Z_N(s) = tau * sum_{k=1..N} (1 + tau s)^{-k}``, a chain of N first-order filters;
* :class:`NaiveQuadratureIntegral` - a point-delay quadrature with few nodes, kept to show where
  it fails (Van Assche et al. 1999; Mondie & Michiels 2003; Zhong 2004).

Protocol for every implementation, at each control step: ``value()`` is the integral over
``[t - h, t]`` of the inputs pushed so far; then the caller computes ``u(t)`` and calls
``push(u)``, the input held over ``[t, t + dt)``, or ``push(u, duration)`` when it is held for
another time (a camera loop that skipped a frame, a jittery control period). Arrays are (N, d):
robots by coordinates.
"""

from __future__ import annotations

import numpy as np

from testbed.errors import ConfigurationError

INTEGRAL_KINDS = ("exact", "zhong", "naive")

#: Sections of Zhong's chain. 50 for h = 0.3 s at 1 ms steps put every random initial condition of
#: the Section IV study under the bound; 20 and 200 did not (scripts/study_fixed_time.py).
DEFAULT_SECTIONS = 50


def _expm(matrix: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small square matrix by scaling and squaring of a Taylor series.

    Here in NumPy rather than ``scipy.linalg.expm`` because importing SciPy's linear algebra
    costs a fifth of a second at every start of the command line. The matrix is scaled by 2^-j
    until its 1-norm is below 1/4; 18 Taylor terms then leave a truncation error below 1e-20,
    and the j squarings keep the result within a few units of round-off of SciPy's."""
    matrix = np.asarray(matrix, dtype=float)
    norm = float(np.max(np.sum(np.abs(matrix), axis=0))) if matrix.size else 0.0
    squarings = max(0, int(np.ceil(np.log2(norm / 0.25)))) if norm > 0.25 else 0
    scaled = matrix / 2.0 ** squarings
    result = np.eye(len(matrix))
    term = np.eye(len(matrix))
    for k in range(1, 19):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def _check(h: float, dt: float, shape) -> tuple[float, float, tuple[int, ...]]:
    if not (np.isfinite(h) and h >= 0):
        raise ConfigurationError(f"the nominal delay h must be >= 0 s, got {h!r}")
    if not (np.isfinite(dt) and dt > 0):
        raise ConfigurationError(f"the control period dt must be > 0 s, got {dt!r}")
    return float(h), float(dt), tuple(int(s) for s in np.atleast_1d(shape))


class _InputHistory:
    """Ring buffer of the last ``length`` held inputs; ``back(j)`` is the input j steps ago (j >= 1)."""

    def __init__(self, length: int, shape: tuple[int, ...]) -> None:
        self.buffer = np.zeros((max(1, length),) + shape)
        self.head = 0  # index where the next push goes

    def push(self, u) -> None:
        self.buffer[self.head] = u
        self.head = (self.head + 1) % len(self.buffer)

    def back(self, j: int) -> np.ndarray:
        return self.buffer[(self.head - j) % len(self.buffer)]


class _TimedHistory:
    """Inputs with the time each was held, newest last, covering at least the last ``h`` seconds."""

    def __init__(self, h: float) -> None:
        from collections import deque

        self.h = h
        self.entries = deque()  # (input, duration)
        self.total = 0.0

    def push(self, u, duration: float) -> None:
        self.entries.append((np.array(u, dtype=float), float(duration)))
        self.total += duration
        while len(self.entries) > 1 and self.total - self.entries[0][1] >= self.h:
            self.total -= self.entries.popleft()[1]

    def integral(self, shape) -> np.ndarray:
        """Integral of the held inputs over the last h seconds (zero before the first push)."""
        total = np.zeros(shape)
        remaining = self.h
        for u, duration in reversed(self.entries):
            if remaining <= 0:
                break
            total += min(duration, remaining) * u
            remaining -= duration
        return total

    def at_lag(self, lag: float, shape) -> np.ndarray:
        """The input being applied ``lag`` seconds ago (the newest at lag 0)."""
        elapsed = 0.0
        for u, duration in reversed(self.entries):
            elapsed += duration
            if lag <= elapsed + 1e-12:
                return u
        return np.zeros(shape)


def _checked_duration(duration, dt: float) -> float | None:
    """None for the nominal step (the fast path), else the duration in seconds."""
    if duration is None:
        return None
    duration = float(duration)
    if not (np.isfinite(duration) and duration > 0):
        raise ConfigurationError(f"an input must be held for a duration > 0 s, got {duration!r}")
    return None if abs(duration - dt) <= 1e-9 * dt else duration


def _whole_periods(duration: float | None, dt: float) -> int:
    """k when ``duration`` is k >= 2 whole periods dt (an input held over missed frames), else 0."""
    if duration is None:
        return 0
    k = round(duration / dt)
    return k if k >= 2 and abs(duration - k * dt) <= 1e-9 * duration else 0


class ExactSampledIntegral:
    """Exact integral of a held input: ``dt * sum`` of the last ``h/dt`` inputs (fractional part weighted).

    A running sum keeps each step O(N d); it is re-summed from the ring buffer every
    ``resum_every`` pushes so rounding cannot accumulate (never an integrator of
    ``u(t) - u(t-h)``, which would keep any error forever).
    """

    kind = "exact"

    def __init__(self, h: float, dt: float, shape, resum_every: int | None = None) -> None:
        self.h, self.dt, self.shape = _check(h, dt, shape)
        steps = self.h / self.dt
        self.whole = int(np.floor(steps + 1e-9))
        self.fraction = max(0.0, steps - self.whole)
        if self.fraction < 1e-9:
            self.fraction = 0.0
        self.history = _InputHistory(self.whole + 1, self.shape)
        self.running = np.zeros(self.shape)
        self.resum_every = resum_every or max(64, 4 * (self.whole + 1))
        self._pushes = 0
        self._timed: _TimedHistory | None = None  # used from the first push held for another duration

    def _to_timed(self) -> _TimedHistory:
        timed = _TimedHistory(self.h)
        for j in range(min(self._pushes, self.whole + 1), 0, -1):
            timed.push(self.history.back(j), self.dt)
        return timed

    def push(self, u, duration: float | None = None) -> None:
        duration = _checked_duration(duration, self.dt)
        if self._timed is None and (k := _whole_periods(duration, self.dt)):
            for _ in range(k):  # the same sum as one held push, and it keeps the fast ring buffer
                self.push(u)
            return
        if duration is not None and self._timed is None:
            self._timed = self._to_timed()
        if self._timed is not None:
            self._timed.push(u, self.dt if duration is None else duration)
            return
        u = np.asarray(u, dtype=float)
        self.history.push(u)
        # The buffer holds whole + 1 inputs, so the oldest one has just left the whole-step window.
        self.running += u - self.history.back(self.whole + 1)
        self._pushes += 1
        if self._pushes % self.resum_every == 0:
            self.running = sum((self.history.back(j) for j in range(1, self.whole + 1)),
                               np.zeros(self.shape))

    def value(self) -> np.ndarray:
        if self._timed is not None:
            return self._timed.integral(self.shape)
        total = self.running * self.dt
        if self.fraction:
            total = total + self.fraction * self.dt * self.history.back(self.whole + 1)
        return total


class ZhongRationalIntegral:
    """Zhong's rational approximation of the integral: N first-order sections, ``tau = h/N``.

    ``w1' = (u - w1)/tau``, ``wk' = (w_{k-1} - wk)/tau``, integral ~= ``tau * sum_k wk``; static
    gain exactly h, all poles at ``-N/h``. Discretised exactly for the held input (zero-order hold),
    so the only approximation is Zhong's, not the time stepping.
    """

    kind = "zhong"

    def __init__(self, h: float, dt: float, shape, sections: int = DEFAULT_SECTIONS) -> None:
        self.h, self.dt, self.shape = _check(h, dt, shape)
        if int(sections) != sections or sections < 1:
            raise ConfigurationError(f"Zhong's approximation needs a whole number of sections >= 1, got {sections!r}")
        self.sections = int(sections)
        width = int(np.prod(self.shape))
        # Two buffers of rows [w_1 .. w_N, slot]. push() writes u into the slot and one matrix
        # product gives the next states and, in the slot of the other buffer, the integral itself:
        # the hot path is one product per step.
        self._buffers = [np.zeros((self.sections + 1, width)), np.zeros((self.sections + 1, width))]
        self._current = 0
        self.tau = self.h / self.sections
        self._step_matrices: dict[float, np.ndarray] = {}
        self.step_matrix = self._step_matrix(self.dt)

    def _step_matrix(self, duration: float) -> np.ndarray:
        """(N+1, N+1) map from [w; u] to [w(t + duration); integral], cached per duration."""
        key = round(duration, 12)
        cached = self._step_matrices.get(key)
        if cached is not None:
            return cached
        if self.h == 0:
            matrix = np.zeros((self.sections + 1, self.sections + 1))
        else:
            a = (np.eye(self.sections, k=-1) - np.eye(self.sections)) / self.tau
            augmented = np.zeros((self.sections + 1, self.sections + 1))
            augmented[: self.sections, : self.sections] = a
            augmented[0, self.sections] = 1.0 / self.tau
            # exp([[A, B], [0, 0]] T) = [[Phi, Gamma], [0, 1]]: the exact zero-order-hold step.
            transition = _expm(augmented * duration)[: self.sections]
            matrix = np.vstack([transition, np.full(self.sections, self.tau) @ transition])
        if len(self._step_matrices) < 256:  # jittery periods would otherwise grow it without end
            self._step_matrices[key] = matrix
        return matrix

    @property
    def state(self) -> np.ndarray:
        """Filter states w_1..w_N, shape (N_sections,) + shape."""
        return self._buffers[self._current][: self.sections].reshape((self.sections,) + self.shape)

    def push(self, u, duration: float | None = None) -> None:
        duration = _checked_duration(duration, self.dt)
        matrix = self.step_matrix if duration is None else self._step_matrix(duration)
        now = self._buffers[self._current]
        now[self.sections] = np.ravel(u)
        self._current ^= 1
        np.matmul(matrix, now, out=self._buffers[self._current])

    def value(self) -> np.ndarray:
        return self._buffers[self._current][self.sections].reshape(self.shape).copy()


class NaiveQuadratureIntegral:
    """Point-delay quadrature of the integral with ``nodes`` intervals (trapezoid, left or right rule).

    ``integral ~= (h/K) * sum_k w_k u(t - k h / K)``: exact only if u is smooth on the scale
    ``h/K``. With the fixed-time law's unbounded local gain near consensus this is the
    implementation that destabilises the loop; it is here to show that.
    """

    kind = "naive"

    def __init__(self, h: float, dt: float, shape, nodes: int = 4, rule: str = "trapezoid") -> None:
        self.h, self.dt, self.shape = _check(h, dt, shape)
        if int(nodes) != nodes or nodes < 1:
            raise ConfigurationError(f"the quadrature needs a whole number of nodes >= 1, got {nodes!r}")
        if rule not in ("trapezoid", "left", "right"):
            raise ConfigurationError(f"quadrature rule must be 'trapezoid', 'left' or 'right', got {rule!r}")
        self.nodes, self.rule = int(nodes), rule
        offsets = np.arange(self.nodes + 1) * self.h / self.nodes  # delays 0 .. h
        weights = np.full(self.nodes + 1, self.h / self.nodes)
        if rule == "trapezoid":
            weights[[0, -1]] *= 0.5
        elif rule == "left":
            weights[-1] = 0.0
        else:
            weights[0] = 0.0
        # u(t - s) is the input held at that instant: pushed ceil(s/dt) steps ago (the last one at s = 0).
        self.lags = np.maximum(1, np.ceil(offsets / self.dt - 1e-9).astype(int))
        self.weights = weights
        self.offsets = offsets
        self.history = _InputHistory(int(self.lags.max()), self.shape)
        self._pushes = 0
        self._timed: _TimedHistory | None = None  # used from the first push held for another duration

    def push(self, u, duration: float | None = None) -> None:
        duration = _checked_duration(duration, self.dt)
        if self._timed is None and (k := _whole_periods(duration, self.dt)):
            for _ in range(k):  # the same samples as one held push, on the fast ring buffer
                self.push(u)
            return
        if duration is not None and self._timed is None:
            self._timed = _TimedHistory(self.h + self.dt)
            for j in range(min(self._pushes, len(self.history.buffer)), 0, -1):
                self._timed.push(self.history.back(j), self.dt)
        if self._timed is not None:
            self._timed.push(u, self.dt if duration is None else duration)
            return
        self.history.push(np.asarray(u, dtype=float))
        self._pushes += 1

    def value(self) -> np.ndarray:
        if self._timed is not None:
            return sum((w * self._timed.at_lag(s, self.shape) for s, w in zip(self.offsets, self.weights) if w),
                       np.zeros(self.shape))
        total = np.zeros(self.shape)
        for lag, weight in zip(self.lags, self.weights):
            if weight:
                total += weight * self.history.back(int(lag))
        return total


def make_integral(kind: str, h: float, dt: float, shape, sections: int = DEFAULT_SECTIONS, nodes: int = 4):
    """Build an integral-term implementation by name: ``"exact"``, ``"zhong"`` or ``"naive"``."""
    if kind == "exact":
        return ExactSampledIntegral(h, dt, shape)
    if kind == "zhong":
        return ZhongRationalIntegral(h, dt, shape, sections=sections)
    if kind == "naive":
        return NaiveQuadratureIntegral(h, dt, shape, nodes=nodes)
    raise ConfigurationError(f"unknown integral implementation {kind!r}; choose one of {INTEGRAL_KINDS}")
