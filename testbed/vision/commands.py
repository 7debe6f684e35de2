"""Sub-commands ``testbed calibrate``, ``testbed calibrate-intrinsics`` and ``testbed locate``."""

from __future__ import annotations

import argparse
import glob
import json
import math
import os

from testbed.errors import ConfigurationError


def register(subparsers) -> None:
    cal = subparsers.add_parser(
        "calibrate", help="fit the floor homography from the landmarks in a frame",
        epilog=("examples:\n"
                "  testbed snapshot paper-static --out frame.png\n"
                "  testbed calibrate --image frame.png --landmarks frame.json --out calib/snapshot.json\n"
                "  testbed calibrate --synthetic --out calib/synthetic.json\n"
                "  testbed calibrate --image arena.png --landmarks layout.json --intrinsics calib/lens.json "
                "--out calib/mycam.json"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Find the floor landmarks in one frame (an image file, a live camera, or the synthetic "
            "camera), match them by ID to the arena coordinates in a layout file, fit the homography "
            "from the image to the floor (RANSAC) and write the calibration as JSON and, beside it, "
            "as OpenCV FileStorage YAML. Prints each landmark's residual in mm and the RMS. Refuses, "
            "saying what to fix, when fewer than 4 landmarks are found, when they are nearly "
            "collinear, when an ID is duplicated or not in the layout, or when a residual exceeds "
            "--max-error-mm."))
    src = cal.add_mutually_exclusive_group(required=True)
    src.add_argument("--image", metavar="FRAME", help="image file of the arena with the landmarks in view")
    src.add_argument("--camera", metavar="DEVICE", help="live camera: index (0, 1, ...), /dev/videoN or URL")
    src.add_argument("--synthetic", action="store_true",
                     help="the synthetic camera (settings from --set); uses its lens model as intrinsics")
    cal.add_argument("--landmarks", metavar="LAYOUT",
                     help="layout file (JSON or TOML): landmarks = [{id, x, y}] in metres, arena frame "
                          "(default with --synthetic: the synthetic scene's landmarks). The JSON that "
                          "`testbed snapshot` writes beside its frame serves as a layout, and its camera "
                          "model is then used as the intrinsics (unless --intrinsics or --focal-px is given)")
    cal.add_argument("--out", required=True, metavar="FILE", help="calibration to write (.json; a .yaml copy is written beside it)")
    cal.add_argument("--intrinsics", metavar="FILE", help="calibration file with the camera matrix and distortion "
                                                          "(from `testbed calibrate-intrinsics`)")
    cal.add_argument("--focal-px", type=float, help="focal length (px) when no intrinsics are given and the "
                                                    "camera looks straight down (principal point at the image "
                                                    "centre, no distortion)")
    cal.add_argument("--estimate-focal", action="store_true",
                     help="without --intrinsics or --focal-px, estimate the focal length from the landmarks' "
                          "perspective (no distortion model): with a typical webcam lens the robots then come "
                          "out 1-3 mm off, so this has to be asked for")
    cal.add_argument("--marker-height", type=float, default=None,
                     help="height of the robot-marker plane above the floor (m; default 0.053)")
    cal.add_argument("--max-error-mm", type=float, default=None, help="largest accepted landmark residual (default 3 mm)")
    cal.add_argument("--gamma", type=float, default=None,
                     help="the camera's output gamma, kept in the calibration: the localiser locates the markers' "
                          "edges and reads their headings on grey values linearised by it (default 2.2, the sRGB "
                          "that webcams deliver; with --synthetic, or --image with a `testbed snapshot` layout, "
                          "that camera's own; 1 for linear frames)")
    cal.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="synthetic camera setting (with --synthetic), e.g. --set tilt_deg=15")
    cal.add_argument("--width", type=int, default=1280, help="live camera mode width (default 1280)")
    cal.add_argument("--height", type=int, default=720, help="live camera mode height (default 720)")
    cal.add_argument("--no-yaml", action="store_true", help="write only the JSON file")
    cal.set_defaults(func=_calibrate)

    intr = subparsers.add_parser(
        "calibrate-intrinsics", help="camera matrix and lens distortion from circle-grid images",
        description=("Find an OpenCV circle grid (the sheet from `testbed patterns`) in each image "
                     "and run cv2.calibrateCamera. Take 10-20 images with the sheet at different "
                     "angles and positions, filling the image. The result is passed to "
                     "`testbed calibrate --intrinsics FILE`."))
    intr.add_argument("images", nargs="+", metavar="IMAGE", help="image files or glob patterns")
    intr.add_argument("--grid", default="4x11", help="circles per row x rows as cv2.findCirclesGrid counts them (default 4x11)")
    intr.add_argument("--spacing", type=float, default=0.02, help="circle spacing (m; default 0.02)")
    intr.add_argument("--symmetric", action="store_true", help="a symmetric grid (default: asymmetric)")
    intr.add_argument("--out", required=True, metavar="FILE", help="intrinsics file to write (.json or .yaml)")
    intr.set_defaults(func=_calibrate_intrinsics)

    loc = subparsers.add_parser(
        "locate", help="print the robots and landmarks found in a frame",
        description=("Run the localiser on one image: robot IDs, positions (m) and headings (deg) in "
                     "the arena frame, with confidence, and the landmarks. Without --calib, pixel "
                     "positions are printed."))
    loc.add_argument("frame", metavar="FRAME", nargs="?", help="image file (or --camera)")
    loc.add_argument("--calib", metavar="FILE", help="calibration file (.json or .yaml), e.g. calib/synthetic.json")
    loc.add_argument("--json", action="store_true", help="print JSON instead of a table")
    loc.add_argument("--robot-ids", metavar="A-B[,C...]",
                     help="the marker IDs of the robots in the arena (e.g. 1-4, a scenario's default robots.marker_ids "
                          "for four robots; needs --calib), as a run knows them: a blurred "
                          "marker's code is then told from the others among these and the landmarks' "
                          "(see docs/vision.md)")
    loc.add_argument("--camera", metavar="SOURCE",
                     help="instead of one image: a camera (index, /dev/videoN) or a recording, localised frame "
                          "after frame until it ends, --duration passes or Ctrl-C (a preview without robots; "
                          "needs --calib; with --live in the browser)")
    loc.add_argument("--scenario", metavar="SCENARIO", default=None,
                     help="with --camera: the scenario whose robots' markers and arena to show (default paper-static)")
    loc.add_argument("--duration", type=float, metavar="S", help="with --camera: stop after this many seconds")
    from testbed.live.options import add_live_arguments

    add_live_arguments(loc)
    loc.set_defaults(func=_locate)


