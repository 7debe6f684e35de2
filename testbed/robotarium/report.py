"""The Robotarium section of a run's report, and its figure.

The section says what the Robotarium script met: the scale of the arena, how many steps it
took and why it ended, the delays it ran with (how old each ``get_poses()`` was, and from a
frame's exposure to each robot applying the inputs computed from it), how often the E-puck's
wheels saturated the inputs, and the Robotarium's own end-of-script checks, counted as its
simulator counts them: on the poses the script was given (what ``call_at_scripts_end()``
prints) and, in emulation, on the robots' true poses at the same moments.
"""

from __future__ import annotations

import math

import numpy as np

from testbed.robotarium import geometry as g


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"count": 0}
    return {"count": int(len(v)), "median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()),
            "mean": float(v.mean())}


def command_delays(data, n: int) -> list[dict]:
    """Per robot: the delay from a frame's exposure to the robot applying the command computed
    from it (the log's ``delay`` column; unknown on hardware)."""
    commands = data.table("commands")
    col = {c: i for i, c in enumerate(data.columns["commands"])}
    return [{"robot": i, **_stats(commands[commands[:, col["robot"]] == i, col["delay"]])} for i in range(1, n + 1)]


def saturation(data, scenario) -> dict:
    """How often the E-puck could not execute the script's inputs: a command whose speed limit
    was active (the loop's ``saturated``) or one of whose wheels was at the firmware's limit, where
    both wheels were scaled down to keep the turning radius (Sec. V-B's whole steps)."""
    commands = data.table("commands")
    col = {c: i for i, c in enumerate(data.columns["commands"])}
    if not len(commands):
        return {"saturated_fraction": math.nan, "saturated_per_robot": []}
    at_limit = np.max(np.abs(commands[:, [col["left"], col["right"]]]), axis=1) >= scenario.limits.max_wheel_steps
    hit = at_limit | (commands[:, col["saturated"]] > 0)
    robots = commands[:, col["robot"]]
    return {"saturated_fraction": float(hit.mean()),
            "saturated_per_robot": [float(hit[robots == i].mean()) for i in range(1, scenario.n_robots + 1)]}


def true_checks(truth: np.ndarray, controller, arena: g.ArenaMap) -> g.ChecksCount:
    """The checks on the true poses (truth rows at exposure starts) at each step's frame."""
    checks = g.ChecksCount()
    if not len(truth) or not controller.steps:
        return checks
    t = truth[:, 0]
    for t_exp, dxu in zip(controller.t_exposure, controller.inputs):
        k = max(int(np.searchsorted(t, t_exp + 1e-9, side="right")) - 1, 0)
        checks.add(arena.poses_to_robotarium(truth[k, 1:].reshape(-1, 3)), dxu)
    return checks


def robotarium_section(result, scenario, controller, setup, arena: g.ArenaMap, *, clock_used: str, pace: str,
                       max_steps, hardware: bool) -> dict:
    report = result.report
    data = result.log
    det = data.table("detections")
    col = {c: i for i, c in enumerate(data.columns["detections"])}
    pose_age = det[:, col["t_control"]] - det[:, col["t_exposure"]] if len(det) else np.empty(0)
    seen = g.ChecksCount()
    for poses, dxu in zip(controller.poses, controller.inputs):
        seen.add(poses, dxu)
    truth_checks = None if hardware else true_checks(data.table("truth"), controller, arena)
    ended = controller.ended
    if not ended:
        ended = (report.get("interrupted") or
                 (f"run-time cap {scenario.duration:g} s reached" if report.get("ending") == "completed" else
                  report.get("ending", "")))
    cam, link = scenario.camera, scenario.link
    delays = {
        "camera_exposure_s": cam.exposure, "camera_latency_s": cam.latency, "camera_latency_jitter_s": cam.latency_jitter,
        "processing_s": scenario.delays.processing if not hardware else None,
        "added_s": scenario.delays.added,
        "link_latency_s": list(link.latency_per_robot) or [link.latency] * scenario.n_robots,
        "link_jitter_s": link.jitter,
        "pose_age_s": _stats(pose_age),
        "command_delay_s": command_delays(data, scenario.n_robots),
    }
    all_delays = [r for r in delays["command_delay_s"] if r.get("count")]
    section = {
        "script": scenario.name.removeprefix("robotarium-") + ".py",
        "robots": setup.number_of_robots, "steps": controller.steps, "max_steps": max_steps, "ended": ended,
        "scale": arena.scale, "arena_m": [arena.width, arena.height],
        "robotarium_arena_m": [g.BOUNDARIES[2], g.BOUNDARIES[3]],
        "time_step_s": g.TIME_STEP, "control_period_s": 1.0 / cam.fps,
        "clock": clock_used, "pace": pace, "sim_in_real_time": setup.sim_in_real_time,
        "show_figure": setup.show_figure,
        "initial_conditions": ("where the robots stood" if hardware else
                               "given by the script" if setup.initial_given else
                               "drawn as the Robotarium draws them (numpy seeded with the run's seed)"),
        "epuck_top_speed_m_s": scenario.limits.max_speed,
        "epuck_top_speed_robotarium_m_s": scenario.limits.max_speed / arena.scale,
        **saturation(data, scenario),
        "delays": delays,
        "command_delay_range_s": ([min(d["min"] for d in all_delays), max(d["max"] for d in all_delays)]
                                  if all_delays else None),
        "checks_seen": seen.as_dict(), "checks_seen_lines": seen.lines(),
        "checks_true": truth_checks.as_dict() if truth_checks is not None else None,
        "checks_true_lines": truth_checks.lines() if truth_checks is not None else None,
    }
    return section


