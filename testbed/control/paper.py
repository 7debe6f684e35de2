"""The paper's numbers, and the reproduction of its Section IV study and Section V bounds.

Every number the paper reports is kept here beside the code that recomputes it, so the report
can print them side by side. Where the paper contradicts itself the report says so
(see ``docs/control.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from testbed import jsonout
from testbed.control.bounds import (initial_condition_estimate, lemma2_bound, printed_theorem_bound,
                                    settling_time_bound)
from testbed.control.graphs import (algebraic_connectivity, laplacian, laplacian_eigenvalues,
                                    mirror_laplacian, paper_graph_fig2, paper_graph_fig9)
from testbed.control.plant import DelayModel
from testbed.control.predictor import DEFAULT_SECTIONS
from testbed.control.protocols import FixedTimeProtocol
from testbed.control.simulation import SimulationResult, simulate

# --- Section IV as printed ------------------------------------------------------------------
SEC4_ALPHA = SEC4_BETA = 4.0
SEC4_M, SEC4_N = 7, 9
SEC4_H = 0.3
SEC4_DELAY_AMPLITUDE = 0.05  # dh_i = 0.05 sin(i t); the Fig. 5-6 captions drop the 0.05
SEC4_BASELINE_H = 0.03
SEC4_X0 = np.array([10.0, -20.0, -3.0, 9.0, 4.0, -30.0])
SEC4_INITIAL_CONDITIONS = {"case 1": SEC4_X0, "case 2": 10.0 * SEC4_X0}
PAPER_SEC4 = {
    "eigenvalues": [0.0, 0.4131, 1.1369, 2.3595, 3.6977, 4.3928],
    "lambda2": 0.4131,
    "t_max": 5.0231,
    "settling": "about 5 s for both initial conditions (Figs. 5-6)",
    "baseline": "never reaches consensus, for both initial conditions (Figs. 3-4)",
}

# --- Section V as printed -------------------------------------------------------------------
SEC5_M, SEC5_N, SEC5_H = 19, 21, 0.5
PAPER_SEC5 = {
    "mirror_eigenvalues": [0.0, 1.0, 2.0, 3.0],
    "t_max_static": 34.5951,      # alpha = beta = 0.5
    "t_max_rotating": 34.5951,    # reported again for alpha = beta = 1
    "min_period": 25.1327,        # "T must be at least 25.1327 s" for a 5 cm/s robot
    "radius": 0.30,
    "max_speed": 0.05,
}

#: The settling tolerance: the largest pairwise error ``max_ij |x_i - x_j|`` in state units.
DEFAULT_TOLERANCE = 0.01
#: Seconds at the end of a run over which the residual (chatter) is measured.
RESIDUAL_WINDOW = 2.0


@dataclass
class RunSummary:
    """What one simulated case did (JSON-friendly)."""

    label: str
    integral: str
    settling_time: float
    residual: float
    diverged: bool
    diverged_at: float | None
    estimate_eq10: float | None
    peak_error: float
    notes: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in self.__dict__.items()}


def random_initial_conditions(low_scale: float, high_scale: float, count: int, seed: int = 0) -> np.ndarray:
    """Random Section IV starts (6, count): each column's spread ``max - min`` is ``s`` times that of
    the paper's case 1 (40), ``s`` log-uniform in ``[low_scale, high_scale]``, around a random centre."""
    rng = np.random.default_rng(seed)
    scales = 10 ** rng.uniform(np.log10(low_scale), np.log10(high_scale), count)
    shape = rng.uniform(-1, 1, (6, count))
    shape = (shape - shape.min(axis=0)) / (shape.max(axis=0) - shape.min(axis=0)) - 0.5
    spread = SEC4_X0.max() - SEC4_X0.min()
    centre = rng.uniform(-0.5, 0.5, count) * spread * scales
    return shape * spread * scales + centre


def section4_graph() -> np.ndarray:
    return laplacian(paper_graph_fig2())


