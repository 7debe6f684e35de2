"""Speed of the closed loop: the paper's static formation for 60 s with full rendering and
localisation at 1280x720, 30 fps, 4 robots, emulated E-pucks behind the serial driver.

Target: at least 20x faster than real time (3 s or less for the 60 s run). Prints the wall time
of each repeat (median, min, max), the speed against real time, and the processor time per
frame of each stage (render, locate, control, send, robots, log). ``--vision ideal`` measures
the loop without images, side by side.

    .venv/bin/python scripts/bench_loop.py [--repeats 3] [--duration 60] [--vision both]
"""

from __future__ import annotations

import argparse
import statistics
import time

from testbed.loop.scenario import load_scenario
from testbed.loop.session import emulate


def run_once(duration: float, vision: str) -> tuple[float, dict]:
    s = load_scenario("paper-static").with_overrides({"duration": duration, "camera.width": 1280,
                                                      "camera.height": 720, "camera.fps": 30.0})
    t0 = time.perf_counter()
    result = emulate(s, None, vision=vision, robots="emulated", figures=False)
    return time.perf_counter() - t0, result.report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--vision", choices=("localiser", "ideal", "both"), default="both")
    args = parser.parse_args()
    modes = ("localiser", "ideal") if args.vision == "both" else (args.vision,)
    for mode in modes:
        walls, stages = [], []
        for _ in range(args.repeats):
            wall, report = run_once(args.duration, mode)
            walls.append(wall)
            stages.append(report["stage_ms_per_frame"])
        med = statistics.median(walls)
        print(f"vision={mode}: {args.duration:g} s run, 1280x720 @ 30 fps, 4 robots, {args.repeats} repeats")
        print(f"  wall time  median {med:.2f} s  min {min(walls):.2f} s  max {max(walls):.2f} s")
        print(f"  speed      {args.duration / med:.1f}x real time (target >= 20x, i.e. <= {args.duration / 20:.1f} s)")
        print("  per-frame processor time by stage (ms, median over repeats):")
        for stage in stages[0]:
            values = [s.get(stage, 0.0) for s in stages]
            print(f"    {stage:8s} median {statistics.median(values):7.3f}  min {min(values):7.3f}  max {max(values):7.3f}")
        budget = 1000.0 / 30.0 / 20.0
        print(f"  budget for 20x real time at 30 fps: {budget:.2f} ms per frame in all")


if __name__ == "__main__":
    main()