def _percent(fraction) -> float | None:
    return None if fraction is None else 100 * fraction


def _f(value, digits: int = 3) -> str:
    return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) else f"{value:.{digits}f}"


def section_markdown(s: dict) -> list[str]:
    d = s["delays"]
    age = d["pose_age_s"]
    lines = [f"# Robotarium script {s['script']} on E-pucks", "",
             f"- {s['robots']} robots, {s['steps']} steps (`step()` calls) of {s['control_period_s'] * 1000:.1f} ms "
             f"(the Robotarium's time_step is {s['time_step_s'] * 1000:.0f} ms); ended: {s['ended']}.",
             f"- Arena: the Robotarium's {s['robotarium_arena_m'][0]:g} m x {s['robotarium_arena_m'][1]:g} m mapped to "
             f"{s['arena_m'][0]:g} m x {s['arena_m'][1]:g} m, **scale {s['scale']:g}** (positions and linear speeds "
             "times the scale; headings and turn rates kept).",
             f"- Clock: {s['clock']} (pace '{s['pace']}', the script's sim_in_real_time = {s['sim_in_real_time']}); "
             f"initial conditions: {s['initial_conditions']}.",
             f"- E-puck top speed {s['epuck_top_speed_m_s'] * 100:.2f} cm/s = {s['epuck_top_speed_robotarium_m_s']:.3f} "
             f"m/s in the Robotarium's units (its limit: {g.MAX_LINEAR_VELOCITY} m/s); inputs saturated by the "
             f"wheels in {_f(_percent(s['saturated_fraction']), 1)} % of the commands.",
             ] + ([f"- For the script, NumPy names removed in NumPy 2 were put back: "
                   f"{', '.join(s['numpy_aliases_restored'])}."] if s.get("numpy_aliases_restored") else []) + [
             "", "## Delays the script ran with", "",
             f"- `get_poses()` returned poses {_f(age.get('median'))} s old (median; {_f(age.get('min'))}-"
             f"{_f(age.get('max'))} s) when the script got them: camera exposure {d['camera_exposure_s'] * 1000:g} ms, "
             f"latency {d['camera_latency_s'] * 1000:g} ms (jitter {d['camera_latency_jitter_s'] * 1000:g} ms)"
             + (f", localisation and control {d['processing_s'] * 1000:g} ms" if d["processing_s"] is not None else "")
             + ".",
             f"- Delay added on purpose: {d['added_s']:g} s. Radio latency per robot (sequential sends): "
             + ", ".join(f"{x * 1000:g}" for x in d["link_latency_s"]) + f" ms (jitter {d['link_jitter_s'] * 1000:g} ms).",
             "- From a frame's exposure to each robot applying the inputs computed from it:", "",
             "| robot | median (s) | min | max |", "|---|---|---|---|"]
    for r in d["command_delay_s"]:
        lines.append(f"| {r['robot']} | {_f(r.get('median'))} | {_f(r.get('min'))} | {_f(r.get('max'))} |")
    lines += ["", "## The Robotarium's end-of-script checks", "",
              "On the poses the script was given (what its `call_at_scripts_end()` prints):", ""]
    lines += [f"    {line}" for line in s["checks_seen_lines"]]
    if s["checks_true_lines"] is not None:
        lines += ["", "On the robots' true poses at the same frames (emulation):", ""]
        lines += [f"    {line}" for line in s["checks_true_lines"]]
    if s.get("figure"):
        lines += ["", f"![paths]({s['figure']})"]
    return lines + [""]


