#!/usr/bin/env python3
"""Where does the fixed-time guarantee hold? Settling time against initial-condition scale and
delay uncertainty, for the three implementations of the predictor's integral term.

Section IV's network (Fig. 2, alpha = beta = 4, m = 7, n = 9, h = 0.3) from random starts whose
spread is 1e-2 .. 1e4 times that of the paper's case 1, with dh_i = A sin(i t) for several A.
Every (integral, A) pair is one batched simulation whose columns are independent runs.

Every pair, and every section count of the last table, is one task on the machinery of
``testbed sweep`` (a local Dask cluster of worker processes by default, ``--scheduler`` for a
running one, ``--workers 0`` in this process); the numbers do not depend on where a task runs.

Writes ``study.md``, ``study.json`` and figures into ``--out`` (default ``runs/study``); the
committed copies live in ``docs/study-fixed-time.md`` and ``docs/figures/``.

    python scripts/study_fixed_time.py            # full map, a few minutes on 2 cores
    python scripts/study_fixed_time.py --quick    # coarse map, under a minute
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from testbed.control import bounds, graphs, paper, plant, simulation


def acceleration_bound(result: simulation.SimulationResult) -> np.ndarray:
    """Measured R2 of Assumption 2 per column: the largest |d u / dt| of the computed input (d,).

    With held inputs the state's acceleration is this input rate, so R1 * R2 is the size of the
    uncertain term of eq. 4 that gamma would have to dominate (Lemma 5).
    """
    with np.errstate(invalid="ignore", over="ignore"):
        du = np.diff(result.u, axis=0) / np.diff(result.t)[:, None, None]
        return np.nanmax(np.abs(du), axis=(0, 1))


def uncertain_term_peak(result: simulation.SimulationResult, amplitude: float) -> np.ndarray:
    """Largest |u~_i(t)| = |u_i(t - h - dh_i(t)) - u_i(t - h)| of eq. 4 over the run, per column (d,)."""
    dt = result.info["dt"]
    n_steps, n_robots, _ = result.u.shape
    k = np.arange(n_steps)[:, None]
    delays = plant.DelayModel(paper.SEC4_H, amplitude).delays(result.t, n_robots)
    late = np.clip(k - np.floor(delays / dt + 1e-9).astype(int), 0, n_steps - 1)
    nominal = np.clip(k - int(round(paper.SEC4_H / dt)), 0, n_steps - 1)
    robots = np.arange(n_robots)
    with np.errstate(invalid="ignore", over="ignore"):
        diff = result.u[late, robots] - result.u[np.broadcast_to(nominal, late.shape), robots]
        return np.nanmax(np.abs(diff), axis=(0, 1))


def pair_rows(item: dict) -> dict:
    """One (integral, A) pair: a batched simulation whose columns are independent runs, reduced
    to one row per scale. A task of the sweep machinery (runs on a Dask worker)."""
    t0 = time.perf_counter()
    lap = graphs.laplacian(graphs.paper_graph_fig2())
    law = paper.section4_protocol()
    integral, amplitude, x0, scales = item["integral"], item["amplitude"], item["x0"], item["scales"]
    scale_of_column = np.repeat(scales, item["repeats"])
    t_max = item["t_max"]
    result = simulation.simulate(lap, law, x0, item["duration"], item["dt"], plant.DelayModel(paper.SEC4_H, amplitude),
                                 integral=integral, independent_columns=True)
    settle = result.column_settling_times(item["tolerance"])
    r2 = acceleration_bound(result)
    u_tilde = uncertain_term_peak(result, amplitude)
    spread0 = x0.max(axis=0) - x0.min(axis=0)
    diverged = ~np.isnan(result.info["diverged_at"])
    rows = []
    for s in scales:
        cols = scale_of_column == s
        finite = settle[cols][np.isfinite(settle[cols])]
        rows.append({
            "integral": integral, "amplitude": amplitude, "scale": float(s),
            "settling_max": float(settle[cols].max()) if np.isfinite(settle[cols]).all() else None,
            "settling_median": float(np.median(finite)) if len(finite) else None,
            "under_bound": int(np.sum(settle[cols] < t_max)),
            "diverged": int(diverged[cols].sum()), "runs": int(cols.sum()),
            "r1_r2": float(amplitude * np.nanmax(r2[cols])) if amplitude else 0.0,
            "final_error": float(np.nanmax(result.coordinate_errors()[-1][cols])),
            "uncertain_term_relative": float(np.nanmax(u_tilde[cols] / spread0[cols])),
        })
    return {"rows": rows, "diverged": int(diverged.sum()), "elapsed_s": time.perf_counter() - t0}


def run(args) -> dict:
    """Every (integral, A) pair as one task on the sweep's Dask machinery (``--workers``,
    ``--scheduler``; ``--workers 0`` in this process), rows in the order of the pairs."""
    from testbed.sweep.execute import cluster_map

    lap = graphs.laplacian(graphs.paper_graph_fig2())
    t_max = bounds.settling_time_bound(4, 4, 7, 9, 6, graphs.algebraic_connectivity(lap), paper.SEC4_H)
    scales = np.logspace(-2, 4, args.scales)
    x0 = np.concatenate([paper.random_initial_conditions(s, s, args.repeats, seed=args.seed + i)
                         for i, s in enumerate(scales)], axis=1)
    items = [{"index": i, "integral": integral, "amplitude": amplitude, "x0": x0, "scales": scales,
              "repeats": args.repeats, "t_max": t_max, "duration": args.duration, "dt": args.dt,
              "tolerance": args.tolerance}
             for i, (integral, amplitude) in enumerate((g, a) for g in args.integrals for a in args.amplitudes)]
    started = time.perf_counter()
    by_index = {}
    with cluster_map(pair_rows, items, workers=args.workers, scheduler=args.scheduler) as results:
        for item, result, _ in results:
            if result.get("status") == "error":
                raise SystemExit(f"integral={item['integral']} A={item['amplitude']} failed: {result['error']}")
            by_index[item["index"]] = result
            under = sum(r["under_bound"] for r in result["rows"])
            print(f"[{len(by_index)}/{len(items)}] integral={item['integral']:5s} dh amplitude={item['amplitude']:<5g} "
                  f"under bound {under}/{x0.shape[1]}, diverged {result['diverged']}  ({result['elapsed_s']:.1f} s)",
                  flush=True)
    rows = [row for i in range(len(items)) for row in by_index[i]["rows"]]
    return {"t_max": t_max, "tolerance": args.tolerance, "duration": args.duration, "dt": args.dt,
            "repeats": args.repeats, "scales": scales.tolist(), "rows": rows,
            "elapsed_s": time.perf_counter() - started}


def section_row(item: dict) -> dict:
    """Zhong's chain with one section count on the shared random starts (a sweep task)."""
    t0 = time.perf_counter()
    lap = graphs.laplacian(graphs.paper_graph_fig2())
    law = paper.section4_protocol()
    x0, sections, t_max = item["x0"], item["sections"], item["t_max"]
    result = simulation.simulate(lap, law, x0, item["duration"], item["dt"],
                                 plant.DelayModel(paper.SEC4_H, paper.SEC4_DELAY_AMPLITUDE), integral="zhong",
                                 sections=sections, independent_columns=True)
    settle = result.column_settling_times(item["tolerance"])
    tail = result.coordinate_errors()[result.t >= result.t[-1] - paper.RESIDUAL_WINDOW]
    return {"sections": sections, "tau_ms": 1e3 * paper.SEC4_H / sections,
            "over_bound": int(np.sum(~(settle < t_max))), "starts": int(x0.shape[1]),
            "worst": float(settle.max()), "median": float(np.median(settle)),
            "residual": float(np.nanmax(tail)), "elapsed_s": time.perf_counter() - t0}


