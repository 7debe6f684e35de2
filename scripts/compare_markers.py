#!/usr/bin/env python3
"""The project's circle markers against OpenCV ArUco and AprilTag 3 on the same frames.

Each scene (12 robots at random poses, the benchmark camera: 20 deg tilt, C525 distortion,
noise, blur, uneven light) is rendered three times by the same synthetic camera, once with each
marker family at the same size: the project's marker (54 mm black disc on a 60 mm card), an
ArUco DICT_4X4_50 tag and an AprilTag tag36h11, each with a 54 mm black square on a 60 mm white
card. Robot bodies are 90 mm across here so the square cards fit on them. All three use the same
calibration (lens model intrinsics, floor homography from the landmarks, marker plane at 53 mm):

* ours: Localiser.locate with tracking off (every frame searched in full; landmarks, which
  the tags do not have to find, are read on the first frame only); tracking timed separately;
* ArUco: cv2.aruco.ArucoDetector with sub-pixel corner refinement; the centre is the crossing
  of the diagonals of the four corners on the marker plane (exact under perspective), the
  heading the direction of the tag's top edge;
* AprilTag 3: pupil_apriltags.Detector(tag36h11, quad_decimate=2, refine_edges) as in the
  reference measurements; its corners are shifted by -0.5 px to OpenCV's pixel convention
  (pupil-apriltags puts pixel centres at +0.5), then treated as ArUco's.

Prints one table: time per frame (median, min, max of wall time; median process CPU time) and position / heading errors against
ground truth (RMS, max) and the detection rate.

``--independent all`` (or a comma-separated list of imagegen condition names) runs the three
families instead on the independent generator's scenes (imagegen.tags: the same camera, lens,
blur, light and sensor per scene for every family, 90 mm robot bodies carrying the project's
printed card or a 54 mm tag on a 60 mm card), ``--scenes`` per condition, all located with the
scene's true calibration, and prints per condition and method the detection rate, wrong IDs or
positions, position and heading RMS, and the median time per frame (``--repeat`` calls of each
method per scene, the methods in turn). A further row per condition (unless ``--no-next-frame``)
is ours tracking: each scene drawn again one frame later (imagegen.tags.draw_next_frame: every
robot 4 mm on or back and 3 deg turned over the frame, blurred over the exposure), located by a
tracking localiser that searched the first frame in full; its time is that of the tracked frame,
and the row says how many of those frames fell back to a full search. The peers have no
tracking: their time per frame is that of their detection.

Usage: python scripts/compare_markers.py [--frames 60] [--markdown] [--opencv-threads N]
       python scripts/compare_markers.py --independent all [--scenes 30] [--repeat 3]
(pupil-apriltags is optional: pip install pupil-apriltags; without it the AprilTag row is skipped)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import cv2
import numpy as np

from benchutil import load_average

sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.dirname(__import__("os").path.abspath(__file__))))

from testbed.camera.scene import MarkerShapes, RobotBody
from testbed.camera.synthetic import SyntheticCamera
from testbed.vision import benchset, markers
from testbed.vision.localiser import Localiser

CARD = markers.ROBOT_MARKER_DIAMETER  # 60 mm square card for the tags
BLACK = 2 * markers.ROBOT_GEOMETRY.black_outer  # 54 mm black square, as our black disc
BODY = RobotBody(radius=0.045)


def tag_polygons(cells: np.ndarray) -> list:
    """Polygons of a square tag whose cell grid (n, n) (1 = white) includes its black border."""
    n = cells.shape[0]
    cell = BLACK / n
    half_card, half = CARD / 2, BLACK / 2
    square = lambda x0, y0, x1, y1: np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)  # noqa: E731
    out = [(square(-half_card, -half_card, half_card, half_card), markers.WHITE),
           (square(-half, -half, half, half), markers.BLACK)]
    for r in range(n):
        for c in range(n):
            if cells[r, c]:
                # image row r (down) -> marker y decreasing; column c -> marker x (the heading)
                x0, x1 = -half + c * cell, -half + (c + 1) * cell
                y1, y0 = half - r * cell, half - (r + 1) * cell
                out.append((square(x0, y0, x1, y1), markers.WHITE))
    return out


class TagShapes(MarkerShapes):
    """Robot markers drawn as tags of an OpenCV dictionary (cells incl. border = ``cells``)."""

    def __init__(self, dictionary_id: int, cells: int) -> None:
        super().__init__()
        self.dictionary = cv2.aruco.getPredefinedDictionary(dictionary_id)
        self.cells = cells
        self.robot_ids = tuple(range(50))

    def robot(self, marker_id: int):
        key = ("tag", int(marker_id))
        if key not in self._cache:
            img = cv2.aruco.generateImageMarker(self.dictionary, int(marker_id), self.cells)
            self._cache[key] = tag_polygons(img > 127)
        return self._cache[key]


def cameras(seed: int):
    base = benchset.bench_camera(seed)
    scene = dataclasses.replace(base.scene, body=BODY)
    families = {
        "ours": MarkerShapes(),
        "aruco": TagShapes(cv2.aruco.DICT_4X4_50, 6),
        "apriltag": TagShapes(cv2.aruco.DICT_APRILTAG_36h11, 8),
    }
    return base, {name: SyntheticCamera(base.model, scene, base.effects, base.timing, seed, check_view=False,
                                        shapes=shapes) for name, shapes in families.items()}


def scenes(count: int, seed: int, obstacles: np.ndarray):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        poses = benchset.random_poses(rng, 12, obstacles, min_gap=0.03, obstacle_radius=0.05)
        # random_poses spaces 70 mm bodies; these are 90 mm, so spread them further apart
        ids = rng.choice(20, 12, replace=False)
        yield poses, ids


def tag_poses(corners_px: list, calibration, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres (K,2) m and headings (K,) of tags from their corners [(4,2) px, TL TR BR BL]."""
    if not corners_px:
        return np.zeros((0, 2)), np.zeros(0)
    c = calibration.pixels_to_plane(np.array(corners_px, float).reshape(-1, 4, 2), height)
    p0, p1, p2, p3 = c[:, 0], c[:, 1], c[:, 2], c[:, 3]
    # diagonals p0-p2 and p1-p3 cross at the square's centre
    d1, d2 = p2 - p0, p3 - p1
    det = d1[:, 0] * (-d2[:, 1]) - d1[:, 1] * (-d2[:, 0])
    rhs = p1 - p0
    t = (rhs[:, 0] * (-d2[:, 1]) - rhs[:, 1] * (-d2[:, 0])) / det
    centres = p0 + t[:, None] * d1
    top = (p1 - p0) + (p2 - p3)
    return centres, np.arctan2(top[:, 1], top[:, 0])


