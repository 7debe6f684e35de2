"""Running the project's calibration and localiser on generated frames, scored against the truth.

For each :class:`imagegen.conditions.Sample`: ``calibrate_floor`` on the frame (with the true
intrinsics when the condition gives them, else none, as ``testbed calibrate`` without
``--intrinsics``), the calibration's true error on a grid of floor and marker-plane points,
then ``Localiser.locate`` with that calibration and, to tell detection from calibration, with
the true one; a second ``locate`` of the same frame, by tracking, must find what the full
search found.
"""

from __future__ import annotations

import glob
import hashlib
import os
from dataclasses import dataclass, field

import numpy as np

from imagegen import conditions as cond
from imagegen import render

#: A detection farther than this from every true robot is a false detection (m).
MATCH_RADIUS = 0.02


def generator_version() -> str:
    """Hash of the generator's sources: cached frames are reused only by the same generator."""
    digest = hashlib.sha1()
    for path in sorted(glob.glob(os.path.join(os.path.dirname(__file__), "*.py"))):
        if os.path.basename(path) not in ("evaluate.py", "tags.py"):  # (neither draws the cached frames)
            with open(path, "rb") as handle:
                digest.update(handle.read())
    return digest.hexdigest()[:10]


def cached_draw(condition: str, seed: int, cache: str | None) -> cond.Sample:
    """:func:`imagegen.conditions.draw`, kept in ``cache`` (a folder) when given."""
    if not cache:
        return cond.draw(condition, seed)
    folder = os.path.join(cache, generator_version())
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f"{condition}-{seed}.npz")
    if os.path.exists(path):
        data = np.load(path, allow_pickle=False)
        layout = {int(i): (float(x), float(y)) for i, x, y in data["layout"]}
        return cond.Sample(condition, seed, data["image"], data["ids"], data["poses"], data["top_reflectance"],
                           data["special"], data["camera_matrix"], data["distortion"], data["rotation"],
                           data["centre"], layout, data["disc_radius_px"])
    s = cond.draw(condition, seed)
    tmp = path + f".{os.getpid()}.tmp.npz"
    np.savez_compressed(tmp, image=s.image, ids=s.ids, poses=s.poses, top_reflectance=s.top_reflectance,
                        special=s.special, camera_matrix=s.camera_matrix, distortion=s.distortion,
                        rotation=s.rotation, centre=s.centre, disc_radius_px=s.disc_radius_px,
                        layout=np.array([(i, x, y) for i, (x, y) in s.layout.items()]))
    os.replace(tmp, path)
    return s


def true_calibration(sample: cond.Sample):
    """The testbed Calibration of the sample's true camera, as a faultless calibration from the
    sample's landmarks would be: with the landmarks in view at their true pixels, error 0, and
    the sensor's gamma (every condition's)."""
    from testbed.vision.calibration import Calibration, LandmarkResidual

    r_wc = sample.rotation.T
    m = np.column_stack([r_wc[:, 0], r_wc[:, 1], -r_wc @ sample.centre])  # floor (x, y, 1) -> normalised
    image_to_floor = np.linalg.inv(m) @ np.linalg.inv(sample.camera_matrix)
    h, w = sample.image.shape[:2]
    landmarks = []
    for landmark_id, (x, y) in sorted(sample.layout.items()):
        u, v = sample.project(np.array([x, y, 0.0]))
        if 0 <= u < w and 0 <= v < h:
            landmarks.append(LandmarkResidual(int(landmark_id), float(x), float(y), float(u), float(v), 0.0))
    return Calibration(w, h, sample.camera_matrix, sample.distortion, image_to_floor / image_to_floor[2, 2],
                       cond.MARKER_HEIGHT, "given", landmarks, note="true camera of a generated frame",
                       gamma=render.Sensor.gamma)


def calibration_true_error_mm(calibration, sample: cond.Sample, z: float) -> np.ndarray:
    """(K,) error (mm) of ``calibration`` on a grid of points of the plane at height z over the arena."""
    g = np.linspace(-0.45, 0.45, 7)
    pts = np.array([(x, y) for x in g for y in g])
    px = sample.project(np.column_stack([pts, np.full(len(pts), z)]))
    est = calibration.pixels_to_plane(px, z)
    return np.linalg.norm(est - pts, axis=1) * 1e3


