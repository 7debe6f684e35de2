"""Making calibrations: the floor homography from landmarks, intrinsics from circle grids.

Floor calibration (:func:`calibrate_floor`): the landmarks are found in one image (the
detector's searches, the card search and a tolerant reading of blurred landmarks; with the
intrinsics known, where the landmarks found put the others, where fewer than four are found the
localiser's blur-aware reading under assumed camera poses, and where all found lie on one line
under the camera's rotations about it), matched by ID
to their arena coordinates in a layout file, and ``cv2.findHomography`` with RANSAC starts the
homography from undistorted pixels to the floor. The landmark centres are then corrected for the
perspective bias of ellipse centres (each landmark's edge points are mapped to the floor with
the current homography and a circle pair is fitted there; its centre is mapped back) and the
homography re-fitted by least squares over every landmark found. Each landmark's residual in mm
and the RMS over all of them are stored; with 5 or more landmarks the note also gives each
landmark's error predicted from the others (leave one out), the figure for points the fit did
not see (not for a landmark without which the others fix no homography: the calibration then
claims no expected error, :attr:`Calibration.unchecked_landmarks`).

Refusals (:class:`CalibrationError`, each saying what to fix): fewer than 4 landmarks found; a
landmark ID found twice; a landmark found that the layout does not list; the landmarks nearly
collinear, or no four of them in general position (three on one wall and one more); a residual
above the threshold; without intrinsics, a focal length that cannot be estimated, or landmarks
that a distortion-free lens does not fit (predicted from each other to more than 0.5 mm RMS).

Intrinsic calibration (:func:`calibrate_intrinsics`): ``cv2.findCirclesGrid`` on each image and
``cv2.calibrateCamera``.
"""

from __future__ import annotations

import json
import math
import os

import cv2
import numpy as np

from testbed.errors import ConfigurationError
from testbed.vision import detector, geometry, markers
from testbed.vision.calibration import MIN_TRIANGLE_HEIGHT, Calibration, CalibrationError, LandmarkResidual
from testbed.vision.detector import LANDMARK, DetectorSettings
from testbed.vision.localiser import detect_markers

#: Default largest accepted landmark residual (mm).
DEFAULT_MAX_ERROR_MM = 3.0
#: Smallest ratio of the landmarks' spread across to along their main direction.
MIN_SPREAD_RATIO = 0.1
#: Least camera tilt (deg) from the floor normal at which the focal length is estimated from
#: the floor homography; a camera closer to straight down must be given its intrinsics.
MIN_TILT_FOR_FOCAL_DEG = 2.5
#: Without intrinsics (no distortion model), the largest RMS error (mm) of landmarks predicted
#: from the others that is accepted: more means the lens distorts.
MAX_PREDICTED_MM_WITHOUT_INTRINSICS = 0.5
#: Without intrinsics, the largest displacement (mm) of the robots' marker plane between the
#: focal length estimated from all landmarks and from all but one (see marker_plane_spread_mm).
MAX_MARKER_PLANE_SPREAD_MM_WITHOUT_INTRINSICS = 0.5


# ----------------------------------------------------------------------------- layout files
def load_layout(path: str) -> dict[int, tuple[float, float]]:
    """Landmark layout {id: (x, y) m} from a JSON or TOML file.

    Format: ``{"landmarks": [{"id": 0, "x": 0.45, "y": 0.45}, ...]}`` (JSON), or the same as
    ``[[landmarks]]`` tables (TOML); arena frame, metres.
    """
    if not os.path.isfile(path):
        raise ConfigurationError(f"landmark layout {path} does not exist; write one with entries "
                                 "{\"id\": ID, \"x\": X_M, \"y\": Y_M} (see docs/vision.md)")
    try:
        if path.lower().endswith(".toml"):
            try:
                import tomllib
            except ImportError:  # Python 3.10
                import tomli as tomllib
            with open(path, "rb") as handle:
                data = tomllib.load(handle)
        else:
            with open(path, encoding="utf-8") as handle:
                data = json.load(handle)
    except (ValueError, OSError) as error:
        raise ConfigurationError(f"landmark layout {path} cannot be read ({error}); use JSON or TOML") from None
    return parse_layout(data, path)


def parse_layout(data, source: str = "layout") -> dict[int, tuple[float, float]]:
    """{id: (x, y)} from ``{"landmarks": [{"id", "x", "y"}, ...]}``; checks IDs and numbers."""
    entries = data.get("landmarks") if isinstance(data, dict) else None
    if not isinstance(entries, list) or not entries:
        raise ConfigurationError(f"{source}: expected a list 'landmarks' of {{id, x, y}} entries (m)")
    layout: dict[int, tuple[float, float]] = {}
    for k, item in enumerate(entries):
        try:
            lid, x, y = int(item["id"]), float(item["x"]), float(item["y"])
        except (KeyError, TypeError, ValueError):
            raise ConfigurationError(f"{source}: landmark entry {k} must have numeric id, x, y (m), got {item!r}") from None
        if lid not in markers.LANDMARK_IDS:
            raise ConfigurationError(f"{source}: landmark ID {lid} does not exist; landmark IDs are "
                                     f"{markers.LANDMARK_IDS[0]}-{markers.LANDMARK_IDS[-1]}")
        if lid in layout:
            raise ConfigurationError(f"{source}: landmark ID {lid} is listed twice; each landmark once")
        if not (np.isfinite(x) and np.isfinite(y)) or max(abs(x), abs(y)) > 20:
            raise ConfigurationError(f"{source}: landmark {lid} at ({x}, {y}) is not a plausible position in metres")
        layout[lid] = (x, y)
    return layout


def layout_from_scene(scene) -> dict[int, tuple[float, float]]:
    """{id: (x, y)} of a camera scene's landmarks (testbed.camera.Scene)."""
    return {int(lm.landmark_id): (float(lm.x), float(lm.y)) for lm in scene.landmarks}


