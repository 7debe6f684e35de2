"""Scenario files: one TOML file describes a whole run (robots, graph, formation, gains, delays,
camera, link, duration, seeds).

A scenario is read by :func:`load_scenario` into a :class:`Scenario` (nested frozen dataclasses,
SI units). Every entry is checked: an unknown key, a wrong type, a value out of range, a graph
that is not connected, a formation that leaves the arena or gains with ``m >= n`` raise
:class:`ScenarioError`, whose message names the file, the key and what is allowed.

A file may start from another with ``extends = "paper-static"`` (a shipped scenario's name or a
path relative to the file) and override only what differs. The format is documented in
``docs/scenarios.md``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from testbed.camera.presets import PRESETS
from testbed.errors import ConfigurationError

#: Name of the scenario ``testbed emulate`` runs when none is given.
DEFAULT_SCENARIO = "paper-static"


class ScenarioError(ConfigurationError):
    """A scenario entry that is not allowed; the message names file, key and the allowed values."""

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        where = f"{source}: " if source else ""
        super().__init__(f"{where}key '{key}': {problem}" if key else f"{where}{problem}")


def _meta(doc: str, *, choices: tuple | None = None, minimum: float | None = None,
          maximum: float | None = None, exclusive_min: bool = False, shape: str | None = None) -> dict:
    return {"doc": doc, "choices": choices, "minimum": minimum, "maximum": maximum,
            "exclusive_min": exclusive_min, "shape": shape}


def _f(default: Any, doc: str, **kw: Any) -> Any:
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: d.copy(), metadata=_meta(doc, **kw))
    return field(default=default, metadata=_meta(doc, **kw))


@dataclass(frozen=True)
class ArenaSpec:
    width: float = _f(1.0, "arena width along x (m); origin at the arena centre", minimum=0.05, exclusive_min=True)
    height: float = _f(1.0, "arena depth along y (m)", minimum=0.05, exclusive_min=True)
    landmarks: list = _f([], "floor landmarks [[id, x, y], ...] (m), seen by the cameras and used to calibrate "
                         "each one (default: IDs 0-3 in the corners)", shape="landmarks")


@dataclass(frozen=True)
class RobotsSpec:
    count: int = _f(4, "number of robots (with vision.mode = 'localiser' at most as many as the marker "
                    "family has robot IDs)", minimum=1, maximum=10000)
    marker_ids: list = _f([], "marker id of each robot, in robot order (default 1..count)", shape="ints")
    placement: str = _f("random", "initial poses: 'random' (seeded, non-overlapping) or 'given'",
                        choices=("random", "given"))
    poses: list = _f([], "initial poses [[x, y, heading], ...] (m, m, rad) when placement = 'given'",
                     shape="poses")
    placement_seed: int = _f(-1, "seed of the random placement (-1: the scenario's seed)")
    min_separation: float = _f(0.12, "least distance between robot centres at the start (m)", minimum=0.0)
    wall_margin: float = _f(0.08, "least distance from a robot centre to a wall at the start (m)", minimum=0.0)
    body_radius: float = _f(0.037, "robot body radius (m); E-puck: 0.037", minimum=0.0, exclusive_min=True)
    contacts: str = _f("rigid", "contacts between robots and with walls: 'rigid' (bodies push, slide and stall "
                       "on their wheels' grip, never overlap) or 'none' (robots pass through each other; "
                       "contacts are only counted)", choices=("rigid", "none"))


@dataclass(frozen=True)
class GraphSpec:
    topology: str = _f("paper-fig9", "communication graph: the paper's, ring, line, star, complete, "
                       "'k-nearest' (each robot's k nearest places in the formation), 'random' (connected, "
                       "seeded), 'spanning-tree' (directed, rooted at robot 1) or 'custom'", choices=(
        "paper-fig9", "paper-fig2", "ring", "line", "star", "complete", "k-nearest", "random", "spanning-tree",
        "custom"))
    k: int = _f(4, "neighbours of each robot for topology = 'k-nearest'", minimum=1)
    edge_probability: float = _f(0.1, "chance of each extra edge for topology = 'random' (a spanning ring is "
                                 "always there)", minimum=0.0, maximum=1.0)
    branching: int = _f(2, "children of each robot for topology = 'spanning-tree'", minimum=1)
    closed: bool = _f(True, "'spanning-tree': the root also receives from every leaf (strongly connected, as "
                      "Theorem 2 needs); false: the bare tree, which no theorem covers")
    seed: int = _f(-1, "seed of a 'random' or shuffled 'spanning-tree' graph (-1: the scenario's seed)")
    adjacency: list = _f([], "adjacency matrix (a_ij = 1 when robot i receives from j) for topology = 'custom'",
                         shape="matrix")
    undirected: bool = _f(False, "make the graph undirected (a_ij = a_ji = 1 for every edge)")


@dataclass(frozen=True)
class FormationSpec:
    shape: str = _f("polygon", "'polygon' (static, Sec. V-C), 'rotating' (time-varying, Sec. V-D), 'circle' "
                    "(a polygon, radius from spacing), 'grid', 'line', 'points' (given places) or 'strokes' "
                    "(robots spread along polylines: letters)",
                    choices=("polygon", "rotating", "circle", "grid", "line", "points", "strokes"))
    radius: float = _f(0.30, "formation radius R (m)", minimum=0.0, exclusive_min=True)
    phase: float = _f(math.pi / 4, "angle psi of robot 1 from the x axis (rad)")
    period: float = _f(50.2655, "rotation period T (s) of a rotating formation", minimum=0.0, exclusive_min=True)
    spacing: float = _f(0.15, "distance between neighbours (m) of a 'grid', 'line' or 'circle' formation",
                        minimum=0.0, exclusive_min=True)
    columns: int = _f(0, "robots per row of a 'grid' (0: ceil(sqrt(count)))", minimum=0)
    points: list = _f([], "places [[x, y], ...] (m) of a 'points' formation, one per robot", shape="points")
    strokes: list = _f([], "polylines [[[x, y], ...], ...] (m) a 'strokes' formation spreads the robots along",
                       shape="strokes")
    scale: float = _f(1.0, "factor on the coordinates of 'points' and 'strokes'", minimum=0.0, exclusive_min=True)
    assignment: str = _f("given", "which robot takes which place: 'given' (robot i the i-th) or 'nearest' (the "
                         "assignment with the least total squared travel from the start, so paths do not cross)",
                         choices=("given", "nearest"))


@dataclass(frozen=True)
class ControllerSpec:
    law: str = _f("fixed-time", "'fixed-time' (eq. 5/11 with predictor), 'baseline' (no predictor) "
                  "or 'module:attribute' naming a user controller", choices=None)
    alpha: float = _f(0.5, "gain alpha of eq. 5", minimum=0.0, exclusive_min=True)
    beta: float = _f(0.5, "gain beta of eq. 5", minimum=0.0, exclusive_min=True)
    m: int = _f(19, "exponent numerator m (positive odd integer, m < n)", minimum=1)
    n: int = _f(21, "exponent denominator n (positive odd integer, m < n)", minimum=1)
    gamma: float = _f(0.0, "gain gamma of the sgn term (>= R1*R2 in theory; 0 disables it)", minimum=0.0)
    boundary_layer: float = _f(0.0, "width of the boundary layer replacing sgn (0: plain sgn)", minimum=0.0)
    h: float = _f(0.5, "nominal input delay h the predictor compensates (s)", minimum=0.0)
    signal: str = _f("mirror", "neighbour signal of a directed graph",
                     choices=("mirror", "in-neighbour", "undirected"))
    integral: str = _f("zhong", "predictor integral: 'zhong' (rational chain), 'exact' (sampled sum), 'naive'",
                       choices=("zhong", "exact", "naive"))
    sections: int = _f(8, "number of sections of Zhong's approximation", minimum=1, maximum=1000)
    control_point: float = _f(0.025, "distance r of the controlled point ahead of the wheel axle (m)",
                              minimum=0.0, exclusive_min=True)
    options: dict = _f({}, "keyword arguments passed to a user controller", shape="table")


@dataclass(frozen=True)
class LimitsSpec:
    max_speed: float = _f(0.05, "linear speed limit (m/s); the paper: 5 cm/s", minimum=0.0, exclusive_min=True)
    max_angular_speed: float = _f(2.0, "angular speed limit (rad/s); 2 rad/s = 5 cm/s at r = 2.5 cm",
                                  minimum=0.0, exclusive_min=True)
    max_acceleration: float = _f(0.025, "linear acceleration limit (m/s^2); the paper: 2.5 cm/s^2",
                                 minimum=0.0, exclusive_min=True)
    max_angular_acceleration: float = _f(1.0, "angular acceleration limit (rad/s^2)", minimum=0.0,
                                         exclusive_min=True)
    max_wheel_steps: int = _f(1000, "firmware wheel speed limit (steps/s); e-puck1: 1000", minimum=1, maximum=1200)


@dataclass(frozen=True)
class DelaySpec:
    added: float = _f(0.5, "delay the host adds on purpose before sending each command (s); "
                      "the paper's reading: h = 0.5 s added, the inherent 0.15-0.195 s is dh_i", minimum=0.0)
    processing: float = _f(0.015, "localisation and control time charged per frame in emulation (s)", minimum=0.0)
    lost_timeout: float = _f(1.0, "a robot whose marker is unseen this long is stopped (s)", minimum=0.0,
                             exclusive_min=True)
    stale_limit: float = _f(0.5, "all robots stop when the newest localisation is older than this (s)",
                            minimum=0.0, exclusive_min=True)


@dataclass(frozen=True)
class CameraSpec:
    fps: float = _f(30.0, "frame rate (1/s)", minimum=0.0, exclusive_min=True)
    width: int = _f(1280, "image width (px)", minimum=16, maximum=8192)
    height: int = _f(720, "image height (px)", minimum=16, maximum=8192)
    latency: float = _f(0.115, "time from the end of exposure to the frame being ready (s)", minimum=0.0)
    latency_jitter: float = _f(0.005, "standard deviation of the latency (s)", minimum=0.0)
    exposure: float = _f(0.008, "exposure time (s); robots moving during it blur", minimum=0.0)
    drop_rate: float = _f(0.0, "probability that a frame is lost", minimum=0.0, maximum=0.99)
    height_above_floor: float = _f(1.5, "camera height above the floor (m)", minimum=0.1)
    noise: float = _f(2.0, "image noise standard deviation (grey levels)", minimum=0.0)
    gamma: float = _f(1.0, "output gamma of the synthetic camera (1: linear frames; 2.2: sRGB, as webcams deliver); "
                      "the loop's calibration holds it, and the localiser locates the markers' edges and reads "
                      "their headings on grey values linearised by it", minimum=0.2, maximum=5.0)
    x: float = _f(0.0, "floor point under the image centre, x (m); several cameras each look at their part")
    y: float = _f(0.0, "floor point under the image centre, y (m)")
    yaw_deg: float = _f(0.0, "turn of the image about the optical axis, counter-clockwise from above (deg)")
    phase: float = _f(0.0, "start of the camera's first exposure after the run's (s): cameras of one fps that are "
                      "not in sync; the first camera's is 0", minimum=0.0)
    preset: str = _f("", "a named bad webcam for the synthetic camera (lens, tilt, blur, dim light, JPEG, grey "
                     "robot tops: docs/camera.md); the keys of [camera] given with it override its values. A "
                     "real camera (testbed run) takes only width, height, fps and latency from [camera]",
                     choices=("", *PRESETS))


@dataclass(frozen=True)
class LinkSpec:
    latency: float = _f(0.008, "one-way radio latency of a message (s)", minimum=0.0)
    latency_per_robot: list = _f([], "one-way latency of each robot's link (s), in robot order; replaces "
                                 "latency. A sequential Bluetooth broadcast reaches later robots later",
                                 shape="floats")
    jitter: float = _f(0.002, "standard deviation of the latency (s)", minimum=0.0)
    exchange: str = _f("send", "'send': set the speeds (binary -'D', no reply); 'send-and-read': also read "
                       "the step counters and wait for each reply before the next robot, so the round "
                       "trips stagger the robots (needs N round trips per frame)",
                       choices=("send", "send-and-read"))
    loss: float = _f(0.0, "probability that a byte is lost on the link", minimum=0.0, maximum=0.99)
    corruption: float = _f(0.0, "probability that a byte has one bit flipped on the link", minimum=0.0,
                           maximum=0.99)
    faults: list = _f([], "fault windows, each a table { kind, robot, start, end, value }: kind 'mute' (the "
                      "robot hears nothing), 'disconnect' (its port fails), 'loss' / 'corruption' (value: "
                      "probability per byte), 'latency' / 'jitter' (value: extra seconds); robot 1..N or 0 "
                      "for all; start and end in s of run time", shape="faults")
    flavour: str = _f("epuck1", "the robots' firmware: 'epuck1' (1000 steps/s, its step timer quantises "
                      "rates; the host allows for it), 'epuck1-nofloor', 'epuck1-webots' or 'epuck2'; "
                      "a comma-separated list gives one per robot, in robot order", choices=None)


def link_latencies(link: "LinkSpec", n_robots: int) -> list[float]:
    """One-way latency of each robot's link (s)."""
    return list(link.latency_per_robot) or [link.latency] * n_robots