def score(found_ids, centres, headings, truth, stats) -> None:
    stats["visible"] += len(truth.ids)
    for i, c, h in zip(found_ids, centres, headings):
        hit = np.flatnonzero(truth.ids == i)
        if not len(hit) or np.hypot(*(truth.poses[hit[0], :2] - c)) > 0.02:
            stats["wrong"] += 1
            continue
        stats["detected"] += 1
        stats["pos"].append(np.hypot(*(truth.poses[hit[0], :2] - c)))
        stats["head"].append(np.angle(np.exp(1j * (h - truth.poses[hit[0], 2]))))


def _tag_results(family, result):
    if family == "aruco":
        corners, ids, _ = result
        ids = [] if ids is None else ids.reshape(-1).tolist()
        return ids, [c.reshape(4, 2) for c in corners]
    return [d.tag_id for d in result], [np.asarray(d.corners, float) - 0.5 for d in result]


TRACKED = "ours, next frame tracked"


def independent(names: list[str], scenes: int, repeat: int = 3, next_frame: bool = True) -> None:
    """The three families on the independent generator's scenes of each condition (see the docstring):
    each scene's frame located ``repeat`` times by each method, the methods in turn, the first
    call of each scored. With ``next_frame``, also the scene one frame later
    (:func:`imagegen.tags.draw_next_frame`: every robot moved and turned, with motion blur) located
    by ours tracking from the first frame (a new tracker for each call, which searches the first
    frame in full; the time is that of the tracked frame alone)."""
    from imagegen import evaluate, tags

    aruco_params = cv2.aruco.DetectorParameters()
    aruco_params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), aruco_params)
    methods = {"ours": ("ours", None), "ArUco 4x4_50": ("aruco", aruco.detectMarkers)}
    try:
        import pupil_apriltags

        april = pupil_apriltags.Detector(families="tag36h11", nthreads=1, quad_decimate=2.0, refine_edges=1)
        methods["AprilTag 36h11"] = ("apriltag", april.detect)
    except ImportError:
        print("pupil-apriltags is not installed: skipping AprilTag (pip install pupil-apriltags)", file=sys.stderr)
    families = tuple(f for f, _ in methods.values())
    print("| condition | method | detected (%) | wrong ID/pos | pos RMS (mm) | heading RMS (deg) | time median (ms) |")
    print("|---|---|---|---|---|---|---|")
    labels = list(methods) + ([TRACKED] if next_frame else [])
    for name in names:
        stats = {m: {"visible": 0, "detected": 0, "wrong": 0, "pos": [], "head": [], "t": [], "offset": None,
                     "full": 0} for m in labels}
        for seed in range(scenes):
            images, truth = tags.draw_families(name, seed, families)
            calibration = evaluate.true_calibration(truth)
            height = calibration.marker_height
            ours = Localiser(calibration, tracking=False, landmark_interval=10 ** 9)
            ours.locate(images["ours"])  # (the first call reads the landmarks, which tags need not find)
            if next_frame:
                later, later_truth = tags.draw_next_frame(name, seed)
            for round_ in range(repeat):
                if next_frame:
                    st = stats[TRACKED]
                    tracker = Localiser(calibration, tracking=True, full_search_interval=10 ** 9,
                                        landmark_interval=10 ** 9)
                    tracker.locate(images["ours"])
                    t = time.perf_counter()
                    result = tracker.locate(later)
                    st["t"].append(time.perf_counter() - t)
                    if not round_:
                        st["full"] += bool(result.full_search)
                        score(result.ids, result.poses[:, :2], result.poses[:, 2], later_truth, st)
                for label, (family, detect) in methods.items():
                    st = stats[label]
                    image = images[family]
                    t = time.perf_counter()
                    result = ours.locate(image) if family == "ours" else detect(image)
                    st["t"].append(time.perf_counter() - t)
                    if round_:
                        continue
                    if family == "ours":
                        score(result.ids, result.poses[:, :2], result.poses[:, 2], truth, st)
                        continue
                    ids, corners = _tag_results(family, result)
                    centres, headings = tag_poses(corners, calibration, height)
                    if family == "apriltag" and len(ids):
                        if st["offset"] is None:
                            k = [truth.ids.tolist().index(i) for i in ids if i in truth.ids]
                            j = [n for n, i in enumerate(ids) if i in truth.ids]
                            if k:
                                mean = np.angle(np.mean(np.exp(1j * (truth.poses[k, 2] - headings[j]))))
                                st["offset"] = float(np.round(mean / (np.pi / 2)) * (np.pi / 2))
                        headings = headings + (st["offset"] or 0.0)
                    score(ids, centres, headings, truth, st)
        for label, st in stats.items():
            pos = np.array(st["pos"]) * 1e3
            head = np.degrees(np.array(st["head"]))
            rms = lambda a: float(np.sqrt(np.mean(a ** 2))) if len(a) else float("nan")  # noqa: E731
            if label == TRACKED:
                label = f"{TRACKED} ({st['full']} of {scenes} searched in full)"
            print(f"| {name} | {label} | {100.0 * st['detected'] / max(st['visible'], 1):.1f} | {st['wrong']} | "
                  f"{rms(pos):.3f} | {rms(head):.3f} | {np.median(st['t']) * 1e3:.2f} |", flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--independent", metavar="CONDITIONS",
                        help="'all' or imagegen condition names: the families on the independent generator's scenes")
    parser.add_argument("--scenes", type=int, default=30, help="scenes per condition with --independent")
    parser.add_argument("--repeat", type=int, default=3,
                        help="with --independent: calls of each method per scene, the methods in turn (the time "
                             "is the median over all of them; the first call is scored)")
    parser.add_argument("--no-next-frame", action="store_true",
                        help="with --independent: leave out the row of ours tracking each scene's next frame "
                             "(its robots moved and turned; one more frame drawn per scene)")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    parser.add_argument("--opencv-threads", type=int, default=None, metavar="N",
                        help="cv2.setNumThreads(N) first (ArUco parallelises over OpenCV's worker threads; "
                             "1 compares single-threaded work)")
    args = parser.parse_args(argv)
    if args.opencv_threads is not None:
        cv2.setNumThreads(args.opencv_threads)
    if args.independent:
        from imagegen import conditions as cond

        names = list(cond.CONDITIONS) if args.independent == "all" else args.independent.split(",")
        unknown = [n for n in names if n not in cond.CONDITIONS]
        if unknown:
            parser.error(f"unknown condition(s) {unknown}; choose from {list(cond.CONDITIONS)}")
        if args.repeat < 1:
            parser.error("--repeat must be at least 1")
        independent(names, args.scenes, args.repeat, not args.no_next_frame)
        return 0

    base, cams = cameras(args.seed)
    calibration = benchset.calibrate_bench_camera(base)
    height = calibration.marker_height
    obstacles = np.array([[lm.x, lm.y] for lm in base.scene.landmarks])
    methods = {}
    ours = Localiser(calibration, tracking=False)
    methods["ours (full search)"] = ("ours", lambda img: ours.locate(img))
    aruco_params = cv2.aruco.DetectorParameters()
    aruco_params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), aruco_params)
    methods["OpenCV ArUco 4x4_50, sub-pixel"] = ("aruco", lambda img: aruco.detectMarkers(img))
    try:
        import pupil_apriltags

        april = pupil_apriltags.Detector(families="tag36h11", nthreads=1, quad_decimate=2.0, refine_edges=1)
        methods["AprilTag 3 tag36h11, decimate 2"] = ("apriltag", lambda img: april.detect(img))
    except ImportError:
        print("pupil-apriltags is not installed: skipping AprilTag (pip install pupil-apriltags)", file=sys.stderr)

    frames = {name: [] for name in cams}
    truths = []
    for poses, ids in scenes(args.frames, args.seed + 1, obstacles):
        for name, cam in cams.items():
            frame, truth = cam.snapshot(poses, ids)
            frames[name].append(frame.image)
        truths.append(truth)

    # Time the methods interleaved, frame by frame, so that changes of the machine's load
    # (it may be shared) affect them alike.
    results = {label: [] for label in methods}
    times = {label: [] for label in methods}
    cpu = {label: [] for label in methods}
    load_before = load_average()
    for k in range(len(truths)):
        for label, (family, detect) in methods.items():
            image = frames[family][k]
            if k == 0:
                detect(image)  # warm up
            c = time.process_time()
            t = time.perf_counter()
            results[label].append(detect(image))
            times[label].append(time.perf_counter() - t)
            cpu[label].append(time.process_time() - c)
    rows = []
    for label, (family, detect) in methods.items():
        stats = {"visible": 0, "detected": 0, "wrong": 0, "pos": [], "head": []}
        offset = None
        for result, truth in zip(results[label], truths):
            if family == "ours":
                score(result.ids, result.poses[:, :2], result.poses[:, 2], truth, stats)
                continue
            if family == "aruco":
                corners, ids, _ = result
                ids = [] if ids is None else ids.reshape(-1).tolist()
                corners = [c.reshape(4, 2) for c in corners]
            else:
                ids = [d.tag_id for d in result]
                corners = [np.asarray(d.corners, float) - 0.5 for d in result]
            centres, headings = tag_poses(corners, calibration, height)
            if family == "apriltag":
                if offset is None and len(ids):
                    # pupil-apriltags starts its corner list at another corner: find which quarter turn
                    k = [truth.ids.tolist().index(i) for i in ids if i in truth.ids]
                    j = [n for n, i in enumerate(ids) if i in truth.ids]
                    mean = np.angle(np.mean(np.exp(1j * (truth.poses[k, 2] - headings[j]))))
                    offset = float(np.round(mean / (np.pi / 2)) * (np.pi / 2))
                headings = headings + (offset or 0.0)
            score(ids, centres, headings, truth, stats)
        ms = np.array(times[label]) * 1e3
        pos = np.array(stats["pos"]) * 1e3
        head = np.degrees(np.array(stats["head"]))
        rows.append((label, np.median(ms), ms.min(), ms.max(), np.median(cpu[label]) * 1e3,
                     np.sqrt(np.mean(pos ** 2)) if len(pos) else np.nan, pos.max() if len(pos) else np.nan,
                     np.sqrt(np.mean(head ** 2)) if len(head) else np.nan,
                     np.abs(head).max() if len(head) else np.nan,
                     100.0 * stats["detected"] / max(stats["visible"], 1), stats["wrong"]))

    tracker = Localiser(calibration, tracking=True, full_search_interval=10 ** 9)
    tracker.locate(frames["ours"][0])
    track_times = []
    track_cpu = []
    for _ in range(min(60, 3 * args.frames)):
        c = time.process_time()
        t = time.perf_counter()
        tracker.locate(frames["ours"][0])
        track_times.append(time.perf_counter() - t)
        track_cpu.append(time.process_time() - c)
    ms = np.array(track_times) * 1e3
    tracking = (np.median(ms), ms.min(), ms.max(), np.median(track_cpu) * 1e3)
    load_after = load_average()

    h = w = None
    h, w = frames["ours"][0].shape[:2]
    title = (f"{args.frames} frames {w}x{h}, 12 robots each, same scenes and camera for every family, "
             f"{cv2.getNumThreads()} OpenCV threads")
    header = ("method", "time median (ms)", "min", "max", "CPU median (ms)", "pos RMS (mm)", "pos max (mm)", "heading RMS (deg)",
              "heading max (deg)", "detected (%)", "wrong ID/pos")
    if args.markdown:
        print(title + f" (load average {load_before} before, {load_after} after)\n")
        print("| " + " | ".join(header) + " |")
        print("|" + "---|" * len(header))
        for r in rows:
            print(f"| {r[0]} | {r[1]:.2f} | {r[2]:.2f} | {r[3]:.2f} | {r[4]:.2f} | {r[5]:.3f} | {r[6]:.3f} | "
                  f"{r[7]:.3f} | {r[8]:.3f} | {r[9]:.1f} | {r[10]} |")
        print(f"| ours, tracking (same 12 robots, static) | {tracking[0]:.2f} | {tracking[1]:.2f} | "
              f"{tracking[2]:.2f} | {tracking[3]:.2f} | | | | | | |")
    else:
        print(title + f" (load average {load_before} before, {load_after} after)")
        print(f"{header[0]:34s} {'time ms med/min/max':>22s} {'CPU ms':>7s} {'pos mm RMS/max':>16s} {'head deg RMS/max':>17s} "
              f"{'det %':>6s} {'wrong':>5s}")
        for r in rows:
            print(f"{r[0]:34s} {r[1]:8.2f}/{r[2]:6.2f}/{r[3]:6.2f} {r[4]:7.2f} {r[5]:8.3f}/{r[6]:6.3f} "
                  f"{r[7]:8.3f}/{r[8]:7.3f} {r[9]:6.1f} {r[10]:5d}")
        print(f"{'ours, tracking (static scene)':34s} {tracking[0]:8.2f}/{tracking[1]:6.2f}/{tracking[2]:6.2f} "
              f"{tracking[3]:7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