# ----------------------------------------------------------------------------- floor
def calibrate_floor(image: np.ndarray, layout: dict[int, tuple[float, float]],
                    camera_matrix: np.ndarray | None = None, distortion: np.ndarray | None = None,
                    marker_height: float = markers.ROBOT_MARKER_HEIGHT,
                    max_error_mm: float = DEFAULT_MAX_ERROR_MM, focal_px: float | None = None,
                    settings: DetectorSettings | None = None, intrinsics_source: str = "given",
                    note: str = "", estimate_focal: bool = True, gamma: float = 1.0) -> Calibration:
    """Calibration from one image of the landmarks (see the module docstring for the method).

    Args:
        image: (H, W) or (H, W, 3) uint8 frame with the landmarks in view.
        layout: {landmark id: (x, y) m} in the arena frame.
        camera_matrix, distortion: known intrinsics; if None, the distortion is taken as zero
            and the focal length is ``focal_px`` or estimated from the homography (principal
            point at the image centre).
        marker_height: robot-marker plane height above the floor (m).
        max_error_mm: largest accepted landmark residual.
        estimate_focal: without intrinsics and ``focal_px``, estimate the focal length from the
            homography (else refuse: a lens's distortion biases that estimate, and the robots'
            marker plane moves with it).
        gamma: the camera's output gamma, kept in the calibration (:attr:`Calibration.gamma`).
    """
    gray = detector.to_gray(np.asarray(image))
    h, w = gray.shape
    # (thresholds scaled to the frame's light, as the localiser's full search does: in a dim
    # frame fixed grey levels keep few rings of a landmark and reject its reading)
    settings = detector.for_light(settings or DetectorSettings(), detector.white_level(gray))
    raw = detect_markers(gray, settings)
    raw = _more_landmarks(gray, settings, raw, len(layout))
    raw = _blurred_landmarks(gray, settings, raw, layout)
    lens = np.zeros(5) if distortion is None else np.asarray(distortion, float)
    if camera_matrix is not None:
        raw = _predicted_landmarks(gray, settings, raw, layout, np.asarray(camera_matrix, float), lens)
        raw = _searched_landmarks(gray, settings, raw, layout, np.asarray(camera_matrix, float), lens, gamma)
    elif focal_px:
        straight_down = np.array([[focal_px, 0, (w - 1) / 2], [0, focal_px, (h - 1) / 2], [0, 0, 1.0]])
        raw = _searched_landmarks(gray, settings, raw, layout, straight_down, np.zeros(5), gamma)
    lms = raw.take(np.flatnonzero(raw.kind == LANDMARK))
    ids = [int(i) for i in lms.ids]
    found_text = f"found landmark(s) {sorted(ids)}" if ids else "found no landmark"
    dupes = sorted({i for i in ids if ids.count(i) > 1})
    if dupes:
        raise CalibrationError(f"landmark ID(s) {dupes} appear more than once in the image; each printed "
                               "landmark must have its own ID: replace the duplicates")
    unknown = sorted(set(ids) - set(layout))
    if unknown:
        raise CalibrationError(f"landmark(s) {unknown} are in the image but not in the layout (which lists "
                               f"{sorted(layout)}); add their positions to the layout or remove them")
    if len(ids) < 4:
        missing = sorted(set(layout) - set(ids))
        hint = ("" if camera_matrix is not None or focal_px else
                "; with the lens's intrinsics (--intrinsics) small and blurred landmarks are also looked for "
                "under assumed camera poses")
        raise CalibrationError(f"{found_text}, need at least 4 (layout lists {sorted(layout)}; not found: "
                               f"{missing}); make sure they are in view, lit evenly, in focus and not covered"
                               + hint)
    floor = np.array([layout[i] for i in ids], float)
    centred = floor - floor.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[1] < MIN_SPREAD_RATIO * sv[0]:
        raise CalibrationError(f"landmarks {sorted(ids)} are nearly collinear (spread ratio {sv[1] / sv[0]:.3f} < "
                               f"{MIN_SPREAD_RATIO}); place them around the arena, e.g. in its four corners")
    _check_general_position(ids, floor, layout)
    given = camera_matrix is not None
    if given:
        k = np.asarray(camera_matrix, float)
        dist = np.zeros(5) if distortion is None else np.asarray(distortion, float)
    else:
        f0 = focal_px if focal_px else float(max(w, h))
        k = np.array([[f0, 0, (w - 1) / 2], [0, f0, (h - 1) / 2], [0, 0, 1.0]])
        dist = np.zeros(5)

    def ideal(px):
        return geometry.apply_homography(k, calib_undistort(px))

    def calib_undistort(px):
        return geometry.undistort(px, k, dist)

    centres = ideal(lms.centres)
    homography, inliers = cv2.findHomography(centres, floor, cv2.RANSAC, min(0.002, 0.5e-3 * max_error_mm))
    if homography is None:
        raise CalibrationError(f"no homography fits landmarks {sorted(ids)}; check the layout coordinates")
    inliers = inliers.reshape(-1).astype(bool)
    outer = ideal(lms.edges.outer)
    inner = ideal(lms.edges.inner)
    for pass_ in range(3):
        # Circle fit on the floor: the true landmark centres, free of the ellipse-centre bias.
        on_floor, radii, _ = geometry.fit_concentric_circles(
            geometry.apply_homography(homography, outer), lms.edges.outer_w,
            geometry.apply_homography(homography, inner), lms.edges.inner_w, lms.edges.outer_g, lms.edges.inner_g)
        centres = geometry.apply_homography(np.linalg.inv(homography), on_floor)
        # The RANSAC inliers only start the fit (a grossly misplaced landmark must not bend the
        # first centres); the calibration is the least-squares fit over every landmark found,
        # and its errors are those of every landmark.
        first = inliers if pass_ == 0 else np.ones(len(ids), bool)
        refit, _ = cv2.findHomography(centres[first], floor[first], 0)
        if refit is None:
            break
        homography = refit
    estimated = geometry.apply_homography(homography, centres)
    errors_mm = np.linalg.norm(estimated - floor, axis=1) * 1e3
    residuals = [LandmarkResidual(i, float(x), float(y), float(u), float(v), float(e), True)
                 for i, (x, y), (u, v), e in zip(ids, floor, lms.centres, errors_mm)]
    predicted_mm = leave_one_out_errors_mm(centres, floor)
    worst = int(np.argmax(errors_mm))
    spreads = []
    if errors_mm[worst] > max_error_mm and len(ids) >= 6:
        # A projective fit can bend to a misplaced landmark and blame a good one; the culprit is
        # the one whose removal lets all the others agree best.
        for i in range(len(ids)):
            rest = np.arange(len(ids)) != i
            h_rest = _homography_of_others(centres, floor, i)
            if h_rest is None:
                continue  # (the others do not determine a homography: this one is no culprit to test)
            res = np.linalg.norm(geometry.apply_homography(h_rest, centres[rest]) - floor[rest], axis=1)
            pred = np.linalg.norm(geometry.apply_homography(h_rest, centres[i:i + 1]) - floor[i:i + 1]) * 1e3
            spreads.append((float(np.sqrt(np.mean(res ** 2))), pred, i))
    if spreads:
        spreads.sort()
        _, predicted, culprit = spreads[0]
        # Landmarks on one line leave a shift along that line undetermined: several removals
        # then fit equally well, and the layout cannot say which landmark moved.
        suspects = sorted(ids[i] for rms, _, i in spreads if rms < max(0.3e-3, 0.1e-3 * max_error_mm))
        if len(suspects) > 1:
            raise CalibrationError(
                f"one of landmarks {suspects} is about {predicted:.1f} mm from where the layout puts it "
                f"(threshold {max_error_mm:g} mm), and their arrangement cannot tell which; measure "
                "their positions again and fix the layout, or add a landmark off their lines")
        worst = culprit
        errors_mm = errors_mm.copy()
        errors_mm[worst] = max(errors_mm[worst], predicted)
    if errors_mm[worst] > max_error_mm:
        if len(ids) == 5:
            raise CalibrationError(
                f"the landmarks disagree with the layout by up to {errors_mm[worst]:.1f} mm (threshold "
                f"{max_error_mm:g} mm) and with 5 landmarks the misplaced one cannot be told; measure the "
                f"positions of landmarks {sorted(ids)} again and fix the layout, or add a sixth landmark")
        raise CalibrationError(
            f"landmark {ids[worst]} is {errors_mm[worst]:.1f} mm from where the layout puts it "
            f"({floor[worst, 0]:.3f}, {floor[worst, 1]:.3f}) m (threshold {max_error_mm:g} mm); measure its "
            "position again and fix the layout, or flatten the landmark"
            + ("" if given else "; a lens with visible distortion needs intrinsics (--intrinsics)"))
    predictable = np.isfinite(predicted_mm)
    predicted_rms = float(np.sqrt(np.mean(predicted_mm[predictable] ** 2))) if predictable.any() else math.nan
    if not given and predicted_rms > MAX_PREDICTED_MM_WITHOUT_INTRINSICS:
        raise CalibrationError(
            f"without intrinsics the landmarks fit a distortion-free lens only to "
            f"{predicted_rms:.1f} mm RMS (each predicted from the others; limit "
            f"{MAX_PREDICTED_MM_WITHOUT_INTRINSICS:g} mm), so the lens distorts and positions inside the arena would "
            "be off by millimetres: calibrate the lens with `testbed calibrate-intrinsics` and give --intrinsics FILE")
    unpredictable = sorted(ids[i] for i in np.flatnonzero(~predictable))
    if len(ids) < 5:
        loo = "; 4 landmarks: the fit passes through all of them, its error is unchecked"
    elif not predictable.any():
        loo = "; no landmark can be predicted from the others (no four of them in general position)"
    else:
        loo = (f"; each landmark predicted from the others: RMS {predicted_rms:.3f} mm, "
               f"max {predicted_mm[predictable].max():.3f} mm"
               + (f" (not {unpredictable}: without one of them no four of the others are in general position)"
                  if unpredictable else ""))
    note = (note + loo) if note else loo[2:]
    source = intrinsics_source if given else "estimated"
    if not given and focal_px is None:
        if not estimate_focal:
            raise CalibrationError(
                "no intrinsics: the focal length would have to be estimated from the landmarks' perspective, "
                "which a lens's distortion biases (robots 1-3 mm off with a typical webcam); calibrate the lens "
                "with `testbed calibrate-intrinsics` and give --intrinsics FILE, or give --focal-px, or "
                "accept the estimate with --estimate-focal")
        f = geometry.focal_from_homography(np.linalg.inv(homography), (k[0, 2], k[1, 2]))
        tilt_deg = 0.0
        if np.isfinite(f):
            k_f = np.array([[f, 0, k[0, 2]], [0, f, k[1, 2]], [0, 0, 1.0]])
            rotation, _ = geometry.pose_from_homography(np.linalg.inv(k_f) @ np.linalg.inv(homography))
            tilt_deg = float(np.degrees(np.arccos(min(1.0, abs(rotation[2, 2])))))
        # (below a few degrees of tilt the view carries almost no information about f: at 1 deg
        # the estimate is 20 % off on the benchmark camera, at 3 deg about 1 %)
        if not np.isfinite(f) or not 0.2 * w < f < 20 * w or tilt_deg < MIN_TILT_FOR_FOCAL_DEG:
            raise CalibrationError(
                "the focal length cannot be estimated from this view (the camera looks almost straight "
                "down); give it with --focal-px or calibrate the intrinsics (--intrinsics FILE)")
        k_new = np.array([[f, 0, k[0, 2]], [0, f, k[1, 2]], [0, 0, 1.0]])
        if len(ids) >= 5:
            spread_mm = marker_plane_spread_mm(centres, floor, homography, (k[0, 2], k[1, 2]), marker_height)
            if not spread_mm <= MAX_MARKER_PLANE_SPREAD_MM_WITHOUT_INTRINSICS:
                raise CalibrationError(
                    f"without intrinsics the focal length is estimated from the landmarks' perspective, and "
                    f"with each landmark left out in turn that estimate moves the robots' markers "
                    f"({marker_height * 1e3:.0f} mm above the floor) by up to {spread_mm:.1f} mm (limit "
                    f"{MAX_MARKER_PLANE_SPREAD_MM_WITHOUT_INTRINSICS:g} mm): calibrate the lens with "
                    "`testbed calibrate-intrinsics` and give --intrinsics FILE, or give --focal-px")
            note = (note + "; " if note else "") + (
                f"focal length {f:.0f} px estimated; each landmark left out moves the marker plane "
                f"by at most {spread_mm:.2f} mm")
        # Ideal pixels do not depend on f when there is no distortion: the homography stands.
        k = k_new
    calib = Calibration(w, h, k, dist, homography, marker_height, source, residuals, max_error_mm, note, gamma)
    return calib


