"""Reproduce both robot experiments of the paper (Sec. V-C static square, Sec. V-D rotating
square) in closed-loop emulation, with the paper's numbers and ours side by side.

For each experiment: one full run folder with the paper-style figures, then the distribution
over seeded random placements (settling time against the bound and against the paper's 20 s,
RMS tracking error after 30 s), the baseline without predictor under the same delays, the
undirected variant, and (static) the predictor over the inherent delay alone. Writes
``reproduction.md`` and ``reproduction.json`` to the output folder.

    .venv/bin/python scripts/reproduce_experiments.py [--seeds 20] [--vision localiser|ideal] [--out runs/reproduction]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path

from testbed.loop.report import _finite
from testbed.loop.scenario import load_scenario
from testbed.loop.session import emulate

PAPER = {
    "static": {"bound_s": 34.5951, "reached_before_s": 20.0, "inherent_delay_s": [0.15, 0.195]},
    "rotating": {"bound_s": 34.5951, "tracking_before_s": 30.0, "period_s": 50.2655},
}


def runs(name: str, seeds: list[int], vision: str, overrides: dict | None = None) -> list[dict]:
    out = []
    for seed in seeds:
        s = load_scenario(name).with_overrides({**(overrides or {}), "seed": seed})
        report = emulate(s, None, vision=vision, robots="emulated", figures=False).report
        out.append(report)
        print(f"  {name} seed {seed}: settling {report['settling_time_s']:.2f} s, "
              f"RMS after {report['tracking_after_s']:g} s {report['rms_deviation_after_mm']:.1f} mm", flush=True)
    return out


def distribution(values: list[float]) -> dict:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return {"count": 0, "not_reached": len(values)}
    return {"count": len(finite), "not_reached": len(values) - len(finite), "min": min(finite),
            "median": statistics.median(finite), "max": max(finite), "values": values}


def summarise(reports: list[dict]) -> dict:
    settle = [r["settling_time_s"] for r in reports]
    delays = [rb["inherent_delay_s"] for r in reports for rb in r["robots"] if rb["inherent_delay_s"].get("count")]
    bound = reports[0].get("bound")
    return {
        "runs": len(reports),
        "settling_time_s": distribution(settle),
        "reached_before_bound": sum(1 for r in reports if r.get("reached_before_bound")),
        "reached_before_20s": sum(1 for s in settle if math.isfinite(s) and s <= 20.0),
        "bound_s": bound, "printed_theorem_bound_s": reports[0].get("printed_theorem_bound"),
        "rms_after_mm": distribution([r["rms_deviation_after_mm"] for r in reports]),
        "final_worst_pair_mm": distribution([r["final_worst_pair_error_mm"] for r in reports]),
        "inherent_delay_s": [min(d["min"] for d in delays), max(d["max"] for d in delays)] if delays else [None, None],
        "saturated_fraction": statistics.mean(r["saturated_fraction"] for r in reports),
        "collisions": sum(r["collisions"] for r in reports),
        "markers_lost": sum(r["markers_lost"] for r in reports),
        "wall_time_s": sum(r["wall_time_s"] for r in reports),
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
             f"- Total wall time {result['wall_time_s']:.0f} s."]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--vision", choices=("localiser", "ideal"), default="localiser")
    parser.add_argument("--out", default="runs/reproduction")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    seeds = list(range(1, args.seeds + 1))
    few = seeds[: max(3, args.seeds // 4)]
    folders = {}
    for key, name in (("static", "paper-static"), ("rotating", "paper-rotating")):
        folder = out / name
        emulate(load_scenario(name), folder, vision=args.vision, robots="emulated", figures=True)
        folders[key] = str(folder)
    result = {"vision": args.vision, "seeds": args.seeds, "paper": PAPER, "folders": folders}
    result["static"] = {
        "main": summarise(runs("paper-static", seeds, args.vision)),
        "baseline": summarise(runs("paper-static-baseline", few, args.vision)),
        "undirected": summarise(runs("paper-static-undirected", few, args.vision)),
        "inherent": summarise(runs("paper-static-inherent", few, args.vision)),
    }
    rot = {"duration": 45.0}
    result["rotating"] = {
        "main": summarise(runs("paper-rotating", seeds, args.vision, rot)),
        "baseline": summarise(runs("paper-rotating-baseline", few, args.vision, rot)),
        "undirected": summarise(runs("paper-rotating-undirected", few, args.vision, rot)),
    }
    result["wall_time_s"] = time.perf_counter() - wall0
    (out / "reproduction.json").write_text(json.dumps(_finite(result), indent=2) + "\n")
    (out / "reproduction.md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
