"""Formation controllers that the closed loop calls: the paper's predictor-based protocol and the baseline.

A controller is any object with ``compute(t, positions) -> u`` (positions (N, 2) m of the control
points, u (N, 2) m/s desired control-point velocities) and ``record_applied(u_applied)`` (what the
robots will really execute after saturation and rounding, which the predictor integrates; a
no-op for controllers without a predictor).
"""

from __future__ import annotations

import numpy as np

from testbed.control.bounds import bound_for_signal
from testbed.control.formations import Formation
from testbed.control.graphs import as_adjacency, check_connected, is_symmetric, laplacian, mirror_laplacian
from testbed.control.predictor import DEFAULT_SECTIONS, make_integral
from testbed.control.protocols import FixedTimeProtocol
from testbed.errors import ConfigurationError

SIGNALS = ("mirror", "in-neighbour", "undirected")


def signal_laplacian(adjacency, signal: str) -> np.ndarray:
    """The Laplacian whose product with y is the neighbourhood signal.

    ``"undirected"``: L of a symmetric graph (eq. 5). ``"mirror"``: the mirror Laplacian L^
    (eq. 11; for an undirected graph it equals L). ``"in-neighbour"``: L itself on a directed
    graph, so each robot uses only what it receives (not covered by Theorem 2).
    """
    a = as_adjacency(adjacency)
    check_connected(a)
    lap = laplacian(a)
    if signal == "undirected":
        if not is_symmetric(a):
            raise ConfigurationError("signal 'undirected' (eq. 5) needs a symmetric adjacency; for a "
                                     "directed graph use 'mirror' (eq. 11) or 'in-neighbour'")
        return lap
    if signal == "mirror":
        return mirror_laplacian(lap)
    if signal == "in-neighbour":
        return lap
    raise ConfigurationError(f"unknown neighbourhood signal {signal!r}; choose one of {SIGNALS}")


#: From this many robots a sparse graph's Laplacian is applied as a sparse matrix. Below it the
#: dense product is as fast, and keeps the results of small runs as they were to the last bit.
SPARSE_FROM = 64


def laplacian_product(lap: np.ndarray):
    """``y -> lap @ y`` for (N, d) arrays: a dense product for few robots or dense graphs, a
    sparse one (CSR, O(edges)) for many robots over a sparse graph (a 1000-robot graph with
    a dozen neighbours each: about 25 us instead of milliseconds)."""
    n = lap.shape[0]
    if n < SPARSE_FROM or np.count_nonzero(lap) > 0.2 * n * n:
        return lap.__matmul__
    import scipy.sparse as sp

    sparse = sp.csr_matrix(lap)
    return sparse.__matmul__


class FormationController:
    """The paper's controller: predictor (eq. 3) + fixed-time protocol (eq. 5 / 11) + feed-forward.

    ``u_i = -alpha sig(zeta_i)^{2-m/n} - beta sig(zeta_i)^{m/n} - gamma sgn(zeta_i) + dF_i(t+h)/dt``
    with ``zeta = L_signal y`` and ``y_i = x_i - F_i(t+h) + integral_{t-h}^{t} u_i``.
    ``dt`` is the period at which :meth:`record_applied` is called (the control rate).
    """

    def __init__(self, adjacency, formation: Formation, alpha: float, beta: float, m: int, n: int,
                 h: float, dt: float, gamma: float = 0.0, boundary_layer: float | None = None,
                 integral: str = "zhong", sections: int = DEFAULT_SECTIONS, signal: str = "mirror") -> None:
        self.adjacency = as_adjacency(adjacency)
        self.lap = signal_laplacian(adjacency, signal)
        self.n_robots = self.lap.shape[0]
        if formation.n_robots != self.n_robots:
            raise ConfigurationError(f"the formation has {formation.n_robots} robots but the graph has "
                                     f"{self.n_robots}; give both the same number")
        self.formation, self.h, self.dt, self.signal = formation, float(h), float(dt), signal
        self.protocol = FixedTimeProtocol(alpha, beta, m, n, gamma, boundary_layer)
        self.integral = make_integral(integral, h, dt, (self.n_robots, 2), sections=sections)
        self._lap_product = laplacian_product(self.lap)

    @property
    def bound(self) -> dict:
        """The settling-time bound of this graph and signal: see :func:`testbed.control.bounds.bound_for_signal`."""
        p = self.protocol
        return bound_for_signal(self.adjacency, self.signal, p.alpha, p.beta, p.m, p.n, self.h)

    @property
    def settling_time_bound(self) -> float | None:
        """Tmax of Theorem 1 / 2 in the proof's form, seconds; None where no theorem covers the signal."""
        return self.bound["bound"]

    def predict(self, t: float, positions) -> np.ndarray:
        """Predictor state y (N, 2) of eq. 3 from positions (N, 2) at time t."""
        y = np.subtract(positions, self.formation.positions(t + self.h), dtype=float)
        y += self.integral.value()
        return y

    def compute(self, t: float, positions) -> np.ndarray:
        y = self.predict(t, positions)
        u = self.protocol.control(self._lap_product(y))
        u += self.formation.velocities(t + self.h)
        return u

    def record_applied(self, u_applied, duration: float | None = None) -> None:
        """Feed the predictor what the robots execute, held for ``duration`` s (default: dt)."""
        self.integral.push(u_applied, duration)


class BaselineController:
    """The controller of the paper's [25] as a formation law: eq. 5 on ``x - F(t)``, no predictor."""

    def __init__(self, adjacency, formation: Formation, alpha: float, beta: float, m: int, n: int,
                 gamma: float = 0.0, boundary_layer: float | None = None, signal: str = "mirror") -> None:
        self.lap = signal_laplacian(adjacency, signal)
        self.n_robots = self.lap.shape[0]
        self.formation = formation
        self.protocol = FixedTimeProtocol(alpha, beta, m, n, gamma, boundary_layer)
        self._lap_product = laplacian_product(self.lap)

    def compute(self, t: float, positions) -> np.ndarray:
        e = np.asarray(positions, dtype=float) - self.formation.positions(t)
        return self.protocol.control(self._lap_product(e)) + self.formation.velocities(t)

    def record_applied(self, u_applied, duration: float | None = None) -> None:
        """Nothing to record: the baseline has no predictor."""
