#!/usr/bin/env python3
"""Accuracy and speed of the localiser.

Accuracy: the benchmark set of testbed.vision.benchset (default 500 generated frames, 4-12
robots each, tilted distorted camera with noise, blur, uneven light and motion blur), scored
against ground truth: position and heading errors, detection rate, ID errors, false detections.

Speed (median, min, max over repeated calls on the same frames):
  * full-frame search, 1280x720, 4 robots + 4 landmarks;
  * tracking (search windows only), same frames;
  * full-frame search, 1920x1080, 100 robots.

Usage: python scripts/bench_localiser.py [--frames 500] [--repeat 200] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from testbed.vision import benchset
from testbed.vision.localiser import Localiser


def timings(fn, repeat: int) -> dict:
    fn()  # warm up
    samples = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t)
    ms = np.array(samples) * 1e3
    return {"median_ms": float(np.median(ms)), "min_ms": float(ms.min()), "max_ms": float(ms.max()), "n": repeat}


def accuracy(frames: int, seed: int) -> dict:
    camera = benchset.bench_camera(seed)
    calibration = benchset.calibrate_bench_camera(camera)
    localiser = Localiser(calibration, tracking=False)
    score = benchset.Score()
    for frame, truth in benchset.generate(frames, seed=seed + 1, camera=camera):
        score.add(localiser.locate(frame), truth)
    out = score.summary()
    out["frames"] = frames
    out["calibration_rms_mm"] = calibration.rms_error_mm
    return out


def four_robot_frames(count: int = 8):
    """Frames of the default 720p camera (4 corner landmarks) with 4 robots each."""
    camera = benchset.bench_camera(3, {"landmarks": "corners"})
    calibration = benchset.calibrate_bench_camera(camera)
    frames = [f for f, _ in benchset.generate(count, seed=5, robots=(4, 4), camera=camera)]
    return calibration, frames


def hundred_robot_frame():
    """One 1920x1080 frame with 100 robots on a jittered grid over a 1.6 m x 1.6 m arena."""
    settings = {"width": 1920, "height": 1080, "arena_width": 1.6, "arena_depth": 1.6, "height_above_floor": 2.6,
                "tilt_deg": 10.0, "landmarks": "corners"}
    camera = benchset.bench_camera(4, settings)
    calibration = benchset.calibrate_bench_camera(camera)
    rng = np.random.default_rng(9)
    g = (np.arange(10) - 4.5) * 0.132
    xy = np.array([(x, y) for x in g for y in g]) + rng.uniform(-0.012, 0.012, (100, 2))
    poses = np.column_stack([xy, rng.uniform(-np.pi, np.pi, 100)])
    ids = np.arange(100) % 20  # 20 IDs: each appears five times, so positions are scored, not IDs
    # The camera refuses repeated IDs in one frame: render five groups of 20 distinct IDs with
    # the same frame index (the same noise) and paste each group's robots onto the empty scene.
    base, _ = camera.snapshot([], [], index=0)
    image = base.image.copy()
    for k in range(5):
        f, _ = camera.snapshot(poses[20 * k:20 * k + 20], ids[20 * k:20 * k + 20], index=0)
        changed = f.image != base.image
        image[changed] = f.image[changed]
    return calibration, image, poses


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=500, help="accuracy set size (default 500)")
    parser.add_argument("--repeat", type=int, default=200, help="timed calls per speed case (default 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the results to this JSON file")
    parser.add_argument("--skip-accuracy", action="store_true")
    args = parser.parse_args(argv)
    results = {}
    if not args.skip_accuracy:
        t = time.perf_counter()
        results["accuracy"] = accuracy(args.frames, args.seed)
        results["accuracy"]["seconds"] = time.perf_counter() - t
        a = results["accuracy"]
        print(f"accuracy over {a['frames']} frames, {a['visible']} visible markers:")
        print(f"  position error RMS {a['position_rms_mm']:.3f} mm, max {a['position_max_mm']:.3f} mm")
        print(f"  heading error RMS {a['heading_rms_deg']:.3f} deg, max {a['heading_max_deg']:.3f} deg")
        print(f"  detection rate {100 * a['detection_rate']:.3f} % ({a['detected']}/{a['visible']}), "
              f"ID errors {a['id_errors']}, false detections {a['false_detections']}")

    calibration, frames = four_robot_frames()
    full = Localiser(calibration, tracking=False)
    cycle = iter(())

    def next_frame():
        nonlocal cycle
        try:
            return next(cycle)
        except StopIteration:
            cycle = iter(frames)
            return next(cycle)

    results["full_720p_4_robots_4_landmarks"] = timings(lambda: full.locate(next_frame()), args.repeat)
    tracker = Localiser(calibration, tracking=True, full_search_interval=10 ** 9)
    still = frames[0]
    tracker.locate(still)
    results["tracking_720p_4_robots"] = timings(lambda: tracker.locate(still), args.repeat)
    assert not tracker.locate(still).full_search

    calibration100, image100, poses100 = hundred_robot_frame()
    loc100 = Localiser(calibration100, tracking=False, unique_ids=False)
    found = loc100.locate(image100)
    results["full_1080p_100_robots"] = timings(lambda: loc100.locate(image100), max(20, args.repeat // 5))
    d = np.hypot(*(found.poses[:, None, :2] - poses100[None, :, :2]).transpose(2, 0, 1)).min(axis=1)
    results["full_1080p_100_robots"]["found"] = int(len(found.ids))
    results["full_1080p_100_robots"]["position_rms_mm"] = float(np.sqrt(np.mean(d ** 2)) * 1e3)

    targets = {"full_720p_4_robots_4_landmarks": 3.0, "tracking_720p_4_robots": 0.5, "full_1080p_100_robots": 15.0}
    for name, target in targets.items():
        r = results[name]
        extra = f", found {r['found']}/100, RMS {r['position_rms_mm']:.3f} mm" if "found" in r else ""
        print(f"{name}: median {r['median_ms']:.2f} ms, min {r['min_ms']:.2f}, max {r['max_ms']:.2f} "
              f"(target {target} ms, n={r['n']}{extra})")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(results, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
