"""Sub-command ``robotarium``: run an unmodified Robotarium script on emulated or real E-pucks."""

from __future__ import annotations

import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "robotarium", help="run an unmodified Robotarium script on emulated or real E-pucks",
        description="Run a Robotarium script (import rps.robotarium as robotarium ...) on the testbed: its "
                    "Robotarium class is the testbed's (get_poses() returns what the localiser saw, with its latency; "
                    "each step() is one control period of the loop), rps.utilities stays the installed Robotarium "
                    "package. The Robotarium's 3.2 m x 2 m arena is scaled onto the testbed's. Writes a run folder as "
                    "`testbed emulate` does, with the Robotarium's checks and the delays in its report.",
        epilog="examples: testbed robotarium consensus.py --max-steps 300 --pace virtual;  testbed robotarium "
               "go_to_pose.py --camera 0 --calib calib/lab.json --robot 1=/dev/rfcomm0 ... --robot 5=/dev/rfcomm4")
    p.add_argument("script", metavar="SCRIPT.py", help="the Robotarium script, unmodified")
    p.add_argument("script_args", nargs="*", metavar="ARG",
                   help="arguments for the script (its sys.argv[1:]); put them after -- when they start with -")
    p.add_argument("--robots", choices=("emulated", "kinematic"), default="emulated",
                   help="'emulated': protocol bytes through emulated E-puck firmware (default); 'kinematic': wheel "
                        "speeds applied directly")
    p.add_argument("--vision", choices=("localiser", "ideal"), default="localiser",
                   help="'localiser': rendered camera frames and the localiser (default); 'ideal': true poses plus "
                        "noise with the camera's timing")
    p.add_argument("--pace", choices=("script", "wall", "virtual"), default="script",
                   help="'script' (default): the wall clock if the script asks for sim_in_real_time=True, else the "
                        "virtual clock (as fast as it can); 'wall' or 'virtual' whatever the script asks")
    p.add_argument("--max-steps", type=int, metavar="N", help="end the run after N step() calls (the script is "
                   "stopped there; for a quick look at a long script)")
    p.add_argument("--duration", type=float, metavar="S", help="cap on the run time in seconds (default 300; "
                   "scripts looping until a goal is reached may never end)")
    p.add_argument("--arena", default="1.6x1.0", metavar="WxD",
                   help="the testbed's arena in metres that holds the Robotarium's 3.2 x 2 m (default 1.6x1.0: "
                        "scale 0.5)")
    p.add_argument("--seed", type=int, default=1, help="seed of the run and of numpy's global generator the "
                   "script draws from (default 1)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="change an entry of the run's scenario, e.g. --set delays.added=0.2 --set camera.latency=0 "
                        "(see docs/scenarios.md)")
    p.add_argument("--out", metavar="DIR", help="run folder (default runs/robotarium-<script>-<date>-<time>)")
    p.add_argument("--overwrite", action="store_true", help="empty the --out folder of a previous run first")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--video", action="store_true", help="also write annotated.mp4, the annotated camera view")
    p.add_argument("--camera", metavar="SOURCE", help="real robots: camera index, device or recording")
    p.add_argument("--calib", metavar="FILE", help="real robots: calibration file of the camera")
    p.add_argument("--robot", action="append", default=[], metavar="N=PORT",
                   help="real robots: robot number (1..N, the script's robot order) and its serial port; repeat")
    p.set_defaults(func=robotarium_command)


def robotarium_command(args) -> int:
    from testbed.loop.commands import parse_overrides
    from testbed.robotarium.geometry import parse_arena
    from testbed.robotarium.link import ScriptFailed
    from testbed.robotarium.session import run_script

    try:
        run = run_script(args.script, robots=args.robots, vision=args.vision, pace=args.pace,
                         max_steps=args.max_steps, duration=args.duration, out=args.out, overwrite=args.overwrite,
                         figures=not args.no_figures, video=args.video, seed=args.seed, arena=parse_arena(args.arena),
                         camera=args.camera, calib=args.calib, ports=args.robot or None,
                         script_args=args.script_args, overrides=parse_overrides(args.set))
    except ScriptFailed as error:  # the run failed (every robot stopped): exit status 1, not bad input
        import traceback

        if error.__cause__ is not None:  # the script's own traceback, as python would print it
            traceback.print_exception(error.__cause__, file=sys.stderr)
        print(f"testbed robotarium: {error}", file=sys.stderr)
        return 1
    print_summary(run.report, folder=run.folder)
    return 1 if run.report.get("failed") else 0


def print_summary(report: dict, folder=None, stream=None) -> None:
    stream = stream or sys.stdout
    s = report["robotarium"]
    d = s["delays"]
    age = d["pose_age_s"]
    lines = [f"robotarium {s['script']}: {s['robots']} robots, {s['steps']} steps; ended: {s['ended']}",
             f"  robots: {report['robots_mode']}; vision: {report['vision_mode']}; clock: {s['clock']}; "
             f"scale {s['scale']:g} ({s['arena_m'][0]:g} x {s['arena_m'][1]:g} m)"]
    if report.get("failed"):
        lines.append("  RUN FAILED: " + "; ".join(report["failures"]))
    if age.get("count"):
        lines.append(f"  get_poses() age {age['median']:.3f} s (median; {age['min']:.3f}-{age['max']:.3f})")
    if s["command_delay_range_s"]:
        lo, hi = s["command_delay_range_s"]
        lines.append(f"  exposure to applied input: {lo:.3f}-{hi:.3f} s over the robots; saturated "
                     f"{100 * s['saturated_fraction']:.1f} % of commands")
    lines.append("  Robotarium checks (poses given to the script): " + " ".join(s["checks_seen_lines"]))
    if s["checks_true_lines"] is not None:
        lines.append("  Robotarium checks (true poses): " + " ".join(s["checks_true_lines"]))
    lines.append(f"  {report['sim_time_s']:.1f} s run in {report['wall_time_s']:.1f} s; run folder: "
                 f"{folder}")
    print("\n".join(lines), file=stream)
