"""Summary of a sweep: ``report.md`` and figures, drawn from the results table alone.

- success rate (formation reached) and median settling time over each axis (line plots; a
  random axis is cut into bins of equal counts) and over the first two axes (heatmaps);
- the distribution of settling times against the settling-time bound (eq. 10 + h) and the
  paper's 20 s (Sec. V-C: the static square was reached before 20 s);
- per-axis sensitivity: how far success rate and median settling time move over the axis, and
  Spearman's rank correlation of settling time with a numeric axis (a run that never settles
  ranks above every settled one).

``testbed sweep --summarise FOLDER`` redraws all of it; nothing here runs an emulation.
"""

from __future__ import annotations

import json
import math
import statistics
from collections import Counter
from pathlib import Path

from testbed.errors import ConfigurationError
from testbed.sweep.table import RESULTS, read_results, rows as table_rows

#: The paper's static square was reached before 20 s (Sec. V-C).
PAPER_REACHED_BEFORE_S = 20.0
#: Bins of a random axis in the per-axis plots.
RANDOM_BINS = 6
#: Axes drawn in the per-axis figure.
MAX_AXES_PLOTTED = 6


def _num(value) -> float:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan


def _is_numeric(values) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values if v is not None)


def _stats(points: list[dict]) -> dict:
    """Success rate and settling times of a group of successful rows."""
    n = len(points)
    settle = [_num(p.get("settling_time_s")) for p in points]
    reached = [s for s, p in zip(settle, points) if p.get("reached") and math.isfinite(s)]
    return {"n": n, "reached": len(reached), "rate": len(reached) / n if n else math.nan,
            "median": statistics.median(reached) if reached else math.nan,
            "min": min(reached) if reached else math.nan, "max": max(reached) if reached else math.nan}


def _cell(value):
    """A grid value as the table holds it (scalars as they are, anything else as JSON text)."""
    return value if value is None or isinstance(value, (bool, int, float, str)) else json.dumps(value)


def _levels(key: str, points: list[dict], kind: str, defined: list | None = None) -> list[tuple]:
    """(label, x, rows) per level of an axis: each grid value, or bins of a random axis.
    Numeric levels go in increasing order, others in the order the sweep defines them
    (``defined``: the axis's values; the table's rows come in the order the points ran, the
    longest studies first), any value it does not name after them."""
    import numpy as np

    values = [p.get(key) for p in points]
    if kind == "random" and _is_numeric(values) and len(set(values)) > RANDOM_BINS:
        x = np.array([_num(v) for v in values])
        edges = np.unique(np.quantile(x, np.linspace(0, 1, RANDOM_BINS + 1)))
        index = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
        out = []
        for b in range(len(edges) - 1):
            members = [p for p, i in zip(points, index) if i == b]
            if members:
                centre = float(np.median([_num(p.get(key)) for p in members]))
                out.append((f"{edges[b]:.3g}-{edges[b + 1]:.3g}", centre, members))
        return out
    if _is_numeric(values):
        order = sorted(set(values), key=lambda v: (_num(v), str(v)))
    else:
        present = set(values)
        order = list(dict.fromkeys([*(v for v in map(_cell, defined or ()) if v in present), *values]))
    return [(f"{v:g}" if isinstance(v, float) else str(v), v, [p for p in points if p.get(key) == v]) for v in order]


def _spearman(key: str, points: list[dict]) -> float:
    from scipy.stats import spearmanr

    x = [_num(p.get(key)) for p in points]
    if len(points) < 3 or len(set(x)) < 2:
        return math.nan
    # a run that never settled ranks above every settled one
    y = [_num(p.get("settling_time_s")) if p.get("reached") else math.inf for p in points]
    finite_max = max([v for v in y if math.isfinite(v)], default=0.0)
    y = [v if math.isfinite(v) else finite_max + 1e6 for v in y]
    if len(set(y)) < 2:
        return math.nan
    return float(spearmanr(x, y).statistic)


def _merged_grids(parts: list[dict]) -> dict:
    """The grid axes of several studies: each key's values in the order the studies list them."""
    out: dict = {}
    for part in parts:
        for key, values in part.get("grid", {}).items():
            merged = out.setdefault(key, [])
            seen = {json.dumps(v, sort_keys=True, default=str) for v in merged}
            for value in values:
                text = json.dumps(value, sort_keys=True, default=str)
                if text not in seen:
                    seen.add(text)
                    merged.append(value)
    return out


