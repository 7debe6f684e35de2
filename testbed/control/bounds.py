"""Settling-time bounds of Theorems 1 and 2, the estimate of eq. 10, Lemma 2, and the design inverse.

The paper's Theorem 1 prints ``sqrt(alpha beta lambda2)`` in the denominator, but its proof
(eq. 10) and every number it reports use ``sqrt(alpha beta) lambda2``; the proof's form is the
bound (:func:`settling_time_bound`), the printed one is kept for comparison
(:func:`printed_theorem_bound`). See ``docs/control.md``.
"""

from __future__ import annotations

import numpy as np

from testbed.control.protocols import check_exponents
from testbed.errors import ConfigurationError


def _check_gains(alpha: float, beta: float) -> None:
    if not (alpha > 0 and beta > 0):
        raise ConfigurationError(f"alpha and beta must be > 0, got alpha = {alpha}, beta = {beta}")


def _graph_factor(m: int, n: int, n_robots: int) -> float:
    """N^{(n-m)/(4n)}: the price of the power-mean step in eq. 8."""
    return float(n_robots) ** ((n - m) / (4.0 * n))


def settling_time_bound(alpha: float, beta: float, m: int, n: int, n_robots: int,
                        lambda2: float, h: float = 0.0) -> float:
    """Tmax as the proof derives it (eq. 10 plus h):
    ``pi n N^{(n-m)/(4n)} / (2 sqrt(alpha beta) lambda2 (n - m)) + h`` in seconds."""
    m, n = check_exponents(m, n)
    _check_gains(alpha, beta)
    if not lambda2 > 0:
        raise ConfigurationError(f"lambda2 must be > 0 (a connected graph), got {lambda2}")
    return np.pi * n * _graph_factor(m, n, n_robots) / (2.0 * np.sqrt(alpha * beta) * lambda2 * (n - m)) + h


def printed_theorem_bound(alpha: float, beta: float, m: int, n: int, n_robots: int,
                          lambda2: float, h: float = 0.0) -> float:
    """Theorem 1 as printed: ``pi n N^{(n-m)/(4n)} / (2 sqrt(alpha beta lambda2) (n - m)) + h``.

    Not what the proof shows; kept to show the difference (3.337 s against 5.026 s in Section IV).
    """
    m, n = check_exponents(m, n)
    _check_gains(alpha, beta)
    return np.pi * n * _graph_factor(m, n, n_robots) / (2.0 * np.sqrt(alpha * beta * lambda2) * (n - m)) + h


def lemma2_settling_time(alpha: float, beta: float, m: int, n: int, x0) -> np.ndarray:
    """Exact settling time of ``dx/dt = -alpha sig(x)^{2-m/n} - beta sig(x)^{m/n}`` from ``x0`` (Lemma 2).

    ``n / ((n-m) sqrt(alpha beta)) * atan(sqrt(alpha/beta) |x0|^{(n-m)/n})``; its supremum over x0
    is Lemma 2's ``n pi / (2 sqrt(alpha beta) (n-m))``, so that bound is tight.
    """
    m, n = check_exponents(m, n)
    _check_gains(alpha, beta)
    x0 = np.abs(np.asarray(x0, dtype=float))
    return n / ((n - m) * np.sqrt(alpha * beta)) * np.arctan(np.sqrt(alpha / beta) * x0 ** ((n - m) / n))


def lemma2_bound(alpha: float, beta: float, m: int, n: int) -> float:
    """Lemma 2's supremum ``n pi / (2 sqrt(alpha beta) (n - m))``."""
    m, n = check_exponents(m, n)
    _check_gains(alpha, beta)
    return n * np.pi / (2.0 * np.sqrt(alpha * beta) * (n - m))


