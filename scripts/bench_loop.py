"""Speed of the closed loop: the paper's static formation for 60 s with full rendering and
localisation at 1280x720, 30 fps, 4 robots, emulated E-pucks behind the serial driver.

Target: at least 20x faster than real time (3 s or less for the 60 s run, 1.67 ms per frame for
everything). Prints, per configuration, the wall time of each repeat (median, min, max), the speed
against real time, the wall time per frame (all of it, and the event loop alone without
building the parts and the report), the processor time per frame of each stage (render,
locate, control, send, robots, log; ``render_wait`` is the time the loop's thread waited for the
render worker) and which stages ran overlapped on the worker thread, with the load average.

Every run is a fresh process that first runs 2 s of the same scenario (numba caches loaded,
kernels and OpenCV warmed up), then the timed run. Configurations are run alternately, one
repeat of each in turn, so a change in the machine's load hits them alike:

    .venv/bin/python scripts/bench_loop.py [--repeats 3] [--duration 60] [--vision both]
    .venv/bin/python scripts/bench_loop.py --render-thread both      # worker against in line
    .venv/bin/python scripts/bench_loop.py --compare /tmp/before     # another checkout, side by side

``--compare DIR`` runs the same benchmark with the ``testbed`` package of DIR (e.g. an export of
an earlier commit: ``git archive COMMIT | tar -x -C DIR``) alternately with this one.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import load_average  # noqa: E402

HERE = Path(__file__).resolve().parent.parent


def run_once(duration: float, vision: str, render_thread: bool) -> dict:
    """One warmed-up timed run in this process: wall time, frames, stages, overlapped stages."""
    import inspect
    import time

    from testbed.loop.scenario import load_scenario
    from testbed.loop.session import emulate

    def scenario(seconds):
        return load_scenario("paper-static").with_overrides({"duration": seconds, "camera.width": 1280,
                                                             "camera.height": 720, "camera.fps": 30.0})

    options = dict(vision=vision, robots="emulated", figures=False)
    if "render_thread" in inspect.signature(emulate).parameters:  # a checkout from before the worker
        options["render_thread"] = render_thread
    emulate(scenario(2.0), None, **options)
    t0, cpu0 = time.perf_counter(), time.process_time()
    result = emulate(scenario(duration), None, **options)
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    report = result.report
    return {"wall": wall, "cpu": cpu, "loop": report["wall_time_s"], "frames": report["frames"], "stages": report["stage_ms_per_frame"],
            "overlapped": report.get("overlapped_stages", []), "settling": report["settling_time_s"]}


def run_in_child(tree: Path, duration: float, vision: str, render_thread: bool) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    command = [sys.executable, str(Path(__file__).resolve()), "--child", "--duration", str(duration),
               "--vision", vision, "--render-thread", "on" if render_thread else "off"]
    out = subprocess.run(command, cwd=str(tree), env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _spread(values) -> str:
    return f"median {statistics.median(values):7.3f}  min {min(values):7.3f}  max {max(values):7.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--vision", choices=("localiser", "ideal", "both"), default="both")
    parser.add_argument("--render-thread", choices=("on", "off", "both"), default="on",
                        help="render on the worker thread (on), in line (off), or both side by side")
    parser.add_argument("--compare", type=Path, action="append", default=[],
                        help="another checkout whose testbed package is measured alternately with this one")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(run_once(args.duration, args.vision, args.render_thread == "on")))
        return

    modes = ("localiser", "ideal") if args.vision == "both" else (args.vision,)
    threads = {"on": (True,), "off": (False,), "both": (True, False)}[args.render_thread]
    trees = [("this checkout", HERE)] + [(f"{path}", path.resolve()) for path in args.compare]
    # the worker only renders images; another checkout is measured with the first setting only
    configs = [(label, tree, mode, thread) for mode in modes for label, tree in trees
               for thread in (threads if mode == "localiser" and tree == HERE else threads[:1])]
    results: dict = {config: [] for config in configs}
    load_before = load_average()
    for _ in range(args.repeats):
        for config in configs:
            label, tree, mode, thread = config
            results[config].append(run_in_child(tree, args.duration, mode, thread))
    load_after = load_average()

    budget = 1000.0 / 30.0 / 20.0
    print(f"closed loop: {args.duration:g} s static formation, 1280x720 @ 30 fps, 4 robots, emulated E-pucks "
          f"behind the serial driver; {args.repeats} repeats per configuration, run alternately")
    print(f"load average (1, 5, 15 min) before {load_before}, after {load_after}; {os.cpu_count()} cores")
    for config in configs:
        label, tree, mode, thread = config
        runs = results[config]
        walls = [r["wall"] for r in runs]
        per_frame = [1000.0 * r["wall"] / max(r["frames"], 1) for r in runs]
        loop_per_frame = [1000.0 * r["loop"] / max(r["frames"], 1) for r in runs]
        outside = [r["wall"] - r["loop"] for r in runs]
        med = statistics.median(walls)
        overlapped = runs[0]["overlapped"]
        worker = "render on a worker thread" if overlapped else "all stages in line"
        print(f"\n{label}: vision={mode}, {worker}")
        print(f"  wall time        median {med:.2f} s  min {min(walls):.2f} s  max {max(walls):.2f} s")
        print(f"  speed            {args.duration / med:.1f}x real time (target >= 20x, i.e. <= {args.duration / 20:.1f} s)")
        print(f"  wall per frame   {_spread(per_frame)} ms (budget for 20x: {budget:.2f} ms)")
        print(f"    of which loop  {_spread(loop_per_frame)} ms; building the parts and the report "
              f"{_spread(outside)} s per run")
        cpu_per_frame = [1000.0 * r["cpu"] / max(r["frames"], 1) for r in runs]
        print(f"  process time     {_spread(cpu_per_frame)} ms per frame (all threads; less sensitive to the load)")
        busy = [r["cpu"] / r["wall"] for r in runs]
        print(f"  cores busy       {_spread(busy)} (process time / wall time: above 1 where stages overlapped)")
        print("  per-frame processor time by stage (ms, over repeats):")
        for stage in runs[0]["stages"]:
            values = [r["stages"].get(stage, 0.0) for r in runs]
            note = "  (worker thread, overlapped)" if stage in overlapped else ""
            print(f"    {stage:12s} {_spread(values)}{note}")
        print(f"  overlapped stages: {', '.join(overlapped) if overlapped else 'none'}; "
              f"settling time {runs[0]['settling']:.2f} s")


if __name__ == "__main__":
    main()
