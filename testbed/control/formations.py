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