@dataclass
class FrameResult:
    """Outcome of one frame (per robot arrays in the sample's order)."""

    condition: str
    seed: int
    calibrated: bool
    calibration_message: str
    reported_rms_mm: float
    true_floor_rms_mm: float
    true_floor_max_mm: float
    true_plane_rms_mm: float
    found: np.ndarray  # (N,) bool, with the frame's own calibration (False when refused)
    position_error_mm: np.ndarray  # (N,) nan where not found
    heading_error_deg: np.ndarray
    wrong_ids: int
    false_detections: int
    found_true_calib: np.ndarray  # (N,) bool, with the true calibration
    position_error_true_mm: np.ndarray
    heading_error_true_deg: np.ndarray
    wrong_ids_true: int
    false_true: int
    tracking_lost: int  # robots the full search found and the tracking pass of the same frame did not
    disc_radius_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    top_reflectance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    special: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    expected_mm: float = float("nan")  # the calibration's expected floor error (nan: unchecked or refused)
    bound_mm: float = float("nan")  # its 95 % upper bound (Calibration.error_bound_mm)


def _score(detections, sample: cond.Sample):
    n = len(sample.ids)
    found = np.zeros(n, bool)
    pos = np.full(n, np.nan)
    head = np.full(n, np.nan)
    wrong = false = 0
    for marker_id, pose in zip(detections.ids, detections.poses):
        d = np.hypot(*(sample.poses[:, :2] - pose[:2]).T)
        k = int(np.argmin(d))
        if d[k] > MATCH_RADIUS:
            false += 1
        elif int(sample.ids[k]) != int(marker_id):
            wrong += 1
        else:
            found[k] = True
            pos[k] = d[k] * 1e3
            head[k] = np.degrees(np.angle(np.exp(1j * (pose[2] - sample.poses[k, 2]))))
    return found, pos, head, wrong, false


def evaluate(sample: cond.Sample, intrinsics_given: bool | None = None, localiser_factory=None) -> FrameResult:
    """Calibrate and localise one sample (see the module docstring)."""
    from testbed.vision.calibrate import calibrate_floor
    from testbed.vision.calibration import CalibrationError
    from testbed.vision.localiser import Localiser

    make = localiser_factory or (lambda calib, tracking: Localiser(calib, tracking=tracking))
    if intrinsics_given is None:
        intrinsics_given = cond.CONDITIONS[sample.condition].intrinsics_given
    calib, message = None, "ok"
    try:
        if intrinsics_given:
            calib = calibrate_floor(sample.image, sample.layout, sample.camera_matrix, sample.distortion,
                                    marker_height=cond.MARKER_HEIGHT, gamma=render.Sensor.gamma)
        else:
            calib = calibrate_floor(sample.image, sample.layout, marker_height=cond.MARKER_HEIGHT,
                                    gamma=render.Sensor.gamma)
    except CalibrationError as error:
        message = str(error)
    n = len(sample.ids)
    truth = true_calibration(sample)
    if calib is not None:
        floor_err = calibration_true_error_mm(calib, sample, 0.0)
        plane_err = calibration_true_error_mm(calib, sample, cond.MARKER_HEIGHT)
        loc = make(calib, True)
        first = loc.locate(sample.image)
        found, pos, head, wrong, false = _score(first, sample)
        again = loc.locate(sample.image)
        found2, _, _, wrong2, false2 = _score(again, sample)
        lost = int(np.count_nonzero(found & ~found2))
        wrong += wrong2
        false += false2
        reported = float(calib.rms_error_mm)
    else:
        floor_err = plane_err = np.array([np.nan])
        found, pos, head = np.zeros(n, bool), np.full(n, np.nan), np.full(n, np.nan)
        wrong = false = lost = 0
        reported = float("nan")
    if calib is not None and intrinsics_given and np.allclose(calib.camera_matrix, truth.camera_matrix) \
            and floor_err.max() < 1e-6:
        t_found, t_pos, t_head, t_wrong, t_false = found, pos, head, wrong, false
    else:
        t_found, t_pos, t_head, t_wrong, t_false = _score(make(truth, False).locate(sample.image), sample)
    return FrameResult(sample.condition, sample.seed, calib is not None, message, reported,
                       float(np.sqrt(np.mean(floor_err ** 2))), float(np.max(floor_err)),
                       float(np.sqrt(np.mean(plane_err ** 2))), found, pos, head, wrong, false,
                       t_found, t_pos, t_head, t_wrong, t_false, lost, sample.disc_radius_px,
                       sample.top_reflectance, sample.special,
                       float(calib.expected_error_mm) if calib is not None else float("nan"),
                       float(calib.error_bound_mm) if calib is not None else float("nan"))


