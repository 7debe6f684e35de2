"""Fast simulation of the delayed single-integrator network under the paper's protocols (Section IV).

One control step per plant step (``dt``, 1 ms in the study). Two engines give the same run:

* a compiled kernel (:mod:`testbed.control.delayed_network_run`) for a dense Laplacian and the
  fixed-time protocol, the small-N case (the paper's 6 robots) where NumPy's per-call overhead
  dominated;
* the NumPy loop, the reference, for everything else (sparse Laplacians, other protocols); it
  keeps to a handful of array operations per step so 1000 robots for 10 s stay within seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from testbed.control.formations import Formation
from testbed.control.plant import DelayModel, DelayedIntegratorPlant
from testbed.control.predictor import (DEFAULT_SECTIONS, ExactSampledIntegral, NaiveQuadratureIntegral,
                                       ZhongRationalIntegral, make_integral)
from testbed.control.protocols import FixedTimeProtocol
from testbed.errors import ConfigurationError


@dataclass
class SimulationResult:
    """Recorded run. ``t`` (K,), ``x`` (K, N, d) states, ``u`` (K, N, d) computed inputs,
    ``error`` (K,): largest pairwise formation error ``max_{i,j,c} |e_ic - e_jc|`` of
    ``e = x - F(t)`` (the L-infinity form of the paper's eq. 2)."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    error: np.ndarray
    diverged: bool = False
    info: dict = field(default_factory=dict)
    offsets: np.ndarray | None = None

    def settling_time(self, tolerance: float) -> float:
        """Last time the formation error exceeds ``tolerance`` (inf if it never ends below it)."""
        return settling_time(self.t, self.error, tolerance)

    def coordinate_errors(self) -> np.ndarray:
        """Largest pairwise error per coordinate ``max_i e_ic - min_i e_ic`` (K, d).

        Coordinates are independent under the protocol (paper: p = 1), so independent runs can be
        simulated at once as columns of x and read back here one column each.
        """
        e = self.x - self.offsets if self.offsets is not None else self.x
        return e.max(axis=1) - e.min(axis=1)

    def column_settling_times(self, tolerance: float) -> np.ndarray:
        """:meth:`settling_time` of each coordinate column (d,)."""
        errors = self.coordinate_errors()
        return np.array([settling_time(self.t, errors[:, c], tolerance) for c in range(errors.shape[1])])

    def residual(self, settle: float, window: float | None = None) -> float:
        """Largest formation error after ``settle`` (or over the last ``window`` seconds)."""
        start = settle if window is None else self.t[-1] - window
        tail = self.error[self.t >= start]
        return float(tail.max()) if len(tail) else float("nan")


def settling_time(t, error, tolerance: float) -> float:
    """Last time ``error`` (K,) exceeds ``tolerance``: 0 if never, inf if it ends above it (or NaN)."""
    error = np.asarray(error, dtype=float)
    above = ~(error <= tolerance)  # NaN counts as above
    if not above.any():
        return 0.0
    last = int(np.flatnonzero(above)[-1])
    if last == len(error) - 1:
        return float("inf")
    return float(t[last + 1])


def formation_error(x, offsets) -> np.ndarray:
    """``max_{i,j,c} |e_ic - e_jc|`` with ``e = x - offsets``; x, offsets (K, N, d) -> (K,)."""
    e = np.asarray(x) - np.asarray(offsets)
    return (e.max(axis=1) - e.min(axis=1)).max(axis=-1)


@np.errstate(over="ignore", invalid="ignore")  # a diverging run overflows before the check stops it
def simulate(lap, protocol, x0, t_end: float, dt: float, delay: DelayModel, h_predictor: float | None = None,
             integral: str = "zhong", sections: int = DEFAULT_SECTIONS, nodes: int = 4, predictor: bool = True,
             formation: Formation | None = None, record_every: int = 1,
             divergence_limit: float = 1e12, independent_columns: bool = False,
             reference: bool = False) -> SimulationResult:
    """Simulate ``dx_i/dt = u_i(t - h_i(t))`` under ``protocol`` with or without the predictor.

    ``lap`` (N, N) dense or sparse: the signal Laplacian (L, L^ or in-neighbour L). ``x0`` (N,) or
    (N, d). ``delay`` gives each robot's true delay; ``h_predictor`` is the controller's nominal h
    (defaults to ``delay.h``). ``predictor=False`` gives the baseline [25]: the law on ``x - F``.
    ``formation`` None means consensus (F = 0). A run whose state passes ``divergence_limit``
    stops early and is marked ``diverged``. With ``independent_columns`` the columns of x0 are
    separate runs (coordinates never mix under the protocol): a column that diverges is set to NaN
    and the others go on; ``info["diverged_at"]`` (d,) says when each column diverged (NaN if never).

    A dense ``lap`` (``numpy.ndarray``) of up to 128 robots with a :class:`FixedTimeProtocol`
    runs in the compiled kernel (with Zhong's chain only up to ``sections^2 N d = 50^2 * 96``,
    where BLAS starts to win: a batch of 100 Section IV starts stays on the NumPy loop);
    ``reference=True`` forces the NumPy loop (the kernel's reference, same results to rounding). ``info["engine"]`` says which ran: ``"compiled"`` or ``"numpy"``.
    """
    x0 = np.array(x0, dtype=float)
    if x0.ndim == 1:
        x0 = x0[:, None]
    n_robots, dims = x0.shape
    if lap.shape != (n_robots, n_robots):
        raise ConfigurationError(f"the Laplacian is {lap.shape} but there are {n_robots} robots in x0")
    if formation is not None and dims != 2:
        raise ConfigurationError("formations are 2-D: give x0 as (N, 2)")
    h = delay.h if h_predictor is None else float(h_predictor)
    steps = int(round(t_end / dt))
    plant = DelayedIntegratorPlant(x0, dt, delay, t_end)
    term = make_integral(integral, h, dt, (n_robots, dims), sections=sections, nodes=nodes) if predictor else None
    lead = h if predictor else 0.0
    if not reference and _kernel_covers(lap, protocol, formation, term, steps, n_robots, dims):
        return _simulate_compiled(lap, protocol, plant, term, formation, lead, steps, dt, record_every,
                                  divergence_limit, independent_columns, h, integral, t_end)

    n_rec = -(-steps // record_every) + 1  # rows at k = 0, r, 2r, ... < steps and the final one
    t_rec = np.empty(n_rec)
    x_rec = np.empty((n_rec, n_robots, dims))
    u_rec = np.zeros((n_rec, n_robots, dims))
    f_rec = np.zeros((n_rec, n_robots, dims))
    x = plant.x
    diverged = False
    diverged_at = np.full(dims, np.nan)
    r = 0
    offsets = np.zeros((n_robots, dims))
    feed_forward = None
    for k in range(steps):
        t = k * dt
        if formation is not None:
            offsets = formation.positions(t + lead)
            feed_forward = formation.velocities(t + lead)
        y = x - offsets if formation is not None else x
        if term is not None:
            y = y + term.value()
        u = protocol.control(lap @ y)
        if feed_forward is not None:
            u += feed_forward
        if term is not None:
            term.push(u)
        if k % record_every == 0:
            t_rec[r] = t
            x_rec[r] = x
            u_rec[r] = u
            if formation is not None:
                f_rec[r] = formation.positions(t)
            r += 1
        if k % 64 == 0:
            if independent_columns:
                bad = ~(np.abs(x).max(axis=0) <= divergence_limit) & np.isnan(diverged_at)
                if bad.any():
                    diverged_at[bad] = t
                    x[:, bad] = np.nan
                    if not np.isnan(diverged_at).any():
                        diverged = True
                        break
            elif not (np.abs(x).max() <= divergence_limit):
                diverged = True
                break
        plant.step(u)
    else:
        t_rec[r] = steps * dt
        x_rec[r] = x
        u_rec[r] = u_rec[r - 1] if r else 0.0
        if formation is not None:
            f_rec[r] = formation.positions(steps * dt)
        r += 1
    t_rec, x_rec, u_rec, f_rec = t_rec[:r], x_rec[:r], u_rec[:r], f_rec[:r]
    with np.errstate(invalid="ignore", over="ignore"):
        error = formation_error(x_rec, f_rec)
    if diverged:
        error[-1] = np.inf
    return SimulationResult(t_rec, x_rec, u_rec, error, diverged, offsets=f_rec if formation is not None else None,
                            info={"h_predictor": h, "integral": integral if predictor else "none",
                                  "diverged_at": diverged_at, "engine": "numpy",
                                  "dt": dt, "t_end": t_end})


#: Largest ``steps * N * d`` for which the kernel takes a formation: it is tabulated per step first.
_MAX_TABULATED_FORMATION = 4_000_000
#: Largest dense network for the kernel: its ``L y`` is a plain loop, BLAS wins from about 150 robots.
_MAX_KERNEL_ROBOTS = 128
#: Largest ``sections^2 * N * d`` for the kernel with Zhong's chain: beyond about 50^2 * 100 the
#: chain's matrix product is faster in BLAS than in the kernel's loop (scripts/bench_control.py).
_MAX_KERNEL_CHAIN_WORK = 50 ** 2 * 96


def _kernel_covers(lap, protocol, formation, term, steps: int, n_robots: int, dims: int) -> bool:
    """Whether the compiled kernel runs this case (faster there; else the NumPy loop does)."""
    if type(lap) is not np.ndarray or type(protocol) is not FixedTimeProtocol or n_robots > _MAX_KERNEL_ROBOTS:
        return False
    if isinstance(term, ZhongRationalIntegral) and term.sections ** 2 * n_robots * dims > _MAX_KERNEL_CHAIN_WORK:
        return False
    return formation is None or steps * n_robots * dims <= _MAX_TABULATED_FORMATION


def _simulate_compiled(lap, protocol, plant, term, formation, lead, steps, dt, record_every,
                       divergence_limit, independent_columns, h, integral, t_end) -> SimulationResult:
    """:func:`simulate` through :func:`run_delayed_network`, with the same integral term and plant tables."""
    from testbed.control import delayed_network_run as kernel

    x = plant.x
    n_robots, dims = x.shape
    zhong_matrix, zhong_last = np.zeros((1, 1)), np.zeros(1, dtype=np.int64)
    whole, fraction, resum_every = 0, 0.0, 1
    lags, weights = np.ones(1, dtype=np.int64), np.zeros(1)
    if term is None:
        kind = kernel.NO_INTEGRAL
    elif isinstance(term, ZhongRationalIntegral):
        kind = kernel.ZHONG
        zhong_matrix = np.ascontiguousarray(term.step_matrix, dtype=float)
        state_part = zhong_matrix[:, : term.sections] != 0
        # last non-zero column of each row (the chain is lower triangular): the product skips exact zeros
        zhong_last = np.where(state_part.any(axis=1), term.sections - 1 - np.argmax(state_part[:, ::-1], axis=1),
                              -1).astype(np.int64)
    elif isinstance(term, ExactSampledIntegral):
        kind = kernel.EXACT
        whole, fraction, resum_every = term.whole, term.fraction, term.resum_every
    elif isinstance(term, NaiveQuadratureIntegral):
        kind = kernel.NAIVE
        lags, weights = np.asarray(term.lags, dtype=np.int64), np.asarray(term.weights, dtype=float)
    else:  # pragma: no cover - make_integral builds only the three above
        raise ConfigurationError(f"no compiled form of the integral {type(term).__name__}")

    if formation is not None:
        offsets = np.empty((steps, n_robots, dims))
        feed_forward = np.empty((steps, n_robots, dims))
        for k in range(steps):
            t = k * dt
            offsets[k] = formation.positions(t + lead)
            feed_forward[k] = formation.velocities(t + lead)
    else:
        offsets = feed_forward = np.zeros((1, n_robots, dims))

    n_rec = -(-steps // record_every) + 1  # rows at k = 0, r, 2r, ... < steps and the final one
    t_rec = np.empty(n_rec)
    x_rec = np.empty((n_rec, n_robots, dims))
    u_rec = np.zeros((n_rec, n_robots, dims))
    diverged_at = np.full(dims, np.nan)
    high, low, alpha, beta, gamma, boundary, width = protocol._kernel_args
    gather = np.ascontiguousarray(plant._gather, dtype=np.int64)
    recorded, diverged = kernel.run_delayed_network(
        np.ascontiguousarray(lap, dtype=float), x, gather, int(plant.history_length), float(dt), int(steps),
        kind, zhong_matrix, zhong_last, int(whole), float(fraction), int(resum_every), lags, weights,
        high, low, alpha, beta, gamma, boundary, width,
        formation is not None, offsets, feed_forward,
        int(record_every), float(divergence_limit), bool(independent_columns),
        t_rec, x_rec, u_rec, diverged_at)
    t_rec, x_rec, u_rec = t_rec[:recorded], x_rec[:recorded], u_rec[:recorded]
    f_rec = np.zeros((recorded, n_robots, dims))
    if formation is not None:
        for r, t in enumerate(t_rec):
            f_rec[r] = formation.positions(float(t))
    with np.errstate(invalid="ignore", over="ignore"):
        error = formation_error(x_rec, f_rec)
    if diverged:
        error[-1] = np.inf
    return SimulationResult(t_rec, x_rec, u_rec, error, diverged, offsets=f_rec if formation is not None else None,
                            info={"h_predictor": h, "integral": integral if term is not None else "none",
                                  "diverged_at": diverged_at, "engine": "compiled",
                                  "dt": dt, "t_end": t_end})