def marker_plane_spread_mm(centres: np.ndarray, floor: np.ndarray, homography: np.ndarray,
                           principal_point: tuple[float, float], marker_height: float) -> float:
    """How far (mm) the robots' marker plane moves when the focal length is estimated with each
    landmark left out in turn: the largest displacement, over the landmarks' own positions, of
    a marker seen at the same pixel. inf when a subset gives no focal length.

    centres: (L, 2) ideal pixels of the landmarks (L >= 5); floor: (L, 2) their layout (m);
    homography: pixels -> floor of all of them. Without intrinsics the focal length, hence the
    camera's height, comes from the perspective of the landmarks alone; an error in the height
    leaves the floor in place but moves the plane 53 mm above it, sideways by the distance from
    the camera's nadir times (marker height / camera height) times the relative error.
    """
    def marker_points(h):
        f = geometry.focal_from_homography(np.linalg.inv(h), principal_point)
        if not np.isfinite(f) or f <= 0:
            return None
        k = np.array([[f, 0, principal_point[0]], [0, f, principal_point[1]], [0, 0, 1.0]])
        rotation, t = geometry.pose_from_homography(np.linalg.inv(k) @ np.linalg.inv(h))
        centre = -rotation.T @ t
        if not centre[2] > marker_height:
            return None
        on_floor = geometry.apply_homography(h, centres)
        return centre[:2] + (on_floor - centre[:2]) * (1.0 - marker_height / centre[2])

    reference = marker_points(homography)
    if reference is None:
        return math.inf
    worst = 0.0
    for j in range(len(centres)):
        others = np.arange(len(centres)) != j
        h_j, _ = cv2.findHomography(centres[others], floor[others], 0)
        moved = marker_points(h_j) if h_j is not None else None
        if moved is None:
            return math.inf
        worst = max(worst, float(np.max(np.linalg.norm(moved - reference, axis=1))) * 1e3)
    return worst


def _more_landmarks(gray: np.ndarray, settings: DetectorSettings, raw, expected: int):
    """``raw`` plus landmarks found through their cards or white centres when fewer than
    ``expected`` were found.

    On a dim, blurred or small view the thin outer black ring washes out between the card's
    white margin and the code's white sectors, so the dark threshold gives a landmark no blob
    of its own. The white margin then still rings the black disc: the holes of the image's
    bright parts are tried first (:func:`testbed.vision.detector.find_card_candidates`). Where
    the margin merges with the floor too, the landmarks found give the size of the others (all
    are within a few tens of per cent of each other in the image), else a range of sizes is
    tried; their white centres are then looked for as bright spots of that size
    (:func:`testbed.vision.detector.find_bright_centres`, whose black-disc radius is here the
    landmark's). Every candidate is read as usual.
    """
    found = np.flatnonzero(raw.kind == LANDMARK)
    if len(found) >= expected:
        return raw
    # The dark threshold at the other scale: the half-resolution minimum image closes a thin
    # black ring that blur and dim light leave barely darker than its surround, and full
    # resolution keeps the white margin of a small landmark open.
    other = DetectorSettings(**{**settings.__dict__, "downscale": 3 - detector.search_scale(settings)})
    raw = _with_landmarks(raw, _away_from(detect_markers(gray, other), raw.centres[found], raw.shapes[found]))
    found = np.flatnonzero(raw.kind == LANDMARK)
    if len(found) >= expected:
        return raw
    # Through the card's white margin (a small or blurred view washes out the thin outer
    # black ring, not the margin), then by the white centres where still too few.
    centres, shapes = detector.find_card_candidates(gray, settings)
    if len(centres) and len(found):
        d = np.linalg.norm(centres[:, None, :] - raw.centres[None, found, :], axis=2)
        far = ~(d < geometry.shape_size(raw.shapes[found])[None, :]).any(axis=1)
        centres, shapes = centres[far], shapes[far]
    if len(centres):
        raw = _with_landmarks(raw, detect_markers(gray, settings, centres, shapes, np.zeros(len(centres), bool)))
        found = np.flatnonzero(raw.kind == LANDMARK)
        if len(found) >= expected:
            return raw
    # the landmarks' black-disc radius (px) from those found, else a range of sizes
    radii = ([float(np.median(geometry.shape_size(raw.shapes[found])))] if len(found)
             else [10.0 * 1.35 ** k for k in range(7)])
    centres, shapes = np.zeros((0, 2)), np.zeros((0, 3))
    for radius in radii:
        sized = DetectorSettings(**{**settings.__dict__, "radius_map": np.full((1, 1), radius)})
        c, sh = detector.find_bright_centres(gray, sized, np.concatenate([raw.centres, centres]), limit=24)
        centres, shapes = np.concatenate([centres, c]), np.concatenate([shapes, sh])
    if not len(centres):
        return raw
    return _with_landmarks(raw, detect_markers(gray, settings, centres, shapes, np.ones(len(centres), bool)))


#: Threshold offsets (grey levels) of the last landmark search: a dim view leaves the rings of a
#: landmark only 10-20 grey levels below the floor around it.
LOW_THRESHOLD_OFFSETS = (8.0, 4.0)
#: Least number of landmarks for landmarks of the last search to be used: their agreement with
#: the others is then checked (a fit through four passes through all of them).
MIN_LANDMARKS_WITH_BLURRED = 5


