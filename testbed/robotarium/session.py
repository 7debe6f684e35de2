"""``testbed robotarium SCRIPT.py``: an unmodified Robotarium script on emulated or real E-pucks.

The script runs on a thread of its own with ``rps.robotarium`` replaced by the testbed's
(:mod:`testbed.robotarium.api`) and every other ``rps`` module, ``rps.utilities`` above all, the
user's installed Robotarium package. When it creates its ``Robotarium`` the run is built from
the constructor's arguments (number of robots, initial conditions mapped to the testbed's arena,
``sim_in_real_time``) and the testbed's loop runs on the main thread, the script being its
controller (:class:`testbed.robotarium.link.ScriptController`): each ``step()`` is one control
period. The run folder is that of ``testbed emulate`` / ``testbed run`` with a Robotarium
section in the report (scale, the delays, saturation, the Robotarium's checks) and a figure of
the paths in the Robotarium's coordinates. Every way out stops every robot (the loop's own
``finally``, :mod:`testbed.loop.shutdown`); the script's thread is then told the run has ended.
"""

from __future__ import annotations

import contextlib
import os
import runpy
import sys
import threading
import time
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from testbed.errors import ConfigurationError, TestbedError
from testbed.robotarium import geometry as g
from testbed.robotarium.link import RunEnded, ScriptController, ScriptFailed, ScriptLink, describe_error

#: Default testbed arena for the Robotarium's 3.2 m x 2 m: scale 0.5, E-pucks (7.4 cm) then stand
#: for robots of 14.8 cm, just under the barrier certificates' 0.17 m safety radius.
DEFAULT_ARENA = (1.6, 1.0)
#: Run-time cap (s) for scripts whose loop never ends (``while not at_pose(...)``).
DEFAULT_DURATION = 300.0
PACES = ("script", "wall", "virtual")


@dataclass
class RobotariumRun:
    folder: Path
    report: dict
    result: object          # the loop's RunResult
    controller: ScriptController


def epuck_limits() -> dict:
    """The E-puck's own speed limits (its wheels at the firmware's 1000 steps/s), as scenario
    overrides: the loop then saturates only where the wheels do, never by the paper's 5 cm/s."""
    from testbed.robots.kinematics import RobotGeometry

    geo = RobotGeometry()
    top = 1000 * np.pi * geo.wheel_diameter / geo.steps_per_revolution
    return {"limits.max_speed": float(top), "limits.max_angular_speed": float(2 * top / geo.axle_length),
            "limits.max_acceleration": 100.0, "limits.max_angular_acceleration": 1000.0,
            "limits.max_wheel_steps": 1000}


def scenario_for(setup, arena: g.ArenaMap, name: str, *, duration: float, seed: int, base: str = "paper-static"):
    """The testbed scenario of a Robotarium run: N robots at the mapped initial conditions in the
    testbed's arena, no delay added on purpose (the loop's own: camera, processing, radio), the
    paper's sequential radio (each later robot 15 ms later), the E-puck's limits."""
    from testbed.loop.scenario import load_scenario

    n = setup.number_of_robots
    if n < 1:
        raise ConfigurationError(f"the script asked for {n} robots: the testbed needs at least one")
    poses = arena.poses_to_testbed(setup.initial_conditions)
    body = load_scenario(base).robots.body_radius
    room = np.array([arena.width / 2 - body, arena.height / 2 - body])
    outside = np.flatnonzero(np.any(np.abs(poses[:, :2]) > room, axis=1))
    if len(outside):
        i = int(outside[0])
        x, y = setup.initial_conditions[:2, i]
        raise ConfigurationError(f"the initial conditions put robot {i + 1} at ({x:g}, {y:g}), where an E-puck's body "
                                 f"({2 * body / arena.scale:.3f} m across in the Robotarium's units) leaves the arena: "
                                 f"keep |x| <= {room[0] / arena.scale:.3f} and |y| <= {room[1] / arena.scale:.3f}")
    snapshots = [t for t in (0.0, 3.0, 10.0, 30.0, 100.0, 300.0) if t <= duration] + [duration]
    # markers 1..N as in every scenario below 20 robots (the one-ring markers' count: those runs
    # keep their IDs); from 20 robots on 0..N-1, which the marker family has up to N = len(ROBOT_IDS)
    ids = list(range(1, n + 1)) if n < 20 else list(range(n))
    overrides = {
        "name": name, "description": f"Robotarium script {name.removeprefix('robotarium-')}.py on E-pucks "
                                      f"(scale {arena.scale:g})",
        "duration": float(duration), "seed": int(seed),
        "arena.width": arena.width, "arena.height": arena.height,
        "robots.count": n, "robots.marker_ids": ids, "robots.placement": "given", "robots.poses": poses.tolist(),
        "graph.topology": "complete", "graph.undirected": True,
        "formation.radius": float(min(0.3, 0.4 * min(arena.width, arena.height))),
        "delays.added": 0.0, "controller.h": 0.0,
        "link.latency_per_robot": [round(0.010 + 0.015 * i, 6) for i in range(n)],
        "report.snapshot_times": sorted(set(snapshots)), "report.tracking_after": 0.0,
        **epuck_limits(),
    }
    return load_scenario(base).with_overrides(overrides)


