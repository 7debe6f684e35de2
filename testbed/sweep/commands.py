"""Sub-command ``sweep``: parameter sweeps and Monte Carlo studies on a Dask cluster.

Dask and pyarrow (the ``sweep`` extra) are imported only when a sweep runs, so the other
commands and ``testbed --help`` work without them.
"""

from __future__ import annotations

import argparse
import sys


def register(subparsers) -> None:
    sweep = subparsers.add_parser(
        "sweep", help="parameter sweeps and Monte Carlo studies on a Dask cluster (needs the 'sweep' extra)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run a scenario over axes of its entries and seeds, every point an independent emulation\n"
                    "on a Dask cluster (a local one of worker processes by default), into one results table\n"
                    "(Parquet and CSV) with a summary report and figures. Rerunning the same command skips\n"
                    "the points already in the table.",
        epilog="examples:\n"
               "  testbed sweep paper-static --grid controller.h=0.3,0.5,0.7 --seeds 10 --vision ideal\n"
               "  testbed sweep paper-static --grid delays.added=0:0.6:7 --random camera.noise=0.5..3 "
               "--samples 20 --lhs\n"
               "  testbed sweep studies/h-vs-delay.toml --workers 2\n"
               "  testbed sweep --summarise runs/sweeps/h-vs-delay\n"
               "docs/sweep.md describes sweep files, clusters on several machines and on Slurm.")
    sweep.add_argument("target", nargs="?", metavar="SCENARIO|STUDY.toml",
                       help="a scenario (file or shipped name) or a sweep file (TOML with a 'scenario' key)")
    axes = sweep.add_argument_group("axes and points")
    axes.add_argument("--grid", action="append", default=[], metavar="KEY=VALUES",
                      help="a grid axis: a list a,b,c or a range lo:hi:n (n values, ends included); KEY is any "
                           "--set key, or 'scenario' to sweep over scenarios")
    axes.add_argument("--random", action="append", default=[], metavar="KEY=LO..HI",
                      help="a random axis drawn from the range (whole numbers for an entry that is one, "
                           "e.g. robots.count)")
    axes.add_argument("--samples", type=int, metavar="N", help="points drawn over the random axes")
    axes.add_argument("--lhs", action="store_true", help="Latin-hypercube sampling of the random axes")
    axes.add_argument("--sample-seed", type=int, metavar="S", help="seed of the sampling (default 0)")
    axes.add_argument("--seeds", metavar="K|LIST", help="seeds 1..K, or a list 1,5,9 (default 1)")
    axes.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                      help="a fixed override for every point, as in testbed emulate")
    axes.add_argument("--duration", type=float, metavar="S", help="override the scenario's duration (s)")
    runs = sweep.add_argument_group("runs")
    runs.add_argument("--vision", choices=("auto", "localiser", "ideal"), help="vision stage (default auto)")
    runs.add_argument("--robots", choices=("auto", "emulated", "kinematic"), help="robot stage (default auto)")
    runs.add_argument("--figures", action="store_true",
                      help="write each point's run folder with its figures under FOLDER/runs (off by default)")
    runs.add_argument("--out", metavar="FOLDER", help="sweep folder (default runs/sweeps/<study name or "
                                                      "scenario-hash>: the same command finds the same folder)")
    cluster = sweep.add_argument_group("cluster")
    cluster.add_argument("--workers", type=int, metavar="N",
                         help="worker processes of the local cluster (default one per core; 0 runs the points "
                              "in this process, without Dask)")
    cluster.add_argument("--scheduler", metavar="tcp://HOST:8786", help="submit to a running Dask scheduler")
    cluster.add_argument("--retries", type=int, default=1, metavar="R", help="retries of a failed point (default 1)")
    output = sweep.add_argument_group("output")
    output.add_argument("--summarise", metavar="FOLDER", help="redraw report.md and the figures of a sweep folder")
    output.add_argument("--no-summary", action="store_true", help="no report.md or figures at the end")
    output.add_argument("--no-progress", action="store_true", help="no progress bar")
    output.add_argument("--check", action="store_true", help="print the study and its number of points, and exit")
    sweep.set_defaults(func=sweep_command)


