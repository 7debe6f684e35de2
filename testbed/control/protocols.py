"""Fixed-time formation protocols (paper eqs. 5 and 11) and the laws they are compared with.

A protocol maps the neighbourhood signal ``zeta`` (N, d) to the feedback part of the input
(N, d); the formation feed-forward ``dF_i(t+h)/dt`` is added by the controller. Which
neighbourhood signal is used (undirected eq. 5, mirror graph eq. 11, or in-neighbours only) is the
choice of the Laplacian handed to :func:`neighbourhood_signal`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.control.fixed_time_feedback import SAT, SGN, TANH, fixed_time_feedback
from testbed.errors import ConfigurationError


def sig(z, p: float) -> np.ndarray:
    """``sig(z)^p = sign(z) |z|^p`` element-wise: odd roots keep the sign of negative arguments.

    A plain ``z ** p`` of a negative float is NaN for fractional ``p``; this never is.
    """
    z = np.asarray(z, dtype=float)
    return np.copysign(np.power(np.abs(z), p), z)


def check_exponents(m, n) -> tuple[int, int]:
    """Assumption 4: ``m < n`` positive odd integers. Returns them as ints or raises."""
    for name, value in (("m", m), ("n", n)):
        if isinstance(value, bool) or not float(value).is_integer():
            raise ConfigurationError(f"{name} must be a positive odd integer (paper Assumption 4), "
                                     f"got {value!r}")
    m, n = int(m), int(n)
    problems = []
    if m <= 0 or n <= 0:
        problems.append("both must be positive")
    if m % 2 == 0 or n % 2 == 0:
        problems.append(f"both must be odd (got m = {m}, n = {n}; try m = {m | 1}, n = {n | 1})"
                        if m > 0 and n > 0 else "both must be odd")
    if m >= n:
        problems.append(f"m must be smaller than n (got m = {m}, n = {n})")
    if problems:
        raise ConfigurationError("fixed-time exponents m, n break paper Assumption 4: "
                                 + "; ".join(problems) + ", e.g. m = 7, n = 9")
    return m, n


def neighbourhood_signal(lap, y) -> np.ndarray:
    """``zeta_i = sum_j l_ij y_j``, i.e. ``sum_j a_ij (y_i - y_j)`` for ``L = D - A``; y (N, d) -> (N, d).

    ``lap`` may be dense or ``scipy.sparse``. With the mirror Laplacian this is ``zeta^`` of eq. 11.
    """
    return lap @ y


@dataclass(frozen=True)
class FixedTimeProtocol:
    """Feedback part of eqs. 5 / 11: ``-alpha sig(z)^{2-m/n} - beta sig(z)^{m/n} - gamma sgn(z)``.

    ``gamma`` (>= R1 R2, Lemma 5) dominates the delay-uncertainty term; the paper's simulation
    leaves it unstated, so it defaults to 0. ``boundary_layer`` replaces ``sgn(z)`` by
    ``clip(z / eps, -1, 1)`` ("sat") or ``tanh(z / eps)`` ("tanh") with width ``eps`` > 0, which
    trades exact convergence for a bounded error and no chatter.
    """

    alpha: float
    beta: float
    m: int
    n: int
    gamma: float = 0.0
    boundary_layer: float | None = None
    boundary_shape: str = "sat"

    def __post_init__(self) -> None:
        m, n = check_exponents(self.m, self.n)
        object.__setattr__(self, "m", m)
        object.__setattr__(self, "n", n)
        for name in ("alpha", "beta"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ConfigurationError(f"{name} must be a positive gain, got {value!r}")
        if not np.isfinite(self.gamma) or self.gamma < 0:
            raise ConfigurationError(f"gamma must be >= 0 (paper: gamma >= R1 R2), got {self.gamma!r}")
        if self.boundary_layer is not None and not self.boundary_layer > 0:
            raise ConfigurationError(f"boundary_layer must be a width > 0 or None, got {self.boundary_layer!r}")
        if self.boundary_shape not in ("sat", "tanh"):
            raise ConfigurationError(f"boundary_shape must be 'sat' or 'tanh', got {self.boundary_shape!r}")
        object.__setattr__(self, "_exponents", np.array([[2.0 - m / n], [m / n]]))
        object.__setattr__(self, "_weights", np.array([-float(self.alpha), -float(self.beta)]))
        boundary = SGN if self.boundary_layer is None else (TANH if self.boundary_shape == "tanh" else SAT)
        object.__setattr__(self, "_kernel_args", (2.0 - m / n, m / n, float(self.alpha), float(self.beta),
                                                  float(self.gamma), boundary, float(self.boundary_layer or 1.0)))

    @property
    def low_power(self) -> float:
        """m/n, the exponent that dominates near consensus."""
        return self.m / self.n

    @property
    def high_power(self) -> float:
        """2 - m/n, the exponent that dominates far from consensus."""
        return 2.0 - self.m / self.n

    def control(self, zeta) -> np.ndarray:
        """Feedback input for neighbourhood signal ``zeta`` (N, d) -> (N, d) (compiled kernel)."""
        if type(zeta) is not np.ndarray or zeta.dtype != np.float64:
            zeta = np.asarray(zeta, dtype=float)
        if zeta.ndim != 2:
            return self.control_reference(zeta)
        out = np.empty_like(zeta)
        fixed_time_feedback(zeta, *self._kernel_args, out)
        return out

    def control_reference(self, zeta) -> np.ndarray:
        """:meth:`control` in NumPy, any shape (the kernel's reference)."""
        zeta = np.asarray(zeta, dtype=float)
        magnitude = np.abs(zeta)
        # Both powers in one ufunc call: this runs once per control step for every robot.
        powers = np.power(magnitude.reshape(1, -1), self._exponents)
        u = (self._weights @ powers).reshape(zeta.shape)
        if self.gamma:
            u -= self.gamma * self.switching(zeta)
        u *= np.sign(zeta)
        return u

    def switching(self, zeta) -> np.ndarray:
        """Magnitude of the ``sgn`` term: 1 (0 at zeta = 0), or the boundary-layer ramp inside it."""
        if self.boundary_layer is None:
            return (zeta != 0).astype(float)
        scaled = np.abs(zeta) / self.boundary_layer
        if self.boundary_shape == "tanh":
            return np.tanh(scaled)
        return np.minimum(scaled, 1.0)


@dataclass(frozen=True)
class LinearConsensusProtocol:
    """Linear consensus ``u = -k zeta``, for comparison."""

    gain: float = 1.0

    def __post_init__(self) -> None:
        if not self.gain > 0:
            raise ConfigurationError(f"linear consensus gain must be > 0, got {self.gain!r}")

    def control(self, zeta) -> np.ndarray:
        return -self.gain * np.asarray(zeta, dtype=float)
