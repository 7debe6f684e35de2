"""Start-up and whole-process times of the main job, as a new user meets them.

    python scripts/bench_startup.py                 # cold once, warm 5 times each
    python scripts/bench_startup.py --cold 0 --warm 3
    python scripts/bench_startup.py --tests         # also the fresh test suite (cold cache)

* cold: the first ``testbed emulate`` on a machine: an empty kernel cache (a temporary
  ``NUMBA_CACHE_DIR``, so the user's cache is untouched), default scenario, figures on;
* warm, whole process: ``testbed emulate --duration 60 --no-figures`` and the default
  ``testbed emulate`` (30 s, figures), start-up included, as ``x real time`` = emulated / wall;
* ``--tests``: ``python -m pytest`` with an empty kernel cache.

Each line gives the median with min and max over the repeats. Every run is a separate process,
timed from outside (what a user waits for).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def timed(argv: list[str], env: dict, cwd: Path) -> tuple[float, str]:
    start = time.perf_counter()
    done = subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return wall, done.stdout + done.stderr


def summary(label: str, walls: list[float], emulated: float | None = None) -> str:
    med, lo, hi = statistics.median(walls), min(walls), max(walls)
    text = f"{label:<52s} median {med:6.2f} s  (min {lo:.2f}, max {hi:.2f}; {len(walls)} runs)"
    if emulated:
        text += f"  = {emulated / med:.1f}x real time (min {emulated / hi:.1f}x, max {emulated / lo:.1f}x)"
    return text


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cold", type=int, default=1, help="cold runs (empty kernel cache each; default 1)")
    parser.add_argument("--warm", type=int, default=5, help="warm runs of each command (default 5)")
    parser.add_argument("--tests", action="store_true", help="also time the test suite with an empty cache")
    args = parser.parse_args()

    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # warm runs use the user's cache (NUMBA_CACHE_DIR if set); cold ones a fresh temporary folder
    testbed = [sys.executable, "-m", "testbed"]
    lines = []
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        tmp = Path(tmp)
        if args.cold:
            walls = []
            for k in range(args.cold):
                cold_env = dict(env, NUMBA_CACHE_DIR=str(tmp / f"cache-{k}"))
                wall, out = timed(testbed + ["emulate", "--no-progress", "--out", str(tmp / f"cold-{k}")],
                                  cold_env, tmp)
                walls.append(wall)
                note = "compil" in (tmp / f"cold-{k}" / "report.md").read_text()
                print(f"cold run {k + 1}: {wall:.1f} s; report notes compilation: {note}", flush=True)
            lines.append(summary("cold: testbed emulate (empty kernel cache)", walls))
        if args.warm:
            timed(testbed + ["emulate", "--duration", "1", "--no-figures", "--no-progress", "--out",
                             str(tmp / "fill")], env, tmp)  # fills the user's cache if it is empty
            for label, extra, emulated in (
                    ("warm: testbed emulate --duration 60 --no-figures", ["--duration", "60", "--no-figures"], 60.0),
                    ("warm: testbed emulate (30 s, figures)", [], 30.0)):
                walls = []
                for k in range(args.warm):
                    wall, _ = timed(testbed + ["emulate", "--no-progress", *extra, "--out",
                                               str(tmp / f"warm-{len(lines)}-{k}")], env, tmp)
                    walls.append(wall)
                lines.append(summary(label, walls, emulated))
                print(lines[-1], flush=True)
            walls = [timed(testbed + ["--help"], env, tmp)[0] for _ in range(args.warm)]
            lines.append(summary("testbed --help", walls))
        if args.tests:
            test_env = dict(env, NUMBA_CACHE_DIR=str(tmp / "cache-tests"))
            wall, out = timed([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(ROOT / "tests")],
                              test_env, ROOT)
            lines.append(summary("cold: python -m pytest (empty kernel cache)", [wall]))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
