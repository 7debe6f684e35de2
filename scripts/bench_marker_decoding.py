#!/usr/bin/env python3
"""Cost of reading one marker's code against the size of the code family.

A reading scores the code rings against every code under every rotation (the soft-bit match,
and for a reading that fails, the blur-aware match over five blurs), so its cost grows with the
number of codes. Each ``--robot-codes`` count runs in its own process with the robot table cut
to its first N codes (the landmarks kept), on the same synthetic readings (sampled at
detector._PATTERN_LOCAL, as tests/vision/test_code_reading_cable.py draws them), alternately,
``--rounds`` times; it prints the median (min-max) microseconds per reading of:

* exact: a sharp marker whose reading is exactly a code (full scan, no word look-up);
* misread: the same with one sector misread (full scan, one sector off);
* blurred: a small marker under a 1.5 px blur, refused by the soft bits, read by the blurred profiles;
* tracking: the exact reading when the expected code is known (the runner-up from the sorted
  neighbour masks);
* and the one-off cost of building the tables (ms): the pattern tables with the blur models, and
  the neighbour masks built at the first tracking.

``--wrong-ids K`` also reads every code of each table 5 K times, small (8-14 px disc radius),
blurred (1-2.5 px) and noisy, in the first round, and prints how many readings were accepted and
how many of those gave a wrong ID (the blur-aware reading's guarantee is statistical: a lead
ratio of 3 over the runner-up); and the same readings with an arena of 20 robot IDs given
(``_PatternTables.arena``), one with the code's own ID and one without.

Usage: PYTHONPATH=$PWD python3 scripts/bench_marker_decoding.py [--robot-codes 200,320] [--rounds 3] [--wrong-ids 4]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def one_count(count: int, repeat: int, wrong_draws: int = 0) -> dict:
    """Times (us per reading; table builds in ms) with the robot table cut to ``count`` codes."""
    sys.path.insert(0, ROOT)
    from testbed.vision import code_table, markers as m0

    code_table.ROBOT_CODES = code_table.ROBOT_CODES[:count - len(m0._LEGACY_ROBOT_CODES)]
    import importlib

    from testbed.vision import markers

    importlib.reload(markers)
    from testbed.vision import detector, marker_measurement as mm
    from tests.vision.test_code_reading_blur import blurred_values
    from tests.vision.test_code_reading_cable import SETTINGS, pattern_values

    assert len(markers.ROBOT_IDS) == count == len(detector._ALL_CODES) - len(markers.LANDMARK_IDS)
    t = time.perf_counter()
    tables = mm.tables()
    build_ms = (time.perf_counter() - t) * 1e3
    rng = np.random.default_rng(5)
    table = markers.robot_code_table()
    ids = rng.integers(0, min(count, 200), 64)  # IDs every count has, so each reads the same markers
    exact = [pattern_values(table[i], rng.uniform(0, 2 * np.pi)) for i in ids]
    misread = []
    for v, i in zip(exact, ids):
        v = pattern_values(table[i].copy(), 0.3)
        code = table[i].copy()
        code[:, 3] = ~code[:, 3]
        misread.append(pattern_values(code, 0.3))
    blurred = [blurred_values(table[i], rng.uniform(0, 2 * np.pi), 12.0, 1.5, 2.0, rng) for i in ids]

    def reader(expected_row=-1, masks=None, arena=None):
        kernels, energy = tables.blur_kernels, tables.blur_inv_energy
        nb, pop = masks if masks is not None else (tables.no_neighbours, tables.no_neighbours)
        arena_tables = tables.arena(arena)

        def read(values, expected=-1):
            return mm.read_pattern(values, tables.n_rings, tables.ring_len, tables.n_code_rhos, tables.edge_cos,
                                   tables.edge_sin, tables.sector_centres, tables.rotated_t, tables.chunks,
                                   SETTINGS.min_contrast, SETTINGS.max_bit_errors, SETTINGS.min_code_margin,
                                   expected, nb, pop, tables.no_word_index, kernels, energy, *arena_tables)
        return read

    read = reader()
    read(exact[0])  # compile / load the kernels
    t = time.perf_counter()
    neighbours = tables.neighbours()
    neighbours_ms = (time.perf_counter() - t) * 1e3
    track = reader(masks=neighbours)

    def per_reading(fn, values, expected=None):
        best = []
        for _ in range(repeat):
            t = time.perf_counter()
            for k, v in enumerate(values):
                fn(v) if expected is None else fn(v, expected[k])
            best.append((time.perf_counter() - t) / len(values) * 1e6)
        return float(np.median(best))

    ok_exact = sum(read(v)[0] for v in exact)
    ok_blur = sum(read(v)[0] for v in blurred)
    stress = {"read": 0, "wrong": 0, "readings": 0, "read_below_200": 0,
              "arena_read": 0, "arena_wrong": 0, "outside_read": 0, "outside_wrong": 0}
    if wrong_draws:
        # every code of the table, small, blurred (some beyond reading) and noisy: read or wrong;
        # and each reading again with an arena of ARENA robot IDs given, one with its own ID
        # among them and one without (read_pattern's runner-up among the arena's codes: an
        # arena without it must not read it as one of its own)
        srng = np.random.default_rng(17)
        arena_size = 20
        for i in range(count):
            others = np.delete(np.arange(count), i)
            arena = srng.choice(others, arena_size - 1, replace=False).tolist()
            inside = reader(arena=arena + [i])
            outside = reader(arena=srng.choice(others, arena_size, replace=False).tolist())
            for radius, sigma in ((8.0, 2.0), (10.0, 1.5), (10.0, 2.5), (12.0, 2.0), (14.0, 1.0)):
                for _ in range(wrong_draws):
                    values = blurred_values(table[i], srng.uniform(0, 2 * np.pi), radius, sigma, 3.0, srng)
                    ok, row, *_ = read(values)
                    stress["readings"] += 1
                    stress["read"] += bool(ok)
                    stress["wrong"] += bool(ok) and row != i
                    stress["read_below_200"] += bool(ok) and row == i < 200  # the same draws at every count
                    for key, fn in (("arena", inside), ("outside", outside)):
                        ok, row, *_ = fn(values)
                        stress[f"{key}_read"] += bool(ok) and row == i
                        stress[f"{key}_wrong"] += bool(ok) and row != i
    return {"codes": count, "tables_ms": build_ms, "neighbours_ms": neighbours_ms, "stress": stress,
            "exact_us": per_reading(read, exact), "misread_us": per_reading(read, misread),
            "blurred_us": per_reading(read, blurred), "tracking_us": per_reading(track, exact, [int(i) for i in ids]),
            "read_exact": int(ok_exact), "read_blurred": int(ok_blur), "readings": len(ids)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robot-codes", default="200,320", help="robot table sizes to compare (default 200,320)")
    parser.add_argument("--rounds", type=int, default=3, help="processes per size, alternately (default 3)")
    parser.add_argument("--repeat", type=int, default=30, help="timed passes over the readings per process")
    parser.add_argument("--wrong-ids", type=int, default=0, metavar="K",
                        help="also read every code K x 5 times small, blurred and noisy (8-14 px radius, blur "
                             "1-2.5 px, noise 3 grey levels) and count the readings given a wrong ID")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(one_count(args.one, args.repeat, args.wrong_ids)))
        return 0
    counts = [int(c) for c in args.robot_codes.split(",")]
    runs: dict[int, list[dict]] = {c: [] for c in counts}
    env = dict(os.environ, PYTHONPATH=ROOT)
    for _ in range(args.rounds):
        for c in counts:
            out = subprocess.run([sys.executable, __file__, "--one", str(c), "--repeat", str(args.repeat),
                                  "--wrong-ids", str(args.wrong_ids if not runs[c] else 0)],
                                 capture_output=True, text=True, env=env, check=True).stdout
            runs[c].append(json.loads(out.strip().splitlines()[-1]))
    keys = ("exact_us", "misread_us", "blurred_us", "tracking_us", "tables_ms", "neighbours_ms")
    print(f"load average: {open('/proc/loadavg').read().split()[:3]}")
    print("| robot codes | " + " | ".join(keys) + " | read exact / blurred |")
    print("|---" * (len(keys) + 2) + "|")
    for c in counts:
        cells = []
        for k in keys:
            v = np.array([r[k] for r in runs[c]])
            cells.append(f"{np.median(v):.2f} ({v.min():.2f}-{v.max():.2f})")
        r = runs[c][0]
        print(f"| {c} | " + " | ".join(cells) + f" | {r['read_exact']}/{r['readings']}, {r['read_blurred']}/{r['readings']} |")
    if args.wrong_ids:
        for c in counts:
            st = runs[c][0]["stress"]
            print(f"{c} robot codes: {st['readings']} small blurred noisy readings of every code, {st['read']} read, "
                  f"{st['wrong']} with a wrong ID; of IDs 0-199 (the same readings at every count) {st['read_below_200']} read")
            print(f"  the same with an arena of 20 robot IDs given: with its own ID {st['arena_read']} read right, "
                  f"{st['arena_wrong']} wrong; without it {st['outside_read']} read right (on the open set's terms), "
                  f"{st['outside_wrong']} wrong")
    return 0


if __name__ == "__main__":
    sys.exit(main())