def study_from_args(args):
    """The study of the command line: a sweep file's entries with the command line's on top."""
    from testbed.errors import ConfigurationError
    from testbed.loop.commands import parse_overrides
    from testbed.sweep.axes import parse_grid, parse_random, split_assignment
    from testbed.sweep.study import is_sweep_file, make_study, read_sweep_file, seeds_from

    if not args.target:
        raise ConfigurationError("give a scenario or a sweep file, e.g. testbed sweep paper-static --grid "
                                 "controller.h=0.3,0.5 (or --summarise FOLDER)")
    spec = read_sweep_file(args.target) if is_sweep_file(args.target) else {"scenario": args.target}
    grid = {a.key: a for a in spec.pop("grid", [])}
    grid.update((a.key, a) for a in (parse_grid(*split_assignment(i, "--grid")) for i in args.grid))
    random = {a.key: a for a in spec.pop("random", [])}
    random.update((a.key, a) for a in (parse_random(*split_assignment(i, "--random")) for i in args.random))
    fixed = {**spec.pop("fixed", {}), **parse_overrides(args.set)}
    if args.duration is not None:
        fixed["duration"] = args.duration
    if args.seeds is not None:
        text = args.seeds.strip()
        try:
            spec["seeds"] = seeds_from(int(text) if "," not in text else [int(v) for v in text.split(",")], "--seeds")
        except ValueError:
            raise ConfigurationError(f"--seeds {text}: give a number K (seeds 1..K) or a list such as 1,5,9") from None
    for key in ("samples", "sample_seed", "vision", "robots"):
        if getattr(args, key) is not None:
            spec[key] = getattr(args, key)
    if args.lhs:
        spec["lhs"] = True
    if args.figures:
        spec["figures"] = True
    return make_study(spec.pop("scenario"), grid=list(grid.values()), random=list(random.values()), fixed=fixed,
                      **spec)


def sweep_command(args) -> int:
    from testbed.errors import ConfigurationError

    if args.summarise:
        from testbed.sweep.summary import write_summary

        for path in write_summary(args.summarise):
            print(path)
        return 0
    if args.workers is not None and args.workers < 0:
        raise ConfigurationError(f"--workers {args.workers}: give a number of worker processes >= 0")
    if args.retries < 0:
        raise ConfigurationError(f"--retries {args.retries}: give a number >= 0")
    if args.workers is not None and args.scheduler:
        raise ConfigurationError("--workers and --scheduler exclude each other: the scheduler's cluster has its "
                                 "own workers")
    study = study_from_args(args)
    folder = args.out or str(study.default_folder())
    if args.check:
        import json

        print(json.dumps(study.to_dict(), indent=1, default=str))
        print(f"{len(study.axes)} points; sweep folder {folder}")
        return 0
    from testbed.sweep.execute import run_sweep

    print(f"sweep of {study.scenario}: {len(study.axes)} points into {folder}", flush=True)
    outcome = run_sweep(study, folder, workers=args.workers, scheduler=args.scheduler, retries=args.retries,
                        progress=not args.no_progress, say=lambda text: print(text, flush=True))
    print(f"{outcome.done} points done, {outcome.failed} failed, {outcome.skipped} already in the table; "
          f"{outcome.wall_s:.1f} s", flush=True)
    if not args.no_summary:
        from testbed.sweep.summary import write_summary

        paths = write_summary(folder)
        print("summary: " + ", ".join(str(p) for p in paths))
    if outcome.failed:
        print(f"{outcome.failed} points failed: their errors are in the table's 'error' column "
              f"({folder}/results.csv)", file=sys.stderr)
    return 0