def section4_protocol(gamma: float = 0.0, boundary_layer: float | None = None) -> FixedTimeProtocol:
    return FixedTimeProtocol(SEC4_ALPHA, SEC4_BETA, SEC4_M, SEC4_N, gamma, boundary_layer)


def section4_bounds() -> dict:
    lap = section4_graph()
    lam2 = algebraic_connectivity(lap)
    n_robots = lap.shape[0]
    return {
        "eigenvalues": (laplacian_eigenvalues(lap).round(4) + 0.0).tolist(),
        "lambda2": lam2,
        "t_max": settling_time_bound(SEC4_ALPHA, SEC4_BETA, SEC4_M, SEC4_N, n_robots, lam2, SEC4_H),
        "t_max_printed_theorem": printed_theorem_bound(SEC4_ALPHA, SEC4_BETA, SEC4_M, SEC4_N, n_robots, lam2, SEC4_H),
        "lemma2_bound": lemma2_bound(SEC4_ALPHA, SEC4_BETA, SEC4_M, SEC4_N),
    }


def section5_bounds() -> dict:
    lap = laplacian(paper_graph_fig9())
    mirror = mirror_laplacian(lap)
    lam2 = algebraic_connectivity(mirror)
    bound = lambda gain: settling_time_bound(gain, gain, SEC5_M, SEC5_N, 4, lam2, SEC5_H)
    printed = lambda gain: printed_theorem_bound(gain, gain, SEC5_M, SEC5_N, 4, lam2, SEC5_H)
    return {
        "mirror_laplacian": mirror.tolist(),
        "mirror_eigenvalues": (np.linalg.eigvalsh(mirror).round(4) + 0.0).tolist(),
        "lambda2_mirror": lam2,
        "t_max_static": bound(0.5),
        "t_max_rotating": bound(1.0),
        "t_max_static_printed_theorem": printed(0.5),
        "t_max_rotating_printed_theorem": printed(1.0),
        "min_period_for_speed": 2 * math.pi * PAPER_SEC5["radius"] / PAPER_SEC5["max_speed"],
    }


def summarise(label: str, result: SimulationResult, tolerance: float, column: int = 0,
              estimate: float | None = None) -> RunSummary:
    errors = result.coordinate_errors()[:, column]
    from testbed.control.simulation import settling_time

    settle = settling_time(result.t, errors, tolerance)
    tail = errors[result.t >= result.t[-1] - RESIDUAL_WINDOW]
    finite = errors[np.isfinite(errors)]
    diverged_at = result.info["diverged_at"][column]
    if np.isnan(diverged_at) and result.diverged:  # a single-column run stopped by its divergence
        diverged_at = float(result.t[-1])
    diverged = bool(np.isfinite(diverged_at))
    return RunSummary(
        label=label, integral=result.info["integral"], settling_time=settle,
        residual=float(tail.max()) if not diverged else float("inf"),
        diverged=diverged, diverged_at=float(diverged_at) if diverged else None,
        estimate_eq10=estimate, peak_error=float(finite.max()) if len(finite) else float("nan"),
    )