def _blurred_landmarks(gray: np.ndarray, settings: DetectorSettings, raw, layout: dict):
    """``raw`` plus the layout's missing landmarks found by the last, most tolerant search.

    The dark threshold at lower offsets (``LOW_THRESHOLD_OFFSETS``) and both scales, and the
    card search, give the candidates; those that fail the usual readings are read as blurred
    landmarks (:func:`testbed.vision.detector.read_patterns`: a thin outer ring and centre dot
    washed out by blur or dim light). Only landmarks of the layout not found yet are taken, and
    only when there are then at least ``MIN_LANDMARKS_WITH_BLURRED`` landmarks in all, so that
    each is checked against the fit of the others (leave one out and the residual threshold).
    """
    found = np.flatnonzero(raw.kind == LANDMARK)
    known = {int(i) for i in raw.ids[found]}
    if not set(layout) - known:
        return raw
    centres, shapes, from_centre = _tolerant_candidates(gray, settings)
    if len(centres) and len(found):
        d = np.linalg.norm(centres[:, None, :] - raw.centres[None, found, :], axis=2)
        far = ~(d < geometry.shape_size(raw.shapes[found])[None, :]).any(axis=1)
        centres, shapes, from_centre = centres[far], shapes[far], from_centre[far]
    if not len(centres):
        return raw
    more = detect_markers(gray, settings, centres, shapes, from_centre, blurred_landmarks=True)
    more = more.take(np.flatnonzero(more.kind == LANDMARK))
    # (one row per ID, of the layout's missing landmarks; an ID read at two places is dropped)
    ids = [int(i) for i in more.ids]
    keep = [k for k, i in enumerate(ids) if i in layout and i not in known and ids.count(i) == 1]
    if len(known) + len(keep) < MIN_LANDMARKS_WITH_BLURRED or not keep:
        return raw
    return _with_landmarks(raw, more.take(np.array(keep)))


def _tolerant_candidates(gray: np.ndarray, settings: DetectorSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The last searches' disc candidates: centres (K, 2), shapes (K, 3) px, from_centre (K,).

    The dark threshold at the lower offsets ``LOW_THRESHOLD_OFFSETS`` and at both scales, and
    the card search (:func:`testbed.vision.detector.find_card_candidates`)."""
    cands_c, cands_s, cands_f = [], [], []
    for offset in LOW_THRESHOLD_OFFSETS:
        for scale in (1, 2):
            low = DetectorSettings(**{**settings.__dict__, "threshold_offset": offset, "downscale": scale})
            c, sh, fc = detector.find_candidates(gray, low)
            cands_c.append(c), cands_s.append(sh), cands_f.append(fc)
    c, sh = detector.find_card_candidates(gray, settings)
    cands_c.append(c), cands_s.append(sh), cands_f.append(np.zeros(len(c), bool))
    return np.concatenate(cands_c), np.concatenate(cands_s), np.concatenate(cands_f)


#: Least number of landmarks found from which the others are looked for where the camera pose
#: (from those, with known intrinsics) puts them.
MIN_LANDMARKS_FOR_PREDICTION = 3


#: Pixel shifts (S, 3, 2) of the three landmarks P3P is solved from in :func:`_poses_of`: none,
#: then each landmark alone moved 1 px in eight directions.
def _p3p_shifts() -> np.ndarray:
    shifts = [np.zeros((3, 2))]
    for landmark in range(3):
        for angle in np.arange(8) * (math.pi / 4):
            shift = np.zeros((3, 2))
            shift[landmark] = math.cos(angle), math.sin(angle)
            shifts.append(shift)
    return np.array(shifts)


P3P_SHIFTS_PX = _p3p_shifts()


def _poses_of(raw, found: np.ndarray, layout: dict, camera_matrix: np.ndarray, distortion: np.ndarray) -> list:
    """The camera poses [(rvec, tvec)] that the landmarks ``found`` (rows of ``raw``, three or
    more, IDs of ``layout``) give with known intrinsics: P3P's roots for three; from four on,
    SQPnP's pose and P3P's roots from the three landmarks of the largest triangle, each refined
    over all of them (three landmarks on one wall and one more fix the pose only up to two
    mirror-image tilts, which put the fourth on its ray alike: SQPnP returns one of them, not
    always the true one). P3P is solved for the three as found and with each of them moved by
    P3P_SHIFTS_PX: where two of its roots nearly coincide, half a pixel of noise in a landmark's
    centre makes both complex, and the true pose is lost (a hard 640x480 frame: two roots left,
    their predictions 35 and 108 px off the fourth landmark; from the true pixels four, one of
    them exact). Only those that put every landmark back within half a disc radius of where it was
    found (a wrong root of three does not), without repeats."""
    obj = np.array([[*layout[int(i)], 0.0] for i in raw.ids[found]], np.float64)
    img = raw.centres[found].astype(np.float64)
    triple = np.arange(3)
    if len(found) > 3:
        from itertools import combinations

        def area(t):
            p, q, r = obj[list(t), :2]
            return abs((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

        triple = np.array(max(combinations(range(len(found)), 3), key=area))
    poses = []
    for shift in P3P_SHIFTS_PX:
        moved = img[triple] + shift
        n, rvecs, tvecs = cv2.solveP3P(obj[triple], moved, camera_matrix, distortion, flags=cv2.SOLVEPNP_P3P)
        poses += list(zip(rvecs, tvecs))[:n]
    if len(found) > 3:
        ok, rvec, tvec = cv2.solvePnP(obj, img, camera_matrix, distortion, flags=cv2.SOLVEPNP_SQPNP)
        poses = ([(rvec, tvec)] if ok else []) + poses
    # (each refined on the landmarks as found: the shifted pixels' roots converge to the unshifted
    # ones, and to a root that the found pixels' noise made complex)
    poses = [cv2.solvePnPRefineLM(obj, img, camera_matrix, distortion, r.copy(), t.copy()) for r, t in poses]
    reach = 0.5 * np.median(geometry.shape_size(raw.shapes[found]))
    kept = []
    for rvec, tvec in poses:
        back = cv2.projectPoints(obj, rvec, tvec, camera_matrix, distortion)[0].reshape(-1, 2)
        if not np.max(np.linalg.norm(back - img, axis=1)) <= reach:
            continue
        if any(np.linalg.norm(np.asarray(tvec).ravel() - np.asarray(t).ravel()) < 1e-3
               and np.linalg.norm(np.asarray(rvec).ravel() - np.asarray(r).ravel()) < 1e-3 for r, t in kept):
            continue
        kept.append((rvec, tvec))
    return kept


def _predicted_landmarks(gray: np.ndarray, settings: DetectorSettings, raw, layout: dict,
                         camera_matrix: np.ndarray, distortion: np.ndarray):
    """``raw`` plus the layout's landmarks found where the landmarks already found put them.

    With the intrinsics known, three landmarks or more give the camera's pose (P3P, or SQPnP
    from four on; three on one wall and one more are enough, where a homography is not), and
    the pose gives each missing landmark's ellipse in the image: its centre and size, where a
    blind search had to guess both (the far side of a tilted dim view has the smallest and
    darkest landmarks). Each predicted ellipse, and the white-centre peaks of the predicted size
    near it, are read as usual; a landmark is kept only when it reads as the ID predicted there.
    The calibration itself is then fitted to the landmarks found, with its usual checks: the
    pose only says where to look.
    """
    found = np.flatnonzero(raw.kind == LANDMARK)
    ids = [int(i) for i in raw.ids[found]]
    missing = sorted(set(layout) - set(ids))
    if len(set(ids)) != len(ids) or not missing or len(ids) < MIN_LANDMARKS_FOR_PREDICTION \
            or not set(ids) <= set(layout):
        return raw
    for rvec, tvec in _poses_of(raw, found, layout, camera_matrix, distortion):
        want, centres, shapes = _predicted_ellipses(layout, missing, rvec, tvec, camera_matrix, distortion, gray.shape)
        if not len(want):
            continue
        # white-centre peaks of the predicted size within half a disc radius of each prediction
        radius = float(np.median(geometry.shape_size(shapes)))
        sized = DetectorSettings(**{**settings.__dict__, "radius_map": np.full((1, 1), radius)})
        peaks, peak_shapes = detector.find_bright_centres(gray, sized, raw.centres, limit=64)
        near = np.linalg.norm(peaks[:, None, :] - centres[None, :, :], axis=2).min(axis=1) < 0.5 * radius \
            if len(peaks) else np.zeros(0, bool)
        cand_c = np.concatenate([centres, peaks[near]])
        cand_s = np.concatenate([shapes, peak_shapes[near]])
        from_centre = np.concatenate([np.zeros(len(centres), bool), np.ones(int(near.sum()), bool)])
        def read(blurred):
            more = detect_markers(gray, settings, cand_c, cand_s, from_centre, wide_first=True,
                                  blurred_landmarks=blurred)
            more = more.take(np.flatnonzero(more.kind == LANDMARK))
            keep = []
            for k in range(len(more.ids)):
                hit = np.flatnonzero(want == int(more.ids[k]))
                if len(hit) and np.linalg.norm(more.centres[k] - centres[hit[0]]) < 0.5 * radius \
                        and int(more.ids[k]) not in [int(more.ids[j]) for j in keep]:
                    keep.append(k)
            return more.take(np.array(keep, int))

        more = read(False)
        if len(more.ids) < len(want) and len(ids) + len(want) >= MIN_LANDMARKS_WITH_BLURRED:
            # Read as blurred landmarks (dim light and blur wash out the centre dot and the
            # contrast of the far side's small cards, while the code still reads exactly),
            # taken only when there are then enough landmarks in all for each to be checked
            # against the others' fit, as in _blurred_landmarks.
            blurred = read(True)
            if len(ids) + len(blurred.ids) >= MIN_LANDMARKS_WITH_BLURRED and len(blurred.ids) > len(more.ids):
                more = blurred
        if len(more.ids):
            return _with_landmarks(raw, more)
    return raw


def _predicted_ellipses(layout: dict, ids, rvec, tvec, camera_matrix: np.ndarray, distortion: np.ndarray,
                        image_shape: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the camera pose (rvec, tvec) puts the black discs of the layout's landmarks ``ids``:
    the IDs (K,) of those wholly inside the image (H, W), their ellipses' centres (K, 2) and
    shapes (K, 3) px."""
    g = markers.LANDMARK_GEOMETRY
    angles = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    h, w = image_shape[:2]
    rows = []
    for i in sorted(ids):
        x, y = layout[i]
        ring = np.column_stack([x + g.black_outer * np.cos(angles), y + g.black_outer * np.sin(angles),
                                np.zeros(len(angles))])
        px = cv2.projectPoints(ring, rvec, tvec, camera_matrix, distortion)[0].reshape(-1, 2)
        if not (np.isfinite(px).all() and (px.min(axis=0) > 2).all() and (px[:, 0].max() < w - 2)
                and (px[:, 1].max() < h - 2)):
            continue
        c, shape, ok = geometry.fit_ellipses(px[None, :, 0], px[None, :, 1], np.ones((1, len(angles))))
        if ok[0]:
            rows.append((i, c[0], shape[0]))
    if not rows:
        return np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 3))
    return (np.array([r[0] for r in rows], int), np.array([r[1] for r in rows], float),
            np.array([r[2] for r in rows], float))