# ------------------------------------------------------------------------------ helpers
def _read_image(path: str):
    import cv2

    if not os.path.isfile(path):
        raise ConfigurationError(f"image {path} does not exist")
    image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ConfigurationError(f"{path} is not an image OpenCV can read (use PNG, JPEG, BMP or TIFF)")
    if image.ndim == 3 and image.shape[2] == 4:
        image = image[:, :, :3]
    if image.dtype != "uint8":
        raise ConfigurationError(f"{path} has {image.dtype} pixels; save it as 8-bit")
    if min(image.shape[:2]) < MIN_IMAGE_SIDE:
        raise ConfigurationError(f"{path} is {image.shape[1]}x{image.shape[0]} px, too small to hold a marker; "
                                 f"give a camera frame (at least {MIN_IMAGE_SIDE} px each way)")
    return image


#: Smallest image side (px) the localiser is given: its downscaled search needs a few pixels.
MIN_IMAGE_SIDE = 16


def _parse_overrides(items):
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigurationError(f"--set {item!r}: write KEY=VALUE, e.g. --set tilt_deg=10")
        key, value = item.split("=", 1)
        text = value.strip()
        if text.lower() in ("true", "false"):
            out[key.strip()] = text.lower() == "true"
            continue
        try:
            out[key.strip()] = json.loads(text)
        except json.JSONDecodeError:
            out[key.strip()] = text
    return out


def _yaml_path(path: str) -> str:
    return os.path.splitext(path)[0] + ".yaml"