def loop_markdown(report: dict) -> list[str]:
    """The loop's own report without its formation section (the scenario's formation is not the
    script's)."""
    from testbed.loop.report import report_markdown

    text = report_markdown(report)
    head, _, rest = text.partition("## Formation")
    _, _, rest = rest.partition("## Delays and limits per robot")
    body = head.replace("# Run report:", "# The loop:", 1) + ("## Delays and limits per robot" + rest if rest else "")
    return body.splitlines()


def paths_figure(result, controller, arena: g.ArenaMap, path, title: str, hardware: bool) -> None:
    """The paths in the Robotarium's coordinates: true (line, emulation) and as the script saw them (dots)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from testbed.loop.figures import robot_colour

    fig, ax = plt.subplots(figsize=(8, 5.4))
    b = g.BOUNDARIES
    ax.add_patch(Rectangle(b[:2], b[2], b[3], fill=False, color="k", lw=1.2))
    n = 0
    if controller.poses:
        seen = np.stack(controller.poses)  # (steps, 3, N)
        n = seen.shape[2]
        for i in range(n):
            ax.plot(seen[:, 0, i], seen[:, 1, i], ".", ms=1.5, color=robot_colour(i), alpha=0.6)
            ax.plot(seen[0, 0, i], seen[0, 1, i], "o", mfc="none", color=robot_colour(i))
            ax.plot(seen[-1, 0, i], seen[-1, 1, i], "s", color=robot_colour(i), ms=5)
    truth = result.log.table("truth")
    if not hardware and len(truth):
        poses = truth[:, 1:].reshape(len(truth), -1, 3)
        for i in range(poses.shape[1]):
            xy = poses[:, i, :2] / arena.scale
            ax.plot(xy[:, 0], xy[:, 1], "-", lw=0.8, color=robot_colour(i), label=f"robot {i + 1}")
    ax.set_aspect("equal")
    ax.set_xlim(b[0] - 0.1, b[0] + b[2] + 0.1)
    ax.set_ylim(b[1] - 0.1, b[1] + b[3] + 0.1)
    ax.set_xlabel("x (m, Robotarium)")
    ax.set_ylabel("y (m, Robotarium)")
    ax.set_title(title + ("\nline: true path; dots: get_poses(); circle: start, square: end" if not hardware
                          else "\ndots: get_poses(); circle: start, square: end"), fontsize=9)
    if 0 < n <= 12:
        ax.legend(fontsize=7, loc="upper right", ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def finish_report(result, scenario, controller, setup, arena: g.ArenaMap, *, clock_used: str, pace: str,
                  max_steps, hardware: bool, figures: bool, compat: list | None = None) -> dict:
    """Add the Robotarium section to the run's report (report.json's ``robotarium`` key, first in
    report.md) and draw ``figures/robotarium.png``; returns the whole report."""
    from testbed.loop.report import write_report

    report = result.report
    section = robotarium_section(result, scenario, controller, setup, arena, clock_used=clock_used, pace=pace,
                                 max_steps=max_steps, hardware=hardware)
    section["numpy_aliases_restored"] = list(compat or [])
    folder = result.folder
    if folder is not None and figures:
        (folder / "figures").mkdir(exist_ok=True)
        paths_figure(result, controller, arena, folder / "figures" / "robotarium.png",
                     f"{section['script']} on E-pucks (scale {arena.scale:g})", hardware)
        section["figure"] = "figures/robotarium.png"
    figures_made = report.get("figures") or {}
    if "error" in figures_made:  # the scenario's formation error: not the script's, so not shown
        (folder / figures_made.pop("error")).unlink(missing_ok=True)
    report["robotarium"] = section
    if folder is not None:
        write_report(folder, report)
        text = "\n".join(section_markdown(section) + loop_markdown(report)) + "\n"
        (folder / "report.md").write_text(text)
    return report