def run_section4(integrals=("zhong", "exact", "naive"), duration: float = 15.0, dt: float = 1e-3,
                 tolerance: float = DEFAULT_TOLERANCE, sections: int = DEFAULT_SECTIONS,
                 gamma: float = 0.0) -> dict:
    """Run Section IV: the protocol from both initial conditions for each integral, and the baseline.

    Returns ``{"bounds": ..., "protocol": {integral: {case: RunSummary}}, "baseline": {case: RunSummary},
    "results": {...SimulationResult for the figures}}``.
    """
    lap = section4_graph()
    protocol = section4_protocol(gamma)
    bounds = section4_bounds()
    delay = DelayModel(SEC4_H, SEC4_DELAY_AMPLITUDE)
    x0 = np.column_stack(list(SEC4_INITIAL_CONDITIONS.values()))  # both cases as columns
    out = {"bounds": bounds, "protocol": {}, "baseline": {}, "results": {},
           "settings": {"duration": duration, "dt": dt, "tolerance": tolerance, "sections": sections,
                        "gamma": gamma, "delay": f"h_i = {SEC4_H} + {SEC4_DELAY_AMPLITUDE} sin(i t)"}}
    for integral in integrals:
        result = simulate(lap, protocol, x0, duration, dt, delay, integral=integral, sections=sections,
                          independent_columns=True)
        out["results"][f"protocol-{integral}"] = result
        out["protocol"][integral] = {}
        for column, (case, x_case) in enumerate(SEC4_INITIAL_CONDITIONS.items()):
            y0 = x_case  # u = 0 before t = 0, so y(0) = x(0)
            estimate = initial_condition_estimate(SEC4_ALPHA, SEC4_BETA, SEC4_M, SEC4_N, lap, y0, SEC4_H)
            out["protocol"][integral][case] = summarise(case, result, tolerance, column, estimate)
    # The baseline diverges from case 2, which ends the run: simulate each case alone.
    for case, x_case in SEC4_INITIAL_CONDITIONS.items():
        result = simulate(lap, protocol, x_case, duration, dt, DelayModel(SEC4_BASELINE_H), predictor=False)
        out["results"][f"baseline-{case}"] = result
        summary = summarise(case, result, tolerance)
        tail = result.coordinate_errors()[:, 0][result.t >= result.t[-1] - RESIDUAL_WINDOW]
        summary.notes.append(
            f"diverged (states beyond 1e12) at t = {result.t[-1]:.2f} s" if result.diverged else
            f"limit cycle: error between {tail.min():.2e} and {tail.max():.2e} over the last {RESIDUAL_WINDOW:g} s")
        out["baseline"][case] = summary
    return out


INCONSISTENCIES = [
    "Theorem 1 prints sqrt(alpha beta lambda2) in the denominator; the proof (eq. 10) and every "
    "number the paper reports use sqrt(alpha beta) lambda2. The proof's form is the bound here; the "
    "printed form is shown beside it.",
    "Lemma 3 is applied in eq. 8 with exponent (3n-m)/(2n) > 1, where it does not hold; the correct "
    "power-mean step gives alpha N^{-(n-m)/(2n)}, which is what puts N^{(n-m)/(4n)} in the bound.",
    "The printed eq. 10 writes the atan argument as N^{(n-m)/(4n)} sqrt(alpha/beta) V(y0); the "
    "proof's own substitution xi = sqrt(2 lambda2 V) gives sqrt(alpha/beta) N^{-(n-m)/(4n)} "
    "xi0^{(n-m)/n}, which is what the estimate here uses.",
    "Section IV states dh_i = 0.05 sin(i t); the Fig. 5-6 captions say sin(i t), which would make "
    "h + dh_i negative (non-causal) for h = 0.3. 0.05 is used.",
    "Section IV reports Tmax = 5.0231 s; the formula with the paper's own lambda2 = 0.4131 gives "
    "5.0256 s (the printed-theorem form gives 3.337 s).",
    "Section V reports 34.5951 s for both experiments; with alpha = beta = 1 (rotating formation) "
    "the formula gives half the feedback part: 17.55 s.",
    "Section V says the rotation period must be at least 25.1327 s (8 pi) for a 5 cm/s robot; "
    "2 pi R / v with R = 30 cm is 37.70 s. The chosen T = 50.2655 s satisfies both.",
]


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        if math.isinf(value):
            return "never (inf)"
        if math.isnan(value):
            return "nan"
        return f"{value:.{digits}f}" if abs(value) >= 1e-3 or value == 0 else f"{value:.2e}"
    return str(value)


