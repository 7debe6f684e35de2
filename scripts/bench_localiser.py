#!/usr/bin/env python3
"""Accuracy and speed of the localiser.

Accuracy: the benchmark set of testbed.vision.benchset (default 500 generated frames, 4-12
robots each, tilted distorted camera with noise, blur, uneven light and motion blur), scored
against ground truth: position and heading errors, detection rate, ID errors, false detections.

Speed (median, min, max of wall time per call, and the median process CPU time, over repeated
calls on the same frames):
  * full-frame search, 1280x720, 4 robots + 4 landmarks;
  * tracking (search windows only), same frames;
  * full-frame search, 1920x1080, 100 robots.

``--baseline REV [REV ...]`` also times the localiser of each git revision REV on the same
frames, call by call in turn with the current one (so load changes from other jobs hit all
alike), and prints the ratio of medians (to the first REV). The load average (/proc/loadavg)
is printed before and after.

Each of the 720p full-search frames has a localiser of its own, called in turn: a localiser
sees one scene, whose robots stay from one full search to the next, as in a run. The current
localiser is also timed given the robot IDs of the frame (``Localiser(robot_ids=...)``), and as
one localiser through the unrelated frames in turn (each frame then misses the robots of the
one before, so the local threshold's search runs as well as the white centres'), in turn with
the others.

``--stages`` also prints where the time of the current localiser goes, stage by stage (median
wall time of each stage called alone on the same frame): the image passes, the candidate
tests, the compiled per-marker measurement of the candidates a full search measures (the known
landmarks are skipped between their readings), and the rest of ``locate`` (bookkeeping).

Independent frames (``--conditions all`` or a comma-separated list of names of
imagegen.conditions.CONDITIONS): ``--scenes`` random scenes per condition from the independent
ray-cast generator (imagegen: the printed SVG sheets, real-lens and sensor effects), each
calibrated with ``calibrate_floor`` and localised; the table gives per condition the robots
found, wrong IDs, false detections (over both the full search and a tracking pass of the same
frame), position RMS / max (all, and where the black disc is >= 30 px across), heading RMS,
calibrations made and their reported (and expected, Calibration.expected_error_mm) against
their true floor error, how many calibrations' true error is above their 95 % bound
(Calibration.error_bound_mm), the robots found with the true calibration (with its wrong IDs, false
detections, position and heading errors), and for the motion-blur and
cable conditions the share of frames whose special marker was found. A second table gives the
same figures with the scene's robot IDs given to the localiser (``Localiser(robot_ids=...)``, as
a run gives them; ``--open-only`` skips it). ``--cache DIR`` keeps the generated frames (keyed by a hash of the
generator's sources) so that a second run only localises; ``--generate-only`` fills the cache.

Usage: python scripts/bench_localiser.py [--frames 500] [--repeat 200] [--baseline REV]
           [--skip-accuracy] [--stages] [--json out.json]
       python scripts/bench_localiser.py --conditions all [--scenes 100] [--cache DIR] [--markdown]
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchutil import load_average

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from testbed.vision import benchset
from testbed.vision.localiser import Localiser


def _stats(samples: list[float]) -> dict:
    ms = np.array(samples) * 1e3
    return {"median_ms": float(np.median(ms)), "min_ms": float(ms.min()), "max_ms": float(ms.max()), "n": len(ms)}


def timings(fns: dict, repeat: int) -> dict:
    """Wall and CPU time per call of each function in ``fns`` (name -> callable), called in turn."""
    for fn in fns.values():
        fn()  # warm up
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            c = time.process_time()
            t = time.perf_counter()
            fn()
            wall[name].append(time.perf_counter() - t)
            cpu[name].append(time.process_time() - c)
    out = {}
    for name in fns:
        out[name] = _stats(wall[name])
        out[name]["cpu_median_ms"] = float(np.median(cpu[name]) * 1e3)
    return out


def stage_times(calibration, image, repeat: int, unique_ids: bool = True) -> dict:
    """Median wall time (ms) of each stage of one full search of ``image``, each called alone."""
    import cv2

    from testbed.vision import detector, search_mask

    def median_ms(fn):
        fn()
        samples = []
        for _ in range(repeat):
            t = time.perf_counter()
            fn()
            samples.append(time.perf_counter() - t)
        return float(np.median(samples) * 1e3)

    loc = Localiser(calibration, tracking=False, unique_ids=unique_ids)
    settings = loc.settings
    gray = detector.to_gray(image)
    s = detector.search_scale(settings)
    small = search_mask.block_minimum(gray, s)
    block = max(3, (settings.threshold_block or int(min(61, 2 * (settings.max_radius_px / s) + 1))) | 1)

    def threshold():
        return cv2.adaptiveThreshold(small, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV, block,
                                     settings.threshold_offset)

    mask = threshold()
    filled = mask.copy()
    search_mask.fill_pinholes(filled)
    out = {"min_image": median_ms(lambda: search_mask.block_minimum(gray, s)),
           "threshold": median_ms(threshold),
           "pinholes": median_ms(lambda: search_mask.fill_pinholes(mask.copy())),
           "contours": median_ms(lambda: cv2.findContours(filled, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE))}
    candidates = median_ms(lambda: detector.find_candidates(gray, settings, with_reserve=True))
    out["candidate_tests"] = candidates - sum(out.values())
    centres, shapes, from_centre, reserve = detector.find_candidates(gray, settings, with_reserve=True)
    loc.locate(image)
    # as locate does between landmark readings: the candidates away from the landmarks it knows
    known = loc._landmarks
    first = ~reserve
    if len(known.ids):
        d = np.linalg.norm(centres[:, None, :] - known.pixels[None, :, :], axis=2)
        first &= ~(d < np.sqrt(np.abs(known.shapes[:, 0] * known.shapes[:, 2] - known.shapes[:, 1] ** 2))).any(axis=1)
    out["measured"] = int(first.sum())
    out["measurement"] = median_ms(lambda: loc._measure(gray, centres[first], shapes[first], from_centre[first]))
    out["locate"] = median_ms(lambda: loc.locate(image))
    out["rest"] = out["locate"] - candidates - out["measurement"]
    return out


def baseline_localiser_class(rev: str):
    """The Localiser class of git revision ``rev``, imported as a private copy of testbed.vision."""
    root = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True,
                          check=True).stdout.strip()
    names = subprocess.run(["git", "ls-tree", "--name-only", rev, "testbed/vision/"], cwd=root,
                           capture_output=True, text=True, check=True).stdout.split()
    package = "_baseline_vision_" + re.sub(r"\W", "_", rev)
    folder = os.path.join(tempfile.mkdtemp(prefix="bench-localiser-"), package)
    os.makedirs(folder)
    for name in names:
        if not name.endswith(".py"):
            continue
        text = subprocess.run(["git", "show", f"{rev}:{name}"], cwd=root, capture_output=True, text=True,
                              check=True).stdout
        text = text.replace("testbed.vision", package)
        with open(os.path.join(folder, os.path.basename(name)), "w", encoding="utf-8") as handle:
            handle.write(text)
    sys.path.insert(0, os.path.dirname(folder))
    return importlib.import_module(package + ".localiser").Localiser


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


def four_robot_frames(count: int = 8, with_ids: bool = False):
    """Frames of the default 720p camera (4 corner landmarks) with 4 robots each (and, with
    ``with_ids``, each frame's sorted robot IDs)."""
    camera = benchset.bench_camera(3, {"landmarks": "corners"})
    calibration = benchset.calibrate_bench_camera(camera)
    pairs = list(benchset.generate(count, seed=5, robots=(4, 4), camera=camera))
    frames = [f for f, _ in pairs]
    if with_ids:
        return calibration, frames, [sorted(int(i) for i in truth.ids) for _, truth in pairs]
    return calibration, frames


def hundred_robot_frame():
    """One 1920x1080 frame with 100 robots on a jittered grid over a 1.6 m x 1.6 m arena."""
    camera, calibration, poses = benchset.hundred_robot_scene()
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


def _fmt(value, digits=2):
    return "-" if value is None or (isinstance(value, float) and not np.isfinite(value)) else f"{value:.{digits}f}"


def _arena_factory(sample):
    """A localiser factory for imagegen.evaluate.evaluate that gives the localiser the scene's robot IDs."""
    ids = [int(i) for i in sample.ids]
    return lambda calib, tracking: Localiser(calib, tracking=tracking, robot_ids=ids)


def independent_table(names: list[str], scenes: int, cache: str | None, first_seed: int = 0,
                      generate_only: bool = False, arena: bool = True) -> dict:
    """Run the conditions on the independent generator's frames; print the table, return the summaries.

    With ``arena`` each frame is localised a second time with the scene's robot IDs given
    (``Localiser(robot_ids=...)``, as a run does), and a second table gives those figures
    (summaries under ``NAME (arena IDs)``)."""
    from imagegen import conditions as cond, evaluate

    out = {}
    header = ("| condition | frames | robots found | wrong IDs | false det. | pos RMS / max (mm) | "
              "pos RMS / max, disc >= 30 px (mm) | heading RMS (deg) | calibrated | calib. error reported / true "
              "(median mm) | calib. error expected / true, checked calib. (median mm) | true above 95 % bound | "
              "found, true calib. | "
              "wrong IDs / false det., true calib. | pos RMS / max, true calib. (mm) | heading RMS, true calib. (deg) | "
              "marker found (motion/cable) | tracking lost |")
    rows = []
    arena_rows = []
    for name in names:
        results = []
        known = []
        t = time.perf_counter()
        for seed in range(first_seed, first_seed + scenes):
            sample = evaluate.cached_draw(name, seed, cache)
            if not generate_only:
                results.append(evaluate.evaluate(sample))
                if arena:
                    known.append(evaluate.evaluate(sample, localiser_factory=_arena_factory(sample)))
        if generate_only:
            print(f"{name}: {scenes} scenes generated ({time.perf_counter() - t:.0f} s)", flush=True)
            continue
        for label, res, table in ((name, results, rows), (f"{name} (arena IDs)", known, arena_rows)):
            if not res:
                continue
            s = evaluate.summarise(res)
            s["seconds"] = time.perf_counter() - t
            out[label] = s
            table.append(f"| {label} | {s['frames']} | {s['found_pct']:.1f} % of {s['robots']} | {s['wrong_ids']} | "
                         f"{s['false_detections']} | {_fmt(s['pos_rms_mm'], 3)} / {_fmt(s['pos_max_mm'])} | "
                         f"{_fmt(s['pos_rms_big_mm'], 3)} / {_fmt(s['pos_max_big_mm'])} | {_fmt(s['heading_rms_deg'], 3)} | "
                         f"{s['calibrated']}/{s['frames']} | {_fmt(s['calib_reported_rms_mm'], 3)} / "
                         f"{_fmt(s['calib_true_rms_mm'], 3)} | {_fmt(s['calib_expected_rms_mm'], 3)} / "
                         f"{_fmt(s['calib_true_rms_checked_mm'], 3)} | {s['calib_above_bound']} of "
                         f"{s['calib_with_bound']} | {s['found_true_calib_pct']:.1f} % | "
                         f"{s['wrong_ids_true_calib']} / {s['false_true_calib']} | "
                         f"{_fmt(s['pos_rms_true_calib_mm'], 3)} / {_fmt(s['pos_max_true_calib_mm'])} | "
                         f"{_fmt(s['heading_rms_true_calib_deg'], 3)} | "
                         f"{_fmt(s['special_found_pct'], 0)}{' %' if np.isfinite(s['special_found_pct']) else ''} | "
                         f"{s['tracking_lost']} |")
            print(table[-1], flush=True)
            if table is rows:  # (the same calibrations in both passes)
                for message in s["refusals"]:
                    print(f"    refused: {message}")
    for title, table in (("no robot IDs given (open set)", rows), ("the arena's robot IDs given", arena_rows)):
        if table:
            print()
            print(f"{title}:")
            print(header)
            print("|" + "---|" * (header.count("|") - 1))
            for row in table:
                print(row)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=500, help="accuracy set size (default 500)")
    parser.add_argument("--repeat", type=int, default=200, help="timed calls per speed case (default 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the results to this JSON file")
    parser.add_argument("--skip-accuracy", action="store_true")
    parser.add_argument("--baseline", metavar="REV", nargs="+",
                        help="also time the localiser of these git revisions, in turn")
    parser.add_argument("--stages", action="store_true", help="also time the stages of the current localiser")
    parser.add_argument("--conditions", help="'all' or names of imagegen conditions: the independent-frame table only")
    parser.add_argument("--scenes", type=int, default=100, help="scenes per condition (default 100)")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--cache", help="folder for the generated frames")
    parser.add_argument("--generate-only", action="store_true", help="only fill the cache")
    parser.add_argument("--open-only", action="store_true",
                        help="independent frames: skip the second pass with the arena's robot IDs given")
    args = parser.parse_args(argv)
    results = {}
    if args.conditions:
        from imagegen import conditions as cond

        names = list(cond.CONDITIONS) if args.conditions == "all" else args.conditions.split(",")
        unknown = [n for n in names if n not in cond.CONDITIONS]
        if unknown:
            parser.error(f"unknown condition(s) {unknown}; choose from {list(cond.CONDITIONS)}")
        results["independent"] = independent_table(names, args.scenes, args.cache, args.first_seed, args.generate_only,
                                                 not args.open_only)
        if args.json:
            with open(args.json, "w", encoding="utf-8") as handle:
                json.dump(results, handle, indent=2, default=float)
        return 0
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

    variants = {"current": Localiser}
    for rev in args.baseline or ():
        variants[f"baseline {rev}"] = baseline_localiser_class(rev)
    results["load_average_before"] = load_average()
    print(f"load average before the speed cases: {results['load_average_before']}")
    calibration, frames, ids720 = four_robot_frames(with_ids=True)

    def per_frame(localisers):
        # (one localiser per frame, the frames in turn: each localiser sees one scene, whose
        # robots stay from one full search to the next, as in a run)
        state = {"i": 0}

        def call():
            i = state["i"] % len(frames)
            localisers[i].locate(frames[i])
            state["i"] += 1
        return call

    fns = {k: per_frame([cls(calibration, tracking=False) for _ in frames]) for k, cls in variants.items()}
    # (the arena's robot IDs given: no search of the local threshold once all are found)
    fns["current, robot IDs given"] = per_frame([Localiser(calibration, tracking=False, robot_ids=ids)
                                                 for ids in ids720])
    # (one localiser through the unrelated scenes in turn: every frame then misses the robots of
    # the one before, so both searches run in each)
    fns["current, unrelated scenes in turn"] = per_frame([Localiser(calibration, tracking=False)] * len(frames))
    results["full_720p_4_robots_4_landmarks"] = timings(fns, args.repeat)
    still = frames[0]
    fns = {}
    for k, cls in variants.items():
        tracker = cls(calibration, tracking=True, full_search_interval=10 ** 9)
        tracker.locate(still)
        assert not tracker.locate(still).full_search
        fns[k] = (lambda t: (lambda: t.locate(still)))(tracker)
    results["tracking_720p_4_robots"] = timings(fns, args.repeat)

    calibration100, image100, poses100 = hundred_robot_frame()
    fns = {}
    found100 = {}
    for k, cls in variants.items():
        loc100 = cls(calibration100, tracking=False, unique_ids=False)
        loc100.locate(image100)
        found100[k] = loc100.locate(image100)  # (the second call, as the timed ones)
        fns[k] = (lambda t: (lambda: t.locate(image100)))(loc100)
    loc100 = Localiser(calibration100, tracking=False, unique_ids=False, robot_ids=range(20))
    loc100.locate(image100)
    found100["current, robot IDs given"] = loc100.locate(image100)
    fns["current, robot IDs given"] = lambda: loc100.locate(image100)
    results["full_1080p_100_robots"] = timings(fns, max(20, args.repeat // 5))
    for k, found in found100.items():
        d = np.hypot(*(found.poses[:, None, :2] - poses100[None, :, :2]).transpose(2, 0, 1)).min(axis=1)
        results["full_1080p_100_robots"][k]["found"] = int(len(found.ids))
        results["full_1080p_100_robots"][k]["position_rms_mm"] = float(np.sqrt(np.mean(d ** 2)) * 1e3)
    if args.stages:
        rows = {"full_720p_4_robots_4_landmarks": stage_times(calibration, frames[0].image, args.repeat),
                "full_1080p_100_robots": stage_times(calibration100, image100, max(20, args.repeat // 5), False)}
        tracker = Localiser(calibration, tracking=True, full_search_interval=10 ** 9)
        tracker.locate(still)
        tracks = tracker._tracks
        from testbed.vision import detector

        gray = detector.to_gray(np.asarray(still.image))
        measure = timings({"m": lambda: tracker._measure(gray, tracks.centres + tracks.velocities, tracks.shapes, None,
                                                          True, tracks.ids)}, args.repeat)["m"]["median_ms"]
        whole = timings({"t": lambda: tracker.locate(still)}, args.repeat)["t"]["median_ms"]
        rows["tracking_720p_4_robots"] = {"measurement": measure, "locate": whole, "rest": whole - measure}
        results["stages"] = rows
        print("stages of the current localiser (median ms, each stage called alone):")
        for name, r in rows.items():
            print(f"  {name}: " + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()))
    results["load_average_after"] = load_average()
    print(f"load average after the speed cases: {load_average()}")

    targets = {"full_720p_4_robots_4_landmarks": 2.5, "tracking_720p_4_robots": 0.35, "full_1080p_100_robots": 13.0}
    for name, target in targets.items():
        print(f"{name} (target {target} ms):")
        for k, r in results[name].items():
            extra = f", found {r['found']}/100, RMS {r['position_rms_mm']:.3f} mm" if "found" in r else ""
            print(f"  {k:>24}: median {r['median_ms']:.2f} ms, min {r['min_ms']:.2f}, max {r['max_ms']:.2f}, "
                  f"CPU median {r['cpu_median_ms']:.2f} ms (n={r['n']}{extra})")
        if len(variants) > 1:
            base = results[name][list(variants)[1]]["median_ms"]
            print(f"  {'speed-up (median)':>24}: {base / results[name]['current']['median_ms']:.2f}x")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(results, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
