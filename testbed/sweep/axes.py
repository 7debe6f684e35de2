"""Axes of a sweep and the points they span.

An axis is a scenario entry (a dotted ``--set`` key such as ``controller.h``) and the values it
takes:

- a grid axis lists its values (``0.3,0.5,0.7``) or spans a range of ``n`` evenly spaced values
  (``lo:hi:n``, both ends included);
- a random axis is a range ``lo..hi`` from which ``samples`` values are drawn, jointly over all
  random axes, either independently (uniform) or as a Latin hypercube (each axis cut into
  ``samples`` strata, one value in each; scipy's ``qmc.LatinHypercube``).

The points of a study are the product of the grid axes, times the random samples, times the
seeds. They are generated lazily (10 000 points cost no memory to list), in a fixed order for a
given sampling seed, so the same command gives the same points (resume depends on it).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, Iterator

from testbed.errors import ConfigurationError

#: The one axis key that is not a scenario entry: the base scenario itself
#: (``--grid scenario=paper-static,paper-rotating``).
SCENARIO_AXIS = "scenario"


@dataclass(frozen=True)
class GridAxis:
    """A scenario entry and the list of values it takes."""

    key: str
    values: tuple

    def __post_init__(self) -> None:
        if not self.values:
            raise ConfigurationError(f"axis '{self.key}': give at least one value, e.g. --grid {self.key}=0.3,0.5")


@dataclass(frozen=True)
class RandomAxis:
    """A scenario entry drawn from ``[low, high]``; ``integer`` draws whole numbers (each with the
    same chance), as for an entry whose value is a whole number (``robots.count``)."""

    key: str
    low: float
    high: float
    integer: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high)) or not self.low <= self.high:
            raise ConfigurationError(f"axis '{self.key}': the range {self.low}..{self.high} must have "
                                     "finite ends with low <= high, e.g. --random camera.noise=0.5..3")

    def value(self, unit: float) -> Any:
        """The axis value at ``unit`` in [0, 1)."""
        if self.integer:
            return int(min(self.high, math.floor(self.low + unit * (self.high - self.low + 1))))
        return float(self.low + unit * (self.high - self.low))


def _toml_value(text: str) -> Any:
    """A value as TOML reads it (numbers, true/false, "strings"); a bare word is a string."""
    from testbed.loop.scenario import tomllib

    text = text.strip()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _is_int_text(text: str) -> bool:
    try:
        int(text.strip())
    except ValueError:
        return False
    return True


def split_assignment(item: str, option: str) -> tuple[str, str]:
    key, sep, text = item.partition("=")
    if not sep or not key.strip() or not text.strip():
        raise ConfigurationError(f"{option} {item!r}: write KEY=VALUES, e.g. {option} controller.h=0.3,0.5,0.7")
    return key.strip(), text.strip()


def parse_grid(key: str, text: str) -> GridAxis:
    """``0.3,0.5,0.7`` (a list) or ``lo:hi:n`` (n evenly spaced values, ends included)."""
    if text.count(":") == 2 and "," not in text and not text.startswith(("\"", "'", "[")):
        lo_text, hi_text, n_text = text.split(":")
        try:
            lo, hi, n = float(lo_text), float(hi_text), int(n_text)
        except ValueError:
            raise ConfigurationError(f"--grid {key}={text}: a range is lo:hi:n with numbers lo, hi and a whole "
                                     "number n, e.g. --grid delays.added=0:0.6:7") from None
        if n < 1:
            raise ConfigurationError(f"--grid {key}={text}: n must be at least 1 (the number of values)")
        values = [lo] if n == 1 else [lo + (hi - lo) * i / (n - 1) for i in range(n)]
        integer = _is_int_text(lo_text) and _is_int_text(hi_text) and all(abs(v - round(v)) < 1e-9 for v in values)
        # 12 significant digits: 0:0.6:7 gives 0.1, not 0.09999999999999999
        return GridAxis(key, tuple(int(round(v)) if integer else float(f"{v:.12g}") for v in values))
    if text.startswith("["):
        values = _toml_value(text)
        if not isinstance(values, list):
            raise ConfigurationError(f"--grid {key}={text}: write a list as a,b,c or [a, b, c]")
        return GridAxis(key, tuple(values))
    return GridAxis(key, tuple(_toml_value(part) for part in text.split(",")))


def parse_random(key: str, text: str) -> RandomAxis:
    """``lo..hi``; whole-number ends draw whole numbers, until the study sets ``integer`` from the
    scenario entry's type."""
    lo_text, sep, hi_text = text.partition("..")
    try:
        if not sep:
            raise ValueError
        lo, hi = float(lo_text), float(hi_text)
    except ValueError:
        raise ConfigurationError(f"--random {key}={text}: write a range lo..hi, e.g. --random camera.noise=0.5..3") from None
    return RandomAxis(key, lo, hi, integer=_is_int_text(lo_text) and _is_int_text(hi_text))


def unit_samples(n_axes: int, samples: int, lhs: bool, seed: int) -> list[list[float]]:
    """``samples`` points in the unit cube of ``n_axes`` dimensions (samples x n_axes)."""
    import numpy as np

    if n_axes == 0:
        return [[] for _ in range(samples)]
    if lhs:
        from scipy.stats import qmc

        return qmc.LatinHypercube(d=n_axes, seed=seed).random(samples).tolist()
    return np.random.default_rng(seed).random((samples, n_axes)).tolist()


@dataclass(frozen=True)
class Point:
    """One emulation: scenario entries to change (``overrides``) and the seed."""

    scenario: str
    overrides: dict
    seed: int
    index: int = 0


@dataclass(frozen=True)
class Axes:
    """Grid and random axes, samples, sampling and seeds: the points of a study."""

    grid: tuple = ()
    random: tuple = ()
    samples: int = 0
    lhs: bool = False
    sample_seed: int = 0
    seeds: tuple = (1,)

    def __post_init__(self) -> None:
        keys = [a.key for a in (*self.grid, *self.random)]
        twice = sorted({k for k in keys if keys.count(k) > 1})
        if twice:
            raise ConfigurationError(f"axis {', '.join(twice)} given more than once; give each key one axis")
        if "seed" in keys:
            raise ConfigurationError("'seed' cannot be an axis: use --seeds K (seeds 1..K) instead")
        if self.random and self.samples < 1:
            raise ConfigurationError("random axes need --samples N (the number of points drawn), e.g. --samples 50")
        if not self.seeds:
            raise ConfigurationError("give at least one seed, e.g. --seeds 5")

    @property
    def keys(self) -> list[str]:
        return [a.key for a in (*self.grid, *self.random)]

    def __len__(self) -> int:
        n = len(self.seeds) * (self.samples if self.random else 1)
        for axis in self.grid:
            n *= len(axis.values)
        return n

    def points(self, scenario: str) -> Iterator[Point]:
        """Grid product (first axis slowest), then random samples, then seeds (fastest)."""
        draws = unit_samples(len(self.random), self.samples, self.lhs, self.sample_seed) if self.random else [[]]
        index = 0
        for combo in itertools.product(*(axis.values for axis in self.grid)):
            for draw in draws:
                overrides = {axis.key: value for axis, value in zip(self.grid, combo)}
                overrides.update({axis.key: axis.value(u) for axis, u in zip(self.random, draw)})
                name = str(overrides.pop(SCENARIO_AXIS, scenario))
                for seed in self.seeds:
                    yield Point(name, dict(overrides), int(seed), index)
                    index += 1