def install_rps(module) -> dict:
    """Make ``import rps.robotarium`` give ``module`` (a module whose ``Robotarium`` is the
    testbed's); every other ``rps`` module stays the installed package's. Returns what to put back."""
    saved = {name: sys.modules.get(name) for name in ("rps", "rps.robotarium")}
    try:
        import rps  # noqa: F401 - the user's installed Robotarium package
    except ImportError:
        rps = types.ModuleType("rps")  # scripts using only rps.robotarium still run
        rps.__path__ = []
        sys.modules["rps"] = rps
    sys.modules["rps.robotarium"] = module
    saved["_attribute"] = getattr(sys.modules["rps"], "robotarium", None)
    sys.modules["rps"].robotarium = module
    return saved


def uninstall_rps(saved: dict) -> None:
    attribute = saved.pop("_attribute", None)
    for name, module in saved.items():
        if module is None:
            sys.modules.pop(name, None)
        else:
            sys.modules[name] = module
    rps = sys.modules.get("rps")
    if rps is not None:
        if attribute is None:
            rps.__dict__.pop("robotarium", None)
        else:
            rps.robotarium = attribute


def robotarium_module() -> types.ModuleType:
    """The module ``rps.robotarium`` becomes: the testbed's ``Robotarium`` (and numpy as ``np``,
    which the Robotarium's module also exports through its star import)."""
    from testbed.robotarium.api import Robotarium

    module = types.ModuleType("rps.robotarium", "The testbed's Robotarium (testbed.robotarium).")
    module.Robotarium = Robotarium
    module.np = np
    module.__file__ = __file__
    return module


#: Names NumPy 2 removed that the Robotarium's examples (2019-2020) use, and what they were.
NUMPY_ALIASES = {"mat": "asmatrix"}


@contextlib.contextmanager
def numpy_compatibility():
    """Put back, for the script's run, the NumPy aliases it may use that NumPy 2 removed
    (``np.mat``, which the Robotarium's examples use for their initial conditions); yields the
    names restored, for the report."""
    restored = []
    for name, target in NUMPY_ALIASES.items():
        if name not in np.__dict__:
            setattr(np, name, getattr(np, target))
            restored.append(f"np.{name} = np.{target}")
    try:
        yield restored
    finally:
        for name in NUMPY_ALIASES:
            if f"np.{name} = np.{NUMPY_ALIASES[name]}" in restored:
                delattr(np, name)


class ScriptThread(threading.Thread):
    """Runs the script as ``__main__`` (``runpy``) and reports how it ended through the link."""

    def __init__(self, path: Path, link: ScriptLink, seed: int, argv: list[str]) -> None:
        super().__init__(name="robotarium-script", daemon=True)
        self.path, self.link, self.seed, self.argv = path, link, seed, argv
        self.error: BaseException | None = None
        self.compat: list[str] = []

    def run(self) -> None:
        np.random.seed(self.seed)  # the scripts draw goals and initial poses from numpy's global generator
        try:
            with numpy_compatibility() as self.compat:
                runpy.run_path(str(self.path), run_name="__main__")
        except RunEnded:
            return  # the run ended first (step limit, duration, a stop): nothing more to say
        except SystemExit as stop:
            if stop.code in (None, 0):
                self.link.script_returned()
            else:
                self.error = stop
                self.link.script_raised(stop)
        except BaseException as error:  # noqa: BLE001 - handed to the loop, which stops the robots
            with contextlib.suppress(AttributeError):  # where describe_error looks for the script's own line
                error._script_file = str(self.path)
            self.error = error
            self.link.script_raised(error)
        else:
            self.link.script_returned()