def sections_sweep(args, t_max: float) -> list[dict]:
    """Zhong's chain with several section counts on 100 random starts up to 10x case 1, A = 0.05."""
    from testbed.sweep.execute import cluster_map

    x0 = paper.random_initial_conditions(0.1, 10, args.sweep_starts, seed=args.seed + 1000)
    items = [{"sections": n, "x0": x0, "t_max": t_max, "duration": args.duration, "dt": args.dt,
              "tolerance": args.tolerance} for n in args.sections]
    found = {}
    with cluster_map(section_row, items, workers=args.workers, scheduler=args.scheduler) as results:
        for item, row, _ in results:
            if row.get("status") == "error":
                raise SystemExit(f"sections={item['sections']} failed: {row['error']}")
            found[item["sections"]] = row
            print(f"sections={row['sections']:4d}: over Tmax {row['over_bound']}/{row['starts']}, worst "
                  f"{row['worst']:.2f} s ({row.pop('elapsed_s'):.1f} s)", flush=True)
    return [found[n] for n in args.sections]


def verdict(row: dict, t_max: float) -> str:
    """Table cell: worst settling time, '*' when over Tmax, 'not settled (final error)', or 'diverged'."""
    if row["diverged"]:
        return f"diverged ({row['diverged']}/{row['runs']})"
    if row["settling_max"] is None:
        return f"not settled ({row['final_error']:.2g})"
    mark = "" if row["under_bound"] == row["runs"] else "*"
    return f"{row['settling_max']:.2f}{mark}"


