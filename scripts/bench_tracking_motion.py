#!/usr/bin/env python3
"""Tracking moving robots on the independent generator's frames, against a full search of each.

Each scene of a condition (imagegen.tags: 8 robots, the project's cards) is drawn at frames
0, 1, ..., ``--frames`` (imagegen.tags.draw_next_frame: every robot 4 mm a frame on or back and
3 deg a frame turned, blurred over the exposure, new sensor noise each frame). A tracking
localiser (the true calibration; no periodic full search unless ``--full-search-interval``)
searches frame 0 in full and tracks the rest; a second localiser searches every frame in full.
With ``--robot-ids`` both are given the scene's robot IDs, as the closed loop gives the
scenario's (``Localiser(robot_ids=...)``); ``--sweep`` sets the tracker's sweep of a band of the
frame a tracked frame (``Localiser(sweep=...)``: by default only while a robot of the given IDs
is not tracked, or, without ``--robot-ids``, while a ringed white centre was left unread).
Per condition:

* tracked frames that fell back to a full search, and tracked frames swept;
* robots found over the tracked frames, by tracking and by the full search of the same frames;
* tracked robots lost (found in a frame, not in the next) and wrong IDs or false detections;
* position and heading RMS / max of both;
* the median time of a tracked frame and of a full search of the same frames.

Usage: python scripts/bench_tracking_motion.py [--conditions vga-4,vga-blur1.5,vga-hard]
       [--scenes 10] [--frames 6] [--full-search-interval N] [--robot-ids]
       [--sweep missing|always|off] [--sweep-bands N] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchutil import load_average  # noqa: E402

DEFAULT_CONDITIONS = "vga-4,vga-20,vga-blur1.5,vga-hard,720p-blur1.5,720p-hard"
MATCH_RADIUS = 0.02  # m: a detection farther from its ID's robot is a wrong one


def _score(detections, truth, stats, key):
    """Adds the detections of one frame to stats[key]; returns the IDs found right."""
    right = set()
    for marker_id, pose in zip(detections.ids, detections.poses):
        k = np.flatnonzero(truth.ids == marker_id)
        if not len(k) or np.hypot(*(pose[:2] - truth.poses[k[0], :2])) > MATCH_RADIUS:
            stats[key + "_wrong"] += 1
            continue
        right.add(int(marker_id))
        stats[key + "_pos"].append(float(np.hypot(*(pose[:2] - truth.poses[k[0], :2]))))
        stats[key + "_head"].append(float(np.angle(np.exp(1j * (pose[2] - truth.poses[k[0], 2])))))
    stats[key + "_found"] += len(right)
    return right


def run_condition(name: str, scenes: int, frames: int, progress, interval: int = 10 ** 9,
                  robot_ids: bool = False, sweep: str = "missing", sweep_bands: int = 2) -> dict:
    from imagegen import evaluate, tags
    from testbed.vision.localiser import Localiser

    stats = {"frames": 0, "visible": 0, "fell_back": 0, "swept": 0, "lost": 0, "t_track": [], "t_full": []}
    for key in ("track", "full"):
        stats.update({key + "_found": 0, key + "_wrong": 0, key + "_pos": [], key + "_head": []})
    for seed in range(scenes):
        images, truth = tags.draw_families(name, seed, families=("ours",))
        calibration = evaluate.true_calibration(truth)
        ids = truth.ids if robot_ids else None
        tracker = Localiser(calibration, tracking=True, full_search_interval=interval, landmark_interval=10 ** 9,
                            robot_ids=ids, sweep=sweep, sweep_bands=sweep_bands)
        searcher = Localiser(calibration, tracking=False, landmark_interval=10 ** 9, robot_ids=ids)
        searcher.locate(images["ours"])  # (reads the landmarks once)
        previous = {int(i) for i in tracker.locate(images["ours"]).ids}
        for k in range(1, frames + 1):
            image, later = tags.draw_next_frame(name, seed, frames=k)
            t = time.perf_counter()
            tracked = tracker.locate(image)
            stats["t_track"].append(time.perf_counter() - t)
            best = np.inf
            for _ in range(3):
                t = time.perf_counter()
                full = searcher.locate(image)
                best = min(best, time.perf_counter() - t)
            stats["t_full"].append(best)
            stats["frames"] += 1
            stats["visible"] += len(later.ids)
            stats["fell_back"] += bool(tracked.full_search)
            now = _score(tracked, later, stats, "track")
            _score(full, later, stats, "full")
            stats["lost"] += len(previous - now)
            previous = now
        stats["swept"] += tracker.frames_swept
        progress(f"{name}: scene {seed + 1} of {scenes}")
    return stats


def summary(name: str, s: dict) -> dict:
    def rms_max(values, scale):
        a = np.abs(np.array(values)) * scale
        return (float(np.sqrt(np.mean(a ** 2))), float(a.max())) if len(a) else (float("nan"), float("nan"))

    return {
        "condition": name, "tracked_frames": s["frames"], "fell_back": s["fell_back"], "swept": s["swept"],
        "found_tracking": s["track_found"], "found_full_search": s["full_found"], "visible": s["visible"],
        "tracked_lost": s["lost"], "wrong_tracking": s["track_wrong"], "wrong_full_search": s["full_wrong"],
        "pos_mm_tracking": rms_max(s["track_pos"], 1e3), "pos_mm_full_search": rms_max(s["full_pos"], 1e3),
        "heading_deg_tracking": rms_max(s["track_head"], np.degrees(1.0)),
        "heading_deg_full_search": rms_max(s["full_head"], np.degrees(1.0)),
        "ms_tracked_frame": float(np.median(s["t_track"]) * 1e3),
        "ms_full_search": float(np.median(s["t_full"]) * 1e3),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--conditions", default=DEFAULT_CONDITIONS,
                        help=f"comma-separated imagegen condition names (default {DEFAULT_CONDITIONS})")
    parser.add_argument("--scenes", type=int, default=10, help="scenes per condition (default 10)")
    parser.add_argument("--frames", type=int, default=6, help="tracked frames after the first (default 6)")
    parser.add_argument("--full-search-interval", type=int, default=0, metavar="N",
                        help="the tracker's periodic full search every N frames, as the localiser's "
                             "full_search_interval (default 0: none, tracking alone)")
    parser.add_argument("--robot-ids", action="store_true",
                        help="give both localisers the scene's robot IDs, as the closed loop does")
    parser.add_argument("--sweep", choices=("missing", "always", "off"), default="missing",
                        help="the tracker's sweep of one band of the frame a tracked frame: while a robot "
                             "of the given IDs is not tracked, or without them while a ringed white centre "
                             "was left unread (default), in every tracked frame, or never")
    parser.add_argument("--sweep-bands", type=int, default=2, metavar="N",
                        help="bands of the frame's rows the sweep searches in turn (default 2)")
    parser.add_argument("--json", metavar="FILE", help="also write the summaries as JSON")
    args = parser.parse_args(argv)
    from imagegen import conditions as cond

    names = args.conditions.split(",")
    unknown = [n for n in names if n not in cond.CONDITIONS]
    if unknown:
        parser.error(f"unknown condition(s) {unknown}; choose from {list(cond.CONDITIONS)}")
    if args.scenes < 1 or args.frames < 1:
        parser.error("--scenes and --frames must be at least 1")
    if args.sweep_bands < 1:
        parser.error("--sweep-bands must be at least 1")
    if args.full_search_interval < 0:
        parser.error("--full-search-interval must be 0 (none) or a number of frames")
    print(f"load average {load_average()}; {args.scenes} scenes x {args.frames} tracked frames per condition; "
          f"robot IDs {'given' if args.robot_ids else 'not given'}, sweep {args.sweep} ({args.sweep_bands} bands)",
          file=sys.stderr)
    print("| condition | tracked frames (fell back to a full search; swept) | robots found: tracking / full search "
          "| tracked robots lost | wrong IDs or false: tracking / full | pos RMS / max (mm): tracking / full "
          "| heading RMS (deg): tracking / full | time median (ms): tracked frame / full search |")
    print("|---|---|---|---|---|---|---|---|")
    out = []
    for name in names:
        r = summary(name, run_condition(name, args.scenes, args.frames,
                                        lambda text: print(text, file=sys.stderr, flush=True),
                                        args.full_search_interval or 10 ** 9, args.robot_ids, args.sweep,
                                        args.sweep_bands))
        out.append(r)
        v = r["visible"]
        print(f"| {name} | {r['tracked_frames']} ({r['fell_back']}; {r['swept']}) | "
              f"{100 * r['found_tracking'] / v:.1f} / {100 * r['found_full_search'] / v:.1f} % of {v} | "
              f"{r['tracked_lost']} | {r['wrong_tracking']} / {r['wrong_full_search']} | "
              f"{r['pos_mm_tracking'][0]:.3f} / {r['pos_mm_tracking'][1]:.2f}, "
              f"{r['pos_mm_full_search'][0]:.3f} / {r['pos_mm_full_search'][1]:.2f} | "
              f"{r['heading_deg_tracking'][0]:.3f} / {r['heading_deg_full_search'][0]:.3f} | "
              f"{r['ms_tracked_frame']:.2f} / {r['ms_full_search']:.2f} |", flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(out, handle, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