@dataclass(frozen=True)
class VisionSpec:
    mode: str = _f("localiser", "'localiser' (render frames, locate markers) or 'ideal' "
                   "(true poses plus noise, no images)", choices=("localiser", "ideal"))
    position_noise: float = _f(0.0005, "position noise of 'ideal' detections (m)", minimum=0.0)
    heading_noise: float = _f(0.005, "heading noise of 'ideal' detections (rad)", minimum=0.0)
    miss_rate: float = _f(0.0, "probability that a marker is missed in a frame ('ideal')", minimum=0.0,
                          maximum=1.0)


@dataclass(frozen=True)
class ReportSpec:
    tolerance: float = _f(0.01, "formation reached when every pairwise error is within this (m)",
                          minimum=0.0, exclusive_min=True)
    tracking_after: float = _f(30.0, "RMS tracking error is measured after this time (s)", minimum=0.0)
    snapshot_times: list = _f([0.0, 6.0, 12.0, 18.0, 24.0, 30.0], "times of the annotated camera snapshots (s)",
                              shape="floats")


SECTIONS: dict[str, type] = {
    "arena": ArenaSpec, "robots": RobotsSpec, "graph": GraphSpec, "formation": FormationSpec,
    "controller": ControllerSpec, "limits": LimitsSpec, "delays": DelaySpec, "camera": CameraSpec,
    "link": LinkSpec, "vision": VisionSpec, "report": ReportSpec,
}
TOP_KEYS = {
    "name": "scenario name (default: the file name)",
    "description": "one line saying what the scenario shows",
    "duration": "length of the run (s)",
    "seed": "seed of every random choice (placement, noise, jitter)",
    "extends": "a shipped scenario name or a path this file starts from",
}


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``source`` is the file it came from (for messages)."""

    name: str
    description: str
    duration: float
    seed: int
    arena: ArenaSpec
    robots: RobotsSpec
    graph: GraphSpec
    formation: FormationSpec
    controller: ControllerSpec
    limits: LimitsSpec
    delays: DelaySpec
    camera: CameraSpec
    link: LinkSpec
    vision: VisionSpec
    report: ReportSpec
    source: str = ""
    #: Cameras after the first (``camera``), from a ``[[camera]]`` list; empty for one camera.
    extra_cameras: tuple = ()

    @property
    def cameras(self) -> tuple:
        """Every camera, (CameraSpec, ...); the first is ``camera``."""
        return (self.camera, *self.extra_cameras)

    @property
    def n_robots(self) -> int:
        return self.robots.count

    @property
    def marker_ids(self) -> list[int]:
        return list(self.robots.marker_ids) or list(range(1, self.robots.count + 1))

    def replace(self, **sections: Any) -> "Scenario":
        """A copy with whole entries replaced, e.g. ``replace(duration=5.0)`` or with a section."""
        return dataclasses.replace(self, **sections)

    def with_overrides(self, overrides: dict[str, Any]) -> "Scenario":
        """A copy with dotted keys changed (``{"controller.h": 0.2}``), validated again."""
        data = scenario_to_dict(self)
        for dotted, value in overrides.items():
            parts = dotted.split(".")
            targets = [data]
            for part in parts[:-1]:
                inner = [t.get(part) for t in targets]
                # (a [[camera]] list: the override applies to every camera)
                inner = [x for item in inner for x in (item if isinstance(item, list) else [item])]
                if not inner or not all(isinstance(t, dict) for t in inner):
                    raise ScenarioError(self.source or self.name, dotted, "no such section; sections are "
                                        + ", ".join(SECTIONS))
                targets = inner
            for target in targets:
                target[parts[-1]] = value
            if parts == ["camera", "preset"]:
                given = {d.split(".", 1)[1] for d in overrides if d.startswith("camera.")}
                for target in targets:
                    kept = _without_preset_keys(target, value, given)
                    if kept is not target:
                        target.clear()
                        target.update(kept)
        source = f"{self.source or self.name} with overrides of {', '.join(overrides)}"
        return scenario_from_dict(data, source=source)

    def to_toml(self) -> str:
        return dict_to_toml(scenario_to_dict(self))


# ---------------------------------------------------------------------------------------------
# Finding and reading files


def shipped_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package (without ``.toml``), sorted."""
    root = resources.files("testbed.scenarios")
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def resolve_scenario_path(name_or_path: str | Path, relative_to: Path | None = None) -> Path:
    """The file of a scenario given as a path or as the name of a shipped scenario."""
    text = str(name_or_path)
    candidates = []
    path = Path(text)
    bases = [relative_to] if relative_to is not None and not path.is_absolute() else []
    for base in [*bases, None]:
        candidates.append(base / path if base else path)
        if not text.endswith(".toml"):
            candidates.append(base / (text + ".toml") if base else Path(text + ".toml"))
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    shipped = resources.files("testbed.scenarios") / (path.stem + ".toml" if text.endswith(".toml") else text + ".toml")
    if "/" not in text and shipped.is_file():
        return Path(str(shipped))
    raise ConfigurationError(
        f"no scenario file '{text}': give a path to a .toml file or one of the shipped scenarios: "
        + ", ".join(shipped_scenarios()))


