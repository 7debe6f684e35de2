#!/usr/bin/env python3
"""Position and heading accuracy of the localiser on the independent frames (imagegen), with
the frame's own calibration and with the true one, so that the localiser's error can be told
from the calibration's.

For each condition: robots found, position RMS / max (all, and where the black disc is >= 30
px across), heading RMS, for the own calibration (``calibrate_floor`` on the frame) and for
the true camera. Reads the frames from ``--cache`` (see scripts/bench_localiser.py).

Usage: python scripts/accuracy_independent.py --conditions 720p-blur1.5,720p-hard [--scenes 100]
           [--cache DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _stats(err, found, big):
    e = err[found]
    b = err[found & big]
    rms = lambda a: float(np.sqrt(np.mean(a ** 2))) if len(a) else float("nan")
    mx = lambda a: float(np.max(np.abs(a))) if len(a) else float("nan")
    return rms(e), mx(e), rms(b), mx(b)


def summary(results) -> dict:
    cat = lambda name: np.concatenate([getattr(r, name) for r in results])
    big = 2 * cat("disc_radius_px") >= 30
    out = {}
    for tag, f, p, h in (("own", "found", "position_error_mm", "heading_error_deg"),
                         ("true", "found_true_calib", "position_error_true_mm", "heading_error_true_deg")):
        found, pos, head = cat(f), cat(p), cat(h)
        r, m, rb, mb = _stats(pos, found, big)
        hr, hm, hrb, hmb = _stats(head, found, big)
        out[tag] = {"found_pct": 100.0 * found.mean(), "pos_rms": r, "pos_max": m, "pos_rms_big": rb,
                    "pos_max_big": mb, "head_rms": hr, "head_max": hm, "head_rms_big": hrb}
    out["wrong_ids"] = int(sum(r.wrong_ids + r.wrong_ids_true for r in results))
    out["false"] = int(sum(r.false_detections + r.false_true for r in results))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--conditions", required=True)
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--cache", default=None)
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    from imagegen import evaluate

    print("| condition | calib. | found | pos RMS / max (mm) | disc >= 30 px: RMS / max (mm) | heading RMS / max (deg) "
          "| heading RMS, >= 30 px | wrong IDs | false |")
    print("|---|---|---|---|---|---|---|---|---|")
    out = {}
    for name in args.conditions.split(","):
        results = [evaluate.evaluate(evaluate.cached_draw(name, seed, args.cache))
                   for seed in range(args.first_seed, args.first_seed + args.scenes)]
        s = out[name] = summary(results)
        for tag in ("own", "true"):
            t = s[tag]
            print(f"| {name} | {tag} | {t['found_pct']:.1f} % | {t['pos_rms']:.3f} / {t['pos_max']:.2f} | "
                  f"{t['pos_rms_big']:.3f} / {t['pos_max_big']:.2f} | {t['head_rms']:.3f} / {t['head_max']:.2f} | "
                  f"{t['head_rms_big']:.3f} | {s['wrong_ids']} | {s['false']} |", flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(out, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