#: The camera poses under which :func:`_searched_landmarks` reads the landmarks: distances (m)
#: from the camera to the floor along its optical axis, 0.9-2.8 m in steps of a tenth (a
#: landmark's radius is then at most 5 % off the one a pose gives, inside the reading's 15 %);
#: tilts of the optical axis from the floor normal (deg); and the directions of a tilt, 45 deg
#: apart.
SEARCH_DISTANCES_M = tuple(0.9 * 1.1 ** k for k in range(13))
SEARCH_TILTS_DEG = (0.0, 10.0, 20.0)
SEARCH_TILT_DIRECTIONS = 8
#: How far apart (px) two readings of one landmark under different poses may lie and count as
#: the same place.
SEARCH_SAME_PLACE_PX = 3.0
#: Most tolerant candidates for which the poses are searched: each costs about 40 us a pose, 9 ms
#: over all of them, and a frame of noise gives thousands (4,626 at 640x480: 42 s). The frames
#: that reach the search gave at most 317 (640x480 to 1280x720, blurred and hard conditions).
SEARCH_MAX_CANDIDATES = 400


def assumed_floor_homography(camera_matrix: np.ndarray, distance: float, tilt_deg: float,
                             direction_deg: float) -> np.ndarray:
    """Undistorted pixels -> floor (3, 3) of a camera whose optical axis meets the floor at the
    origin, ``distance`` m away, tilted by ``tilt_deg`` from the floor normal towards
    ``direction_deg`` (the floor's x axis at 0). The floor's orientation about the normal is
    arbitrary: a pose to read markers under, not a calibration."""
    t, p = math.radians(tilt_deg), math.radians(direction_deg)
    axis = np.array([math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), -math.cos(t)])
    x = np.cross(axis, [0.0, 0.0, 1.0]) if tilt_deg else np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    world_to_camera = np.vstack([x, np.cross(axis, x), axis])
    return _pose_floor_homography(world_to_camera, world_to_camera @ (distance * axis), camera_matrix)


def _pose_floor_homography(world_to_camera: np.ndarray, translation: np.ndarray, camera_matrix: np.ndarray):
    """Undistorted pixels -> floor (3, 3) of a camera pose (world -> camera rotation (3, 3) and
    translation (3,)), scaled to 1 in its last entry."""
    floor_to_normalised = np.column_stack([world_to_camera[:, 0], world_to_camera[:, 1],
                                           np.asarray(translation, float).reshape(3)])
    h = np.linalg.inv(floor_to_normalised) @ np.linalg.inv(camera_matrix)
    return h / h[2, 2]


def _searched_landmarks(gray: np.ndarray, settings: DetectorSettings, raw, layout: dict,
                        camera_matrix: np.ndarray, distortion: np.ndarray, gamma: float):
    """``raw`` plus the layout's missing landmarks that the compiled reading finds: under assumed
    camera poses when the other searches left fewer than four (:func:`_assumed_pose_landmarks`),
    under the rotations about their line when all found lie on one (:func:`_line_swept_landmarks`),
    and on the floor of the pose the landmarks found give (:func:`_posed_landmarks`).

    Where the landmark cards are small and blurred (under 30 px across at 640x480, blur 1.5 px)
    the searches above find almost none, while the localiser's reading, on a marker plane and
    blur-aware, reads their codes. It needs the plane: each of the poses of
    SEARCH_DISTANCES_M x SEARCH_TILTS_DEG x SEARCH_TILT_DIRECTIONS (:func:`assumed_floor_homography`)
    serves as one, and the tolerant candidates (:func:`_tolerant_candidates`) are measured under
    it as landmarks (:class:`marker_measurement.PlaneMeasurer`; without the centre-dot test, which
    a 2-px dot fails under blur: a landmark's radii, 36 mm against a robot's 27 mm, must fit that
    pose). A landmark of the layout is taken where every reading of its ID, under every pose, lies
    within SEARCH_SAME_PLACE_PX of one place and no other ID is read there (a frame of more than
    SEARCH_MAX_CANDIDATES candidates, clutter or noise, is not searched). With three or more
    landmarks then, the camera pose they give (:func:`_poses_of`) is the plane for one more
    reading, of the landmarks still missing, each kept only within half a disc radius of where
    that pose puts it; with three or more all on one line, the poses about that line are first.
    Their edges are fitted as any other landmark's, and the calibration is fitted to them with its
    usual checks.
    """
    found = np.flatnonzero(raw.kind == LANDMARK)
    known = {int(i) for i in raw.ids[found]}
    if not set(layout) - known:
        return raw
    k = np.asarray(camera_matrix, float)
    dist = np.asarray(distortion, float)
    candidates = None
    if len(known) < 4:
        candidates = _tolerant_candidates(gray, settings)
        raw = _assumed_pose_landmarks(gray, settings, raw, layout, k, dist, gamma, candidates)
    raw = _line_swept_landmarks(gray, settings, raw, layout, k, dist, gamma)
    return _posed_landmarks(gray, settings, raw, layout, k, dist, gamma, candidates)


