"""Reproduce both robot experiments of the paper (Sec. V-C static square, Sec. V-D rotating
square) in closed-loop emulation, with the paper's numbers and ours side by side.

For each experiment: one full run folder with the paper-style figures, then the distribution
over seeded random placements (settling time against the bound and against the paper's 20 s,
RMS tracking error after 30 s), the baseline without predictor under the same delays, the
undirected variant, and (static) the predictor over the inherent delay alone. Writes
``reproduction.md`` and ``reproduction.json`` to the output folder.

Every run is a point of one sweep (``testbed.sweep``) on a Dask cluster, a local one of worker
processes by default: the table, the resume and the summary figures of ``testbed sweep`` are in
``OUT/sweep``; rerunning the script skips the runs already there.

    python scripts/reproduce_experiments.py [--seeds 20] [--vision localiser|ideal] [--out runs/reproduction]
                                            [--workers N | --scheduler tcp://HOST:8786]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path

from testbed.jsonout import json_ready
from testbed.sweep.axes import parse_grid
from testbed.sweep.study import make_study

PAPER = {
    "static": {"bound_s": 34.5951, "reached_before_s": 20.0, "inherent_delay_s": [0.15, 0.195]},
    "rotating": {"bound_s": 34.5951, "tracking_before_s": 30.0, "period_s": 50.2655},
}


def studies(seeds: list[int], few: list[int], vision: str) -> list:
    """The reproduction's runs as sweep studies: the figure runs, then each experiment's main
    scenario over every seed and its variants over a few."""
    rot = {"duration": 45.0}
    return [
        make_study("paper-static", name="figures", vision=vision, robots="emulated", figures=True, seeds=(1,),
                   grid=[parse_grid("scenario", "paper-static,paper-rotating")]),
        make_study("paper-static", name="static-main", vision=vision, robots="emulated", seeds=seeds),
        make_study("paper-static", name="static-variants", vision=vision, robots="emulated", seeds=few, grid=[
            parse_grid("scenario", "paper-static-baseline,paper-static-undirected,paper-static-inherent")]),
        make_study("paper-rotating", name="rotating-main", vision=vision, robots="emulated", seeds=seeds, fixed=rot),
        make_study("paper-rotating", name="rotating-variants", vision=vision, robots="emulated", seeds=few, fixed=rot,
                   grid=[parse_grid("scenario", "paper-rotating-baseline,paper-rotating-undirected")]),
    ]


def print_row(row: dict) -> None:
    if row["status"] != "ok":
        print(f"  {row['scenario']} seed {row['seed']}: FAILED {row['error']}", flush=True)
        return
    print(f"  {row['scenario']} seed {row['seed']}: settling {row['settling_time_s']:.2f} s, "
          f"RMS after {row['tracking_after_s']:g} s {row['rms_deviation_after_mm']:.1f} mm", flush=True)


def distribution(values: list[float]) -> dict:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return {"count": 0, "not_reached": len(values)}
    return {"count": len(finite), "not_reached": len(values) - len(finite), "min": min(finite),
            "median": statistics.median(finite), "max": max(finite), "values": values}


def summarise(rows: list[dict]) -> dict:
    """The distribution over a group of runs, from their table rows (report scalars)."""
    ok = [r for r in rows if r["status"] == "ok"]
    settle = [r["settling_time_s"] for r in ok]
    delays = [(r[f"robots.{i}.inherent_delay_s.min"], r[f"robots.{i}.inherent_delay_s.max"]) for r in ok
              for i in range(1, 65) if r.get(f"robots.{i}.inherent_delay_s.count")]
    return {
        "runs": len(ok), "failed": len(rows) - len(ok),
        "settling_time_s": distribution(settle),
        "reached_before_bound": sum(1 for r in ok if r.get("reached_before_bound")),
        "reached_before_20s": sum(1 for s in settle if math.isfinite(s) and s <= 20.0),
        "bound_s": ok[0].get("bound") if ok else None,
        "printed_theorem_bound_s": ok[0].get("printed_theorem_bound") if ok else None,
        "rms_after_mm": distribution([r["rms_deviation_after_mm"] for r in ok]),
        "final_worst_pair_mm": distribution([r["final_worst_pair_error_mm"] for r in ok]),
        "inherent_delay_s": [min(d[0] for d in delays), max(d[1] for d in delays)] if delays else [None, None],
        "saturated_fraction": statistics.mean(r["saturated_fraction"] for r in ok) if ok else math.nan,
        "collisions": sum(r["collisions"] for r in ok),
        "markers_lost": sum(r["markers_lost"] for r in ok),
        "wall_time_s": sum(r["wall_time_s"] for r in ok),
    }


def fmt(value, digits=2, unit=""):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}{unit}"


def markdown(result: dict) -> str:
    st, ro = result["static"], result["rotating"]
    lines = ["# Reproduction of the paper's robot experiments (emulated)", "",
             f"Vision: {result['vision']}; robots: emulated E-pucks behind the serial driver; "
             f"{result['seeds']} seeded random placements per experiment; h = 0.5 s added on purpose, "
             "inherent delay from camera, processing and radio.", "",
             "## Static square (Sec. V-C, Figs. 10-12)", "",
             "| quantity | paper | ours |", "|---|---|---|",
             f"| settling-time bound (eq. 10 + h) | 34.5951 s | {fmt(st['main']['bound_s'], 4, ' s')} |",
             f"| Theorem 1 as printed | - | {fmt(st['main']['printed_theorem_bound_s'], 3, ' s')} |",
             f"| formation reached | before 20 s (one run) | median {fmt(st['main']['settling_time_s'].get('median'), 1, ' s')}, "
             f"range {fmt(st['main']['settling_time_s'].get('min'), 1)}-{fmt(st['main']['settling_time_s'].get('max'), 1, ' s')} |",
             f"| runs reached before the bound | - | {st['main']['reached_before_bound']} / {st['main']['runs']} |",
             f"| runs reached before 20 s | - | {st['main']['reached_before_20s']} / {st['main']['runs']} |",
             f"| final worst pairwise error | - | median {fmt(st['main']['final_worst_pair_mm'].get('median'), 1, ' mm')} |",
             f"| inherent loop delay | 0.15-0.195 s | {fmt(st['main']['inherent_delay_s'][0], 3)}-{fmt(st['main']['inherent_delay_s'][1], 3, ' s')} |",
             f"| commands in saturation | - | {fmt(100 * st['main']['saturated_fraction'], 0, ' %')} |",
             f"| baseline [25], same delays | (Sec. IV: fails) | reached in {st['baseline']['runs'] - st['baseline']['settling_time_s'].get('not_reached', 0)} / {st['baseline']['runs']} runs; "
             f"RMS after 20 s median {fmt(st['baseline']['rms_after_mm'].get('median'), 1, ' mm')} "
             f"(ours {fmt(st['main']['rms_after_mm'].get('median'), 1, ' mm')}) |",
             f"| undirected graph (eq. 5) | - | median {fmt(st['undirected']['settling_time_s'].get('median'), 1, ' s')} |",
             f"| predictor over the inherent delay alone (h = 0.17 s, no hold) | - | median "
             f"{fmt(st['inherent']['settling_time_s'].get('median'), 1, ' s')} |",
             "", "## Rotating square (Sec. V-D, Figs. 13-15)", "",
             "| quantity | paper | ours |", "|---|---|---|",
             f"| settling-time bound | 34.5951 s (reported) | {fmt(ro['main']['bound_s'], 2, ' s')} (alpha = beta = 1 halves it) |",
             f"| tracking reached | before 30 s | median {fmt(ro['main']['settling_time_s'].get('median'), 1, ' s')} |",
             f"| RMS error after 30 s | - | median {fmt(ro['main']['rms_after_mm'].get('median'), 1, ' mm')}, "
             f"max {fmt(ro['main']['rms_after_mm'].get('max'), 1, ' mm')} |",
             f"| baseline [25] RMS after 30 s | - | median {fmt(ro['baseline']['rms_after_mm'].get('median'), 1, ' mm')} |",
             f"| undirected RMS after 30 s | - | median {fmt(ro['undirected']['rms_after_mm'].get('median'), 1, ' mm')} |",
             "", "## Notes", "",
             "- The paper reports 34.5951 s for the rotating experiment too; with its alpha = beta = 1 the "
             "formula gives about 17.6 s (see docs/control.md).",
             "- The paper shows one run per experiment; the distribution here is over seeded random placements.",
             "- Settling is measured on the robots' true control points (every pairwise error within 1 cm "
             "until the end of the run); the controller only ever saw the detections.",
             f"- Full runs with figures: {result['folders']['static']} and {result['folders']['rotating']}.",
             f"- Total wall time {result['wall_time_s']:.0f} s; every run is a point of the sweep in "
             f"{Path(result['folders']['static']).parent.parent} (table, summary figures).",]
    return "\n".join(lines) + "\n"


def main() -> None:
    from testbed.sweep.execute import run_sweep, tasks_of
    from testbed.sweep.study import base_scenarios
    from testbed.sweep.summary import write_summary
    from testbed.sweep.table import read_results

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--vision", choices=("localiser", "ideal"), default="localiser")
    parser.add_argument("--out", default="runs/reproduction")
    parser.add_argument("--workers", type=int, help="worker processes (default one per core; 0: in this process)")
    parser.add_argument("--scheduler", help="a running Dask scheduler, tcp://HOST:8786")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    seeds = list(range(1, args.seeds + 1))
    few = seeds[: max(3, args.seeds // 4)]
    parts = studies(seeds, few, args.vision)
    folder = out / "sweep"
    run_sweep(parts, folder, workers=args.workers, scheduler=args.scheduler, on_row=print_row,
              progress=False)
    write_summary(folder)
    # the rows of this run's points (a folder may hold more from earlier runs with other seeds)
    wanted = {task["point_id"] for study in parts
              for task in tasks_of(study, folder, base_scenarios(study), set())}
    ids = {}
    for row in read_results(folder).to_pylist():
        if row["point_id"] in wanted:
            ids.setdefault((row["study"], row["scenario"]), []).append(row)

    def group(study: str, scenario: str) -> list[dict]:
        return sorted(ids.get((study, scenario), []), key=lambda r: r["seed"])

    folders = {key: str(folder / "runs" / group("figures", name)[0]["point_id"])
               for key, name in (("static", "paper-static"), ("rotating", "paper-rotating"))}
    result = {"vision": args.vision, "seeds": args.seeds, "paper": PAPER, "folders": folders}
    result["static"] = {
        "main": summarise(group("static-main", "paper-static")),
        "baseline": summarise(group("static-variants", "paper-static-baseline")),
        "undirected": summarise(group("static-variants", "paper-static-undirected")),
        "inherent": summarise(group("static-variants", "paper-static-inherent")),
    }
    result["rotating"] = {
        "main": summarise(group("rotating-main", "paper-rotating")),
        "baseline": summarise(group("rotating-variants", "paper-rotating-baseline")),
        "undirected": summarise(group("rotating-variants", "paper-rotating-undirected")),
    }
    result["wall_time_s"] = time.perf_counter() - wall0
    (out / "reproduction.json").write_text(json.dumps(json_ready(result), indent=2, allow_nan=False) + "\n")
    (out / "reproduction.md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
