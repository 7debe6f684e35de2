#!/usr/bin/env python3
"""Benchmark of the control core: one Section IV run, and 1000 robots on a sparse graph.

Targets (issue): a Section IV run (6 robots, 10 s, 1 ms steps) at most 0.2 s median; a
1000-robot random sparse graph, 10 s at 1 ms steps, at most 5 s. Prints min / median / max
over repeats, all measured in this one run so machine noise shows as spread, and the load
average. The compiled kernel is warmed up (compiled or loaded from its cache) before timing.

With ``--reference`` the 6-robot cases are also timed on the NumPy loop
(``simulate(..., reference=True)``), alternating call by call with the compiled run, and the
ratio of the medians is printed.

    python scripts/bench_control.py [--repeats 7] [--large-repeats 3] [--reference] [--skip-large]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from benchutil import load_average
from testbed.control import graphs, paper, plant, protocols, simulation


def timed(fn, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def timed_alternating(fns: list, repeats: int) -> list[list[float]]:
    """Time each of ``fns`` ``repeats`` times, one call of each in turn, so load changes hit all alike."""
    times = [[] for _ in fns]
    for _ in range(repeats):
        for fn, record in zip(fns, times):
            t0 = time.perf_counter()
            fn()
            record.append(time.perf_counter() - t0)
    return times


def line(name: str, times: list[float], target: float | None) -> str:
    med = statistics.median(times)
    verdict = "" if target is None else ("  OK" if med <= target else f"  over target {target:g} s")
    return f"{name:58s} min {min(times):7.3f}  median {med:7.3f}  max {max(times):7.3f} s{verdict}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--large-repeats", type=int, default=3)
    parser.add_argument("--reference", action="store_true",
                        help="also time the NumPy loop on the 6-robot cases, alternating with the kernel")
    parser.add_argument("--skip-large", action="store_true", help="skip the 1000-robot cases")
    args = parser.parse_args(argv)

    lap = graphs.laplacian(graphs.paper_graph_fig2())
    law = paper.section4_protocol()
    delay = plant.DelayModel(paper.SEC4_H, paper.SEC4_DELAY_AMPLITUDE)
    cases = [(f"protocol, integral '{integral}'", None if integral == "naive" else 0.2,
              lambda integral=integral, **kw: simulation.simulate(lap, law, paper.SEC4_X0, 10.0, 1e-3, delay,
                                                                  integral=integral, **kw))
             for integral in ("zhong", "exact", "naive")]
    cases.append(("baseline [25] (no predictor)", None,
                  lambda **kw: simulation.simulate(lap, law, paper.SEC4_X0, 10.0, 1e-3, plant.DelayModel(0.03),
                                                   predictor=False, **kw)))
    for _, _, run in cases:
        run()  # warm-up: compiles the kernel (or loads it from the cache) outside the timing
    print(f"load average before: {load_average()}")
    print("Section IV run: 6 robots, 10 s, 1 ms steps (10 000 steps); the naive quadrature diverges and stops early")
    for name, target, run in cases:
        if args.reference:
            compiled, reference = timed_alternating([run, lambda run=run: run(reference=True)], args.repeats)
            print(line(f"  {name}", compiled, target))
            print(line(f"  {name}, NumPy loop", reference, None)
                  + f"  ({statistics.median(reference) / statistics.median(compiled):.1f}x the compiled run)")
        else:
            print(line(f"  {name}", timed(run, args.repeats), target))
    print(f"load average after: {load_average()}")
    if args.skip_large:
        return 0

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
    print(f"load average after: {load_average()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