def load_scenario(name_or_path: str | Path = DEFAULT_SCENARIO) -> Scenario:
    """Read, merge (``extends``) and validate a scenario file or shipped scenario name."""
    path = resolve_scenario_path(name_or_path)
    data = _read_with_extends(path, seen=())
    data.setdefault("name", path.stem)
    return scenario_from_dict(data, source=str(path))


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(str(path), "", f"is not valid TOML ({error})") from None
    except UnicodeDecodeError as error:
        raise ScenarioError(str(path), "", f"is not UTF-8 text (byte {error.start}: {error.reason}); "
                            "save the scenario as UTF-8") from None
    except OSError as error:
        raise ScenarioError(str(path), "", f"cannot be read ({error.strerror})") from None


def _read_with_extends(path: Path, seen: tuple) -> dict:
    if path.resolve() in seen:
        raise ScenarioError(str(path), "extends", "scenarios extend each other in a circle: "
                            + " -> ".join(str(p) for p in (*seen, path.resolve())))
    data = _read_toml(path)
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise ScenarioError(str(path), "extends", "must be a string: a shipped scenario name or a path")
    try:
        parent_path = resolve_scenario_path(parent, relative_to=path.parent)
    except ConfigurationError as error:
        raise ScenarioError(str(path), "extends", str(error)) from None
    base = _read_with_extends(parent_path, seen=(*seen, path.resolve()))
    base.pop("name", None)
    base.pop("description", None)
    if isinstance(base.get("camera"), dict) and isinstance(data.get("camera"), dict):
        base["camera"] = _without_preset_keys(base["camera"], data["camera"].get("preset"), data["camera"])
    return _deep_merge(base, data)


