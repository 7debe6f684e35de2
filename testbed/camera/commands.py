"""Sub-commands ``testbed snapshot`` and ``testbed patterns``."""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from pathlib import Path

from testbed.errors import ConfigurationError, TestbedError


def register(subparsers) -> None:
    snap = subparsers.add_parser(
        "snapshot", help="write one synthetic camera frame (PNG) and its ground truth (JSON)",
        description=textwrap.fill(
            "Render one frame of the synthetic overhead camera for a scenario: the robots at their "
            "initial poses, with the scenario's camera settings. Writes the image and, beside it, a "
            "JSON file with the ground truth (marker IDs, poses, projected centres, landmarks) and "
            "the camera's parameters. SCENARIO is a scenario name or .toml file, or a camera "
            "snapshot file ([camera] settings and [[robots]] id + pose; see docs/camera.md)."),
        epilog=("examples:\n"
                "  testbed snapshot paper-static --out frame.png\n"
                "  testbed snapshot paper-static --out tilted.png --set tilt_deg=10 --set height_above_floor=1.6\n"
                "  testbed snapshot paper-static --out geometry.png --ideal   # no noise, blur or shading\n"
                + textwrap.fill("camera settings for --set (width, height, fps, tilt_deg, distortion, jpeg_quality, "
                                "...) are listed in docs/camera.md; an unknown key is refused with the list of "
                                "known ones.")),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    snap.add_argument("scenario", metavar="SCENARIO", help="scenario name or file (e.g. paper-static)")
    snap.add_argument("--out", default="frame.png", help="image to write (default frame.png); PNG keeps it lossless")
    snap.add_argument("--seed", type=int, default=None, help="noise seed (default: the scenario's)")
    snap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                      help="override a camera setting, e.g. --set tilt_deg=10 --set colour=true (repeatable)")
    snap.add_argument("--ideal", action="store_true", help="no noise, blur or shading (geometry only)")
    snap.add_argument("--camera", type=int, default=1, metavar="K",
                      help="with a scenario of several [[camera]] entries: the camera to render (1..C, default 1)")
    snap.set_defaults(func=_snapshot)

    pat = subparsers.add_parser(
        "patterns", help="write the printable marker, landmark and calibration sheets",
        description=textwrap.fill("Write print-ready A4 sheets at true scale (SVG per page and one PDF per set, "
                     "optionally 300-dpi PNG): robot markers by ID, the floor landmarks, and an "
                     "asymmetric circle grid for intrinsic calibration. Each sheet states its scale "
                     "and carries a 100 mm ruler. Existing files of the same names are overwritten."),
        epilog=("examples:\n"
                "  testbed patterns                      # into ./patterns\n"
                "  testbed patterns --out sheets --png   # also 300-dpi PNG pages\n"
                "  testbed patterns --out sheets --robot-ids 100-299   # more robot markers\n"
                "print at 100 % (no 'fit to page') and check the 100 mm ruler with a real one."),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    pat.add_argument("--out", default="patterns", help="output folder (default ./patterns)")
    pat.add_argument("--png", action="store_true", help="also write PNG pages")
    pat.add_argument("--dpi", type=int, default=300, help="PNG resolution (default 300)")
    pat.add_argument("--robot-ids", default="0-99", metavar="A-B[,C...]",
                     help="robot markers to print: ranges and single IDs (default 0-99)")
    pat.set_defaults(func=_patterns)


# ------------------------------------------------------------------------------ snapshot
def _parse_value(text: str):
    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigurationError(f"--set {item!r}: write KEY=VALUE, e.g. --set tilt_deg=10")
        key, value = item.split("=", 1)
        out[key.strip()] = _parse_value(value)
    return out


def _read_toml(path: Path) -> dict:
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as error:
        raise ConfigurationError(f"{path}: not valid TOML ({error})") from None
    except UnicodeDecodeError as error:
        raise ConfigurationError(f"{path}: not UTF-8 text ({error.reason}); save it as UTF-8") from None
    except OSError as error:
        raise ConfigurationError(f"{path}: cannot be read ({error.strerror}); check the path") from None


def load_snapshot_setup(name: str, camera: int = 1) -> tuple[dict, list[int], list[list[float]]]:
    """Camera settings, marker IDs and poses (N,3) for ``testbed snapshot``.

    ``name`` is a camera snapshot file (``[camera]`` table of settings and ``[[robots]]`` entries
    with ``id`` and ``pose = [x, y, heading]``), or a loop scenario (name or file): its camera
    section, arena and the robots' initial poses.
    """
    path = Path(name)
    if path.suffix == ".toml" and path.is_file():
        data = _read_toml(path)
        if isinstance(data.get("robots"), list):
            return _snapshot_file(data, path)
    from testbed.loop.scenario import load_scenario

    return _from_scenario(load_scenario(name), camera)


def _snapshot_file(data: dict, path: Path) -> tuple[dict, list[int], list[list[float]]]:
    unknown = set(data) - {"camera", "robots", "seed", "description"}
    if unknown:
        raise ConfigurationError(f"{path}: unknown top-level key(s) {sorted(unknown)}; a snapshot file has "
                                 "[camera], [[robots]] (id, pose) and optional seed")
    settings = dict(data.get("camera", {}))
    if "seed" in data:
        settings.setdefault("seed", data["seed"])
    ids, poses = [], []
    for k, robot in enumerate(data["robots"]):
        if not isinstance(robot, dict) or set(robot) - {"id", "pose"} or "id" not in robot or "pose" not in robot:
            raise ConfigurationError(f"{path}: robots entry {k} must have id = <marker id> and "
                                     "pose = [x, y, heading] (m, m, rad)")
        pose = robot["pose"]
        if not (isinstance(pose, list) and len(pose) == 3):
            raise ConfigurationError(f"{path}: robots entry {k}: pose must be [x, y, heading], got {pose!r}")
        ids.append(int(robot["id"]))
        poses.append([float(v) for v in pose])
    return settings, ids, poses


def scenario_camera_settings(scenario, camera: int = 1) -> dict:
    """Camera settings (for :func:`~testbed.camera.synthetic.camera_from_settings`) of camera
    ``camera`` (1..C) of a loop scenario."""
    import dataclasses

    from testbed.camera.synthetic import SETTINGS_KEYS

    cameras = scenario.cameras
    if not 1 <= camera <= len(cameras):
        raise ConfigurationError(f"--camera {camera}: the scenario has {len(cameras)} camera(s), numbered 1..{len(cameras)}")
    spec = cameras[camera - 1]
    # Only the keys the camera knows: a scenario section may carry entries for other parts.
    settings = {k: v for k, v in dataclasses.asdict(spec).items() if k in SETTINGS_KEYS}
    if not spec.preset:
        del settings["preset"]  # (none named; its keys' values are the spec's own)
    settings["arena_width"] = scenario.arena.width
    settings["arena_depth"] = scenario.arena.height
    if spec.x or spec.y:
        settings["target"] = [spec.x, spec.y]
    if scenario.arena.landmarks:
        settings["landmarks"] = [{"id": i, "x": x, "y": y} for i, x, y in scenario.arena.landmarks]
    if len(cameras) > 1:
        settings["check_view"] = False  # each camera sees its part of the arena
    settings["body_radius"] = scenario.robots.body_radius
    settings["seed"] = scenario.seed
    return settings


def _from_scenario(scenario, camera: int = 1) -> tuple[dict, list[int], list[list[float]]]:
    from testbed.loop.build import initial_poses

    poses = initial_poses(scenario)
    return scenario_camera_settings(scenario, camera), list(scenario.marker_ids), poses.tolist()


def _snapshot(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from testbed.camera.synthetic import camera_from_settings

    out = Path(args.out)
    # Checked before the scenario is read and the frame drawn, so a typo costs nothing.
    if out.suffix.lower() not in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"):
        raise ConfigurationError(f"--out {out}: use an image file name ending in .png (lossless) or .jpg")
    if not out.parent.exists():
        raise TestbedError(f"--out {out}: folder {out.parent} does not exist; create it first")
    settings, ids, poses = load_snapshot_setup(args.scenario, args.camera)
    if args.ideal:
        settings["effects"] = "ideal"
        settings.pop("noise", None)
    settings.update(_overrides(args.overrides))
    camera = camera_from_settings(settings, seed=args.seed)
    frame, truth = camera.snapshot(np.array(poses, dtype=float).reshape(-1, 3), ids)
    if not cv2.imwrite(str(out), frame.image):
        raise TestbedError(f"could not write {out}: check that the folder is writable and the disk not full")
    truth_path = out.with_suffix(".json")
    # "landmarks" at the top level is the layout format of `testbed calibrate --landmarks`.
    landmarks = [{"id": lm.landmark_id, "x": lm.x, "y": lm.y, "heading": lm.heading} for lm in camera.scene.landmarks]
    record = {"image": out.name, "scenario": args.scenario, "t_exposure": frame.t_exposure,
              "t_ready": frame.t_ready, "landmarks": landmarks, "camera": camera.describe(),
              "truth": truth.to_dict()}
    from testbed import jsonout

    truth_path.write_text(jsonout.dumps(record, indent=2) + "\n")
    print(f"wrote {out} ({frame.image.shape[1]}x{frame.image.shape[0]}) and its ground truth {truth_path}")
    return 0



# ------------------------------------------------------------------------------ patterns
def _id_list(text: str) -> list[int]:
    """Robot IDs of ``--robot-ids`` ("0-99", "3,7,20-29"), each checked against the marker family."""
    from testbed.vision import markers

    ids: list[int] = []
    for part in text.split(","):
        first, _, last = part.strip().partition("-")
        try:
            lo, hi = int(first), int(last or first)
        except ValueError:
            raise ConfigurationError(f"--robot-ids {text!r}: use ranges and IDs such as 0-99 or 3,7,20-29") from None
        if lo > hi or lo < 0 or hi > markers.ROBOT_IDS[-1]:
            raise ConfigurationError(f"--robot-ids {text!r}: robot IDs run from 0 to {markers.ROBOT_IDS[-1]}")
        ids.extend(range(lo, hi + 1))
    return ids


def _patterns(args: argparse.Namespace) -> int:
    from testbed.camera.patterns import write_patterns

    if not 72 <= args.dpi <= 1200:
        raise ConfigurationError(f"--dpi {args.dpi}: use 72-1200 (300 is print quality)")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigurationError(f"--out {out}: that is a file; give a folder for the sheets (created if missing)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigurationError(f"--out {out}: cannot create the folder ({error.strerror}); give a path you can "
                                 "write") from None
    written = write_patterns(args.out, png=args.png, dpi=args.dpi, robot_ids=_id_list(args.robot_ids))
    for path in written:
        print(path)
    return 0
