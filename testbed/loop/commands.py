"""Sub-commands ``emulate``, ``run`` and ``measure-delay``.

Imports of the heavy parts happen inside the handlers so that ``testbed --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys

from testbed.live.options import add_live_arguments


def _scenario_help(default: bool = True) -> str:
    return ("a scenario file (.toml) or the name of a shipped one ("
            + ("default: paper-static, the paper's static formation; " if default else "")
            + "`testbed emulate --list` shows them all)")


def _add_common(parser: argparse.ArgumentParser, default_scenario: bool) -> None:
    parser.add_argument("scenario", nargs="?" if default_scenario else None, default=None, metavar="SCENARIO",
                        help=_scenario_help(default_scenario))
    parser.add_argument("--out", metavar="DIR", help="run folder (default: runs/<scenario>-<date>-<time>); "
                        "must be new or empty unless --overwrite")
    parser.add_argument("--overwrite", action="store_true",
                        help="empty the --out folder of a previous run first instead of refusing it")
    parser.add_argument("--duration", type=float, metavar="S", help="override the scenario's duration (s)")
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override any scenario entry, e.g. --set controller.h=0.2 --set delays.added=0 "
                             "(VALUE is read as TOML: numbers, true/false, \"strings\", [lists])")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures (faster)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def register(subparsers) -> None:
    emulate = subparsers.add_parser(
        "emulate", help="run a scenario in closed-loop emulation (camera, localiser, radio, firmware)",
        description="Run a scenario in closed loop with a synthetic camera, the localiser and emulated E-pucks "
                    "on a virtual clock (much faster than real time, deterministic for a seed), and write a run "
                    "folder with the log, a report and the paper-style figures.")
    _add_common(emulate, default_scenario=True)
    emulate.add_argument("--vision", choices=("auto", "localiser", "ideal"), default="auto",
                         help="'localiser': render frames and locate markers; 'ideal': true poses plus noise, no "
                              "images (fast); 'auto': the scenario's vision.mode")
    emulate.add_argument("--robots", choices=("auto", "emulated", "kinematic"), default="auto",
                         help="'emulated': protocol bytes through emulated firmware; 'kinematic': wheel speeds "
                              "applied directly (no serial stack); 'auto': emulated if available")
    emulate.add_argument("--video", action="store_true",
                         help="also write annotated.mp4, the annotated camera view (detections, targets and time drawn "
                              "on the frames: to watch, not to replay; use --record for that)")
    emulate.add_argument("--record", action="store_true",
                         help="also record the raw camera frames losslessly (camera.mkv, or camera/*.png, with "
                              "each frame's timestamps) and the camera's calib.json, to replay with "
                              "`testbed run SCENARIO --camera RUN_FOLDER --calib RUN_FOLDER/calib.json ...`; cameras "
                              "with their own timing: one recording per camera in RUN_FOLDER/camera-K/, K = 1, 2, ... (replay "
                              "with --camera RUN_FOLDER/camera-K --calib RUN_FOLDER/camera-K/calib.json per camera)")
    emulate.add_argument("--realtime", action="store_true",
                         help="run on the wall clock (as with real robots) instead of the virtual clock")
    emulate.add_argument("--ports", choices=("inprocess", "pty"), default="inprocess",
                         help="with --realtime: 'pty' runs the emulated robots in another process behind "
                              "pseudo-terminals, so the operating system's serial path is used")
    emulate.add_argument("--render-inline", action="store_true",
                         help="render each frame on the loop's thread instead of the render server's thread "
                              "(same results; slower on two or more cores)")
    emulate.add_argument("--list", action="store_true", help="list the shipped scenarios and exit")
    emulate.add_argument("--check", action="store_true", help="validate the scenario, print it as used, and exit")
    add_live_arguments(emulate)
    emulate.set_defaults(func=emulate_command)

    run = subparsers.add_parser(
        "run", help="run a scenario on real E-pucks with one or more webcams",
        description="Run the same closed loop on real robots and one or more cameras on the wall clock. Every robot "
                    "is stopped at the end, "
                    "on Ctrl-C, on any error, and whenever localisation is older than delays.stale_limit.")
    _add_common(run, default_scenario=False)
    run.add_argument("--camera", required=True, action="append", metavar="SOURCE",
                     help="camera index (0), device path (/dev/video0), or a recording to replay: a run folder "
                          "written with --record, its camera.mkv, or another video file. Several cameras: give "
                          "--camera once per camera, each followed by its --calib (--camera /dev/video0 --calib "
                          "calib/cam1.json --camera /dev/video2 --calib calib/cam2.json); each is read with its "
                          "own timing, and each frame of the first makes one control step from every robot's "
                          "newest pose from any camera. A recording of several cameras replays with --camera "
                          "RUN/camera-1 --calib RUN/camera-1/calib.json --camera RUN/camera-2 ...")
    run.add_argument("--calib", required=True, action="append", metavar="FILE",
                     help="calibration file (calib/NAME.json) of the --camera before it; one per --camera")
    run.add_argument("--robot", action="append", default=[], metavar="ID=PORT", required=True,
                     help="robot number (1..N, in scenario order) and its serial port, e.g. 1=/dev/rfcomm0; "
                          "repeat for each robot")
    run.add_argument("--dry-run", action="store_true",
                     help="show the detections and the commands it would send, without moving anything")
    run.add_argument("--video", action="store_true",
                     help="also write annotated.mp4, the annotated camera view (to watch; use --record to replay)")
    run.add_argument("--record", action="store_true",
                     help="also record the raw camera frames losslessly with their timestamps (camera.mkv or "
                          "camera/*.png in the run folder), to replay the run with --camera RUN_FOLDER; with "
                          "several cameras one recording per camera, RUN_FOLDER/camera-K/ (K = 1, 2, ... in --camera "
                          "order, each with a copy of its calib.json)")
    add_live_arguments(run)
    run.set_defaults(func=run_command)

    measure = subparsers.add_parser(
        "measure-delay", help="measure the loop delay per robot and suggest h",
        description="Command a known motion (a short turn on the spot) to each robot and time when it appears in "
                    "the detections; print the delay per robot, and the h and uncertainty bound to put in the "
                    "scenario. Emulated by default; with --camera/--calib/--robot it measures real robots.")
    measure.add_argument("scenario", nargs="?", default=None, metavar="SCENARIO", help=_scenario_help())
    measure.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override scenario entries")
    measure.add_argument("--trials", type=int, default=5, help="motions per robot (default 5)")
    measure.add_argument("--vision", choices=("auto", "localiser", "ideal"), default="auto",
                         help="vision stage in emulation")
    measure.add_argument("--robots", choices=("auto", "emulated", "kinematic"), default="auto",
                         help="robot stage in emulation")
    measure.add_argument("--camera", metavar="SOURCE", help="real camera (with --calib and --robot)")
    measure.add_argument("--calib", metavar="FILE", help="calibration file for the real camera")
    measure.add_argument("--robot", action="append", default=[], metavar="ID=PORT", help="real robot ports")
    measure.add_argument("--json", metavar="FILE", help="also write the measurement as JSON")
    add_live_arguments(measure)
    measure.set_defaults(func=measure_delay_command)


def parse_overrides(items: list[str]) -> dict:
    """``["controller.h=0.2", ...]`` -> ``{"controller.h": 0.2}`` (values read as TOML)."""
    from testbed.errors import ConfigurationError
    from testbed.loop.scenario import tomllib

    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigurationError(f"--set {item!r}: write KEY=VALUE, e.g. --set controller.h=0.2")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()  # a bare word is a string: --set controller.integral=exact
        out[key.strip()] = value
    return out


def load_for_command(args):
    """The scenario named on the command line with its --set, --duration and --seed applied."""
    from testbed.loop.scenario import DEFAULT_SCENARIO, load_scenario

    scenario = load_scenario(args.scenario or DEFAULT_SCENARIO)
    overrides = parse_overrides(getattr(args, "set", []))
    if getattr(args, "duration", None) is not None:
        overrides["duration"] = args.duration
    if getattr(args, "seed", None) is not None:
        overrides["seed"] = args.seed
    return scenario.with_overrides(overrides) if overrides else scenario


def emulate_command(args) -> int:
    from testbed.loop.scenario import shipped_scenarios

    if args.list:
        from testbed.loop.scenario import load_scenario

        for name in shipped_scenarios():
            print(f"{name:28s} {load_scenario(name).description}")
        return 0
    scenario = load_for_command(args)
    if args.check:
        print(f"# {scenario.source}: valid\n" + scenario.to_toml(), end="")
        return 0
    if args.realtime:
        from testbed.loop.realtime import emulate_realtime

        return emulate_realtime(scenario, args)
    if args.ports != "inprocess":
        from testbed.errors import ConfigurationError

        raise ConfigurationError("--ports pty needs --realtime: pseudo-terminals carry bytes in real time")
    from testbed.loop.session import default_run_folder, emulate, print_summary

    from testbed.warmup import CompileRecorder, precompile

    folder = args.out or default_run_folder(scenario)
    vision = scenario.vision.mode if args.vision == "auto" else args.vision
    ahead = precompile(scenario) if vision == "localiser" else None
    from testbed.live.options import live_view_from_args

    with live_view_from_args(args) as live, CompileRecorder() as compiled:
        result = emulate(scenario, folder, vision=args.vision, robots=args.robots, figures=not args.no_figures,
                         video=args.video, progress=not args.no_progress and sys.stderr.isatty(),
                         render_thread=not args.render_inline, record=args.record, overwrite=args.overwrite,
                         live=live)
    note_compilation(result, compiled, ahead)
    print_summary(result)
    return 1 if result.report.get("failed") else 0


def note_compilation(result, compiled, ahead) -> None:
    """Say in the report (and on the terminal) when the run's stage times include compiling kernels."""
    if not compiled.count and not ahead:
        return
    from testbed.loop.report import write_report

    result.report["compilation"] = {"during_run_kernels": compiled.count, "during_run_s": compiled.seconds,
                                    "ahead_s": ahead["seconds"] if ahead else 0.0}
    if result.folder is not None:
        write_report(result.folder, result.report)
    if compiled.count:
        print(f"note: {compiled.count} kernel(s) compiled during the run ({compiled.seconds:.0f} s): its stage times "
              "include compilation (report.md says so); later runs load them from the cache", file=sys.stderr)


def run_command(args) -> int:
    from testbed.loop.hardware import run_on_robots
    from testbed.warmup import precompile

    scenario = load_for_command(args)
    precompile(scenario, parts=("localiser", "control"))  # on a fresh machine, before the robots move
    return run_on_robots(scenario, args)


def measure_delay_command(args) -> int:
    from testbed.loop.delay import measure_delay_command as handler

    return handler(args)