def _without_preset_keys(camera: dict, preset: Any, given) -> dict:
    """``camera`` without the keys a valid ``preset`` sets, but for those in ``given``: a preset
    named in a file that extends another, or in an override, replaces the camera's own values of
    its keys (:func:`_with_preset` then fills them from it), and what is given with it overrides it."""
    if not isinstance(preset, str) or preset not in PRESETS:
        return camera
    return {k: v for k, v in camera.items() if k not in PRESETS[preset] or k in given}


def _deep_merge(base: dict, override: dict) -> dict:
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict) and key != "options":
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


# ---------------------------------------------------------------------------------------------
# Validation


def scenario_from_dict(data: dict, source: str = "") -> Scenario:
    """Validate a nested dict (as read from TOML) into a :class:`Scenario`."""
    data = dict(data)
    data.pop("extends", None)
    for key, value in data.items():
        if key == "camera" and isinstance(value, list):
            if not value or not all(isinstance(v, dict) for v in value):
                raise ScenarioError(source, key, "must be a table [camera] or a list of [[camera]] tables")
        elif key in SECTIONS:
            if not isinstance(value, dict):
                raise ScenarioError(source, key, f"must be a table [{key}]")
        elif key not in TOP_KEYS:
            raise ScenarioError(source, key, "unknown key; allowed at the top level: "
                                + ", ".join([*TOP_KEYS, *(f"[{s}]" for s in SECTIONS)]))
    name = _check_str(source, "name", data.get("name", Path(source).stem if source else "scenario"))
    description = _check_str(source, "description", data.get("description", ""))
    duration = _check_number(source, "duration", data.get("duration", 30.0), float)
    if not duration > 0:
        raise ScenarioError(source, "duration", f"must be a positive number of seconds (got {duration})")
    seed = _check_number(source, "seed", data.get("seed", 1), int)
    if not 0 <= seed < 2**63:
        raise ScenarioError(source, "seed", f"must be an integer from 0 to 2**63 - 1 (got {seed})")
    cameras = data.get("camera", {})
    cameras = [_with_preset(c) for c in (cameras if isinstance(cameras, list) else [cameras])]
    data["camera"] = cameras[0]
    sections = {name_: _section(source, name_, cls, data.get(name_, {})) for name_, cls in SECTIONS.items()}
    extra = tuple(_section(source, f"camera[{k}]", CameraSpec, c) for k, c in enumerate(cameras[1:], start=1))
    scenario = Scenario(name=name, description=description, duration=duration, seed=seed, source=source,
                        extra_cameras=extra, **sections)
    _check_consistency(scenario)
    return scenario


