"""Start-up and whole-process times of the main job, as a new user meets them.

    python scripts/bench_startup.py                 # cold once, warm 5 times each
    python scripts/bench_startup.py --cold 0 --warm 3
    python scripts/bench_startup.py --cold 0 --warm 5 --baseline /tmp/base   # against another checkout
    python scripts/bench_startup.py --tests         # also the fresh test suite (cold cache)
    python scripts/bench_startup.py --cold 0 --warm 5 --swarm --baseline /tmp/base   # and 30 robots, 2 cameras

* cold: the first ``testbed emulate`` on a machine: an empty kernel cache (a temporary
  ``NUMBA_CACHE_DIR``, so the user's cache is untouched), default scenario, figures on;
* warm, whole process: ``testbed emulate --duration 60 --no-figures`` and the default
  ``testbed emulate`` (30 s, figures), start-up included, as ``x real time`` = emulated / wall;
  and ``--duration 1 --no-figures``: start-up, kernel loading and a run's end alone;
* ``--swarm``: also ``testbed emulate swarm-30-two-cameras --no-figures`` (30 robots on 2 m x 2 m
  under two 720p cameras, 40 s), the same way;
* ``--baseline DIR``: the same warm commands from another checkout of the package (e.g. the main
  branch: ``git worktree add /tmp/base main``), run alternately with this one (old, new, old,
  new, ...) so that both meet the same load on a shared machine; prints both and new / old;
* ``--tests``: ``python -m pytest`` with an empty kernel cache.

Each line gives the median with min and max over the repeats, of the wall time and of the
processor time of the process and its children (user + system). Every run is a separate
process, timed from outside (what a user waits for). Warm runs use a kernel cache folder of the
benchmark's own (``--kernel-cache``), which other checkouts on the machine cannot prune, and
write bytecode caches as an installed package does (``PYTHONDONTWRITEBYTECODE`` is cleared).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: 30 robots on 2 m x 2 m under two 720p cameras, 40 s (issue 15's target: 5x real time or faster)
SWARM = "swarm-30-two-cameras"
sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import load_average  # noqa: E402


def timed(argv: list[str], env: dict, cwd: Path) -> tuple[float, str, float]:
    """(wall s, output, processor s of the process and its children)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, done.stdout + done.stderr, cpu


def summary(label: str, walls: list[float], emulated: float | None = None, cpus: list[float] | None = None) -> str:
    med, lo, hi = statistics.median(walls), min(walls), max(walls)
    text = f"{label:<58s} median {med:6.2f} s  (min {lo:.2f}, max {hi:.2f}; {len(walls)} runs)"
    if emulated:
        text += f"  = {emulated / med:.1f}x real time (min {emulated / hi:.1f}x, max {emulated / lo:.1f}x)"
    if cpus:
        text += f"; CPU {statistics.median(cpus):.2f} s ({min(cpus):.2f}-{max(cpus):.2f})"
    return text


def tree_env(env: dict, tree: Path) -> dict:
    return dict(env, PYTHONPATH=str(tree) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cold", type=int, default=1, help="cold runs (empty kernel cache each; default 1)")
    parser.add_argument("--warm", type=int, default=5, help="warm runs of each command (default 5)")
    parser.add_argument("--tests", action="store_true", help="also time the test suite with an empty cache")
    parser.add_argument("--swarm", action="store_true",
                        help="also time the 30-robot, two-camera scenario (swarm-30-two-cameras, 40 s)")
    parser.add_argument("--baseline", type=Path, metavar="DIR",
                        help="another checkout of the package, timed alternately with this one")
    parser.add_argument("--only", action="append", metavar="LABEL",
                        help="time only this warm command (its label as printed; repeatable)")
    parser.add_argument("--kernel-cache", type=Path, default=Path(tempfile.gettempdir()) / "bench-startup-numba",
                        help="numba cache folder of the warm runs (kept between runs)")
    args = parser.parse_args()

    base_env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env = tree_env(base_env, ROOT)
    warm_env = dict(env, NUMBA_CACHE_DIR=str(args.kernel_cache))
    trees = [("new", ROOT)] + ([("old", args.baseline.resolve())] if args.baseline else [])
    # warm runs use the benchmark's cache; cold ones a fresh temporary folder
    testbed = [sys.executable, "-m", "testbed"]
    lines = [f"load average at the start: {load_average()}"]
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        tmp = Path(tmp)
        if args.cold:
            walls = []
            for k in range(args.cold):
                cold_env = dict(env, NUMBA_CACHE_DIR=str(tmp / f"cache-{k}"))
                wall, out, _ = timed(testbed + ["emulate", "--no-progress", "--out", str(tmp / f"cold-{k}")],
                                     cold_env, tmp)
                walls.append(wall)
                note = "compil" in (tmp / f"cold-{k}" / "report.md").read_text()
                print(f"cold run {k + 1}: {wall:.1f} s; report notes compilation: {note}", flush=True)
            lines.append(summary("cold: testbed emulate (empty kernel cache)", walls))
        if args.warm:
            fills = [["--duration", "1"]] + ([[SWARM, "--duration", "2", "--no-figures"]] if args.swarm else [])
            for name, tree in trees:  # fills the cache (and the bytecode caches) if empty
                for k, fill in enumerate(fills):
                    timed(testbed + ["emulate", *fill, "--no-progress", "--out", str(tmp / f"fill-{name}-{k}")],
                          tree_env(warm_env, tree), tmp)
            commands = (("testbed emulate --duration 60 --no-figures", ["--duration", "60", "--no-figures"], 60.0),
                        ("testbed emulate (30 s, figures)", [], 30.0),
                        # start-up, kernel loading and the end of a run, with almost no loop
                        ("testbed emulate --duration 1 --no-figures", ["--duration", "1", "--no-figures"], None))
            if args.swarm:
                commands += ((f"testbed emulate {SWARM} --no-figures", [SWARM, "--no-figures"], 40.0),)
            if args.only:
                commands = [c for c in commands if c[0] in args.only]
            for label, extra, emulated in commands:
                walls = {name: [] for name, _ in trees}
                cpus = {name: [] for name, _ in trees}
                for k in range(args.warm):
                    for name, tree in (trees if k % 2 == 0 else trees[::-1]):
                        wall, _, cpu = timed(testbed + ["emulate", "--no-progress", *extra, "--out",
                                                        str(tmp / f"warm-{name}-{len(lines)}-{k}")],
                                             tree_env(warm_env, tree), tmp)
                        walls[name].append(wall)
                        cpus[name].append(cpu)
                for name, _ in trees:
                    lines.append(summary(f"warm ({name}): {label}", walls[name], emulated, cpus[name]))
                    print(lines[-1], flush=True)
                if args.baseline:
                    ratio = statistics.median(walls["new"]) / statistics.median(walls["old"])
                    lines.append(f"{'':<58s} new / old (medians): wall {ratio:.2f}, CPU "
                                 f"{statistics.median(cpus['new']) / statistics.median(cpus['old']):.2f}")
                    print(lines[-1], flush=True)
            for name, tree in trees:
                walls = [timed(testbed + ["--help"], tree_env(warm_env, tree), tmp)[0] for _ in range(args.warm)]
                lines.append(summary(f"testbed --help ({name})", walls))
        if args.tests:
            test_env = dict(env, NUMBA_CACHE_DIR=str(tmp / "cache-tests"))
            wall, out, _ = timed([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(ROOT / "tests")],
                                 test_env, ROOT)
            lines.append(summary("cold: python -m pytest (empty kernel cache)", [wall]))
    lines.append(f"load average at the end: {load_average()}")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
