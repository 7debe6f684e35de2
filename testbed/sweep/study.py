"""A study: base scenario, fixed overrides, axes, seeds and run options, from the command line
or from a sweep file.

A sweep file is a TOML file with a top-level ``scenario`` key (scenario files never have one)::

    scenario = "paper-static"      # a shipped name or a path (relative to this file)
    vision = "ideal"               # 'localiser', 'ideal' or 'auto' (the scenario's vision.mode)
    seeds = 20                     # seeds 1..20, or a list [1, 5, 9]
    samples = 50                   # points drawn over the [random] ranges
    sampling = "lhs"               # 'lhs' (Latin hypercube) or 'random'

    [set]                          # fixed overrides for every point
    duration = 20.0

    [grid]
    controller.h = [0.3, 0.5, 0.7] # a list, or a range "lo:hi:n"
    delays.added = "0:0.6:7"

    [random]
    camera.noise = "0.5..3"        # or [0.5, 3.0]

Command-line axes and ``--set`` entries add to (and replace) the file's.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from testbed.errors import ConfigurationError
from testbed.sweep.axes import SCENARIO_AXIS, Axes, GridAxis, RandomAxis, parse_grid, parse_random

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: Keys allowed at the top level of a sweep file.
FILE_KEYS = {
    "scenario": "the base scenario: a shipped name or a path (relative to the sweep file)",
    "name": "name of the study (default: the file name); the default sweep folder is runs/sweeps/<name>",
    "description": "one line saying what the study shows",
    "vision": "'localiser', 'ideal' or 'auto'",
    "robots": "'emulated', 'kinematic' or 'auto'",
    "seeds": "a number K (seeds 1..K) or a list of seeds",
    "samples": "points drawn over the [random] ranges",
    "sampling": "'lhs' (Latin hypercube) or 'random'",
    "sample_seed": "seed of the random sampling (same seed, same points)",
    "figures": "write each point's run folder with its figures (default false)",
    "set": "table of fixed overrides for every point",
    "grid": "table of grid axes: a list of values or a range 'lo:hi:n'",
    "random": "table of random axes: 'lo..hi' or [lo, hi]",
}


@dataclass(frozen=True)
class Study:
    """Everything that decides a study's points and how each is run."""

    scenario: str
    axes: Axes
    fixed: dict = field(default_factory=dict)
    vision: str = "auto"
    robots: str = "auto"
    figures: bool = False
    name: str = ""
    description: str = ""
    base_dir: str = ""  # folder a sweep file's relative scenario paths are read from

    def to_dict(self) -> dict:
        """A plain description (sweep.json) from which the summary knows the axes."""
        return {
            "name": self.name, "description": self.description, "scenario": self.scenario,
            "vision": self.vision, "robots": self.robots, "figures": self.figures, "set": self.fixed,
            "grid": {a.key: list(a.values) for a in self.axes.grid},
            "random": {a.key: [a.low, a.high] for a in self.axes.random},
            "samples": self.axes.samples, "sampling": "lhs" if self.axes.lhs else "random",
            "sample_seed": self.axes.sample_seed, "seeds": list(self.axes.seeds), "points": len(self.axes),
        }

    def fingerprint(self) -> str:
        """8 hex digits naming the study (the default folder of a study given on the command line)."""
        text = json.dumps({k: v for k, v in self.to_dict().items() if k not in ("name", "description")},
                          sort_keys=True, default=str)
        return hashlib.sha1(text.encode()).hexdigest()[:8]

    def default_folder(self) -> Path:
        stem = self.name or f"{Path(self.scenario).stem}-{self.fingerprint()}"
        return Path("runs") / "sweeps" / stem

    def scenario_path(self, name: str) -> str:
        """A scenario name as given, or a path relative to the sweep file when it is one there."""
        if self.base_dir and not Path(name).is_absolute():
            candidate = Path(self.base_dir) / name
            for path in (candidate, candidate.with_name(candidate.name + ".toml")):
                if path.is_file():
                    return str(path)
        return name


def seeds_from(value: Any, where: str) -> tuple:
    if isinstance(value, bool):
        value = None
    if isinstance(value, int):
        if value < 1:
            raise ConfigurationError(f"{where}: the number of seeds must be at least 1 (got {value})")
        return tuple(range(1, value + 1))
    if isinstance(value, list) and value and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        return tuple(value)
    raise ConfigurationError(f"{where}: give a number of seeds K (seeds 1..K) or a list of whole numbers, e.g. seeds = 20")


def _flatten(table: dict, where: str, prefix: str = "") -> dict:
    """``{"controller": {"h": [..]}}`` (TOML's dotted keys) -> ``{"controller.h": [..]}``."""
    out = {}
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict) and not dotted.endswith(".options"):
            out.update(_flatten(value, where, dotted + "."))
        else:
            out[dotted] = value
    return out


def _grid_from_file(key: str, value: Any, source: str) -> GridAxis:
    if isinstance(value, list):
        return GridAxis(key, tuple(value))
    if isinstance(value, str):
        return parse_grid(key, value)
    raise ConfigurationError(f"{source}: [grid] {key}: give a list [a, b, c] or a range \"lo:hi:n\"")