def _with_preset(camera: Any) -> Any:
    """A [camera] table with its preset's image size, mount height and noise where it gives none (the
    preset's other settings go to the synthetic camera as the preset: rendered.camera_settings)."""
    if not isinstance(camera, dict) or not isinstance(camera.get("preset"), str) or camera["preset"] not in PRESETS:
        return camera  # (a bad preset is refused with the other keys' checks)
    own = {f.name for f in fields(CameraSpec)}
    return {**{k: v for k, v in PRESETS[camera["preset"]].items() if k in own}, **camera}


def _check_str(source: str, key: str, value: Any) -> str:
    if not isinstance(value, str):
        raise ScenarioError(source, key, f"must be a string (got {value!r})")
    return value


def _check_number(source: str, key: str, value: Any, kind: type) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(source, key, f"must be {'an integer' if kind is int else 'a number'} (got {value!r})")
    if kind is int:
        if isinstance(value, float):
            raise ScenarioError(source, key, f"must be an integer (got {value!r})")
        return int(value)
    if not math.isfinite(value):
        raise ScenarioError(source, key, f"must be a finite number (got {value!r})")
    return float(value)


def _section(source: str, section: str, cls: type, values: dict) -> Any:
    known = {f.name: f for f in fields(cls)}
    kwargs = {}
    for key, value in values.items():
        dotted = f"{section}.{key}"
        if key not in known:
            raise ScenarioError(source, dotted, f"unknown key; allowed in [{section}]: " + ", ".join(known))
        kwargs[key] = _check_value(source, dotted, known[key], value)
    return cls(**kwargs)


def _describe(meta: dict) -> str:
    doc = meta["doc"]
    if meta["choices"]:
        return f"{doc}; one of " + ", ".join(repr(c) for c in meta["choices"])
    return doc


def _check_value(source: str, key: str, spec: dataclasses.Field, value: Any) -> Any:
    meta = spec.metadata
    kind = spec.type
    if kind in ("float", float) or kind in ("int", int):
        number = _check_number(source, key, value, float if kind in ("float", float) else int)
        low, high = meta["minimum"], meta["maximum"]
        if low is not None and (number < low or (meta["exclusive_min"] and number == low)):
            bound = f"greater than {low:g}" if meta["exclusive_min"] else f"at least {low:g}"
            raise ScenarioError(source, key, f"must be {bound} (got {number!r}): {meta['doc']}")
        if high is not None and number > high:
            raise ScenarioError(source, key, f"must be at most {high:g} (got {number!r}): {meta['doc']}")
        return number
    if kind in ("bool", bool):
        if not isinstance(value, bool):
            raise ScenarioError(source, key, f"must be true or false (got {value!r}): {meta['doc']}")
        return value
    if kind in ("str", str):
        if not isinstance(value, str):
            raise ScenarioError(source, key, f"must be a string (got {value!r}): {_describe(meta)}")
        if meta["choices"] and value not in meta["choices"]:
            raise ScenarioError(source, key, f"{value!r} is not allowed: {_describe(meta)}")
        return value
    if kind in ("dict", dict):
        if not isinstance(value, dict):
            raise ScenarioError(source, key, f"must be a table (got {value!r}): {meta['doc']}")
        return dict(value)
    return _check_list(source, key, meta, value)


