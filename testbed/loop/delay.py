"""``testbed measure-delay``: how long a command takes to show in the detections, per robot.

Each robot in turn is commanded to turn on the spot for a moment; the delay is the time from
the exposure of the frame the command was computed from to the onset of the turn in the
detections (the heading's departure from rest, extrapolated back to its start). With no hold
added (``delays.added = 0``) the mean is the setup's inherent delay: use it as ``controller.h``,
and the largest departure from it as the uncertainty bound |dh_i|.
"""

from __future__ import annotations


import numpy as np

from testbed import jsonout
from testbed.errors import TestbedError

TURN_RATE = 1.0     # rad/s, on the spot
TURN_TIME = 0.6     # s
SPACING = 1.5       # s between motions


def turn_schedule(n_robots: int, trials: int) -> list[tuple[int, float]]:
    """(robot, start time) of every motion: robots in turn, ``trials`` rounds, from t = 1 s."""
    return [(i, 1.0 + SPACING * (k * n_robots + i)) for k in range(trials) for i in range(n_robots)]


def make_turn_controller(schedule: list[tuple[int, float]], r: float):
    """A control function: robot i's control point circles so that the robot turns on the spot."""
    def control(t, poses):
        u = np.zeros((len(poses), 2))
        for i, start in schedule:
            if start <= t < start + TURN_TIME:
                th = poses[i, 2]
                u[i] = r * TURN_RATE * np.array([-np.sin(th), np.cos(th)])
        return u
    return control


def onsets(t: np.ndarray, heading: np.ndarray, start: float, threshold: float = 0.03) -> float:
    """When the heading starts to change after ``start`` (s): first crossing of the threshold
    from the resting heading, extrapolated back at the commanded rate."""
    rest_rows = (t < start) & np.isfinite(heading)
    if not rest_rows.any():
        return np.nan
    rest = np.median(heading[rest_rows][-5:])
    moved = (t >= start) & np.isfinite(heading) & (np.abs(np.angle(np.exp(1j * (heading - rest)))) > threshold)
    if not moved.any():
        return np.nan
    return float(t[np.argmax(moved)] - threshold / TURN_RATE)


def measurement_scenario(scenario, trials: int):
    n = scenario.n_robots
    schedule = turn_schedule(n, trials)
    s = scenario.with_overrides({"duration": schedule[-1][1] + SPACING + 1.0, "robots.placement": "given",
                                 "robots.poses": [[-0.3 + 0.6 * i / max(n - 1, 1), 0.0, 0.0] for i in range(n)],
                                 "limits.max_angular_acceleration": 1000.0})
    return s, schedule


def measure_emulated(scenario, trials: int, vision: str, robots: str, live=None) -> dict:
    from testbed.loop.session import emulate

    s, schedule = measurement_scenario(scenario, trials)
    result = emulate(s, None, vision=vision, robots=robots, figures=False,
                     controller=make_turn_controller(schedule, s.controller.control_point), live=live)
    return delays_from_log(result.log, schedule, s)


def measure_hardware(scenario, trials: int, camera: str, calib: str, ports: list[str], live=None) -> dict:
    """The same motions on real robots (each turns on the spot where it stands)."""
    from testbed.loop.hardware import run_hardware

    s, schedule = measurement_scenario(scenario, trials)
    result = run_hardware(s, camera, calib, ports, None, figures=False,
                          controller=make_turn_controller(schedule, s.controller.control_point), live=live)
    return delays_from_log(result.log, schedule, s)


def delays_from_log(log, schedule, s) -> dict:
    n = s.n_robots
    det = log.table("detections")
    t = det[:, 1]
    per_robot: dict[int, list[float]] = {i: [] for i in range(n)}
    for i, start in schedule:
        # the first frame at or after `start` carries the command; its exposure time is the reference
        first = t[t >= start]
        if first.size == 0:
            continue
        onset = onsets(t, det[:, 4 + 4 * i + 3], start)
        per_robot[i].append(onset - first[0])
    return summarise(per_robot, s.delays.added)


def summarise(per_robot: dict[int, list[float]], added: float) -> dict:
    robots = []
    every = []
    for i, values in per_robot.items():
        values = np.array([v for v in values if np.isfinite(v)])
        every.extend(values)
        robots.append({"robot": i + 1, "trials": int(values.size),
                       "mean_s": float(values.mean()) if values.size else None,
                       "min_s": float(values.min()) if values.size else None,
                       "max_s": float(values.max()) if values.size else None})
    if not every:
        raise TestbedError("no motion was seen in the detections: check that the camera sees every robot")
    every = np.array(every)
    h = float(np.mean(every))
    return {"robots": robots, "added_s": added, "suggested_h_s": h,
            "suggested_uncertainty_s": float(np.max(np.abs(every - h))),
            "inherent_mean_s": h - added}


def measure_delay_command(args) -> int:
    from testbed.loop.commands import load_for_command

    if not 1 <= args.trials <= 1000:
        raise TestbedError(f"--trials {args.trials}: give 1 to 1000 motions per robot (5 is the default)")
    if args.json:
        from pathlib import Path

        target = Path(args.json)
        if target.is_dir() or not target.parent.is_dir():
            raise TestbedError(f"--json {args.json}: give a file name in an existing folder")
    scenario = load_for_command(args)
    from testbed.live.options import live_view_from_args

    if args.camera or args.robot or args.calib:
        from testbed.loop.fleet import parse_robot_ports

        if not (args.camera and args.calib and args.robot):
            raise TestbedError("to measure real robots give --camera, --calib and one --robot N=PORT per robot")
        ports = parse_robot_ports(args.robot, scenario.n_robots)
        with live_view_from_args(args) as live:
            result = measure_hardware(scenario, args.trials, args.camera, args.calib, ports, live=live)
    else:
        with live_view_from_args(args) as live:
            result = measure_emulated(scenario, args.trials, args.vision, args.robots, live=live)
    print(f"loop delay per robot (command frame's exposure -> motion seen), {args.trials} motions each:")
    for r in result["robots"]:
        if r["trials"]:
            print(f"  robot {r['robot']}: mean {r['mean_s']:.3f} s  (min {r['min_s']:.3f}, max {r['max_s']:.3f})")
        else:
            print(f"  robot {r['robot']}: no motion seen")
    print(f"suggested controller.h = {result['suggested_h_s']:.3f} s, uncertainty bound |dh_i| <= "
          f"{result['suggested_uncertainty_s']:.3f} s"
          + (f" (including the {result['added_s']:g} s added on purpose)" if result["added_s"] else ""))
    print("  frames are 1/fps apart, so each measurement is quantised to about one frame period")
    if args.json:
        with open(args.json, "w") as handle:
            handle.write(jsonout.dumps(result, indent=2) + "\n")
    return 0
