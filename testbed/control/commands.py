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
    if not 0 < args.duration <= 1000 or not 1e-6 <= args.dt < args.duration:
        raise ConfigurationError("--duration must be in (0, 1000] s and --dt between 1e-6 s and the duration "
                                 f"(got {args.duration}, {args.dt})")
    if args.duration / args.dt > 2e7:
        raise ConfigurationError(f"--duration {args.duration:g} s at --dt {args.dt:g} s is {args.duration / args.dt:.0f} "
                                 "steps; use a larger --dt or a shorter --duration (at most 2e7 steps)")
    if not 0 < args.tolerance < float("inf"):
        raise ConfigurationError(f"--tolerance must be a positive finite number, got {args.tolerance}")
    if not -1e6 < args.gamma < 1e6:
        raise ConfigurationError(f"--gamma must be a finite number, got {args.gamma}")
    if args.sections is not None and not 1 <= args.sections <= 100000:
        raise ConfigurationError(f"--sections must be 1 to 100000, got {args.sections}")
    if args.out.exists() and not args.out.is_dir():
        raise ConfigurationError(f"--out {args.out}: that is a file; give a folder for the report")
    print(f"Simulating Section IV ({args.duration:g} s at {args.dt * 1e3:g} ms steps; integrals: {', '.join(integrals)}) ...",
          flush=True)
    written = write_section4(args.out, figures=not args.no_figures, integrals=integrals, duration=args.duration,
                             dt=args.dt, tolerance=args.tolerance, sections=args.sections or DEFAULT_SECTIONS,
                             gamma=args.gamma)
    print(written["markdown"])
    print("Wrote " + ", ".join(str(p) for p in written["files"]))
    return 0