def _check_list(source: str, key: str, meta: dict, value: Any) -> list:
    shape = meta["shape"]
    if not isinstance(value, list):
        raise ScenarioError(source, key, f"must be a list (got {value!r}): {meta['doc']}")

    def numbers(items: list, where: str, kind: type = float) -> list:
        if not isinstance(items, list):
            raise ScenarioError(source, where, f"must be a list of numbers (got {items!r}): {meta['doc']}")
        return [_check_number(source, where, item, kind) for item in items]

    if shape == "ints":
        return numbers(value, key, int)
    if shape == "floats":
        return numbers(value, key)
    if shape == "poses":
        rows = [numbers(row, f"{key}[{i}]") for i, row in enumerate(value)]
        for i, row in enumerate(rows):
            if len(row) != 3:
                raise ScenarioError(source, f"{key}[{i}]", f"must be [x, y, heading] in m, m, rad (got {row!r})")
        return rows
    if shape == "matrix":
        rows = [numbers(row, f"{key}[{i}]") for i, row in enumerate(value)]
        if rows and any(len(row) != len(rows) for row in rows):
            raise ScenarioError(source, key, "must be a square matrix (one row per robot, as many columns)")
        return rows
    if shape == "faults":
        return [_check_fault(source, f"{key}[{i}]", item) for i, item in enumerate(value)]
    if shape == "landmarks":
        rows = [numbers(row, f"{key}[{i}]") for i, row in enumerate(value)]
        for i, row in enumerate(rows):
            if len(row) != 3 or row[0] != int(row[0]):
                raise ScenarioError(source, f"{key}[{i}]", f"must be [id, x, y] with an integer landmark id "
                                    f"(got {row!r})")
        return [[int(r[0]), float(r[1]), float(r[2])] for r in rows]
    if shape == "points":
        rows = [numbers(row, f"{key}[{i}]") for i, row in enumerate(value)]
        for i, row in enumerate(rows):
            if len(row) != 2:
                raise ScenarioError(source, f"{key}[{i}]", f"must be [x, y] in m (got {row!r})")
        return rows
    if shape == "strokes":
        return [_check_list(source, f"{key}[{i}]", {**meta, "shape": "points"}, stroke)
                for i, stroke in enumerate(value)]
    raise AssertionError(shape)  # a field without a known shape is a programming error


#: Fault kinds a scenario's ``link.faults`` may inject, and what their ``value`` means.
FAULT_KINDS = {"mute": None, "disconnect": None, "loss": "probability per byte in [0, 0.99]",
               "corruption": "probability per byte in [0, 0.99]", "latency": "extra one-way latency (s) >= 0",
               "jitter": "extra latency standard deviation (s) >= 0"}


def _check_fault(source: str, key: str, item: Any) -> dict:
    example = "{ kind = \"mute\", robot = 2, start = 10.0, end = 15.0 }"
    if not isinstance(item, dict):
        raise ScenarioError(source, key, f"must be a table such as {example} (got {item!r})")
    unknown = set(item) - {"kind", "robot", "start", "end", "value"}
    if unknown:
        raise ScenarioError(source, key, f"unknown entries {sorted(unknown)}; a fault has kind, robot, start, "
                            f"end and value, e.g. {example}")
    kind = item.get("kind")
    if kind not in FAULT_KINDS:
        raise ScenarioError(source, f"{key}.kind", f"{kind!r} is not allowed: one of "
                            + ", ".join(repr(k) for k in FAULT_KINDS))
    robot = _check_number(source, f"{key}.robot", item.get("robot", 0), int)
    if robot < 0:
        raise ScenarioError(source, f"{key}.robot", f"must be a robot number 1..N, or 0 for all (got {robot})")
    start = _check_number(source, f"{key}.start", item.get("start", 0.0), float)
    end = _check_number(source, f"{key}.end", item.get("end", 1e9), float)
    if not 0 <= start < end:
        raise ScenarioError(source, key, f"needs 0 <= start < end in s (got start {start}, end {end})")
    out = {"kind": kind, "robot": robot, "start": start, "end": end}
    meaning = FAULT_KINDS[kind]
    if meaning is not None:
        if "value" not in item:
            raise ScenarioError(source, f"{key}.value", f"a {kind!r} fault needs a value: {meaning}")
        value = _check_number(source, f"{key}.value", item["value"], float)
        high = 0.99 if kind in ("loss", "corruption") else math.inf
        if not 0 <= value <= high:
            raise ScenarioError(source, f"{key}.value", f"must be {meaning} (got {value})")
        out["value"] = value
    elif "value" in item:
        raise ScenarioError(source, f"{key}.value", f"a {kind!r} fault takes no value")
    return out