# ------------------------------------------------------------------------------ calibrate
def _calibrate(args) -> int:
    import numpy as np

    from testbed.vision import calibrate as fit
    from testbed.vision.calibration import GAMMA_RANGE, SRGB_GAMMA, load_calibration, save_calibration
    from testbed.vision.markers import ROBOT_MARKER_HEIGHT

    if not args.out.lower().endswith((".json", ".yaml", ".yml")):
        raise ConfigurationError(f"--out {args.out}: use a .json (or .yaml) file name, e.g. calib/mycam.json")
    k = dist = None
    source = "given"
    note = ""
    gamma = SRGB_GAMMA
    marker_height = args.marker_height if args.marker_height is not None else ROBOT_MARKER_HEIGHT
    if args.intrinsics:
        intr = load_calibration(args.intrinsics)
        k, dist = intr.camera_matrix, intr.distortion
        source = intr.intrinsics_source if intr.intrinsics_source != "estimated" else "given"
    layout = fit.load_layout(args.landmarks) if args.landmarks else None
    snapshot_camera = _snapshot_camera(args.landmarks) if args.landmarks else None
    if args.focal_px is not None:
        if args.intrinsics:
            raise ConfigurationError("give either --intrinsics or --focal-px, not both")
        if not (np.isfinite(args.focal_px) and args.focal_px > 0):
            raise ConfigurationError(f"--focal-px {args.focal_px:g}: a focal length is a positive number of pixels")
    if args.synthetic:
        from testbed.camera import camera_from_settings

        settings = _parse_overrides(args.overrides)
        camera = camera_from_settings(settings)
        frame, _ = camera.snapshot([], [], t=0.0)
        image = frame.image
        if k is None:
            k, dist = camera.model.camera_matrix, camera.model.distortion
            source = "given"
            note = "synthetic camera, intrinsics from its lens model; settings " + json.dumps(settings, sort_keys=True)
        if layout is None:
            layout = fit.layout_from_scene(camera.scene)
        if args.marker_height is None:
            marker_height = camera.renderer.marker_height
        gamma = camera.effects.gamma
    elif args.camera is not None:
        from testbed.camera import VideoCaptureSource
        from testbed.clock import WallClock

        with VideoCaptureSource(args.camera, WallClock(), width=args.width, height=args.height) as cam:
            for _ in range(5):  # let exposure and white balance settle
                frame = cam.read()
        image = frame.image
        note = f"live camera {args.camera}"
    else:
        if args.overrides:
            raise ConfigurationError("--set only applies with --synthetic")
        image = _read_image(args.image)
        note = f"image {args.image}"
    if layout is None:
        raise ConfigurationError("give the landmark layout with --landmarks LAYOUT (JSON or TOML, see docs/vision.md)")
    if k is None and args.focal_px is not None:
        # Reported as given: the user stated f; principal point at the centre, no distortion.
        h, w = image.shape[:2]
        k = np.array([[args.focal_px, 0, (w - 1) / 2], [0, args.focal_px, (h - 1) / 2], [0, 0, 1.0]])
        dist = np.zeros(5)
        source = "given"
        note = (note + "; " if note else "") + f"focal length {args.focal_px:g} px from --focal-px"
    elif k is None and snapshot_camera is not None:
        size = (int(snapshot_camera["width"]), int(snapshot_camera["height"]))
        if size != (image.shape[1], image.shape[0]):
            raise ConfigurationError(
                f"{args.landmarks} describes a {size[0]}x{size[1]} camera but the frame is "
                f"{image.shape[1]}x{image.shape[0]}; use the JSON written beside this frame")
        k = np.array(snapshot_camera["camera_matrix"], dtype=float)
        dist = np.array(snapshot_camera["distortion"], dtype=float)
        source = "given"
        note = (note + "; " if note else "") + f"intrinsics from the camera model in {args.landmarks}"
        if args.marker_height is None and snapshot_camera.get("marker_height") is not None:
            marker_height = float(snapshot_camera["marker_height"])
    where = "--gamma"
    if (snapshot_camera is not None and snapshot_camera.get("gamma") is not None and args.image
            and args.gamma is None):
        # (a frame that `testbed snapshot` wrote has that camera's gamma; a live camera has its own)
        where = f"the camera's gamma in {args.landmarks}"
        try:
            gamma = float(snapshot_camera["gamma"])
        except (TypeError, ValueError):
            raise ConfigurationError(f"{where} is {snapshot_camera['gamma']!r}, not a number; give --gamma, or "
                                     "use the JSON that `testbed snapshot` wrote beside the frame") from None
    if args.gamma is not None:
        gamma = args.gamma
    low, high = GAMMA_RANGE
    if not (np.isfinite(gamma) and low <= gamma <= high):
        raise ConfigurationError(f"{where} {gamma:g}: give the camera's output gamma, in [{low:g}, {high:g}] "
                                 "(1 for linear frames, about 2.2 for a webcam's sRGB frames)")
    calib = fit.calibrate_floor(
        image, layout, k, dist, marker_height=marker_height,
        max_error_mm=args.max_error_mm if args.max_error_mm is not None else fit.DEFAULT_MAX_ERROR_MM,
        focal_px=args.focal_px, intrinsics_source=source, note=note,
        estimate_focal=bool(getattr(args, "estimate_focal", False)), gamma=float(gamma))
    if not calib.camera_centre()[2] > 0:
        # a homography fits a mirror image as well as the floor: only the camera's side tells them apart
        raise ConfigurationError("the fitted camera is below the floor: the landmark layout is mirrored (x or y "
                                 "flipped, or ids swapped); check the layout's x and y against the arena frame "
                                 "(docs/vision.md)")
    save_calibration(calib, args.out)
    written = [args.out]
    if not args.no_yaml and args.out.lower().endswith(".json"):
        save_calibration(calib, _yaml_path(args.out))
        written.append(_yaml_path(args.out))
    print("landmark   x (m)    y (m)    u (px)    v (px)   error (mm)")
    for lm in calib.landmarks:
        print(f"{lm.landmark_id:8d} {lm.x:8.3f} {lm.y:8.3f} {lm.u:9.2f} {lm.v:9.2f} {lm.error_mm:11.3f}"
              + ("" if lm.inlier else "  (outlier)"))
    print(f"RMS error {calib.rms_error_mm:.3f} mm over all {len(calib.landmarks)} landmarks "
          f"(threshold {calib.max_error_mm:g} mm); intrinsics: {_intrinsics_text(args, calib, snapshot_camera)}")
    if math.isfinite(calib.expected_error_mm):
        n = len(calib.landmarks)
        print(f"expected floor error away from the landmarks about {calib.expected_error_mm:.3f} mm RMS (the "
              f"RMS error scaled for the 8 parameters the fit took from {n} landmarks), at most "
              f"{calib.error_bound_mm:.3f} mm at 95 % confidence ({2 * n - 8} degrees of freedom"
              + ("; more landmarks narrow it" if n < 8 else "") + ")")
    if calib.note:
        print(f"note: {calib.note}")
    if len(calib.landmarks) == 4:
        print("note: with exactly 4 landmarks the homography fits them exactly, so these errors do not "
              "check it; place 5 or more landmarks for a checked calibration")
    elif calib.unchecked_landmarks:
        print(f"note: without one of landmarks {calib.unchecked_landmarks} no four of the others are in general "
              "position, so the fit follows them wherever they are and their errors do not show: the calibration "
              "is unchecked there; bring another landmark into view, off the lines of the others")
    centre = calib.camera_centre()
    print(f"camera centre ({centre[0]:.3f}, {centre[1]:.3f}, {centre[2]:.3f}) m; marker plane "
          f"{calib.marker_height:.3f} m above the floor; camera gamma {calib.gamma:g}"
          + ("" if args.gamma is not None else " (--gamma to change)"))
    print("wrote " + ", ".join(written))
    return 0


