"""Formations F(t) (N, 2) and their derivatives: the paper's Section V shapes and any user one.

Positions are offsets from the formation's centre in metres; consensus on ``y = x - F``
(paper eq. 2) leaves the centre free.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from testbed.errors import ConfigurationError


class Formation:
    """Interface: ``positions(t)`` -> (N, 2) m, ``velocities(t)`` -> (N, 2) m/s; t a float."""

    n_robots: int

    def positions(self, t: float) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def velocities(self, t: float) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError


def _check_polygon(n_robots: int, radius: float) -> None:
    if int(n_robots) != n_robots or n_robots < 1:
        raise ConfigurationError(f"a formation needs a whole number of robots >= 1, got {n_robots!r}")
    if not (np.isfinite(radius) and radius >= 0):
        raise ConfigurationError(f"formation radius must be >= 0 m, got {radius!r}")


class PolygonFormation(Formation):
    """Static regular polygon (Section V-C): ``F_i = R [cos(2 pi (i-1)/N + psi), sin(...)]``."""

    def __init__(self, n_robots: int, radius: float, phase: float = 0.0) -> None:
        _check_polygon(n_robots, radius)
        self.n_robots, self.radius, self.phase = int(n_robots), float(radius), float(phase)
        angles = 2 * np.pi * np.arange(self.n_robots) / self.n_robots + self.phase
        self._points = self.radius * np.column_stack([np.cos(angles), np.sin(angles)])

    def positions(self, t: float) -> np.ndarray:
        return self._points.copy()

    def velocities(self, t: float) -> np.ndarray:
        return np.zeros((self.n_robots, 2))  # np.zeros_like costs 5x more on 4 robots


class RotatingFormation(Formation):
    """Rotating polygon (Section V-D): ``F_i(t) = R [cos(2 pi t/T + 2 pi (i-1)/N + psi), sin(...)]``.

    A robot on it moves at ``2 pi R / T``; with R = 0.3 m and the paper's T = 16 pi s that is
    3.75 cm/s, inside the E-puck's 5 cm/s.
    """

    def __init__(self, n_robots: int, radius: float, period: float, phase: float = 0.0) -> None:
        _check_polygon(n_robots, radius)
        if not (np.isfinite(period) and period != 0):
            raise ConfigurationError(f"rotation period T must be a non-zero number of seconds, got {period!r}")
        self.n_robots, self.radius, self.period, self.phase = int(n_robots), float(radius), float(period), float(phase)
        self._base = 2 * np.pi * np.arange(self.n_robots) / self.n_robots + self.phase

    def _angles(self, t: float) -> np.ndarray:
        return 2 * np.pi * t / self.period + self._base

    def positions(self, t: float) -> np.ndarray:
        a = self._angles(t)
        return self.radius * np.column_stack([np.cos(a), np.sin(a)])

    def velocities(self, t: float) -> np.ndarray:
        a = self._angles(t)
        w = 2 * np.pi / self.period
        return self.radius * w * np.column_stack([-np.sin(a), np.cos(a)])

    @property
    def speed(self) -> float:
        """Speed of each robot on the formation, m/s."""
        return abs(2 * np.pi * self.radius / self.period)


class CustomFormation(Formation):
    """Any user formation: ``positions_fn(t) -> (N, 2)``; ``velocities_fn`` by central difference if omitted."""

    def __init__(self, positions_fn: Callable[[float], np.ndarray],
                 velocities_fn: Callable[[float], np.ndarray] | None = None, step: float = 1e-4) -> None:
        self._positions_fn, self._velocities_fn, self._step = positions_fn, velocities_fn, step
        self.n_robots = int(np.asarray(positions_fn(0.0)).shape[0])

    def positions(self, t: float) -> np.ndarray:
        return np.asarray(self._positions_fn(t), dtype=float)

    def velocities(self, t: float) -> np.ndarray:
        if self._velocities_fn is not None:
            return np.asarray(self._velocities_fn(t), dtype=float)
        return (self.positions(t + self._step) - self.positions(t - self._step)) / (2 * self._step)


class ConsensusFormation(Formation):
    """F = 0 (consensus, paper Remark 4), in ``dims`` coordinates."""

    def __init__(self, n_robots: int, dims: int = 2) -> None:
        self.n_robots, self.dims = int(n_robots), int(dims)

    def positions(self, t: float) -> np.ndarray:
        return np.zeros((self.n_robots, self.dims))

    def velocities(self, t: float) -> np.ndarray:
        return np.zeros((self.n_robots, self.dims))


def _check_count(n_robots: int) -> int:
    if int(n_robots) != n_robots or n_robots < 1:
        raise ConfigurationError(f"a formation needs a whole number of robots >= 1, got {n_robots!r}")
    return int(n_robots)


def _check_spacing(spacing: float) -> float:
    if not (np.isfinite(spacing) and spacing > 0):
        raise ConfigurationError(f"formation spacing must be > 0 m, got {spacing!r}")
    return float(spacing)


def _rotated(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return points @ np.array([[c, s], [-s, c]])


class StaticFormation(Formation):
    """Any fixed set of offsets (N, 2) m, centred on their mean (the centre is free, eq. 2)."""

    def __init__(self, points) -> None:
        p = np.asarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 2 or len(p) < 1:
            raise ConfigurationError(f"formation points must be a list of [x, y] pairs, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ConfigurationError("formation points must be finite numbers (m)")
        self._points = p - p.mean(axis=0)
        self.n_robots = len(p)

    def positions(self, t: float) -> np.ndarray:
        return self._points.copy()

    def velocities(self, t: float) -> np.ndarray:
        return np.zeros((self.n_robots, 2))


class CircleFormation(StaticFormation):
    """N robots evenly spaced on a circle: the polygon of Section V-C with its radius either
    given or chosen so that neighbours are ``spacing`` apart along the chord."""

    def __init__(self, n_robots: int, radius: float | None = None, phase: float = 0.0,
                 spacing: float | None = None) -> None:
        n = _check_count(n_robots)
        if radius is None:
            if spacing is None:
                raise ConfigurationError("a circle formation needs its radius or the spacing between robots")
            radius = _check_spacing(spacing) / (2 * np.sin(np.pi / n)) if n > 1 else 0.0
        _check_polygon(n, radius)
        super().__init__(PolygonFormation(n, radius, phase).positions(0.0))
        self.radius = float(radius)


class GridFormation(StaticFormation):
    """N robots on a square grid of ``spacing`` m, ``columns`` per row (default ceil(sqrt N)),
    filled row by row from the top; a partial last row is centred. Rotated by ``angle`` rad."""

    def __init__(self, n_robots: int, spacing: float, columns: int = 0, angle: float = 0.0) -> None:
        n = _check_count(n_robots)
        spacing = _check_spacing(spacing)
        cols = int(columns) if columns else int(np.ceil(np.sqrt(n)))
        if cols < 1:
            raise ConfigurationError(f"grid columns must be >= 1, got {columns!r}")
        rows = -(-n // cols)
        k = np.arange(n)
        row, col = k // cols, k % cols
        in_row = np.where(row == rows - 1, n - (rows - 1) * cols, cols)
        x = (col - (in_row - 1) / 2.0) * spacing
        y = ((rows - 1) / 2.0 - row) * spacing
        super().__init__(_rotated(np.column_stack([x, y]), angle))
        self.spacing, self.columns = spacing, cols


class LineFormation(StaticFormation):
    """N robots on a straight line, ``spacing`` m apart, at ``angle`` rad from the x axis."""

    def __init__(self, n_robots: int, spacing: float, angle: float = 0.0) -> None:
        n = _check_count(n_robots)
        spacing = _check_spacing(spacing)
        s = (np.arange(n) - (n - 1) / 2.0) * spacing
        super().__init__(np.column_stack([s * np.cos(angle), s * np.sin(angle)]))
        self.spacing = spacing


class StrokeFormation(StaticFormation):
    """N robots spread evenly by length along polylines (letters drawn as strokes).

    strokes: a list of polylines, each a list of [x, y] points (m). Each stroke gets a share of
    the robots in proportion to its length (at least one), placed at the middles of equal
    parts of it, so strokes that meet (the bar of an H) never put two robots on one point and
    any N >= the number of strokes draws the same letters. ``scale`` multiplies the coordinates.
    """

    def __init__(self, n_robots: int, strokes, scale: float = 1.0) -> None:
        n = _check_count(n_robots)
        lines = [np.asarray(s, dtype=float) * float(scale) for s in strokes]
        if not lines or any(s.ndim != 2 or s.shape[1] != 2 or len(s) < 1 for s in lines):
            raise ConfigurationError("formation strokes must be a list of polylines, each a list of [x, y] points")
        lengths = [float(np.sum(np.hypot(*np.diff(s, axis=0).T))) for s in lines]
        total = sum(lengths)
        if n < len(lines) or (total == 0 and n > len(lines)):
            raise ConfigurationError(f"{n} robots cannot draw {len(lines)} strokes of total length {total:.3f} m: "
                                     "give at least one robot per stroke, and strokes of non-zero length")
        # robots per stroke by length (largest remainders), at least one each
        share = np.array(lengths) / total * (n - len(lines)) if total > 0 else np.zeros(len(lines))
        extra = np.floor(share).astype(int)
        order = np.argsort(-(share - extra), kind="stable")
        extra[order[: (n - len(lines)) - int(extra.sum())]] += 1
        points = []
        for s, length, k in zip(lines, lengths, extra + 1):
            if length == 0:
                points.extend([s[0]] * k)  # a dot (its robots would coincide: the scenario refuses k > 1)
                continue
            along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(s, axis=0).T))])
            at = (np.arange(k) + 0.5) * (length / k)
            points.extend(np.column_stack([np.interp(at, along, s[:, 0]), np.interp(at, along, s[:, 1])]))
        super().__init__(np.array(points))


def minimum_spacing(points: np.ndarray) -> float:
    """Smallest distance between two formation places (m); inf for fewer than two."""
    p = np.asarray(points, dtype=float)
    if len(p) < 2:
        return float("inf")
    if len(p) <= 2000:
        # all pairs at once (at most 32 MB): importing SciPy's spatial package would cost about
        # half a second of every run's start-up
        gaps = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
        gaps[np.diag_indices(len(p))] = np.inf
        return float(gaps.min())
    from scipy.spatial import cKDTree

    d, _ = cKDTree(p).query(p, k=2)
    return float(d[:, 1].min())


class AssignedFormation(Formation):
    """A formation whose places are handed to the robots by a permutation: robot i takes place
    ``order[i]`` of ``base``. See :func:`nearest_assignment`."""

    def __init__(self, base: Formation, order) -> None:
        self.base = base
        self.order = np.asarray(order, dtype=int)
        self.n_robots = base.n_robots
        if sorted(self.order.tolist()) != list(range(self.n_robots)):
            raise ConfigurationError("a formation assignment must be a permutation of the robots")

    def positions(self, t: float) -> np.ndarray:
        return self.base.positions(t)[self.order]

    def velocities(self, t: float) -> np.ndarray:
        return self.base.velocities(t)[self.order]


def nearest_assignment(start_xy, places) -> np.ndarray:
    """The permutation (N,) giving robot i place ``order[i]`` that minimises the sum of squared
    distances from each robot's start to its place, both taken about their centroids (the
    formation's centre is free).

    With every robot moving towards its place at a common pace this assignment makes paths
    that do not cross (Turpin, Michael, Kumar: concurrent assignment and planning of
    trajectories, 2014), which for many robots avoids most of the contacts a random
    assignment causes.
    """
    from scipy.optimize import linear_sum_assignment

    a = np.asarray(start_xy, dtype=float)
    b = np.asarray(places, dtype=float)
    a = a - a.mean(axis=0)
    b = b - b.mean(axis=0)
    cost = ((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2)
    rows, cols = linear_sum_assignment(cost)
    order = np.empty(len(a), dtype=int)
    order[rows] = cols
    return order