def summarise_table(folder: Path) -> dict:
    """The numbers behind report.md: counts, settling times, per-axis levels and sensitivity."""
    table = read_results(folder)
    if not table.num_rows:
        raise ConfigurationError(f"{folder}: no results table ({RESULTS}); run the sweep first")
    meta = json.loads((folder / "sweep.json").read_text()) if (folder / "sweep.json").is_file() else {}
    parts = meta.get("studies", [meta])
    if len(parts) > 1:  # several studies in one table: their axes together, and the study as an axis
        meta = {**meta, "name": folder.name, "scenario": ", ".join(dict.fromkeys(p["scenario"] for p in parts)),
                "vision": parts[0].get("vision"), "robots": parts[0].get("robots"),
                "seeds": sorted({x for p in parts for x in p.get("seeds", [])}), "set": {},
                "grid": {"study": [p.get("name") for p in parts], **_merged_grids(parts)},
                "random": {k: v for p in parts for k, v in p.get("random", {}).items()}}
    axes = [(k, "grid") for k in meta.get("grid", {})] + [(k, "random") for k in meta.get("random", {})]
    axes = [(k, kind) for k, kind in axes if k in table.column_names]
    wanted = ["point_id", "status", "error", "study", "scenario", "seed", "settling_time_s", "reached", "bound",
              "reached_before_bound", "duration_s", "point_wall_s", "source_hash", "version", *(k for k, _ in axes)]
    rows = table_rows(table, wanted)
    ok = [r for r in rows if r.get("status") == "ok"]
    failed = [r for r in rows if r.get("status") != "ok"]
    bounds = [_num(r.get("bound")) for r in ok if math.isfinite(_num(r.get("bound")))]
    settle = [_num(r.get("settling_time_s")) for r in ok if r.get("reached")]
    per_axis = {}
    for key, kind in axes:
        levels = []
        for label, x, members in _levels(key, rows, kind, meta.get("grid", {}).get(key) if kind == "grid" else None):
            st = _stats([r for r in members if r.get("status") == "ok"])
            st["failed"] = sum(1 for r in members if r.get("status") != "ok")
            levels.append((label, x, st))
        rates = [s["rate"] for _, _, s in levels if s["n"]]
        medians = [s["median"] for _, _, s in levels if math.isfinite(s["median"])]
        per_axis[key] = {
            "kind": kind, "levels": levels,
            "rate_spread": (max(rates) - min(rates)) if rates else math.nan,
            "median_spread_s": (max(medians) - min(medians)) if medians else math.nan,
            "spearman": _spearman(key, ok) if _is_numeric([r.get(key) for r in ok]) else math.nan,
        }
    return {
        "meta": meta, "rows": rows, "ok": ok, "failed": failed, "axes": axes, "per_axis": per_axis,
        "overall": _stats(ok), "settle": settle,
        "bound": (min(bounds), statistics.median(bounds), max(bounds)) if bounds else None,
        "before_bound": sum(1 for r in ok if r.get("reached_before_bound")),
        "before_20s": sum(1 for s in settle if s <= PAPER_REACHED_BEFORE_S),
        "errors": Counter(str(r.get("error") or "unknown error") for r in failed),
        "versions": Counter(f"{r.get('version')} ({r.get('source_hash')})" for r in rows),
        "wall_s": sum(_num(r.get("point_wall_s")) for r in rows if math.isfinite(_num(r.get("point_wall_s")))),
    }


def _fmt(value, digits: int = 2, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}{unit}"