def write(study: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    t_max = study["t_max"]
    rows = study["rows"]
    integrals = list(dict.fromkeys(r["integral"] for r in rows))
    amplitudes = list(dict.fromkeys(r["amplitude"] for r in rows))
    scales = study["scales"]
    files = []

    fig, axes = plt.subplots(1, len(integrals), figsize=(4.6 * len(integrals), 3.8), sharey=True, squeeze=False)
    for ax, integral in zip(axes[0], integrals):
        grid = np.full((len(amplitudes), len(scales)), np.nan)
        for r in rows:
            if r["integral"] != integral:
                continue
            i, j = amplitudes.index(r["amplitude"]), scales.index(r["scale"])
            grid[i, j] = (r["settling_max"] / t_max) if (r["settling_max"] is not None and not r["diverged"]) else np.nan
        mesh = ax.imshow(grid, aspect="auto", origin="lower", cmap="viridis", vmin=0, vmax=2, interpolation="nearest",
                         extent=(np.log10(scales[0]), np.log10(scales[-1]), -0.5, len(amplitudes) - 0.5))
        bad = np.isnan(grid)
        step = (np.log10(scales[-1]) - np.log10(scales[0])) / max(1, len(scales) - 1)
        for i, j in zip(*np.nonzero(bad)):
            ax.add_patch(plt.Rectangle((np.log10(scales[j]) - step / 2, i - 0.5), step, 1, color="#d62728", alpha=0.85))
        over = (grid > 1)
        for i, j in zip(*np.nonzero(over)):
            ax.text(np.log10(scales[j]), i, "x", ha="center", va="center", color="w", fontsize=7)
        ax.set_yticks(range(len(amplitudes)))
        ax.set_yticklabels([f"{a:g}" for a in amplitudes])
        ax.set_xlabel("log10(initial spread / paper case 1)")
        ax.set_title(f"integral '{integral}'", fontsize=10)
    axes[0][0].set_ylabel("delay uncertainty A (s), dh_i = A sin(i t)")
    fig.colorbar(mesh, ax=axes[0].tolist(), label="worst settling time / Tmax (x: over Tmax; red: not settled or diverged)")
    fig.suptitle(f"Section IV network: where settling stays under Tmax = {t_max:.2f} s", fontsize=10)
    path = out / "study_settling_map.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    files.append(path)

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for integral in integrals:
        sel = [r for r in rows if r["integral"] == integral and r["amplitude"] == paper.SEC4_DELAY_AMPLITUDE]
        if not sel:
            continue
        x = [r["scale"] for r in sel]
        y = [r["settling_max"] if (r["settling_max"] is not None and not r["diverged"]) else np.nan for r in sel]
        ax1.semilogx(x, y, "o-", label=integral, ms=3)
        ax2.loglog(x, [max(r["uncertain_term_relative"], 1e-12) for r in sel], "o-", label=integral, ms=3)
    ax1.axhline(t_max, color="k", ls="--", lw=0.8, label="Tmax")
    ax1.set_xlabel("initial spread / paper case 1")
    ax1.set_ylabel("worst settling time (s); gap = diverged")
    ax1.set_title("Paper's delays dh_i = 0.05 sin(i t)", fontsize=10)
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3, which="both")
    ax2.set_xlabel("initial spread / paper case 1")
    ax2.set_ylabel("peak |u~| / initial spread (1/s)")
    ax2.set_title("Uncertain term of eq. 4 outgrows the state", fontsize=10)
    ax2.grid(alpha=0.3, which="both")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    path = out / "study_scale_paper_delays.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)

    lines = ["# Where the fixed-time guarantee holds", "",
             f"Section IV's network, Tmax = {t_max:.3f} s (proof's form). Settling: the last time the largest "
             f"pairwise error exceeds {study['tolerance']:g}; {study['repeats']} random starts per scale, "
             f"{study['duration']:g} s at {study['dt'] * 1e3:g} ms steps. Each cell: the worst settling time in s, "
             "`*` when some start settled after Tmax, `not settled (final error)` when some start was still "
             "above the tolerance at the end, `diverged` when the states passed 1e12. Scale: the initial "
             "spread over that of the paper's case 1; A: the delay uncertainty in dh_i = A sin(i t).",
             "", "Generated by `python scripts/study_fixed_time.py`.", ""]
    for integral in integrals:
        lines += [f"## integral '{integral}'", "",
                  "| scale \\ A (s) | " + " | ".join(f"{a:g}" for a in amplitudes) + " |",
                  "|---" * (len(amplitudes) + 1) + "|"]
        for s in scales:
            cells = [verdict(r, t_max) for a in amplitudes for r in rows
                     if r["integral"] == integral and r["amplitude"] == a and r["scale"] == s]
            lines.append(f"| {s:.3g} | " + " | ".join(cells) + " |")
        lines.append("")
    if study.get("sections_sweep"):
        lines += ["## Sections of Zhong's chain", "",
                  f"{study['sections_sweep'][0]['starts']} random starts between 0.1 and 10 times case 1, "
                  "dh_i = 0.05 sin(i t).", "",
                  "| sections | tau = h/N (ms) | starts over Tmax | worst (s) | median (s) | residual |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {r['sections']} | {r['tau_ms']:.1f} | {r['over_bound']}/{r['starts']} | {r['worst']:.2f} | "
                  f"{r['median']:.2f} | {r['residual']:.1e} |" for r in study["sections_sweep"]]
        lines.append("")
    path = out / "study.md"
    path.write_text("\n".join(lines) + "\n")
    files.append(path)
    path = out / "study.json"
    path.write_text(json.dumps(study, indent=1))
    files.append(path)
    return files


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("runs/study"))
    parser.add_argument("--quick", action="store_true", help="coarse grid: 7 scales, 3 starts each, 3 amplitudes")
    parser.add_argument("--scales", type=int, default=19, help="log-spaced scales from 1e-2 to 1e4")
    parser.add_argument("--repeats", type=int, default=6, help="random starts per scale")
    parser.add_argument("--amplitudes", default="0,0.01,0.02,0.05,0.1", help="delay uncertainties A, s")
    parser.add_argument("--integrals", default="zhong,exact,naive")
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--dt", type=float, default=1e-3)
    parser.add_argument("--tolerance", type=float, default=paper.DEFAULT_TOLERANCE)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sections", default="10,20,50,100,200",
                        help="section counts of Zhong's chain to compare (empty to skip)")
    parser.add_argument("--sweep-starts", type=int, default=100)
    parser.add_argument("--workers", type=int, help="Dask worker processes (default one per core; 0: in this "
                                                 "process, no Dask)")
    parser.add_argument("--scheduler", help="a running Dask scheduler, tcp://HOST:8786")
    args = parser.parse_args(argv)
    args.amplitudes = [float(a) for a in args.amplitudes.split(",")]
    args.integrals = [s.strip() for s in args.integrals.split(",")]
    args.sections = [int(v) for v in args.sections.split(",") if v.strip()]
    if args.quick:
        args.scales, args.repeats, args.amplitudes = 7, 3, [0.0, 0.05, 0.1]
        args.sections, args.sweep_starts = [20, 50], 20
    study = run(args)
    study["sections_sweep"] = sections_sweep(args, study["t_max"]) if args.sections else []
    files = write(study, args.out)
    print(f"done in {study['elapsed_s']:.0f} s; wrote " + ", ".join(map(str, files)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