def _assumed_pose_landmarks(gray: np.ndarray, settings: DetectorSettings, raw, layout: dict,
                            k: np.ndarray, dist: np.ndarray, gamma: float, candidates: tuple):
    """``raw`` plus the landmarks the tolerant ``candidates`` (centres, shapes, from_centre) read
    as under every assumed camera pose, at one place (the first stage of
    :func:`_searched_landmarks`); none from a frame of more than SEARCH_MAX_CANDIDATES.

    Under each pose every candidate also starts a reading as a disc of the landmark's radius there
    (:func:`_pose_sized`): the tolerant searches' blob of a small blurred landmark is often its
    code ring's, a quarter smaller than the disc, and the edge fit from that size fails."""
    centres, shapes, from_centre = candidates
    if not len(centres) or len(centres) > SEARCH_MAX_CANDIDATES:
        return raw
    found = np.flatnonzero(raw.kind == LANDMARK)
    known = {int(i) for i in raw.ids[found]}
    readings: dict[int, list] = {}
    for distance in SEARCH_DISTANCES_M:
        for tilt in SEARCH_TILTS_DEG:
            for direction in np.arange(SEARCH_TILT_DIRECTIONS if tilt else 1) * (360.0 / SEARCH_TILT_DIRECTIONS):
                homography = assumed_floor_homography(k, distance, tilt, direction)
                c, sh, fc = _pose_sized(centres, shapes, from_centre, homography)
                for landmark_id, row, pixel in _landmark_readings(gray, settings, c, sh, fc, k, dist, homography,
                                                                  gamma):
                    readings.setdefault(landmark_id, []).append(((c[row], sh[row], fc[row]), pixel))
    places = {}
    for landmark_id, seen in readings.items():
        at = np.array([p for _, p in seen])
        if landmark_id in layout and landmark_id not in known \
                and (np.linalg.norm(at - at.mean(axis=0), axis=1) <= SEARCH_SAME_PLACE_PX).all():
            places[landmark_id] = (at.mean(axis=0), seen[0][0])
    # (a place where two IDs read, or where a landmark was found already, is no landmark's)
    others = [p for p, _ in places.values()] + list(raw.centres[found])
    starts = {i: start for i, (p, start) in places.items()
              if sum(np.linalg.norm(q - p) <= SEARCH_SAME_PLACE_PX for q in others) == 1}
    if starts:
        ids = sorted(starts)
        raw = _with_landmarks(raw, _landmark_rows(
            gray, settings, np.array([starts[i][0] for i in ids]), np.array([starts[i][1] for i in ids]),
            np.array([starts[i][2] for i in ids], bool), {i: n for n, i in enumerate(ids)}))
    return raw


#: How far (a fraction) a candidate's size may be from the landmark disc's radius that a pose gives
#: there for :func:`_pose_sized` to add no start of that radius (the edge fit's first window
#: reaches about as far).
POSE_SIZED_WITHIN = 0.15
#: The sizes, as fractions of that radius, of the candidates :func:`_pose_sized` gives a start
#: of the disc's radius: of the 846 such starts that read a landmark in 40 blurred 640x480
#: frames, half were 0.66-0.81 (the code ring's blob) and 90 % 0.23-1.15; of the 867,127 starts
#: added without a limit half were under 0.24 (specks of noise and texture). In 40 hard frames
#: this range calibrates 18, as many as no limit, in 60 % of its time; 0.5-1.6 calibrates 17.
POSE_SIZED_RANGE = (0.2, 1.8)


def _pose_sized(centres: np.ndarray, shapes: np.ndarray, from_centre: np.ndarray, homography: np.ndarray):
    """The candidates (centres (K, 2), shapes (K, 3) px, from_centre (K,)) and, after them, a
    disc start at each candidate's centre of the radius a landmark's black disc has there on the
    floor of ``homography`` (undistorted px -> floor; the local scale from its Jacobian, the
    lens's distortion left out), for those whose own size is more than POSE_SIZED_WITHIN off it
    and within POSE_SIZED_RANGE of it."""
    g = markers.LANDMARK_GEOMETRY
    here = geometry.apply_homography(homography, centres)
    dx = geometry.apply_homography(homography, centres + [1.0, 0.0]) - here
    dy = geometry.apply_homography(homography, centres + [0.0, 1.0]) - here
    area = np.abs(dx[:, 0] * dy[:, 1] - dx[:, 1] * dy[:, 0])  # floor m^2 per pixel
    radius = g.black_outer / np.sqrt(np.maximum(area, 1e-18))
    size = geometry.shape_size(shapes)
    ratio = size / radius
    add = (np.abs(ratio - 1.0) > POSE_SIZED_WITHIN) & (ratio >= POSE_SIZED_RANGE[0]) & (ratio <= POSE_SIZED_RANGE[1])
    if not add.any():
        return centres, shapes, from_centre
    return (np.concatenate([centres, centres[add]]), np.concatenate([shapes, geometry.circle_shapes(radius[add])]),
            np.concatenate([from_centre, np.zeros(int(add.sum()), bool)]))


#: Step (deg) of the rotation about the line of landmarks found all on one line
#: (:func:`_line_poses`): the far row of the default layout then moves 2-5 px a step at
#: 640x480, within the edge fit's reach of a start.
LINE_SWEEP_STEP_DEG = 0.5
#: Largest tilt (deg) of the camera's optical axis from straight down among those poses.
LINE_SWEEP_MAX_TILT_DEG = 45.0