def _plot_axes(s: dict, path: Path) -> Path | None:
    import matplotlib.pyplot as plt

    keys = list(s["per_axis"])[:MAX_AXES_PLOTTED]
    if not keys:
        return None
    cols = min(3, len(keys))
    rows_ = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(rows_, cols, figsize=(5.2 * cols, 3.4 * rows_), squeeze=False)
    for ax in axes.flat[len(keys):]:
        ax.set_visible(False)
    for ax, key in zip(axes.flat, keys):
        levels = s["per_axis"][key]["levels"]
        numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for _, x, _ in levels)
        xs = [x for _, x, _ in levels] if numeric else list(range(len(levels)))
        rate = [100 * st["rate"] for _, _, st in levels]
        median = [st["median"] for _, _, st in levels]
        # categories (scenarios, laws) are not a sequence: markers only
        ax.plot(xs, rate, "o-" if numeric else "o", color="tab:blue", ms=4 if numeric else 6)
        ax.set_ylim(-5, 105)
        ax.set_ylabel("reached (%)", color="tab:blue")
        ax.set_xlabel(f"{key} ({s['per_axis'][key]['kind']})")
        if not numeric:
            ax.set_xticks(xs, [label for label, _, _ in levels], rotation=20, fontsize=8)
        ax2 = ax.twinx()
        ax2.plot(xs, median, "s--" if numeric else "s", color="tab:red", ms=4 if numeric else 6)
        ax2.set_ylabel("median settling time (s)", color="tab:red")
        finite = [m for m in median if math.isfinite(m)]
        top = max(finite + ([s["bound"][1]] if s["bound"] else []) + [1.0])
        ax2.set_ylim(0, 1.1 * top)
        if s["bound"]:
            ax2.axhline(s["bound"][1], color="tab:red", lw=0.7, ls=":")
        ax.grid(alpha=0.3)
    fig.suptitle("Success rate (blue) and median settling time of the runs that settled (red; dotted: bound)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_heatmap(s: dict, path: Path) -> Path | None:
    import matplotlib.pyplot as plt
    import numpy as np

    keys = list(s["per_axis"])
    if len(keys) < 2:
        return None
    kx, ky = keys[0], keys[1]
    lx = _levels(kx, s["ok"], s["per_axis"][kx]["kind"])
    ly = _levels(ky, s["ok"], s["per_axis"][ky]["kind"])
    rate = np.full((len(ly), len(lx)), np.nan)
    median = np.full_like(rate, np.nan)
    for j, (_, _, mx) in enumerate(lx):
        ids = {id(r) for r in mx}
        for i, (_, _, my) in enumerate(ly):
            st = _stats([r for r in my if id(r) in ids])
            if st["n"]:
                rate[i, j], median[i, j] = 100 * st["rate"], st["median"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.9))
    for ax, grid, title, cmap, vmin, vmax in (
            (axes[0], rate, "reached (%)", "viridis", 0, 100),
            (axes[1], median, "median settling time (s)", "magma_r", None, None)):
        mesh = ax.imshow(grid, origin="lower", aspect="auto", cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
        ax.set_xticks(range(len(lx)), [label for label, _, _ in lx], rotation=30, fontsize=8)
        ax.set_yticks(range(len(ly)), [label for label, _, _ in ly], fontsize=8)
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        ax.set_title(title, fontsize=10)
        for i in range(grid.shape[0]):
            for j in range(grid.shape[1]):
                if np.isfinite(grid[i, j]):
                    # text in the colour that stands out from the cell's
                    r, g, b, _ = mesh.cmap(mesh.norm(grid[i, j]))
                    ax.text(j, i, f"{grid[i, j]:.0f}" if title.startswith("reached") else f"{grid[i, j]:.1f}",
                            ha="center", va="center", fontsize=7,
                            color="k" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "w")
        fig.colorbar(mesh, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_settling(s: dict, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    settle = s["settle"]
    not_reached = s["overall"]["n"] - s["overall"]["reached"]
    top = max(settle + [PAPER_REACHED_BEFORE_S] + ([s["bound"][2]] if s["bound"] else []))
    if settle:
        ax.hist(settle, bins=min(40, max(8, len(settle) // 5)), range=(0, top * 1.05), color="tab:blue",
                alpha=0.8, label=f"settled ({len(settle)})")
    ax.axvline(PAPER_REACHED_BEFORE_S, color="k", ls="--", lw=1, label="paper: reached before 20 s")
    if s["bound"]:
        lo, mid, hi = s["bound"]
        if hi - lo > 1e-6:
            ax.axvspan(lo, hi, color="tab:red", alpha=0.15, label=f"bound (eq. 10 + h): {lo:.1f}-{hi:.1f} s")
        ax.axvline(mid, color="tab:red", lw=1.2, label=f"bound (eq. 10 + h), median {mid:.2f} s")
    ax.set_xlabel("settling time (s): all pairwise errors within the tolerance to the end")
    ax.set_ylabel("runs")
    ax.set_title(f"{s['overall']['reached']} of {s['overall']['n']} runs settled; {not_reached} did not",
                 fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_sensitivity(s: dict, path: Path) -> Path | None:
    import matplotlib.pyplot as plt

    keys = list(s["per_axis"])
    if not keys:
        return None
    data = s["per_axis"]
    fig, axes = plt.subplots(1, 3, figsize=(12, 0.5 * len(keys) + 2.0), sharey=True)
    for ax, field, label, scale in ((axes[0], "rate_spread", "spread of success rate over the axis (points)", 100),
                                    (axes[1], "median_spread_s", "spread of median settling time (s)", 1),
                                    (axes[2], "spearman", "Spearman rho, settling time vs axis", 1)):
        values = [scale * data[k][field] if math.isfinite(data[k][field]) else 0.0 for k in keys]
        ax.barh(range(len(keys)), values, color="tab:purple" if field != "spearman" else
                ["tab:red" if v > 0 else "tab:green" for v in values])
        ax.set_yticks(range(len(keys)), keys, fontsize=8)
        ax.set_xlabel(label, fontsize=8)
        ax.grid(alpha=0.3, axis="x")
    axes[2].set_xlim(-1, 1)
    axes[2].axvline(0, color="k", lw=0.6)
    fig.suptitle("Per-axis sensitivity (rho > 0: larger values settle later)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _markdown(s: dict, figures: list[Path]) -> str:
    meta, o = s["meta"], s["overall"]
    lines = [f"# Sweep: {meta.get('name') or meta.get('scenario', '')}", ""]
    if meta.get("description"):
        lines += [meta["description"], ""]
    axes_text = ", ".join(f"`{k}` ({kind})" for k, kind in s["axes"]) or "none (seeds only)"
    lines += [f"Scenario `{meta.get('scenario', '?')}`, vision {meta.get('vision', '?')}, robots {meta.get('robots', '?')}; "
              f"axes: {axes_text}; seeds: {len(meta.get('seeds', [])) or '?'}; fixed: "
              + (", ".join(f"`{k} = {v}`" for k, v in meta.get("set", {}).items()) or "none") + ".", "",
              "| quantity | value |", "|---|---|",
              f"| points in the table | {len(s['rows'])} (ran: {len(s['ok'])}, failed: {len(s['failed'])}) |",
              f"| formation reached | {o['reached']} / {o['n']} ({_fmt(100 * o['rate'], 0, ' %')}) |",
              f"| settling time of those reached | median {_fmt(o['median'], 2, ' s')}, range "
              + (f"{_fmt(o['min'], 2)}-{_fmt(o['max'], 2, ' s')} |" if o["reached"] else "- |")]
    if s["bound"]:
        lines.append(f"| settling-time bound (eq. 10 + h) | {_fmt(s['bound'][1], 2, ' s')}"
                     + (f" (range {_fmt(s['bound'][0], 2)}-{_fmt(s['bound'][2], 2, ' s')})"
                        if s["bound"][2] - s["bound"][0] > 1e-6 else "") + " |")
        lines.append(f"| reached before the bound | {s['before_bound']} / {o['n']} |")
    lines += [f"| reached before 20 s (the paper's run) | {s['before_20s']} / {o['n']} |",
              f"| worker time of all points | {_fmt(s['wall_s'], 0, ' s')} |", ""]
    for key, data in s["per_axis"].items():
        lines += [f"## `{key}`", "", "| value | runs | failed | reached | median settling (s) | range (s) |",
                  "|---|---|---|---|---|---|"]
        for label, _, st in data["levels"]:
            span = f"{_fmt(st['min'])}-{_fmt(st['max'])}" if st["reached"] else "-"
            lines.append(f"| {label} | {st['n']} | {st['failed']} | {st['reached']} ({_fmt(100 * st['rate'], 0, ' %')}) | "
                         f"{_fmt(st['median'])} | {span} |")
        lines.append("")
    if s["per_axis"]:
        lines += ["## Sensitivity", "",
                  "Spread: largest minus smallest over the axis's values (bins for a random axis). Spearman's rho "
                  "ranks settling time against the axis value, a run that never settled above every other.", "",
                  "| axis | success-rate spread | median-settling spread | Spearman rho |", "|---|---|---|---|"]
        for key, data in sorted(s["per_axis"].items(), key=lambda kv: -abs(kv[1]["median_spread_s"])
                                if math.isfinite(kv[1]["median_spread_s"]) else 0):
            lines.append(f"| `{key}` | {_fmt(100 * data['rate_spread'], 0, ' points')} | "
                         f"{_fmt(data['median_spread_s'], 2, ' s')} | {_fmt(data['spearman'], 2)} |")
        lines.append("")
    if s["failed"]:
        lines += ["## Failed points", "", "| count | error |", "|---|---|"]
        lines += [f"| {n} | {err.replace('|', '/')[:300]} |" for err, n in s["errors"].most_common(10)]
        lines.append("")
    lines += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures]
    lines += ["", "Code: " + "; ".join(f"{v} ({n} rows)" for v, n in s["versions"].items()) + ".",
              "Redraw with `testbed sweep --summarise FOLDER`."]
    return "\n".join(lines) + "\n"


def write_summary(folder: str | Path) -> list[Path]:
    """Write report.md and the figures into the sweep folder; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigurationError(f"no sweep folder {folder}: give the folder a sweep wrote (it holds {RESULTS})")
    s = summarise_table(folder)
    figures = [p for p in (_plot_axes(s, folder / "summary_axes.png"),
                           _plot_heatmap(s, folder / "summary_heatmap.png"),
                           _plot_settling(s, folder / "summary_settling.png"),
                           _plot_sensitivity(s, folder / "summary_sensitivity.png")) if p is not None]
    report = folder / "report.md"
    report.write_text(_markdown(s, figures))
    return [report, *figures]
