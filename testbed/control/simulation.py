"""Fast simulation of the delayed single-integrator network under the paper's protocols (Section IV).

One control step per plant step (``dt``, 1 ms in the study); the whole loop keeps to a handful of
array operations per step so 1000 robots for 10 s stay within seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from testbed.control.formations import Formation
from testbed.control.plant import DelayModel, DelayedIntegratorPlant
from testbed.control.predictor import DEFAULT_SECTIONS, make_integral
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
             divergence_limit: float = 1e12, independent_columns: bool = False) -> SimulationResult:
    """Simulate ``dx_i/dt = u_i(t - h_i(t))`` under ``protocol`` with or without the predictor.

    ``lap`` (N, N) dense or sparse: the signal Laplacian (L, L^ or in-neighbour L). ``x0`` (N,) or
    (N, d). ``delay`` gives each robot's true delay; ``h_predictor`` is the controller's nominal h
    (defaults to ``delay.h``). ``predictor=False`` gives the baseline [25]: the law on ``x - F``.
    ``formation`` None means consensus (F = 0). A run whose state passes ``divergence_limit``
    stops early and is marked ``diverged``. With ``independent_columns`` the columns of x0 are
    separate runs (coordinates never mix under the protocol): a column that diverges is set to NaN
    and the others go on; ``info["diverged_at"]`` (d,) says when each column diverged (NaN if never).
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

    n_rec = steps // record_every + 1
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
                                  "diverged_at": diverged_at,
                                  "dt": dt, "t_end": t_end})
