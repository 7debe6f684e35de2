"""Run report: what the run measured, as JSON (for scripts) and Markdown (for people).

Formation errors are taken on the robots' *true* control points (Sec. V-B), never on detections:
the pairwise error of robots i, j is ``|(p_i - p_j) - (F_i(t) - F_j(t))|``, and the formation is
reached when every pairwise error stays within ``report.tolerance`` (1 cm) until the end. The
settling-time bound is eq. 10's (the proof's form, which the paper's numbers use), with the
Theorem as printed beside it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from testbed import jsonout
from testbed.loop.drive import control_points
from testbed.loop.runlog import EVENT_CODES, LogData
from testbed.loop.scenario import Scenario


def formation_errors(truth: np.ndarray, formation, r: float) -> dict[str, np.ndarray]:
    """From the truth table (T, 1 + 3N): times (T,), worst pairwise error (T,) and each robot's
    deviation from the formation around its free centre (T, N), metres."""
    t = truth[:, 0]
    n = (truth.shape[1] - 1) // 3
    if len(t) == 0:  # a run ended before its first frame
        return {"t": t, "worst_pair": np.empty(0), "deviation": np.empty((0, n))}
    poses = truth[:, 1:].reshape(len(t), n, 3)
    cp = control_points(poses.reshape(-1, 3), r).reshape(len(t), n, 2)
    target = np.stack([formation.positions(float(ti)) for ti in t]) if len(t) else np.empty((0, n, 2))
    offset = cp - target                                        # x_i - F_i, (T, N, 2)
    if n <= 64:
        pair = offset[:, :, None, :] - offset[:, None, :, :]
        worst = np.max(np.linalg.norm(pair, axis=3).reshape(len(t), -1), axis=1) if n > 1 else np.zeros(len(t))
    else:
        worst = np.array([_diameter(o) for o in offset])
    deviation = np.linalg.norm(offset - offset.mean(axis=1, keepdims=True), axis=2)
    return {"t": t, "worst_pair": worst, "deviation": deviation}


def _diameter(points: np.ndarray) -> float:
    """Largest distance between two of ``points`` (N, 2): attained by two corners of their convex
    hull, so only those are compared (O(N log N) instead of the N^2 pairs); NaN if any is NaN."""
    if not np.all(np.isfinite(points)):
        return math.nan
    try:
        from scipy.spatial import ConvexHull, QhullError

        corners = points[ConvexHull(points).vertices]
    except QhullError:  # fewer than three points off one line: compare them all
        corners = points
    d = corners[:, None, :] - corners[None, :, :]
    return float(np.sqrt((d ** 2).sum(axis=2)).max())


def settling_time(t: np.ndarray, worst_pair: np.ndarray, tolerance: float) -> float:
    """First time after which the worst pairwise error stays within tolerance (NaN if never).
    An unknown error (NaN: a robot not seen, on hardware) is never within the tolerance."""
    outside = np.flatnonzero(~(worst_pair <= tolerance))
    if len(t) == 0:
        return math.nan
    if outside.size == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[last + 1]) if last + 1 < len(t) else math.nan


def bounds_for(scenario: Scenario, adjacency: np.ndarray) -> dict:
    """Settling-time bound (eq. 10 + h) and the printed Theorem's value for the scenario's gains.

    No ``bound`` where no theorem covers the signal (in-neighbour on a directed graph): then
    ``bound_note`` says why.
    """
    from testbed.control.bounds import bound_for_signal

    c = scenario.controller
    if scenario.n_robots < 2:
        return {}
    signal = c.signal if not (c.signal == "undirected" and not np.allclose(adjacency, adjacency.T)) else "mirror"
    found = bound_for_signal(adjacency, signal, c.alpha, c.beta, c.m, c.n, c.h)
    if not found["covered"]:
        return {"bound_note": found["note"]}
    return {"lambda2": found["lambda2"], "bound": found["bound"],
            "printed_theorem_bound": found["printed_theorem_bound"]}


def _stats(values: np.ndarray) -> dict:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"count": 0}
    return {"count": int(values.size), "mean": float(values.mean()), "std": float(values.std()),
            "min": float(values.min()), "p50": float(np.median(values)), "p95": float(np.percentile(values, 95)),
            "max": float(values.max())}


def build_report(scenario: Scenario, log: LogData, formation, adjacency: np.ndarray, summary,
                 extra: dict | None = None) -> dict:
    """Every figure of merit of a run, as a JSON-ready dict."""
    n = scenario.n_robots
    truth = log.table("truth")
    errors = formation_errors(truth, formation, scenario.controller.control_point)
    t, worst = errors["t"], errors["worst_pair"]
    tol = scenario.report.tolerance
    settle = settling_time(t, worst, tol)
    after = t >= scenario.report.tracking_after
    rms_after = float(np.sqrt(np.mean(errors["deviation"][after] ** 2))) if np.any(after) else math.nan
    worst_after = float(np.max(worst[after])) if np.any(after) else math.nan
    commands = log.table("commands")
    col = {name: i for i, name in enumerate(log.columns["commands"])}
    per_robot = []
    by_robot = rows_by_robot(commands, col["robot"], n)
    for i in range(1, n + 1):
        rows = by_robot[i - 1]
        delay = rows[:, col["delay"]]
        per_robot.append({
            "robot": i, "marker_id": scenario.marker_ids[i - 1],
            "loop_delay_s": _stats(delay),
            "inherent_delay_s": _stats(delay - scenario.delays.added),
            "saturated_fraction": float(rows[:, col["saturated"]].mean()) if len(rows) else math.nan,
            "stopped_fraction": float(rows[:, col["stopped"]].mean()) if len(rows) else math.nan,
        })
    events = log.table("events")
    counts = {name: int(np.count_nonzero(events[:, 2] == code)) for name, code in EVENT_CODES.items()}
    report = {
        "scenario": scenario.name, "description": scenario.description, "duration_s": scenario.duration,
        "seed": scenario.seed, "controller": scenario.controller.law, "h_s": scenario.controller.h,
        "added_delay_s": scenario.delays.added, "integral": scenario.controller.integral,
        "formation": scenario.formation.shape, "tolerance_m": tol,
        "settling_time_s": settle, "reached": bool(np.isfinite(settle)),
        "final_worst_pair_error_mm": float(worst[-1] * 1000) if len(worst) else math.nan,
        "final_rms_deviation_mm": float(np.sqrt(np.mean(errors["deviation"][-1] ** 2)) * 1000) if len(t) else math.nan,
        "tracking_after_s": scenario.report.tracking_after,
        "rms_deviation_after_mm": rms_after * 1000,
        "worst_pair_error_after_mm": worst_after * 1000,
        "saturated_fraction": float(commands[:, col["saturated"]].mean()) if len(commands) else math.nan,
        "loop_delay_s": _stats(commands[:, col["delay"]]),
        "robots": per_robot,
        "frames": int(summary.frames), "frames_dropped": int(summary.frames_dropped),
        "control_steps": int(summary.control_steps),
        "markers_lost": counts["marker_lost"], "robot_stops": counts["robot_stopped"],
        "localisation_stale_stops": counts["localisation_stale"], "collisions": int(summary.collisions),
        "contacts": list(getattr(summary, "contacts", [])),
        "interrupted": summary.interrupted, "wall_time_s": float(summary.wall_time),
        "sim_time_s": float(summary.sim_time),
        "speed_vs_realtime": float(summary.sim_time / summary.wall_time) if summary.wall_time else math.nan,
        "stage_ms_per_frame": summary.stages_ms,
        "overlapped_stages": list(getattr(summary, "overlapped", [])),
    }
    report.update(bounds_for(scenario, adjacency) if scenario.controller.law in ("fixed-time", "baseline") else {})
    if "bound" in report:
        report["reached_before_bound"] = bool(report["reached"] and settle <= report["bound"])
    report.update(extra or {})
    report.update(fault_report(scenario, log, summary, report.get("robots_mode", "")))
    return report


def rows_by_robot(table: np.ndarray, column: int, n: int) -> list[np.ndarray]:
    """The rows of ``table`` for robots 1..n (by its ``column``), each in the table's order: one
    stable sort instead of a scan of the whole table per robot (1000 robots: seconds saved)."""
    robots = table[:, column] if len(table) else np.zeros(0)
    order = np.argsort(robots, kind="stable")
    ends = np.searchsorted(robots[order], np.arange(1, n + 2) - 0.5)
    return [table[order[ends[i]:ends[i + 1]]] for i in range(n)]


def _unreachable_windows(events: np.ndarray, robot: int, end: float) -> list[tuple[float, float]]:
    """(start, end) intervals during which ``robot`` did not answer, from its events."""
    lost, back = EVENT_CODES["robot_unreachable"], EVENT_CODES["robot_back"]
    windows, since = [], None
    for t, r, code in events[events[:, 1] == robot][:, :3]:
        if code == lost and since is None:
            since = float(t)
        elif code == back and since is not None:
            windows.append((since, float(t)))
            since = None
    if since is not None:
        windows.append((since, end))
    return windows


def fault_report(scenario: Scenario, log: LogData, summary, robots_mode: str) -> dict:
    """How the run ended, every fault per robot, and whether the run failed (and why).

    A run *fails* when a robot was never seen by the camera, or never took a command
    (unreachable, or none of its commands applied), or was unreachable for most of the run:
    its numbers say nothing about the controller then.
    """
    n = scenario.n_robots
    end = float(summary.sim_time) if getattr(summary, "sim_time", 0) else scenario.duration
    events = log.table("events")
    commands = log.table("commands")
    col = {name: i for i, name in enumerate(log.columns["commands"])}
    det = log.table("detections")
    dcol = {name: i for i, name in enumerate(log.columns["detections"])}
    apply_known = robots_mode in ("emulated", "kinematic")
    faults, failures, per_robot = [], [], []
    commands_of = rows_by_robot(commands, col["robot"], n)
    events_of = rows_by_robot(events, 1, n) if len(events) else None
    seen_counts = {}
    if len(det):
        seen_cols = [dcol.get(f"seen_{i}") for i in range(1, n + 1)]
        if all(c is not None for c in seen_cols):
            seen_counts = dict(zip(range(1, n + 1), np.count_nonzero(det[:, seen_cols] > 0, axis=0).tolist()))
    for i in range(1, n + 1):
        rows = commands_of[i - 1]
        sent = rows[np.isfinite(rows[:, col["t_send"]])]
        applied = int(np.count_nonzero(np.isfinite(sent[:, col["t_apply"]]))) if apply_known else None
        lost = (len(sent) - applied) if apply_known else None
        mine = events_of[i - 1] if len(events) else events
        resyncs = int(np.count_nonzero(mine[:, 2] == EVENT_CODES["robot_resync"])) if len(mine) else 0
        unacked = int(np.count_nonzero(mine[:, 2] == EVENT_CODES["stop_unacknowledged"])) if len(mine) else 0
        windows = _unreachable_windows(mine, i, end) if len(mine) else []
        if i in seen_counts:
            seen = seen_counts[i]
        else:
            seen_col = dcol.get(f"seen_{i}")
            seen = int(np.count_nonzero(det[:, seen_col] > 0)) if seen_col is not None and len(det) else 0
        entry = {"robot": i, "commands": int(len(rows)), "commands_sent": int(len(sent)),
                 "commands_applied": applied, "commands_lost": lost,
                 "commands_lost_fraction": (lost / len(sent)) if apply_known and len(sent) else None,
                 "unreachable": [[a, b] for a, b in windows], "resyncs": resyncs,
                 "stop_unacknowledged": unacked, "frames_seen": seen}
        counts = getattr(summary, "read_backs", None) or []
        if i <= len(counts):
            entry["read_backs"] = counts[i - 1]["read_backs"]
            entry["read_backs_answered"] = counts[i - 1]["answered"]
        per_robot.append(entry)
        words = []
        for a, b in windows:
            words.append(f"unreachable {a:.1f}-{b:.1f} s")
        unanswered = entry.get("read_backs", 0) - entry.get("read_backs_answered", 0)
        if not apply_known and unanswered > 0:  # on hardware the read-backs are what shows lost commands
            words.append(f"{unanswered} of {entry['read_backs']} read-backs unanswered")
        if apply_known and len(sent) and lost:
            fraction = lost / len(sent)
            if fraction >= 0.005:
                words.append(f"{100 * fraction:.0f} % of its commands lost ({lost} of {len(sent)})")
        if resyncs:
            words.append(f"resynchronised {resyncs} time{'s' if resyncs != 1 else ''}")
        if unacked:
            words.append("its last stop was not acknowledged")
        if words:
            faults.append(f"robot {i} " + "; ".join(words))
        if len(det) and seen == 0:
            failures.append(f"robot {i} was never seen by the camera (check the markers, the calibration "
                            "and that the robot is in view)")
        elif len(det) == 0:
            failures.append("no frame was localised: the camera delivered nothing")
        if not len(sent) or (apply_known and applied == 0):
            failures.append(f"robot {i} never took a command (it never answered: check it is on, in range "
                            "and on the right port)")
        elif sum(b - a for a, b in windows) > 0.5 * end:
            failures.append(f"robot {i} was unreachable for {sum(b - a for a, b in windows):.1f} of {end:.1f} s")
    failures = list(dict.fromkeys(failures))
    if getattr(summary, "ended", "completed") != "completed" and end < 2.0:
        failures = []  # ended before the first commands could show anything: no verdict on the robots
    if getattr(summary, "stop_failures", None):
        faults.append("stopping the robots failed: " + "; ".join(summary.stop_failures))
    for e in getattr(summary, "camera_events", []):
        what = "delivered no more frames" if e["event"] == "camera_ended" else "delivered no frame for a while"
        faults.append(f"camera {e['camera']} ({e['source']}) {what} from {e['t']:.1f} s")
    moving = int(getattr(summary, "robots_moving_after_stop", -1))
    if moving > 0:
        faults.append(f"{moving} robot(s) still had their wheels turning after the final stop")
    from testbed.loop.faults import describe_faults

    ended = getattr(summary, "ended", "completed")
    ended_at = float(getattr(summary, "ended_at", end))
    ending = "completed" if ended == "completed" else f"{ended} at {ended_at:.1f} s"
    verdict = ("FAILED: " + "; ".join(failures)) if failures else ("run " + ending)
    if failures and ended != "completed":
        verdict += f" (run {ending})"
    if faults:
        verdict += "; faults: " + "; ".join(faults)
    return {"ended": ended, "ended_at_s": ended_at, "ending": ending,
            "failed": bool(failures), "failures": failures, "faults": faults, "verdict": verdict,
            "robot_faults": per_robot, "injected_faults": describe_faults(scenario),
            "robots_moving_after_stop": moving,
            "stops_acknowledged": int(getattr(summary, "stops_acknowledged", -1)),
            "robot_events": list(getattr(summary, "robot_events", []))}


def _fmt(value, unit: str = "", digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}{unit}"


def report_markdown(report: dict) -> str:
    """The report as a short Markdown page."""
    lines = [f"# Run report: {report['scenario']}", "", report.get("description", ""), ""]
    if "verdict" in report:
        lines += [f"**Verdict:** {report['verdict']}.", ""]
        if report.get("injected_faults"):
            lines += ["Faults injected by the scenario: " + "; ".join(report["injected_faults"]) + ".", ""]
    settle = report["settling_time_s"]
    verdict = (f"reached at **{_fmt(settle, ' s')}**" if report["reached"]
               else "**not reached** within the run")
    lines += ["## Formation", "",
              f"- Formation ({report['formation']}, tolerance {report['tolerance_m'] * 100:.1f} cm on every pairwise "
              f"error): {verdict}.",
              ]
    if "bound" in report:
        lines.append(f"- Settling-time bound (eq. 10 + h, lambda2 = {report['lambda2']:.3f}): "
                     f"{_fmt(report['bound'], ' s')}; the Theorem as printed gives "
                     f"{_fmt(report['printed_theorem_bound'], ' s')}. "
                     + ("Reached before the bound." if report.get("reached_before_bound") else "Not reached before the bound."))
    elif "bound_note" in report:
        lines.append(f"- Settling-time bound: none claimed ({report['bound_note']}).")
    lines += [f"- Final worst pairwise error: {_fmt(report['final_worst_pair_error_mm'], ' mm', 1)}; "
              f"final RMS deviation from the formation: {_fmt(report['final_rms_deviation_mm'], ' mm', 1)}.",
              f"- After t = {report['tracking_after_s']:g} s: RMS deviation {_fmt(report['rms_deviation_after_mm'], ' mm', 1)}, "
              f"worst pairwise error {_fmt(report['worst_pair_error_after_mm'], ' mm', 1)}.",
              f"- Controller: {report['controller']}, h = {report['h_s']:g} s (integral: {report['integral']}), "
              f"commands held back {report['added_delay_s']:g} s on purpose.",
              "", "## Delays and limits per robot", "",
              "| robot | marker | loop delay mean (s) | min | max | inherent part mean (s) | saturated | stopped |",
              "|---|---|---|---|---|---|---|---|"]
    for r in report["robots"]:
        d, inh = r["loop_delay_s"], r["inherent_delay_s"]
        lines.append(f"| {r['robot']} | {r['marker_id']} | {_fmt(d.get('mean'), '', 3)} | {_fmt(d.get('min'), '', 3)} | "
                     f"{_fmt(d.get('max'), '', 3)} | {_fmt(inh.get('mean'), '', 3)} | "
                     f"{_fmt(100 * r['saturated_fraction'], ' %', 1)} | {_fmt(100 * r['stopped_fraction'], ' %', 1)} |")
    lines += ["", "## Run", "",
              f"- Time in saturation (all robots): {_fmt(100 * report['saturated_fraction'], ' %', 1)}.",
              f"- Frames: {report['frames']} exposed, {report['frames_dropped']} dropped; control steps: "
              f"{report['control_steps']}; markers lost: {report['markers_lost']}; robots stopped for a lost "
              f"marker: {report['robot_stops']}; stops for stale localisation: {report['localisation_stale_stops']}.",
              f"- Collisions between robots: {report['collisions']}"
              + (" (" + ", ".join(f"robots {c['robots'][0]} and {c['robots'][1]} at {c['t']:.2f} s"
                                  for c in report["contacts"][:5])
                 + (f" and {len(report['contacts']) - 5} more" if len(report["contacts"]) > 5 else "") + ")"
                 if report.get("contacts") else "") + ".",
              f"- {report['sim_time_s']:.1f} s of robot time in {report['wall_time_s']:.2f} s "
              f"({_fmt(report['speed_vs_realtime'], 'x', 1)} real time)."
              + (f" The run was {report['interrupted']}." if report["interrupted"] else "")]
    if report.get("stage_ms_per_frame"):
        budget = ", ".join(f"{k} {v:.3f}" for k, v in report["stage_ms_per_frame"].items())
        lines.append(f"- Processor time per frame (ms): {budget}."
                     + (f" Run on a worker thread, overlapped with the rest: {', '.join(report['overlapped_stages'])}."
                        if report.get("overlapped_stages") else ""))
    lines += _compilation_lines(report.get("compilation"))
    if report.get("figures"):
        lines += ["", "## Figures", ""]
        lines += [f"![{name}]({path})" for name, path in report["figures"].items()]
    return "\n".join(lines) + "\n"


def _compilation_lines(info: dict | None) -> list[str]:
    """What the report says when the run's kernels were compiled on this run (first run on a
    machine): ``info`` {"during_run_kernels", "during_run_s", "ahead_s"} from the command line."""
    if not info:
        return []
    lines = []
    if info.get("during_run_kernels"):
        lines.append(f"- **These stage times and the real-time factor include compilation**: {info['during_run_kernels']} "
                     f"numba kernel(s) were compiled during the run ({info['during_run_s']:.1f} s; the first run on "
                     "this machine or after a change to the kernels). Later runs load them from the cache.")
    if info.get("ahead_s"):
        lines.append(f"- The kernels were compiled before the run started ({info['ahead_s']:.0f} s, in parallel "
                     "processes), not in these times.")
    return lines


def write_report(folder: Path, report: dict) -> None:
    folder = Path(folder)
    (folder / "report.json").write_text(jsonout.dumps(report, indent=2, default=_json_default) + "\n")
    (folder / "report.md").write_text(report_markdown(report))



def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(repr(value))