def _check_consistency(s: Scenario) -> None:
    src = s.source or s.name
    n = s.robots.count
    c = s.controller
    for key, value in (("controller.m", c.m), ("controller.n", c.n)):
        if value % 2 == 0:
            raise ScenarioError(src, key, f"must be a positive odd integer (got {value}); the exponents "
                                "m/n and 2 - m/n of eq. 5 need odd m and n")
    if not c.m < c.n:
        raise ScenarioError(src, "controller.m", f"must be less than controller.n (got m = {c.m}, n = {c.n}); "
                            "the fixed-time protocol needs m < n, e.g. m = 19, n = 21")
    if c.law not in ("fixed-time", "baseline") and ":" not in c.law:
        raise ScenarioError(src, "controller.law", f"{c.law!r} is not allowed: 'fixed-time', 'baseline' or "
                            "'module:attribute' naming a user controller")
    flavours = [f.strip() for f in s.link.flavour.split(",")]
    from testbed.robots.firmware import FLAVOURS
    known = tuple(FLAVOURS)
    if any(f not in known for f in flavours) or len(flavours) not in (1, n):
        raise ScenarioError(src, "link.flavour", f"{s.link.flavour!r} is not allowed: one of "
                            f"{', '.join(map(repr, known))}, or a comma-separated list of {n} of them")
    if s.link.latency_per_robot and len(s.link.latency_per_robot) != n:
        raise ScenarioError(src, "link.latency_per_robot", f"must give one latency per robot ({n}), "
                            f"got {len(s.link.latency_per_robot)}")
    if any(v < 0 for v in s.link.latency_per_robot):
        raise ScenarioError(src, "link.latency_per_robot", "latencies must be >= 0 s")
    for i, fault in enumerate(s.link.faults):
        if fault["robot"] > n:
            raise ScenarioError(src, f"link.faults[{i}].robot", f"robot {fault['robot']} does not exist: robots "
                                f"are numbered 1..{n} (0 for all)")
    _check_cameras(s, src)
    ids = s.marker_ids
    if len(ids) != n:
        raise ScenarioError(src, "robots.marker_ids", f"must list one id per robot ({n}), got {len(ids)}")
    if len(set(ids)) != n:
        raise ScenarioError(src, "robots.marker_ids", f"ids must differ (got {ids})")
    if s.robots.placement == "given":
        if len(s.robots.poses) != n:
            raise ScenarioError(src, "robots.poses", f"must give {n} poses [x, y, heading] when "
                                f"placement = 'given' (got {len(s.robots.poses)})")
        half_w, half_h = s.arena.width / 2, s.arena.height / 2
        for i, (x, y, _) in enumerate(s.robots.poses):
            if abs(x) > half_w - s.robots.body_radius or abs(y) > half_h - s.robots.body_radius:
                raise ScenarioError(src, f"robots.poses[{i}]", f"({x}, {y}) puts the robot outside the arena "
                                    f"(x within +-{half_w - s.robots.body_radius:.3f} m, "
                                    f"y within +-{half_h - s.robots.body_radius:.3f} m)")
    elif s.robots.poses:
        raise ScenarioError(src, "robots.poses", "is only used with placement = 'given'; remove it or set "
                            "robots.placement = 'given'")
    g = s.graph
    if g.topology == "custom":
        if len(g.adjacency) != n:
            raise ScenarioError(src, "graph.adjacency", f"must be a {n} x {n} matrix for {n} robots "
                                f"(got {len(g.adjacency)} rows)")
    elif g.adjacency:
        raise ScenarioError(src, "graph.adjacency", "is only used with topology = 'custom'")
    elif g.topology == "paper-fig9" and n != 4:
        raise ScenarioError(src, "graph.topology", f"'paper-fig9' is the paper's 4-robot graph; robots.count is "
                            f"{n}: choose ring, line, star, complete or custom")
    elif g.topology == "paper-fig2" and n != 6:
        raise ScenarioError(src, "graph.topology", f"'paper-fig2' is the paper's 6-robot graph; robots.count "
                            f"is {n}")
    f = s.formation
    if f.shape == "points" and len(f.points) != n:
        raise ScenarioError(src, "formation.points", f"must give one place [x, y] per robot ({n}), got {len(f.points)}")
    if f.shape == "strokes" and not f.strokes:
        raise ScenarioError(src, "formation.strokes", "a 'strokes' formation needs at least one polyline")
    if f.shape not in ("points", "strokes") and (f.points or f.strokes):
        raise ScenarioError(src, "formation.points" if f.points else "formation.strokes",
                            f"is only used with formation.shape = 'points' or 'strokes' (the shape is {f.shape!r})")
    from testbed.control.graphs import check_connected  # late: pulls in the control core
    from testbed.loop.build import adjacency_of

    if n >= 2:
        try:
            check_connected(adjacency_of(s))
        except ConfigurationError as error:
            raise ScenarioError(src, "graph", str(error)) from None
    # Consensus on y = x - F leaves the formation's centre free; it settles near the robots'
    # starting centroid, which random placement keeps near the arena centre.
    room = min(s.arena.width, s.arena.height) / 2 - s.robots.body_radius
    if f.shape not in ("polygon", "rotating"):
        _check_places(s, src)
        return
    if f.radius > room:
        raise ScenarioError(src, "formation.radius", f"a formation of radius {f.radius} m does not fit the "
                            f"{s.arena.width} x {s.arena.height} m arena with {s.robots.body_radius} m robots: "
                            f"radius at most {room:.3f} m")
    if n > 1:
        spacing = 2 * f.radius * math.sin(math.pi / n)
        if spacing < 2 * s.robots.body_radius:
            raise ScenarioError(src, "formation.radius", f"{n} robots on radius {f.radius} m are {spacing:.3f} m "
                                f"apart, closer than two bodies ({2 * s.robots.body_radius:.3f} m): enlarge the radius")