def report_tables(study: dict) -> tuple[str, dict]:
    """Markdown report and a JSON-friendly dict of the Section IV and V numbers, paper beside ours."""
    b = study["bounds"]
    s = study["settings"]
    sec5 = section5_bounds()
    rows = [
        ("Eigenvalues of L (Fig. 2)", ", ".join(f"{v:.4f}" for v in PAPER_SEC4["eigenvalues"]),
         ", ".join(f"{v:.4f}" for v in b["eigenvalues"]), ""),
        ("lambda2(L)", f"{PAPER_SEC4['lambda2']}", f"{b['lambda2']:.4f}", ""),
        ("Tmax, proof's form (eq. 10) + h", f"{PAPER_SEC4['t_max']}", f"{b['t_max']:.4f}",
         "the bound used here"),
        ("Tmax, Theorem 1 as printed + h", "-", f"{b['t_max_printed_theorem']:.4f}", "not what the proof shows"),
    ]
    for integral, cases in study["protocol"].items():
        for case, summary in cases.items():
            if summary.diverged:
                ours = f"diverged at t = {summary.diverged_at:.2f} s"
            elif math.isinf(summary.settling_time):
                ours = f"not settled (residual {_fmt(summary.residual)})"
            else:
                ours = f"{_fmt(summary.settling_time)} s (residual {_fmt(summary.residual)})"
            paper = "about 5 s" if integral == "zhong" else "-"
            rows.append((f"Settling, {case}, integral '{integral}'", paper, ours,
                         f"eq. 10 estimate {summary.estimate_eq10:.3f} s"))
    for case, summary in study["baseline"].items():
        rows.append((f"Baseline [25], {case}, h = {SEC4_BASELINE_H}, dh = 0", "no consensus",
                     "; ".join(summary.notes), ""))
    rows += [
        ("Eigenvalues of mirror L^ (Fig. 9)", "0, 1, 2, 3", ", ".join(f"{v:g}" for v in sec5["mirror_eigenvalues"]), ""),
        ("Tmax static, alpha = beta = 0.5, m = 19, n = 21, h = 0.5", f"{PAPER_SEC5['t_max_static']}",
         f"{sec5['t_max_static']:.4f}", f"printed theorem: {sec5['t_max_static_printed_theorem']:.4f} (the same: lambda2 = 1)"),
        ("Tmax rotating, alpha = beta = 1", f"{PAPER_SEC5['t_max_rotating']}", f"{sec5['t_max_rotating']:.4f}",
         "paper repeats the static value"),
        ("Shortest rotation period for 5 cm/s at R = 30 cm", f"{PAPER_SEC5['min_period']}",
         f"{sec5['min_period_for_speed']:.4f}", "2 pi R / v"),
    ]
    lines = [
        "# Section IV reproduction: the paper's numbers beside ours",
        "",
        f"Settings: dt = {s['dt'] * 1e3:g} ms steps for {s['duration']:g} s, {s['delay']}, gamma = {s['gamma']:g} "
        f"(not given in the paper), Zhong's chain with {s['sections']} sections.",
        "",
        f"Settling time: the last time the largest pairwise error max_ij |x_i - x_j| exceeds "
        f"{s['tolerance']:g} (state units); 'never' if it ends above. Residual: the largest error over "
        f"the last {RESIDUAL_WINDOW:g} s (the sampled law's chatter).",
        "",
        "| quantity | paper | ours | note |",
        "|---|---|---|---|",
    ] + [f"| {a} | {p} | {o} | {n} |" for a, p, o, n in rows] + [
        "",
        "## Where the paper is inconsistent",
        "",
    ] + [f"- {item}" for item in INCONSISTENCIES]
    data = {
        "settings": s,
        "paper": {"section4": PAPER_SEC4, "section5": PAPER_SEC5},
        "ours": {
            "section4": {"bounds": b,
                         "protocol": {k: {c: v.as_dict() for c, v in cs.items()} for k, cs in study["protocol"].items()},
                         "baseline": {c: v.as_dict() for c, v in study["baseline"].items()}},
            "section5": sec5,
        },
        "inconsistencies": INCONSISTENCIES,
    }
    return "\n".join(lines) + "\n", data


#: Time span (s) of the state panels of Figs. 3-6: every state moves in the first 3 s.
STATE_SPAN = 3.0