def _wait_for_setup(link: ScriptLink, thread: ScriptThread, script: Path):
    import queue

    while True:
        try:
            kind, payload = link.to_loop.get(timeout=0.5)  # interruptible: Ctrl-C ends the wait
        except queue.Empty:
            continue
        if kind == "setup":
            return payload
        if kind == "end":
            raise TestbedError(f"{script} ended without creating a Robotarium (robotarium.Robotarium(...)): "
                               "nothing to run")
        if kind == "error":
            raise ScriptFailed(f"{script} raised {describe_error(payload)} before creating its Robotarium") \
                from payload


def run_script(script: str | Path, *, robots: str = "emulated", vision: str = "localiser", pace: str = "script",
               max_steps: int | None = None, duration: float | None = None, out=None, overwrite: bool = False,
               figures: bool = True, video: bool = False, seed: int = 1, arena: tuple = DEFAULT_ARENA,
               camera: str | None = None, calib: str | None = None, ports: list[str] | None = None,
               script_args: list[str] | None = None, progress: bool = False,
               overrides: dict | None = None) -> RobotariumRun:
    """Run a Robotarium script (see the module's docstring) -> :class:`RobotariumRun`.

    ``robots``: 'emulated' (protocol bytes through emulated firmware) or 'kinematic'; ``vision``:
    'localiser' (rendered frames, the localiser) or 'ideal'; ``pace``: 'script' (the wall clock
    if the script asks for ``sim_in_real_time``, else the virtual clock), 'wall' or 'virtual'.
    ``camera``, ``calib`` and ``ports`` (['N=PORT', ...]) run real robots instead (wall clock).
    ``max_steps``: end the run after that many ``step()`` calls; ``duration``: run-time cap (s).
    ``overrides``: scenario entries to change ({"camera.latency": 0.0, "delays.added": 0.2, ...}).
    """
    from testbed.robotarium import api

    script = Path(script)
    if not script.is_file():
        raise ConfigurationError(f"no script {script}: give the path of a Robotarium script (.py)")
    if pace not in PACES:
        raise ConfigurationError(f"pace {pace!r} is not allowed: one of {', '.join(PACES)}")
    if max_steps is not None and max_steps < 1:
        raise ConfigurationError(f"--max-steps {max_steps}: give at least 1")
    hardware = camera is not None or calib is not None or bool(ports)
    if hardware and not (camera and calib and ports):
        raise ConfigurationError("real robots need --camera, --calib and one --robot N=PORT per robot")
    arena_map = g.ArenaMap(*arena)
    name = "robotarium-" + script.stem
    if duration is None:
        duration = DEFAULT_DURATION if max_steps is None else (max_steps + 30) * g.TIME_STEP * 1.1 + 1.0
    if api._active_link is not None:
        raise TestbedError("a Robotarium script is already running in this process")

    # The script's thread may import pyplot: no window (the run folder has the figures), and no
    # interactive backend driven from a thread that is not the main one.
    os.environ.setdefault("MPLBACKEND", "Agg")
    link = ScriptLink()
    saved = install_rps(robotarium_module())
    api._active_link = link
    saved_path, saved_argv = list(sys.path), list(sys.argv)
    sys.path.insert(0, str(script.resolve().parent))
    sys.argv = [str(script), *(script_args or [])]
    thread = ScriptThread(script, link, seed, sys.argv)
    runner = LoopRunner(link, name, robots=robots, vision=vision, pace=pace, max_steps=max_steps, duration=duration,
                        out=out, overwrite=overwrite, figures=figures, video=video, seed=seed, arena=arena_map,
                        camera=camera, calib=calib, ports=ports, progress=progress, overrides=overrides)
    failed = False
    try:
        thread.start()
        setup = _wait_for_setup(link, thread, script)
        runner.run(setup)
    except BaseException:
        failed = True
        raise
    finally:
        link.stop(runner.controller.ended if runner.controller is not None and runner.controller.ended
                  else "the run ended")
        thread.join(timeout=5.0)
        api._active_link = None
        sys.path[:] = saved_path
        sys.argv = saved_argv
        uninstall_rps(saved)
        runner.compat = thread.compat
        if failed:
            runner.finish_after_failure()
    report = runner.finish()
    return RobotariumRun(runner.result.folder, report, runner.result, runner.controller)


def warm_up(scenario, vision: str, robots: str) -> None:
    """Load the compiled kernels and the loop's modules into this process with a short emulated
    run (0.3 s of virtual time, nothing kept) before a run on the wall clock: otherwise its first
    frame is late by as long as that takes (0.5-1 s), and the script's first steps get a burst of
    stale frames."""
    from testbed.loop.session import emulate

    emulate(scenario.with_overrides({"duration": 0.3}), None, vision=vision, robots=robots, figures=False)


