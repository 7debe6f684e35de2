"""``testbed simulate``: the paper's numerical study (Section IV) and its bounds (Section V)."""

from __future__ import annotations

import argparse
from pathlib import Path

STUDIES = ("paper-sec4",)


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="reproduce the paper's numerical study (Section IV) without vision or robots",
        description=(
            "Run the paper's Section IV study: the fixed-time protocol with the predictor "
            "(h = 0.3 s, dh_i = 0.05 sin(i t)) from both initial conditions, for each "
            "implementation of the integral term, and the baseline of the paper's [25] "
            "(h = 0.03 s, no predictor). Prints the paper's numbers beside ours and writes a "
            "Markdown and JSON report and figures like Figs. 3-6."),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("study", nargs="?", default="paper-sec4", choices=STUDIES, help="which study to run")
    parser.add_argument("--out", type=Path, default=Path("runs/paper-sec4"), help="folder for the report and figures")
    parser.add_argument("--duration", type=float, default=15.0, help="simulated time, s")
    parser.add_argument("--dt", type=float, default=1e-3, help="control and integration step, s")
    parser.add_argument("--tolerance", type=float, default=0.01,
                        help="settling tolerance on the largest pairwise error (state units)")
    parser.add_argument("--integrals", default="zhong,exact,naive",
                        help="comma-separated implementations of the predictor's integral term")
    # 50 is testbed.control.predictor.DEFAULT_SECTIONS (not imported here: --help stays light).
    parser.add_argument("--sections", type=int, default=50,
                        help="sections of Zhong's chain (the closed loop's scenarios default to 8: "
                             "docs/scenarios.md)")
    parser.add_argument("--gamma", type=float, default=0.0, help="gain of the sgn term (not given in the paper)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.set_defaults(func=run)


def run(args) -> int:
    from testbed.control.paper import write_section4
    from testbed.control.predictor import DEFAULT_SECTIONS, INTEGRAL_KINDS
    from testbed.errors import ConfigurationError

    integrals = tuple(s.strip() for s in args.integrals.split(",") if s.strip())
    unknown = [s for s in integrals if s not in INTEGRAL_KINDS]
    if unknown or not integrals:
        raise ConfigurationError(f"--integrals: unknown {unknown or 'empty list'}; choose from {', '.join(INTEGRAL_KINDS)}")
    if not args.duration > 0 or not 0 < args.dt < args.duration:
        raise ConfigurationError("--duration must be > 0 and --dt between 0 and the duration")
    print(f"Simulating Section IV ({args.duration:g} s at {args.dt * 1e3:g} ms steps; integrals: {', '.join(integrals)}) ...",
          flush=True)
    written = write_section4(args.out, figures=not args.no_figures, integrals=integrals, duration=args.duration,
                             dt=args.dt, tolerance=args.tolerance, sections=args.sections or DEFAULT_SECTIONS,
                             gamma=args.gamma)
    print(written["markdown"])
    print("Wrote " + ", ".join(str(p) for p in written["files"]))
    return 0