def _limit_cycle_inset(ax, t: np.ndarray, x: np.ndarray, span: float) -> None:
    """An inset with each state's offset from the mean over the last half second of the panel,
    magnified: the chatter of a limit cycle that the panel's scale hides."""
    from testbed.loop.figures import robot_colour

    window = (t >= span - 0.5) & (t <= span)
    offsets = x[window] - x[window].mean(axis=1, keepdims=True)
    scale = float(np.abs(offsets).max()) if offsets.size else 0.0
    if not scale > 0:
        return
    unit = 10.0 ** np.floor(np.log10(scale))
    inset = ax.inset_axes([0.52, 0.1, 0.45, 0.45])
    for i in range(x.shape[1]):
        inset.plot(t[window], offsets[:, i] / unit, color=robot_colour(i), lw=0.7)
    inset.set_title(f"x_i - mean(x), x {unit:.0e}, {span - 0.5:g}-{span:g} s", fontsize=6, pad=2)
    inset.tick_params(labelsize=6)
    inset.grid(alpha=0.3)


def plot_section4(study: dict, out_dir: Path) -> list[Path]:
    """Figs. 3-6 for print (7 in wide, 200 dpi): each has the states over the first
    :data:`STATE_SPAN` s (where they move) and, below, the largest pairwise error on a log scale
    over the whole run, against the tolerance and Tmax, which shows whether it settles, chatters
    in a limit cycle or diverges. Plus ``errors_log.png``: every case's error together."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from testbed.loop.figures import robot_colour

    plt.rcParams.update({"font.size": 8, "axes.titlesize": 9, "legend.fontsize": 7, "xtick.labelsize": 7,
                         "ytick.labelsize": 7})
    out_dir = Path(out_dir)
    written = []
    t_max = study["bounds"]["t_max"]
    tolerance = study["settings"]["tolerance"]
    panels = [("fig3_baseline_case1.png", "baseline-case 1", 0, "case 1", "Baseline [25], h = 0.03 s, dh = 0 (case 1)"),
              ("fig4_baseline_case2.png", "baseline-case 2", 0, "case 2", "Baseline [25], h = 0.03 s, dh = 0 (case 2)"),
              ("fig5_protocol_case1.png", "protocol-zhong", 0, "case 1",
               "Protocol (5) with predictor, h = 0.3 s, dh_i = 0.05 sin(i t) (case 1)"),
              ("fig6_protocol_case2.png", "protocol-zhong", 1, "case 2",
               "Protocol (5) with predictor, h = 0.3 s, dh_i = 0.05 sin(i t) (case 2)")]
    for name, key, column, case, title in panels:
        result = study["results"].get(key)
        if result is None:
            continue
        summary = (study["baseline"][case] if key.startswith("baseline")
                   else study["protocol"][key.split("-", 1)[1]][case])
        t = result.t
        x = result.x[:, :, column]
        error = result.coordinate_errors()[:, column]
        shown = np.isfinite(x).all(axis=1) & (np.abs(x).max(axis=1) < 1e12)  # the run stops beyond 1e12
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.0, 4.4), gridspec_kw={"height_ratios": [3, 2]})
        span = STATE_SPAN
        if summary.diverged:  # drawn up to where the run stopped, on a scale that shows the growth
            span = float(summary.diverged_at)
            top.set_yscale("symlog", linthresh=10.0)
            top.set_yticks([-1e12, -1e8, -1e4, 0, 1e4, 1e8, 1e12])
            top.set_ylim(-1e13, 1e13)
            top.minorticks_off()
        window = shown & (t <= span + 1e-9)
        for i in range(x.shape[1]):
            top.plot(t[window], x[window, i], color=robot_colour(i), lw=1.0, label=f"x{i + 1}")
        top.set_xlim(0, span)
        if key.startswith("baseline") and not summary.diverged:
            _limit_cycle_inset(top, t, x, span)
        top.set_ylabel("x_i" + (" (symmetric log scale)" if summary.diverged else ""))
        top.set_xlabel("t (s)", labelpad=1)
        top.legend(ncol=6, loc="upper right", frameon=False)
        top.grid(alpha=0.3)
        ok = np.isfinite(error) & (error < 1e12)
        bottom.semilogy(t[ok], np.maximum(error[ok], 1e-12), color="k", lw=0.9, label="max_ij |x_i - x_j|")
        bottom.axhline(tolerance, color="g", ls="--", lw=0.8, label=f"tolerance {tolerance:g}")
        if key.startswith("protocol"):
            bottom.axvline(t_max, color="r", ls=":", lw=1.0, label=f"Tmax = {t_max:.2f} s")
            if np.isfinite(summary.settling_time):
                bottom.axvline(summary.settling_time, color="g", lw=0.8,
                               label=f"settled at {summary.settling_time:.2f} s")
        if summary.diverged:
            verdict = f"diverged: states beyond 1e12 at t = {summary.diverged_at:.2f} s"
        elif key.startswith("baseline"):
            tail = error[t >= t[-1] - RESIDUAL_WINDOW]
            verdict = (f"limit cycle: the error keeps oscillating between {tail.min():.1e} and {tail.max():.1e} "
                       f"over the last {RESIDUAL_WINDOW:g} s")
            bottom.axvspan(t[-1] - RESIDUAL_WINDOW, t[-1], color="0.85", lw=0, zorder=0,
                           label=f"last {RESIDUAL_WINDOW:g} s")
        else:
            verdict = (f"settled at {summary.settling_time:.2f} s (Tmax {t_max:.2f} s)"
                       if np.isfinite(summary.settling_time) else "did not settle within the run")
        bottom.set_xlim(0, float(summary.diverged_at) if summary.diverged else float(t[-1]))
        bottom.set_xlabel("t (s)", labelpad=1)
        bottom.set_ylabel("largest pairwise error")
        bottom.legend(loc="upper right", frameon=False, ncol=2)
        bottom.grid(alpha=0.3)
        top.set_title(f"{title}\n{verdict}")
        fig.subplots_adjust(left=0.09, right=0.98, top=0.89, bottom=0.09, hspace=0.42)
        fig.savefig(out_dir / name, dpi=200)
        plt.close(fig)
        written.append(out_dir / name)
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    styles = ["-", "--", ":", "-."]
    for k, (key, result) in enumerate(study["results"].items()):
        errors = result.coordinate_errors()
        for column in range(errors.shape[1]):
            label = f"{key}" + (f" case {column + 1}" if errors.shape[1] > 1 else "")
            e = errors[:, column]
            ok = np.isfinite(e) & (e < 1e12)
            baseline = key.startswith("baseline")  # its limit cycle is a band: drawn under the rest
            ax.semilogy(result.t[ok], np.maximum(e[ok], 1e-12), label=label, lw=0.6 if baseline else 0.9,
                        color=robot_colour(k), ls=styles[column % len(styles)], alpha=0.55 if baseline else 1.0,
                        zorder=1 if baseline else 2)
    ax.axvline(t_max, color="k", ls="--", lw=0.8, label=f"Tmax = {t_max:.2f} s")
    ax.axhline(tolerance, color="grey", ls=":", lw=0.8, label=f"tolerance {tolerance:g}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("max_ij |x_i - x_j|")
    ax.set_title("Largest pairwise error, every case")
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.grid(alpha=0.3, which="major")
    fig.subplots_adjust(left=0.09, right=0.7, top=0.92, bottom=0.12)
    fig.savefig(out_dir / "errors_log.png", dpi=200)
    plt.close(fig)
    written.append(out_dir / "errors_log.png")
    return written



def write_section4(out_dir, figures: bool = True, **kwargs) -> dict:
    """Run Section IV and write ``report.md``, ``report.json`` and the figures into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    study = run_section4(**kwargs)
    markdown, data = report_tables(study)
    (out_dir / "report.md").write_text(markdown)
    (out_dir / "report.json").write_text(jsonout.dumps(data, indent=2, default=float))
    files = [out_dir / "report.md", out_dir / "report.json"]
    if figures:
        files += plot_section4(study, out_dir)
    return {"markdown": markdown, "data": data, "files": files, "study": study}