class LoopRunner:
    """The testbed's side of a Robotarium run: the scenario from the script's setup, the loop
    (emulated or on real robots) with the script as its controller, and the report."""

    def __init__(self, link: ScriptLink, name: str, *, robots, vision, pace, max_steps, duration, out, overwrite,
                 figures, video, seed, arena: g.ArenaMap, camera, calib, ports, progress,
                 overrides: dict | None = None) -> None:
        self.link, self.name = link, name
        self.robots, self.vision, self.pace, self.max_steps = robots, vision, pace, max_steps
        self.duration, self.out, self.overwrite, self.figures, self.video = duration, out, overwrite, figures, video
        self.seed, self.arena, self.camera, self.calib, self.ports = seed, arena, camera, calib, ports
        self.progress = progress
        self.overrides = dict(overrides or {})
        self.hardware = bool(camera or calib or ports)
        self.controller = self.result = self.scenario = self.setup = None
        self.clock_used = ""
        self.compat: list[str] = []  # NumPy aliases put back for the script (numpy_compatibility)

    def run(self, setup) -> None:
        from testbed.loop.runfolder import default_run_folder

        self.setup = setup
        scenario = scenario_for(setup, self.arena, self.name, duration=self.duration, seed=self.seed)
        if self.overrides:
            scenario = scenario.with_overrides(self.overrides)
        self.scenario = scenario
        folder = self.folder = Path(self.out) if self.out is not None else default_run_folder(self.name)
        self.started = time.time()
        self.controller = ScriptController(self.link, self.arena, scenario.controller.control_point, self.max_steps)
        realtime = self.hardware or self.pace == "wall" or (self.pace == "script" and setup.sim_in_real_time)
        if realtime:
            warm_up(scenario, "localiser" if self.hardware else self.vision, "kinematic" if self.hardware else self.robots)
        if self.hardware or self.vision == "localiser":
            from testbed.vision.markers import ROBOT_IDS

            if setup.number_of_robots > len(ROBOT_IDS):
                raise ConfigurationError(f"the script asks for {setup.number_of_robots} robots and the markers have "
                                         f"{len(ROBOT_IDS)} IDs: run it with --vision ideal, or with fewer robots")
        if self.hardware:
            from testbed.loop.fleet import parse_robot_ports
            from testbed.loop.hardware import run_hardware

            from testbed.warmup import precompile

            ports = parse_robot_ports(list(self.ports), scenario.n_robots)
            precompile(scenario, parts=("localiser", "control"))  # on a fresh machine, before the robots move
            self.clock_used = "wall"
            self.result = run_hardware(scenario, self.camera, self.calib, ports, folder, figures=self.figures,
                                       controller=self.controller, video=self.video, progress=self.progress,
                                       overwrite=self.overwrite)
        else:
            from testbed.clock import WallClock
            from testbed.loop.session import emulate

            self.clock_used = "wall" if realtime else "virtual"
            self.result = emulate(scenario, folder, vision=self.vision, robots=self.robots, figures=self.figures,
                                  video=self.video, controller=self.controller,
                                  clock=WallClock() if realtime else None, overwrite=self.overwrite)

    def finish_after_failure(self) -> None:
        """A run that ended by a signal or an error has its loop report (written by the loop's
        own ending); add the Robotarium section to it, so the delays and checks are there too."""
        folder = getattr(self, "folder", None)
        report = None if folder is None else folder / "report.json"
        if self.controller is None or not self.controller.steps or report is None or not report.is_file() \
                or report.stat().st_mtime < self.started:  # a previous run's folder, refused by this one
            return
        import json
        from types import SimpleNamespace

        from testbed.loop.runlog import read_log
        from testbed.loop.shutdown import shielded

        with shielded():
            try:
                self.result = SimpleNamespace(folder=folder, report=json.loads((folder / "report.json").read_text()),
                                              log=read_log(folder))
                self.finish(figures=False)
            except Exception as error:  # noqa: BLE001 - the loop's own report stays
                print(f"warning: the Robotarium section of the report could not be written: {error}",
                      file=sys.stderr)

    def finish(self, figures: bool | None = None) -> dict:
        from testbed.robotarium.report import finish_report

        return finish_report(self.result, self.scenario, self.controller, self.setup, self.arena,
                             clock_used=self.clock_used, pace=self.pace, max_steps=self.max_steps,
                             hardware=self.hardware, figures=self.figures if figures is None else figures,
                             compat=self.compat)