def initial_condition_estimate(alpha: float, beta: float, m: int, n: int, lap, y0,
                               h: float = 0.0) -> float:
    """Settling-time estimate of eq. 10 for a given initial predictor state ``y0`` (N,) or (N, d).

    Derived as in the proof: ``xi = sqrt(2 lambda2 V)``, ``V = y^T L y / 2``, obeys
    ``xi' <= -a xi^{2-m/n} - b xi^{m/n}`` with ``a = alpha N^{-(n-m)/(2n)} lambda2`` and
    ``b = beta lambda2``, so Lemma 2 gives ``T(y0)``. (The printed eq. 10 writes the atan
    argument as ``N^{(n-m)/(4n)} sqrt(alpha/beta) V(y0)``, which does not follow from the proof.)
    Coordinates are independent (paper p = 1), so the estimate is the largest over them.
    """
    m, n = check_exponents(m, n)
    _check_gains(alpha, beta)
    lap = np.asarray(lap, dtype=float)
    if not np.allclose(lap, lap.T):
        raise ConfigurationError("the eq. 10 estimate needs a symmetric Laplacian: for a directed graph "
                                 "pass its mirror Laplacian (graphs.mirror_laplacian), as in Theorem 2")
    y0 = np.asarray(y0, dtype=float)
    if y0.ndim == 1:
        y0 = y0[:, None]
    n_robots = lap.shape[0]
    lambda2 = float(np.linalg.eigvalsh(lap)[1])
    v = 0.5 * np.einsum("ic,ij,jc->c", y0, lap, y0)
    xi0 = np.sqrt(np.maximum(2.0 * lambda2 * v, 0.0))
    a = alpha * n_robots ** (-(n - m) / (2.0 * n)) * lambda2
    b = beta * lambda2
    t = n / ((n - m) * np.sqrt(a * b)) * np.arctan(np.sqrt(a / b) * xi0 ** ((n - m) / n))
    return float(np.max(t)) + h


def design_gains(t_max: float, m: int, n: int, n_robots: int, lambda2: float, h: float = 0.0) -> float:
    """The gain ``alpha = beta`` that makes :func:`settling_time_bound` equal ``t_max``.

    Inverts ``Tmax = pi n N^{(n-m)/(4n)} / (2 alpha lambda2 (n-m)) + h`` for alpha = beta.
    """
    m, n = check_exponents(m, n)
    if not lambda2 > 0:
        raise ConfigurationError(f"lambda2 must be > 0 (a connected graph), got {lambda2}")
    if not t_max > h:
        raise ConfigurationError(
            f"the requested settling time {t_max} s must exceed the delay h = {h} s: no gain can "
            "settle the formation before the first delayed input arrives")
    return np.pi * n * _graph_factor(m, n, n_robots) / (2.0 * lambda2 * (n - m) * (t_max - h))


def second_eigenvalue(lap: np.ndarray) -> float:
    """lambda2 of a symmetric Laplacian (N, N). Dense for fewer than 200 robots; for more over a
    sparse graph, the two eigenvalues nearest a small negative shift of the sparse matrix
    (shift-invert Lanczos: milliseconds where the dense solver takes seconds for 1000 robots)."""
    n = lap.shape[0]
    if n < 200 or np.count_nonzero(lap) > 0.05 * n * n:
        return float(np.linalg.eigvalsh(lap)[1])
    import scipy.sparse as sp
    from scipy.sparse.linalg import eigsh

    values = eigsh(sp.csc_matrix(lap), k=2, sigma=-1e-3, which="LM", return_eigenvectors=False, tol=1e-12)
    return float(np.sort(values)[1])


def bound_for_signal(adjacency, signal: str, alpha: float, beta: float, m: int, n: int, h: float) -> dict:
    """Settling-time bound for a graph and neighbourhood signal, with whether a theorem covers it.

    ``"undirected"`` (Theorem 1) and ``"mirror"`` (Theorem 2) are covered, with lambda2 of L or L^.
    ``"in-neighbour"`` on a directed graph is not covered by either theorem: ``bound`` is None and
    ``mirror_bound`` gives the mirror signal's bound for the same graph, for reference only.
    Returns ``{"lambda2", "bound", "printed_theorem_bound", "covered", "note", ...}``.
    """
    from testbed.control.controller import signal_laplacian
    from testbed.control.graphs import as_adjacency, is_symmetric

    a = as_adjacency(adjacency)
    n_robots = a.shape[0]
    if signal == "in-neighbour" and not is_symmetric(a):
        mirror = bound_for_signal(a, "mirror", alpha, beta, m, n, h)
        return {"lambda2": None, "bound": None, "printed_theorem_bound": None, "covered": False,
                "mirror_bound": mirror["bound"],
                "note": "the in-neighbour signal on a directed graph is not covered by Theorem 2 (which "
                        "uses the mirror graph); no bound is claimed"}
    lap = signal_laplacian(a, signal)
    lambda2 = second_eigenvalue(lap)
    theorem = "Theorem 1" if is_symmetric(a) else "Theorem 2"
    return {"lambda2": lambda2, "covered": True, "note": f"{theorem}, proof's form (eq. 10) + h",
            "bound": settling_time_bound(alpha, beta, m, n, n_robots, lambda2, h),
            "printed_theorem_bound": printed_theorem_bound(alpha, beta, m, n, n_robots, lambda2, h)}