def _line_poses(raw, found: np.ndarray, layout: dict, camera_matrix: np.ndarray, distortion: np.ndarray) -> list:
    """The camera poses [(world -> camera rotation (3, 3), translation (3,))] that landmarks
    ``found`` (rows of ``raw``, three or more, IDs of ``layout``) all on one floor line give
    with known intrinsics, every LINE_SWEEP_STEP_DEG of the rotation about that line that looks
    down on the floor within LINE_SWEEP_MAX_TILT_DEG.

    The landmarks' rays and their spacing along the line fix the line in the camera's frame
    (the depths lam_i of the rays r_i with lam_i r_i = C + a_i v, a_i the landmarks' distances
    along the line: a null vector of a 3 x 3 system, scaled so that |v| = 1); any rotation of
    the floor about that line then puts them at the same pixels, and only the other landmarks
    tell those poses apart."""
    floor = np.array([layout[int(i)] for i in raw.ids[found]], float)
    rays = cv2.undistortPoints(raw.centres[found].reshape(-1, 1, 2).astype(np.float64), camera_matrix,
                               distortion).reshape(-1, 2)
    rays = np.column_stack([rays, np.ones(len(rays))])
    rays /= np.linalg.norm(rays, axis=1)[:, None]
    ends = np.argsort(np.linalg.norm(floor - floor[0], axis=1))
    first, last = ends[0], ends[-1]
    w = floor[last] - floor[first]
    span = float(np.linalg.norm(w))
    if span < 1e-6:
        return []
    w = np.array([*(w / span), 0.0])
    a = (floor - floor[first]) @ w[:2]
    others = [i for i in range(len(found)) if i not in (first, last)]
    # lam_i r_i - lam_first r_first = a_i v for every i: v eliminated with the last landmark
    rows = []
    for i in others:
        for c in range(3):
            row = np.zeros(len(found))
            row[i] += a[last] * rays[i, c]
            row[last] -= a[i] * rays[last, c]
            row[first] += (a[i] - a[last]) * rays[first, c]
            rows.append(row)
    lam = np.linalg.svd(np.array(rows))[2][-1]
    if lam[first] < 0:
        lam = -lam
    v = (lam[last] * rays[last] - lam[first] * rays[first]) / a[last]
    scale = float(np.linalg.norm(v))
    if not scale > 0 or (lam <= 0).any():
        return []
    lam, v = lam / scale, v / scale
    centre = lam[first] * rays[first]  # the first landmark in the camera's frame
    up = np.array([0.0, 0.0, 1.0])
    perpendicular = np.cross(v, [1.0, 0.0, 0.0] if abs(v[0]) < 0.9 else [0.0, 1.0, 0.0])
    perpendicular /= np.linalg.norm(perpendicular)
    base = np.column_stack([v, perpendicular, np.cross(v, perpendicular)]) @ np.vstack([w, up, np.cross(w, up)])
    origin = np.array([*floor[first], 0.0])
    poses = []
    for angle in np.radians(np.arange(0.0, 360.0, LINE_SWEEP_STEP_DEG)):
        about = math.cos(angle) * np.eye(3) + math.sin(angle) * np.array(
            [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) + (1 - math.cos(angle)) * np.outer(w, w)
        rotation = base @ about
        translation = centre - rotation @ origin
        optical_axis = rotation[2]  # the camera's z axis in the floor's frame
        camera = -rotation.T @ translation
        if camera[2] > 0 and -optical_axis[2] >= math.cos(math.radians(LINE_SWEEP_MAX_TILT_DEG)):
            poses.append((rotation, translation))
    return poses


def _line_swept_landmarks(gray: np.ndarray, settings: DetectorSettings, raw, layout: dict,
                          k: np.ndarray, dist: np.ndarray, gamma: float):
    """``raw`` plus the layout's missing landmarks read where the poses that landmarks found all
    on one line allow (:func:`_line_poses`), when three or more were found and no three off one
    line: where each pose puts a missing landmark's disc, the compiled reading (without the
    centre-dot test) starts, and a landmark is kept where it reads as that ID within half a disc
    radius of the place predicted (its reading nearest that place). The pose the landmarks then
    give (:func:`_posed_landmarks`) reads the rest."""
    found = np.flatnonzero(raw.kind == LANDMARK)
    ids = [int(i) for i in raw.ids[found]]
    missing = set(layout) - set(ids)
    if len(found) < 3 or not missing or len(set(ids)) != len(ids) or not set(ids) <= set(layout):
        return raw
    floor = np.array([layout[i] for i in ids], float)
    size = max(np.max(np.linalg.norm(floor[:, None] - floor[None], axis=2)), 1e-9)
    from itertools import combinations

    if not all(geometry.on_line(floor, *t, MIN_TRIANGLE_HEIGHT * size)
               for t in combinations(range(len(ids)), 3)):
        return raw
    reach = 0.5 * float(np.median(geometry.shape_size(raw.shapes[found])))
    best: dict[int, tuple] = {}
    for rotation, translation in _line_poses(raw, found, layout, k, dist):
        rvec = cv2.Rodrigues(rotation)[0]
        want, at, ellipses = _predicted_ellipses(layout, missing, rvec, translation, k, dist, gray.shape)
        if not len(want):
            continue
        homography = _pose_floor_homography(rotation, translation, k)
        for landmark_id, row, pixel in _landmark_readings(gray, settings, at, ellipses, np.zeros(len(at), bool), k,
                                                          dist, homography, gamma):
            off = float(np.linalg.norm(pixel - at[row]))
            if landmark_id == want[row] and off <= reach and off < best.get(landmark_id, (np.inf,))[0]:
                best[landmark_id] = (off, at[row], ellipses[row])
    if not best:
        return raw
    chosen = sorted(best)
    centres = np.array([best[i][1] for i in chosen])
    shapes = np.array([best[i][2] for i in chosen])
    return _with_landmarks(raw, _landmark_rows(gray, settings, centres, shapes, np.zeros(len(chosen), bool),
                                               {i: n for n, i in enumerate(chosen)}))


def _posed_landmarks(gray: np.ndarray, settings: DetectorSettings, raw, layout: dict, camera_matrix: np.ndarray,
                     distortion: np.ndarray, gamma: float, candidates: tuple | None = None):
    """``raw`` plus the layout's missing landmarks that the compiled reading finds on the floor of
    the camera pose the landmarks of ``raw`` give (three or more; :func:`_poses_of`), each kept
    only within half a disc radius of where that pose puts it.

    The reading is the localiser's, without the centre-dot test (as in :func:`_searched_landmarks`),
    from the tolerant candidates (``candidates``: centres, shapes, from_centre; found here when
    None). It runs however many landmarks were found: with four, three of them on one wall, the
    homography is undetermined while the pose is not, and a fifth or sixth landmark is what
    checks the fit (with four it passes through all of them).
    """
    found = np.flatnonzero(raw.kind == LANDMARK)
    ids = [int(i) for i in raw.ids[found]]
    missing = set(layout) - set(ids)
    if len(found) < MIN_LANDMARKS_FOR_PREDICTION or not missing or len(set(ids)) != len(ids) \
            or not set(ids) <= set(layout):
        return raw
    k, dist = camera_matrix, distortion
    poses = _poses_of(raw, found, layout, k, dist)
    if not poses:
        return raw
    centres, shapes, from_centre = candidates if candidates is not None else _tolerant_candidates(gray, settings)
    reach = 0.5 * float(np.median(geometry.shape_size(raw.shapes[found])))
    for rvec, tvec in poses:
        homography = _pose_floor_homography(cv2.Rodrigues(rvec)[0], tvec, k)
        # (the predicted discs themselves start readings too: the tolerant candidates miss some
        # landmarks that read from where the pose puts them)
        _, at, ellipses = _predicted_ellipses(layout, missing, rvec, tvec, k, dist, gray.shape)
        c = np.concatenate([centres, at])
        sh = np.concatenate([shapes, ellipses])
        fc = np.concatenate([from_centre, np.zeros(len(at), bool)])
        rows = {}
        for landmark_id, row, pixel in _landmark_readings(gray, settings, c, sh, fc, k, dist, homography, gamma):
            if landmark_id in missing and landmark_id not in rows:
                there = cv2.projectPoints(np.array([[*layout[landmark_id], 0.0]]), rvec, tvec, k, dist)[0].reshape(2)
                if np.linalg.norm(pixel - there) <= reach:
                    rows[landmark_id] = row
        if rows:
            return _with_landmarks(raw, _landmark_rows(gray, settings, c, sh, fc, rows))
    return raw


def _landmark_readings(gray, settings, centres, shapes, from_centre, camera_matrix, distortion, homography,
                       gamma) -> list:
    """[(landmark ID, candidate row, pixel centre)] of the candidates (centres (K, 2), shapes
    (K, 3) px, from_centre (K,)) that the compiled measurement reads as landmarks on the floor of
    ``homography`` (undistorted px -> floor), without the centre-dot test."""
    from testbed.vision import marker_measurement

    h, w = gray.shape
    floor = Calibration(w, h, camera_matrix, distortion, homography, gamma=gamma)
    measurer = marker_measurement.PlaneMeasurer(
        camera_matrix, distortion, floor.normalised_to_plane(0.0), floor.plane_to_normalised(0.0),
        floor.normalised_to_plane(0.0), floor.metres_per_pixel(0.0), None, gamma, landmark_dot=False)
    use, kind, ids, _, _, pixels, _ = measurer(gray, centres, shapes, from_centre, True, np.full(len(centres), -1),
                                               settings)
    return [(int(ids[i]), int(i), pixels[i]) for i in np.flatnonzero(use & (kind == LANDMARK))]


def _landmark_rows(gray, settings, centres, shapes, from_centre, rows: dict):
    """RawMarkers of the landmarks {ID: candidate row} with their edges fitted from those
    candidates (those whose edge fit fails left out)."""
    from testbed.vision import marker_measurement
    from testbed.vision.localiser import RawMarkers

    ids = np.array(sorted(rows), int)
    pick = np.array([rows[i] for i in ids], int)
    edges = detector.EdgeFit(*marker_measurement.refine_edges(
        np.ascontiguousarray(gray), np.ascontiguousarray(centres[pick]), np.ascontiguousarray(shapes[pick]),
        np.ascontiguousarray(from_centre[pick]), True, int(settings.rays), 0.5 * float(settings.min_contrast)))
    ok = np.flatnonzero(edges.valid)
    edges = edges.take(ok)
    n = len(ok)
    return RawMarkers(np.full(n, LANDMARK), ids[ok], edges.centres, edges.shapes, edges, np.zeros(n),
                      np.zeros(n, int), edges.rms, np.zeros(n))


def _away_from(more, centres: np.ndarray, shapes: np.ndarray):
    """The rows of ``more`` (RawMarkers) farther than a disc radius from every marker of
    ``centres`` (K, 2), ``shapes`` (K, 3) px (the same landmark found twice is one landmark)."""
    if not len(centres) or not len(more.ids):
        return more
    d = np.linalg.norm(more.centres[:, None, :] - centres[None, :, :], axis=2)
    return more.take(np.flatnonzero(~(d < geometry.shape_size(shapes)[None, :]).any(axis=1)))


def _with_landmarks(raw, more):
    """``raw`` (RawMarkers) plus the landmarks of ``more``."""
    from testbed.vision.localiser import RawMarkers

    more = more.take(np.flatnonzero(more.kind == LANDMARK))
    if not len(more.ids):
        return raw
    return RawMarkers(*(np.concatenate([getattr(raw, f), getattr(more, f)]) for f in
                        ("kind", "ids", "centres", "shapes")),
                      detector.EdgeFit(*(np.concatenate([getattr(raw.edges, f), getattr(more.edges, f)]) for f in
                                         detector.EdgeFit.FIELDS)),
                      *(np.concatenate([getattr(raw, f), getattr(more, f)]) for f in
                        ("margin", "bit_errors", "rms", "image_heading")))


def leave_one_out_errors_mm(centres: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """(N,) mm: each landmark's distance from where the least-squares homography of the others
    puts it (centres (N, 2) undistorted px, floor (N, 2) m); empty below 5 landmarks. NaN for a
    landmark without which no four of the others are in general position
    (:func:`geometry.general_quad`): they do not determine a homography (of five landmarks in the
    default layout's two rows of three, either of the two in the shorter row).

    Unlike the residuals of a fit through all of them (zero with 4 landmarks, and shrunk by
    the fit with a few more), this is what the calibration's error is at a point it was not
    fitted to: the honest figure for the rest of the arena.
    """
    n = len(centres)
    if n < 5:
        return np.zeros(0)
    out = np.empty(n)
    for i in range(n):
        h_rest = _homography_of_others(centres, floor, i)
        out[i] = np.nan if h_rest is None else \
            np.linalg.norm(geometry.apply_homography(h_rest, centres[i:i + 1]) - floor[i:i + 1]) * 1e3
    return out


def _homography_of_others(centres: np.ndarray, floor: np.ndarray, i: int) -> np.ndarray | None:
    """The least-squares homography (3, 3) of all landmarks but row ``i`` (centres (N, 2)
    undistorted px -> floor (N, 2) m), or None where no four of them are in general position
    (:func:`geometry.general_quad`) and they determine none."""
    rest = np.arange(len(centres)) != i
    if geometry.general_quad(floor[rest], MIN_TRIANGLE_HEIGHT) is None:
        return None
    return cv2.findHomography(centres[rest], floor[rest], 0)[0]


def _check_general_position(ids: list[int], floor: np.ndarray, layout: dict) -> None:
    """Refuse landmarks among which no four are in general position (no three on a line).

    A homography needs four points no three of which are collinear; with three landmarks on one
    wall and a fourth elsewhere the fit is degenerate (robots came out centimetres off) even
    though the set as a whole is not collinear. The message names the line and says where to
    add a landmark.
    """
    n = len(ids)
    size = max(np.max(np.linalg.norm(floor[:, None] - floor[None], axis=2)), 1e-9)

    def on_line(a, b, c):
        return geometry.on_line(floor, a, b, c, MIN_TRIANGLE_HEIGHT * size)

    from itertools import combinations

    if geometry.general_quad(floor, MIN_TRIANGLE_HEIGHT) is not None:
        return
    # the largest group on one line
    best = ()
    for a, b in combinations(range(n), 2):
        group = tuple(k for k in range(n) if k in (a, b) or on_line(a, b, k))
        if len(group) > len(best):
            best = group
    line = sorted(ids[k] for k in best)
    rest = sorted(ids[k] for k in range(n) if k not in best)
    g = floor[list(best)]
    mean = floor.mean(axis=0)
    target = np.clip(2 * mean - g.mean(axis=0), -20, 20)
    p0, p1 = floor[best[0]], floor[best[1]]
    direction = (p1 - p0) / max(np.hypot(*(p1 - p0)), 1e-12)

    def from_line(xy):
        d = np.asarray(xy, float) - p0
        return abs(d[0] * direction[1] - d[1] * direction[0])

    off_line = [i for i, xy in layout.items() if i not in ids and from_line(xy) >= MIN_TRIANGLE_HEIGHT * size]
    hint = (f"bring layout landmark(s) {sorted(off_line)} into view, or " if off_line else "")
    raise CalibrationError(
        f"landmarks {line} lie nearly on one line and {rest or 'no other'} cannot fix the view with them (a "
        f"homography needs four landmarks, no three on a line); {hint}add a landmark away from that line, e.g. "
        f"near ({target[0]:.2f}, {target[1]:.2f}) m")


# ----------------------------------------------------------------------------- intrinsics
def calibrate_intrinsics(images, grid: tuple[int, int], spacing: float, asymmetric: bool = True,
                         note: str = "") -> tuple[Calibration, float]:
    """Intrinsics from images of a circle grid; returns (Calibration without floor, RMS px).

    ``grid`` is (columns, rows) of circles as ``cv2.findCirclesGrid`` counts them, ``spacing``
    the distance between neighbouring circle centres (m; for an asymmetric grid, between a
    circle and the next one in its row is 2 x spacing).
    """
    cols, rows = grid
    flags = cv2.CALIB_CB_ASYMMETRIC_GRID if asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    object_points = []
    for i in range(rows):
        for j in range(cols):
            if asymmetric:
                object_points.append(((2 * j + i % 2) * spacing, i * spacing, 0.0))
            else:
                object_points.append((j * spacing, i * spacing, 0.0))
    obj = np.array(object_points, np.float32)
    found_obj, found_img, size, used = [], [], None, 0
    for k, image in enumerate(images):
        gray = detector.to_gray(np.asarray(image))
        if size is None:
            size = gray.shape[::-1]
        elif gray.shape[::-1] != size:
            raise CalibrationError(f"image {k} is {gray.shape[1]}x{gray.shape[0]} px, the first was "
                                   f"{size[0]}x{size[1]}; use images of one camera mode")
        ok, centres = cv2.findCirclesGrid(gray, (cols, rows), flags=flags)
        if ok:
            found_obj.append(obj)
            found_img.append(centres.astype(np.float32))
            used += 1
    if used < 3:
        raise CalibrationError(f"the {cols}x{rows} {'asymmetric' if asymmetric else 'symmetric'} circle grid was "
                               f"found in {used} image(s), need at least 3 (better 10+ from different angles); "
                               "check --grid (circles per row x rows) and that the whole grid is in view")
    rms, k, dist, _, _ = cv2.calibrateCamera(found_obj, found_img, size, None, None)
    calib = Calibration(size[0], size[1], k, dist.reshape(-1)[:5], None, intrinsics_source="calibrated",
                        note=note or f"circle grid {cols}x{rows}, {used} images, RMS {rms:.3f} px")
    return calib, float(rms)
