"""Cost per frame of the whole emulated loop against the number of robots, and where it goes.

Each row is one in-process ``emulate`` (30 fps, full rendering and localisation, emulated
firmware through the protocol bytes, render on its worker thread as `testbed emulate` does) of
a shipped multi-camera scenario with ``robots.count`` changed (the formation radius scaled so
the polygon fits): per frame slot, the loop's wall time and the stage times the loop's timer
keeps (render: every camera's frame, on the worker thread; render_wait: the loop waiting for
it; locate: every camera's localiser and the merge; control; send: protocol bytes out and the
firmware's parser; robots: the emulated robots' motion), all in ms per frame slot.
x real = simulated / wall seconds of the loop alone (interpreter start-up, kernel loading and
the scenario's set-up excluded; time `testbed emulate` for the whole process). cpu ms =
processor time of the process per frame slot, both threads, without the set-up (a run of 0.5 s
is timed first and taken off): other programs on a shared machine disturb it less than the
wall clock, and on two free cores the loop's wall time per frame is at least half of it.

    PYTHONPATH=$PWD python3 scripts/bench_swarm_vision.py                     # both layouts
    PYTHONPATH=$PWD python3 scripts/bench_swarm_vision.py --layout 3m --counts 100 --duration 10

Layouts: 2m = swarm-30-two-cameras (two 1280x720 over 2 m x 2 m), 3m = swarm-100-two-cameras
(two 1920x1080 over 3 m x 3 m), both into a polygon; 4m = random-static-300 (two 1920x1080, 3.5 m
up, over 4 m x 4 m: 2.15 mm per pixel, a 25 px black disc) from a random start into a grid over a
random graph of about 12 neighbours per robot. (300 robots do not fit a polygon 12 cm apart on
4 m x 4 m: its radius would be 5.7 m.)

    PYTHONPATH=$PWD python3 scripts/bench_swarm_vision.py --layout 4m --counts 4 16 30 100 300
"""

from __future__ import annotations

import argparse
import math
import time

from benchutil import load_average

from testbed.loop.scenario import load_scenario
from testbed.loop.session import emulate

LAYOUTS = {"2m": ("swarm-30-two-cameras", (4, 16, 30, 60)), "3m": ("swarm-100-two-cameras", (4, 16, 30, 100)),
           "4m": ("random-static-300", (4, 16, 30, 100, 300))}
STAGES = ("render", "render_wait", "locate", "control", "send", "robots")


def scenario_for(base: str, count: int, duration: float):
    s = load_scenario(base)
    if s.formation.shape == "grid":
        # a grid fits any count; the random graph keeps about 12 neighbours per robot; rendered
        # vision (the scenario's own mode is "ideal")
        return s.with_overrides({"robots.count": count, "graph.edge_probability": min(1.0, 12.0 / count),
                                 "vision.mode": "localiser", "duration": duration})
    room = min(s.arena.width, s.arena.height) / 2 - 0.2
    # the polygon's neighbours at least 12 cm apart, within the arena
    radius = min(room, max(0.3, 0.12 / (2 * math.sin(math.pi / count))))
    return s.with_overrides({"robots.count": count, "formation.radius": radius, "duration": duration})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layout", choices=(*LAYOUTS, "all"), default="all")
    parser.add_argument("--counts", type=int, nargs="*", help="robot counts (default: per layout)")
    parser.add_argument("--duration", type=float, default=5.0, help="simulated seconds per row (default 5)")
    args = parser.parse_args()
    layouts = LAYOUTS if args.layout == "all" else {args.layout: LAYOUTS[args.layout]}
    print(f"load average before: {load_average()}")
    header = f"{'layout':6} {'robots':>6} {'frames':>6} {'ms/frame':>9} {'cpu ms':>7} {'x real':>7} " + " ".join(
        f"{s:>11}" for s in STAGES) + "  lost"
    print(header)
    for name, (base, counts) in layouts.items():
        for count in args.counts or counts:
            # the processor time of set-up and the first frames, from a run of 0.5 s, is taken off
            cpu = time.process_time()
            short = emulate(scenario_for(base, count, 0.5), None, figures=False, progress=False).summary
            cpu_short = time.process_time() - cpu
            tick, cpu = time.perf_counter(), time.process_time()
            result = emulate(scenario_for(base, count, args.duration), None, figures=False, progress=False)
            total, cpu = time.perf_counter() - tick, time.process_time() - cpu
            summary = result.summary
            per_frame = summary.wall_time / max(summary.frames, 1) * 1e3
            cpu_per_frame = (cpu - cpu_short) / max(summary.frames - short.frames, 1) * 1e3
            stages = " ".join(f"{summary.stages_ms.get(k, float('nan')):11.2f}" for k in STAGES)
            print(f"{name:6} {count:6d} {summary.frames:6d} {per_frame:9.2f} {cpu_per_frame:7.2f} "
                  f"{summary.sim_time / summary.wall_time:7.2f} "
                  f"{stages}  {summary.markers_lost}   (set-up + loop {total:.1f} s)", flush=True)
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