def _snapshot_camera(path: str) -> dict | None:
    """The camera model (K, distortion, size, marker height) in a layout file written by
    ``testbed snapshot``, or None for a plain layout."""
    if not path.lower().endswith(".json"):
        return None
    try:
        with open(path, encoding="utf-8") as handle:
            data = json.load(handle)
    except (OSError, ValueError):
        return None
    model = (data.get("camera") or {}).get("model") if isinstance(data, dict) else None
    if not isinstance(model, dict) or not {"camera_matrix", "distortion", "width", "height"} <= set(model):
        return None
    effects = data["camera"].get("effects")
    return {**model, "marker_height": data["camera"].get("marker_height"),
            "gamma": effects.get("gamma") if isinstance(effects, dict) else None}


def _intrinsics_text(args, calib, snapshot_camera) -> str:
    if args.intrinsics:
        return f"{calib.intrinsics_source}, from {args.intrinsics}"
    if args.focal_px is not None:
        return f"given (--focal-px {args.focal_px:g}, principal point at the image centre, no distortion)"
    if args.synthetic:
        return "given (the synthetic camera's lens model)"
    if snapshot_camera is not None:
        return f"given (the camera model in {args.landmarks})"
    return f"{calib.intrinsics_source} (focal length from the homography, no distortion)"