def summarise(results: list[FrameResult]) -> dict:
    """Per-condition figures of a list of frame results."""
    def cat(name):
        arrays = [getattr(r, name) for r in results]
        return np.concatenate(arrays) if arrays else np.zeros(0)

    found, pos, head = cat("found"), cat("position_error_mm"), cat("heading_error_deg")
    tfound, tpos = cat("found_true_calib"), cat("position_error_true_mm")
    special = cat("special").astype(bool)
    radius = cat("disc_radius_px")
    pos_ok = pos[found]
    big = found & (2 * radius >= 30)
    cal = [r for r in results if r.calibrated]
    out = {
        "frames": len(results), "robots": int(len(found)),
        "found_pct": 100.0 * found.mean() if len(found) else float("nan"),
        "wrong_ids": int(sum(r.wrong_ids for r in results)),
        "false_detections": int(sum(r.false_detections for r in results)),
        "pos_rms_mm": float(np.sqrt(np.mean(pos_ok ** 2))) if len(pos_ok) else float("nan"),
        "pos_max_mm": float(pos_ok.max()) if len(pos_ok) else float("nan"),
        "pos_rms_big_mm": float(np.sqrt(np.mean(pos[big] ** 2))) if big.any() else float("nan"),
        "pos_max_big_mm": float(pos[big].max()) if big.any() else float("nan"),
        "heading_rms_deg": float(np.sqrt(np.mean(head[found] ** 2))) if found.any() else float("nan"),
        "calibrated": len(cal),
        "calib_reported_rms_mm": float(np.median([r.reported_rms_mm for r in cal])) if cal else float("nan"),
        "calib_true_rms_mm": float(np.median([r.true_floor_rms_mm for r in cal])) if cal else float("nan"),
        # (over the checked calibrations, which have an expected error: Calibration.unchecked_landmarks)
        "calib_expected_rms_mm": float(np.median(e)) if len(e := [r.expected_mm for r in cal if np.isfinite(r.expected_mm)])
        else float("nan"),
        "calib_true_rms_checked_mm": float(np.median([r.true_floor_rms_mm for r in cal if np.isfinite(r.expected_mm)]))
        if len(e) else float("nan"),
        # (calibrations whose true floor error exceeds their 95 % bound, of those that have one)
        "calib_above_bound": int(sum(r.true_floor_rms_mm > r.bound_mm for r in cal if np.isfinite(r.bound_mm))),
        "calib_with_bound": int(sum(np.isfinite(r.bound_mm) for r in cal)),
        "calib_true_max_mm": float(np.max([r.true_floor_max_mm for r in cal])) if cal else float("nan"),
        "found_true_calib_pct": 100.0 * tfound.mean() if len(tfound) else float("nan"),
        "pos_rms_true_calib_mm": float(np.sqrt(np.mean(tpos[tfound] ** 2))) if tfound.any() else float("nan"),
        "pos_max_true_calib_mm": float(tpos[tfound].max()) if tfound.any() else float("nan"),
        "heading_rms_true_calib_deg": float(np.sqrt(np.mean(cat("heading_error_true_deg")[tfound] ** 2)))
        if tfound.any() else float("nan"),
        "wrong_ids_true_calib": int(sum(r.wrong_ids_true for r in results)),
        "false_true_calib": int(sum(r.false_true for r in results)),
        "tracking_lost": int(sum(r.tracking_lost for r in results)),
        "special_found_pct": 100.0 * found[special].mean() if special.any() else float("nan"),
        "refusals": sorted({r.calibration_message.split(";")[0][:90] for r in results if not r.calibrated}),
    }
    return out