def _check_cameras(s: Scenario, src: str) -> None:
    """Each camera's exposure fits its frame period, the first camera starts the run's clock
    (phase 0: the control period is its frame period), landmark IDs exist and differ. Cameras
    may each have their own fps, exposure and phase (:mod:`testbed.loop.multicamera`)."""
    from testbed.vision.markers import LANDMARK_IDS  # late: the marker tables

    for k, c in enumerate(s.cameras):
        key = "camera" if not s.extra_cameras else f"camera[{k}]"
        if c.exposure > 1.0 / c.fps:
            raise ScenarioError(src, f"{key}.exposure", f"is {c.exposure} s, longer than the frame period "
                                f"1/fps = {1.0 / c.fps:.4f} s: shorten it or lower fps")
        if k == 0 and c.phase != 0.0:
            raise ScenarioError(src, f"{key}.phase", f"is {c.phase} s: the first camera's frames set the control "
                                "period and start at 0; give the other cameras a phase instead")
        if k and c.phase >= 1.0 / c.fps:
            raise ScenarioError(src, f"{key}.phase", f"is {c.phase} s, not less than its frame period "
                                f"1/fps = {1.0 / c.fps:.4f} s: give a phase within one frame period")
    ids = [row[0] for row in s.arena.landmarks]
    if len(set(ids)) != len(ids):
        raise ScenarioError(src, "arena.landmarks", f"landmark ids must differ (got {ids})")
    bad = [i for i in ids if i not in LANDMARK_IDS]
    if bad:
        raise ScenarioError(src, "arena.landmarks", f"landmark id(s) {bad} do not exist: use "
                            f"{LANDMARK_IDS[0]}-{LANDMARK_IDS[-1]}")


def _check_places(s: Scenario, src: str) -> None:
    """A static formation's places fit the arena and keep robots two bodies apart."""
    import numpy as np

    from testbed.control.formations import minimum_spacing
    from testbed.loop.build import base_formation_of

    try:
        places = base_formation_of(s).positions(0.0)
    except ConfigurationError as error:
        raise ScenarioError(src, "formation", str(error)) from None
    half = np.abs(places).max(axis=0) if len(places) else np.zeros(2)
    room_x, room_y = s.arena.width / 2 - s.robots.body_radius, s.arena.height / 2 - s.robots.body_radius
    if half[0] > room_x or half[1] > room_y:
        raise ScenarioError(src, "formation", f"the {s.formation.shape} formation spans +-{half[0]:.3f} m x "
                            f"+-{half[1]:.3f} m, more than the {s.arena.width} x {s.arena.height} m arena holds "
                            f"(+-{room_x:.3f} x +-{room_y:.3f} m for the robots' centres): make it smaller or the "
                            "arena larger")
    gap = minimum_spacing(places)
    if gap < 2 * s.robots.body_radius:
        raise ScenarioError(src, "formation", f"two places of the {s.formation.shape} formation are {gap:.3f} m "
                            f"apart, closer than two bodies ({2 * s.robots.body_radius:.3f} m): raise the spacing "
                            "or scale")


# ---------------------------------------------------------------------------------------------
# Writing


def scenario_to_dict(s: Scenario) -> dict:
    data: dict[str, Any] = {"name": s.name, "description": s.description, "duration": s.duration, "seed": s.seed}
    for section in SECTIONS:
        data[section] = dataclasses.asdict(getattr(s, section))
    if s.extra_cameras:
        data["camera"] = [dataclasses.asdict(c) for c in s.cameras]
    for camera in data["camera"] if isinstance(data["camera"], list) else [data["camera"]]:
        if camera["phase"] == 0.0:
            del camera["phase"]  # cameras in sync write what they wrote before phases existed
        if not camera["preset"]:
            del camera["preset"]
        if camera["gamma"] == 1.0:
            del camera["gamma"]  # (a linear camera writes what it wrote before the key existed)
    return data


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
        return f'"{escaped}"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {value!r} as TOML")


def dict_to_toml(data: dict) -> str:
    """Nested dict of scalars, lists and one level of tables as TOML text."""
    def tables(value) -> bool:
        return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)

    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict) and not tables(v)]
    for key, value in data.items():
        for table in [value] if isinstance(value, dict) else value if tables(value) else []:
            lines.append("")
            lines.append(f"[{key}]" if isinstance(value, dict) else f"[[{key}]]")
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in table.items())
    return "\n".join(lines) + "\n"
