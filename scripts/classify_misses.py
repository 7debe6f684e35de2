#!/usr/bin/env python3
"""Why the localiser misses robots on the independent frames: every missed robot classified.

For each scene of the given imagegen conditions (true calibration, as the "found, true calib."
column of ``bench_localiser.py --conditions``), each robot the localiser misses is put in one
class by what the code reading gives at the robot's true pose (the pattern sampled about its
true centre on the marker plane, at the printed radius) and what the search gives near it:

* ``no candidate``: readable at the true pose, but no candidate of the full search (threshold
  blobs, white holes, white-centre peaks) lies within half a disc radius of its true centre;
* ``search/edge fit``: readable at the true pose and a candidate lies near, but no marker came
  out of it (the edge fit, the plane fit's radii, or the reading from the fitted pose failed);
* ``rings/contrast``: at the true pose the rings' tests of every reading fail (white centre,
  black rings, contrast, sector phase);
* ``code wrong``: at the true pose the blur-aware reading's best code is not the robot's;
* ``correlation``: the best code is right, but correlates below BLUR_LEAST_CORRELATION;
* ``lead``: the best code is right and correlates enough, but leads the runner-up by less than
  BLUR_LIKELIHOOD_RATIO; ``lead, arena passes`` when the runner-up among the arena's own robot
  codes (and every landmark code) would pass.

Usage: python scripts/classify_misses.py [--conditions vga-hard,vga-blur1.5] [--scenes 100]
           [--cache /tmp/igcache] [--arena]
``--arena`` localises with the arena's robot IDs given (``Localiser(robot_ids=...)``).
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from imagegen import conditions as cond, evaluate  # noqa: E402
from testbed.vision import detector, marker_measurement as mm  # noqa: E402
from testbed.vision.localiser import Localiser  # noqa: E402


def _sampled_pattern(gray, calib, xy, t):
    """The pattern's samples about plane point xy (2,) m on the robots' marker plane."""
    values = np.empty(t.local.shape[0])
    mm._sample_pattern(gray, float(xy[0]), float(xy[1]), float(t.robot_radii[0]), t.local,
                       np.ascontiguousarray(calib.plane_to_normalised(calib.marker_height), dtype=np.float64),
                       np.ascontiguousarray(calib.camera_matrix, dtype=np.float64),
                       np.ascontiguousarray(calib.distortion, dtype=np.float64)[:5].copy(), values)
    return values


def _code_rings(values, t):
    """The blur-aware reading's view of a sampled pattern: (contrast, middle grey, the two code
    rings normalised (2, samples), their phase (rad) and its strength)."""
    ring_len = t.ring_len
    levels = [np.median(values[r * ring_len:(r + 1) * ring_len]) for r in range(t.n_rings)]
    white, black = levels[0], levels[2]
    contrast = white - black
    mid = 0.5 * (white + black)
    base = t.n_rings * ring_len
    samples = len(t.edge_cos)
    per = t.n_code_rhos // 2
    code = values[base:base + t.n_code_rhos * samples].reshape(t.n_code_rhos, samples)
    q = np.stack([(code[g * per:(g + 1) * per].mean(axis=0) - mid) / max(contrast, 1e-6) for g in range(2)])
    d = np.abs(np.roll(q, -1, axis=1) - q).sum(axis=0)
    pc, ps = float((d * t.edge_cos).sum()), float((d * t.edge_sin).sum())
    return contrast, mid, q, math.atan2(ps, pc) / len(t.sector_centres), math.hypot(pc, ps)


def read_at_truth(gray, calib, xy, settings, arena_rows=None):
    """What the reading gives about plane point xy (2,) m: (class, detail dict)."""
    t = mm.tables()
    values = _sampled_pattern(gray, calib, xy, t)
    nb_masks, nb_pop = t.neighbours()
    ok, row, _, _, _, _, dark = mm.read_pattern(
        values, t.n_rings, t.ring_len, t.n_code_rhos, t.edge_cos, t.edge_sin, t.sector_centres, t.rotated_t,
        t.chunks, float(settings.min_contrast), int(settings.max_bit_errors), float(settings.min_code_margin), -1,
        nb_masks, nb_pop, t.word_index(), t.blur_kernels, t.blur_inv_energy, *t.no_arena)
    ring_len = t.ring_len
    contrast, mid, q, phase, strength = _code_rings(values, t)
    below = [(values[r * ring_len:(r + 1) * ring_len] < mid).sum() for r in range(3)]
    partial = np.empty((t.chunks.shape[0], 1 << mm.CHUNK_CELLS))
    r3, c1, c2 = mm.read_blurred(np.ascontiguousarray(q), phase, t.blur_kernels, t.blur_inv_energy, t.chunks, partial)
    code_contrast = mm.code_spread(np.ascontiguousarray(q)) * max(contrast, 1e-6)
    ok_blur = (strength > mm.BLUR_LEAST_PHASE_STRENGTH
               and mm.blurred_contrast(contrast, code_contrast) >= mm.BLUR_CONTRAST_FRACTION * settings.min_contrast
               and below[1] >= mm.BLUR_RING_SHARE * ring_len and below[2] >= mm.BLUR_RING_SHARE * ring_len
               and below[0] <= mm.BLUR_CENTRE_DARK * ring_len)
    detail = {"ok": bool(ok), "row": int(row), "c1": c1, "c2": c2, "contrast": contrast,
              "contrast_rel": contrast / settings.min_contrast,
              "code_contrast_rel": code_contrast / settings.min_contrast, "below": below, "strength": strength,
              "blur_row": r3}
    return ok, ok_blur, r3, c1, c2, detail


def arena_runner_up(gray, calib, xy, settings, arena_codes, true_code):
    """c1, c2 of the blur-aware reading with the runner-up among arena_codes (code indices)."""
    t = mm.tables()
    n_bits = len(t.sector_centres)
    rows = np.concatenate([np.arange(c * n_bits, (c + 1) * n_bits) for c in arena_codes])
    chunks = np.ascontiguousarray(t.chunks[:, rows])
    values = _sampled_pattern(gray, calib, xy, t)
    _, _, q, phase, _ = _code_rings(values, t)
    inv = np.ascontiguousarray(t.blur_inv_energy[:, arena_codes])
    partial = np.empty((t.chunks.shape[0], 1 << mm.CHUNK_CELLS))
    r, c1, c2 = mm.read_blurred(np.ascontiguousarray(q), phase, t.blur_kernels, inv, chunks, partial)
    return (arena_codes[r // n_bits] if r >= 0 else -1), c1, c2


def near_candidate(gray, settings, pixel, radius):
    c, _, _ = detector.find_candidates(gray, settings)
    b, _ = detector.find_bright_centres(gray, settings, None)
    pts = np.vstack([c.reshape(-1, 2), b.reshape(-1, 2)])
    return bool(len(pts) and np.linalg.norm(pts - pixel, axis=1).min() < 0.5 * radius)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--conditions", default="vga-hard,vga-blur1.5")
    p.add_argument("--scenes", type=int, default=100)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--cache", default="/tmp/igcache")
    p.add_argument("--arena", action="store_true", help="give the localiser the arena's robot IDs")
    p.add_argument("--verbose", action="store_true")
    args = p.parse_args(argv)
    n_bits = len(mm.tables().sector_centres)
    landmark_codes = np.flatnonzero(mm.tables().kinds == detector.LANDMARK)
    for name in args.conditions.split(","):
        classes = collections.Counter()
        radii = collections.defaultdict(list)
        robots = 0
        for seed in range(args.first_seed, args.first_seed + args.scenes):
            s = evaluate.cached_draw(name, seed, args.cache)
            calib = evaluate.true_calibration(s)
            ids = [int(i) for i in s.ids]
            loc = Localiser(calib, tracking=False, robot_ids=ids if args.arena else None)
            det = loc.locate(s.image)
            found, _, _, wrong, false = evaluate._score(det, s)
            robots += len(ids)
            if wrong or false:
                classes["WRONG/FALSE"] += wrong + false
            gray = detector.to_gray(np.asarray(s.image))
            settings = loc._settings
            px = s.project(np.column_stack([s.poses[:, :2], np.full(len(ids), cond.MARKER_HEIGHT)]))
            arena_codes = np.concatenate([np.array(sorted(ids)), landmark_codes])
            for k in np.flatnonzero(~found):
                ok, ok_blur, r3, c1, c2, d = read_at_truth(gray, calib, s.poses[k, :2], settings)
                true_row = ids[k]
                if ok and d["row"] == true_row:
                    cls = "search/edge fit" if near_candidate(gray, settings, px[k], s.disc_radius_px[k]) \
                        else "no candidate"
                elif not ok_blur:
                    cls = "rings/contrast"
                elif r3 // n_bits != true_row:
                    cls = "code wrong"
                elif c1 < mm.BLUR_LEAST_CORRELATION:
                    cls = "correlation"
                else:
                    code, a1, a2 = arena_runner_up(gray, calib, s.poses[k, :2], settings, arena_codes, true_row)
                    cls = "lead, arena passes" if code == true_row and mm.blurred_accepted(a1, a2) else "lead"
                classes[cls] += 1
                radii[cls].append(float(s.disc_radius_px[k]))
                if args.verbose:
                    print(name, seed, ids[k], f"r={s.disc_radius_px[k]:.1f}", cls,
                          {kk: (round(v, 3) if isinstance(v, float) else v) for kk, v in d.items()})
        missed = sum(v for k, v in classes.items() if k != "WRONG/FALSE")
        print(f"{name}: {robots} robots, {missed} missed ({100 * (1 - missed / robots):.1f} % found)"
              + (" [arena IDs given]" if args.arena else ""))
        for cls, n in classes.most_common():
            r = radii.get(cls, [])
            extra = f", disc radius {np.median(r):.1f} px ({min(r):.1f}-{max(r):.1f})" if r else ""
            print(f"  {cls:>20}: {n}{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
