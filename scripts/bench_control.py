#!/usr/bin/env python3
"""Benchmark of the control core: one Section IV run, and 1000 robots on a sparse graph.

Targets (issue): a Section IV run (6 robots, 10 s, 1 ms steps) at most 0.2 s median; a
1000-robot random sparse graph, 10 s at 1 ms steps, at most 5 s. Prints min / median / max
over repeats, all measured in this one run so machine noise shows as spread.

    python scripts/bench_control.py [--repeats 7] [--large-repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from testbed.control import graphs, paper, plant, protocols, simulation


def timed(fn, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def line(name: str, times: list[float], target: float | None) -> str:
    med = statistics.median(times)
    verdict = "" if target is None else ("  OK" if med <= target else f"  over target {target:g} s")
    return f"{name:58s} min {min(times):7.3f}  median {med:7.3f}  max {max(times):7.3f} s{verdict}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--large-repeats", type=int, default=3)
    args = parser.parse_args(argv)

    lap = graphs.laplacian(graphs.paper_graph_fig2())
    law = paper.section4_protocol()
    delay = plant.DelayModel(paper.SEC4_H, paper.SEC4_DELAY_AMPLITUDE)
    print("Section IV run: 6 robots, 10 s, 1 ms steps (10 000 steps)")
    for integral in ("zhong", "exact"):
        times = timed(lambda: simulation.simulate(lap, law, paper.SEC4_X0, 10.0, 1e-3, delay, integral=integral),
                      args.repeats)
        print(line(f"  protocol, integral '{integral}'", times, 0.2))
    times = timed(lambda: simulation.simulate(lap, law, paper.SEC4_X0, 10.0, 1e-3, plant.DelayModel(0.03),
                                              predictor=False), args.repeats)
    print(line("  baseline [25] (no predictor)", times, None))

    n = 1000
    adjacency = graphs.sparse_random_connected(n, mean_degree=4, seed=0)
    big_lap = graphs.sparse_laplacian(adjacency)
    rng = np.random.default_rng(0)
    x0 = rng.uniform(-0.5, 0.5, (n, 2))
    big_law = protocols.FixedTimeProtocol(1.0, 1.0, 19, 21)
    print(f"\n{n} robots, random sparse graph (mean degree 4), 2-D, 10 s, 1 ms steps, dh_i = 0.05 sin(i t)")
    cases = [("exact", {}, 5.0), ("zhong", {"sections": 10}, None)]
    for integral, extra, target in cases:
        times = timed(lambda: simulation.simulate(big_lap, big_law, x0, 10.0, 1e-3, plant.DelayModel(0.3, 0.05),
                                                  integral=integral, record_every=100, **extra), args.large_repeats)
        label = f"  integral '{integral}'" + (f", {extra['sections']} sections" if extra else "")
        print(line(label, times, target))
    return 0


if __name__ == "__main__":
    sys.exit(main())