def _calibrate_intrinsics(args) -> int:
    from testbed.vision.calibrate import calibrate_intrinsics
    from testbed.vision.calibration import save_calibration

    try:
        cols, rows = (int(v) for v in args.grid.lower().split("x"))
    except ValueError:
        raise ConfigurationError(f"--grid {args.grid!r}: write COLUMNSxROWS, e.g. 4x11") from None
    paths = []
    for pattern in args.images:
        hits = sorted(glob.glob(pattern))
        paths.extend(hits if hits else [pattern])
    import cv2

    from testbed.vision import detector

    images = [_read_image(p) for p in paths]
    # Which images show the grid, to say so (the fit itself uses only those).
    flags = cv2.CALIB_CB_SYMMETRIC_GRID if args.symmetric else cv2.CALIB_CB_ASYMMETRIC_GRID
    found = [cv2.findCirclesGrid(detector.to_gray(image), (cols, rows), flags=flags)[0] for image in images]
    rejected = [p for p, ok in zip(paths, found) if not ok]
    print(f"grid {cols}x{rows} found in {sum(found)} of {len(paths)} images"
          + (f"; not found in (left out): {', '.join(rejected)}" if rejected else ""))
    used = [image for image, ok in zip(images, found) if ok] if sum(found) >= 3 else images
    calib, rms = calibrate_intrinsics(used, (cols, rows), args.spacing, asymmetric=not args.symmetric)
    save_calibration(calib, args.out)
    k = calib.camera_matrix
    print(f"fx {k[0, 0]:.2f} fy {k[1, 1]:.2f} cx {k[0, 2]:.2f} cy {k[1, 2]:.2f} px; distortion "
          + " ".join(f"{v:.5f}" for v in calib.distortion))
    print(f"reprojection RMS {rms:.3f} px over the {sum(found)} images with the grid; wrote {args.out}")
    return 0



# ------------------------------------------------------------------------------ locate
def _locate(args) -> int:
    from testbed.vision.calibration import load_calibration
    from testbed.vision.localiser import Localiser

    if args.camera is not None:
        return _locate_camera(args)
    if args.frame is None:
        raise ConfigurationError("give an image file to locate the markers in, or --camera SOURCE for a camera")
    if args.live or args.scenario or args.duration is not None:
        raise ConfigurationError("--live, --scenario and --duration go with --camera SOURCE (a camera preview)")
    from testbed.camera.commands import _id_list

    robot_ids = None
    if args.robot_ids is not None:
        if not args.robot_ids.strip():
            raise ConfigurationError("--robot-ids is empty: give the arena's marker IDs, e.g. --robot-ids 1-4")
        if not args.calib:
            raise ConfigurationError("--robot-ids needs --calib FILE: the arena's codes are judged on the marker "
                                     "plane, which only a calibration gives")
        robot_ids = _id_list(args.robot_ids)
    image = _read_image(args.frame)
    calib = load_calibration(args.calib) if args.calib else None
    detections = Localiser(calib, tracking=False, robot_ids=robot_ids).locate(image)
    if args.json:
        from testbed import jsonout

        print(jsonout.dumps(detections.to_dict(), indent=2))
        return 0
    unit = "m" if detections.in_arena_frame else "px"
    print(f"{len(detections.ids)} robot(s), {len(detections.landmark_ids)} landmark(s)"
          + ("" if calib else " (no --calib: image coordinates)"))
    if len(detections.ids):
        print(f"robot   x ({unit})    y ({unit})  heading (deg)  confidence")
        for i, p, c in zip(detections.ids, detections.poses, detections.confidence):
            fmt = "{:9.4f}" if unit == "m" else "{:9.2f}"
            print(f"{i:5d} {fmt.format(p[0])} {fmt.format(p[1])} {math.degrees(p[2]):13.2f} {c:11.2f}")
    for i, p in zip(detections.landmark_ids, detections.landmark_positions):
        print(f"landmark {i}: ({p[0]:.4f}, {p[1]:.4f}) {unit}")
    return 0


def _locate_camera(args) -> int:
    """``locate --camera``: the preview of :mod:`testbed.live.preview`."""
    if args.frame is not None:
        raise ConfigurationError(f"give either an image ({args.frame}) or --camera {args.camera}, not both")
    if not args.calib:
        raise ConfigurationError("--camera needs --calib FILE: the preview shows the markers on the floor")
    if args.json:
        raise ConfigurationError("--json prints one image's detections; leave it out with --camera")
    if args.robot_ids is not None:
        raise ConfigurationError("--robot-ids goes with an image; with --camera the scenario's robots are used "
                                 "(--scenario)")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigurationError(f"--duration {args.duration}: give a positive number of seconds")
    from testbed.live.options import live_view_from_args
    from testbed.live.preview import preview
    from testbed.loop.scenario import DEFAULT_SCENARIO, load_scenario

    scenario = load_scenario(args.scenario or DEFAULT_SCENARIO)
    with live_view_from_args(args) as live:
        counts = preview(scenario, args.camera, args.calib, live=live, duration=args.duration)
    seen = ", ".join(f"{marker}: {k}" for marker, k in zip(scenario.marker_ids, counts["seen"]))
    print(f"{counts['frames']} frame(s) localised; frames with each robot marker seen: {seen}")
    return 0