def _random_from_file(key: str, value: Any, source: str) -> RandomAxis:
    if isinstance(value, str):
        return parse_random(key, value)
    if (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        return RandomAxis(key, float(value[0]), float(value[1]),
                          integer=all(isinstance(v, int) for v in value))
    raise ConfigurationError(f"{source}: [random] {key}: give a range \"lo..hi\" or [lo, hi]")


def is_sweep_file(path: str) -> bool:
    """True for a .toml file with a top-level ``scenario`` key (a scenario file has none)."""
    p = Path(path)
    if p.suffix != ".toml" or not p.is_file():
        return False
    try:
        with open(p, "rb") as handle:
            return "scenario" in tomllib.load(handle)
    except (OSError, tomllib.TOMLDecodeError):
        return False


def read_sweep_file(path: str | Path) -> dict:
    """The sweep file's entries, checked, as keyword material for :func:`make_study`."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            data = tomllib.load(handle)
    except tomllib.TOMLDecodeError as error:
        raise ConfigurationError(f"{path}: is not valid TOML ({error})") from None
    except OSError as error:
        raise ConfigurationError(f"{path}: cannot be read ({error.strerror})") from None
    unknown = sorted(set(data) - set(FILE_KEYS))
    if unknown:
        raise ConfigurationError(f"{path}: unknown key {', '.join(unknown)}; allowed in a sweep file: "
                                 + ", ".join(FILE_KEYS))
    if not isinstance(data.get("scenario"), str):
        raise ConfigurationError(f"{path}: 'scenario' must be a string: a shipped scenario name or a path")
    for table in ("set", "grid", "random"):
        if not isinstance(data.get(table, {}), dict):
            raise ConfigurationError(f"{path}: [{table}] must be a table: {FILE_KEYS[table]}")
    src = str(path)
    out = {
        "scenario": data["scenario"], "name": data.get("name", path.stem), "description": data.get("description", ""),
        "base_dir": str(path.parent),
        "fixed": _flatten(data.get("set", {}), src),
        "grid": [_grid_from_file(k, v, src) for k, v in _flatten(data.get("grid", {}), src).items()],
        "random": [_random_from_file(k, v, src) for k, v in _flatten(data.get("random", {}), src).items()],
    }
    for key in ("vision", "robots", "samples", "sample_seed", "figures"):
        if key in data:
            out[key] = data[key]
    if "seeds" in data:
        out["seeds"] = seeds_from(data["seeds"], f"{path}: seeds")
    if "sampling" in data:
        if data["sampling"] not in ("lhs", "random"):
            raise ConfigurationError(f"{path}: sampling must be 'lhs' or 'random' (got {data['sampling']!r})")
        out["lhs"] = data["sampling"] == "lhs"
    return out


def make_study(scenario: str, *, grid=(), random=(), fixed=None, seeds=(1,), samples=0, lhs=False, sample_seed=0,
               vision="auto", robots="auto", figures=False, name="", description="", base_dir="") -> Study:
    """A checked study: vision and robots modes allowed, every axis key a scenario entry."""
    if vision not in ("auto", "localiser", "ideal"):
        raise ConfigurationError(f"vision {vision!r} is not allowed: 'localiser', 'ideal' or 'auto'")
    if robots not in ("auto", "emulated", "kinematic"):
        raise ConfigurationError(f"robots {robots!r} is not allowed: 'emulated', 'kinematic' or 'auto'")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0:
        raise ConfigurationError(f"samples must be a whole number >= 0 (got {samples!r})")
    axes = Axes(grid=tuple(grid), random=tuple(random), samples=samples, lhs=bool(lhs),
                sample_seed=int(sample_seed), seeds=tuple(seeds))
    study = Study(scenario=scenario, axes=axes, fixed=dict(fixed or {}), vision=vision, robots=robots,
                  figures=bool(figures), name=name, description=description, base_dir=base_dir)
    types = check_keys(study)
    # a random axis draws whole numbers when its entry is one (robots.count), whatever its ends look like
    fitted = tuple(dataclasses.replace(a, integer=types.get(a.key) is int) for a in axes.random)
    if fitted != axes.random:
        study = dataclasses.replace(study, axes=dataclasses.replace(axes, random=fitted))
    return study


def base_scenarios(study: Study) -> dict:
    """Each base scenario of the study (several with a ``scenario`` axis) with the fixed overrides
    applied, as a plain dict (what a worker rebuilds the scenario from): ``{name: dict}``."""
    from testbed.loop.scenario import load_scenario, scenario_to_dict

    names = [study.scenario]
    for axis in study.axes.grid:
        if axis.key == SCENARIO_AXIS:
            names = [str(v) for v in axis.values]
    out = {}
    for name in names:
        scenario = load_scenario(study.scenario_path(name))
        if study.fixed:
            scenario = scenario.with_overrides(study.fixed)  # a bad --set is the user's to fix now
        out[name] = scenario_to_dict(scenario)
    return out


def check_keys(study: Study) -> dict:
    """Every axis key names a scenario entry (a typo is one error now, not a failure per point);
    returns the type of each entry's value in the base scenario."""
    if any(isinstance(a, RandomAxis) and a.key == SCENARIO_AXIS for a in study.axes.random):
        raise ConfigurationError("'scenario' can only be a grid axis: --grid scenario=paper-static,paper-rotating")
    bases = base_scenarios(study)
    data = next(iter(bases.values()))
    types: dict = {}
    for key in study.axes.keys:
        if key == SCENARIO_AXIS:
            continue
        target: Any = data
        for part in key.split("."):
            if not isinstance(target, dict) or part not in target:
                from testbed.loop.scenario import SECTIONS

                raise ConfigurationError(
                    f"axis '{key}' is not a scenario entry; use a --set key such as controller.h, delays.added "
                    f"or duration (sections: {', '.join(SECTIONS)}; docs/scenarios.md lists the keys)")
            target = target[part]
        types[key] = type(target)
    return types
