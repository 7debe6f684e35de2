"""The localiser: frames in, robot poses in arena coordinates out.

``Localiser(calibration).locate(frame) -> Detections`` (see docs/vision.md). Per frame:

1. candidates: the predicted ellipses of the tracked markers (tracking), or a full search of
   the image on the first frame, every ``full_search_interval`` frames, and whenever a tracked
   marker is not found again: the markers' white centres
   (:func:`testbed.vision.detector.find_bright_centres`), and the local threshold's blobs
   (:func:`testbed.vision.detector.find_candidates`) where those can add something;
2. sub-pixel edges and pattern decoding (:mod:`testbed.vision.detector`); duplicates of one
   marker (found as a disc and as a white centre) are merged;
3. geometry, with a calibration: the edge points are undistorted and mapped onto the marker's
   own plane (the robot-marker plane at ``marker_height`` for robots, the floor for
   landmarks) and a pair of concentric circles is fitted there. The centre of that fit is the
   marker centre in arena coordinates: because the fit is done on the plane, the centre is free
   of the ellipse-centre bias of perspective (the centre of a circle's image is not the centre
   of the image ellipse) and of the parallax of the raised marker. The heading is read from the
   code ring sampled on the same plane, so it is in the arena frame; on markers under
   marker_measurement.CODE_FIT_BELOW_PX of disc radius, the fit of the decoded code's blurred
   profile (marker_measurement.fit_code_pose) then gives the heading and moves a robot's
   centre by the offset its code's edges show.

Without a floor homography the localiser reports pixel coordinates (ellipse centres) and the
heading in the image (counter-clockwise as displayed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from testbed.vision import contour_measures, detection_merging, detector, geometry, marker_measurement, markers, track_update
from testbed.vision.calibration import Calibration
from testbed.vision.detector import LANDMARK, ROBOT, DetectorSettings

@dataclass
class Detections:
    """Robots (and landmarks) found in one frame.

    Attributes:
        ids: (N,) robot marker IDs, ascending.
        poses: (N, 3) [x, y, heading] in the arena frame (m, m, rad); with no floor
            calibration, [u, v] in px and the heading in the image.
        confidence: (N,) in [0, 1].
        t_exposure: exposure time of the frame (s).
        pixels: (N, 2) marker centres in the image (px).
        landmark_ids: (L,) landmark IDs; landmark_positions (L, 2) arena m (or px).
        frame_index: index of the frame, or -1.
        in_arena_frame: whether poses are arena coordinates (a floor calibration was used).
        full_search: whether the frame was searched in full (else only the tracking windows).
    """

    ids: np.ndarray
    poses: np.ndarray
    confidence: np.ndarray
    t_exposure: float
    pixels: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    landmark_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    landmark_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    landmark_pixels: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    frame_index: int = -1
    in_arena_frame: bool = True
    full_search: bool = True

    def __len__(self) -> int:
        return len(self.ids)

    def pose_of(self, marker_id: int) -> np.ndarray | None:
        """Pose (3,) of robot ``marker_id``, or None if it was not seen."""
        hit = np.flatnonzero(self.ids == marker_id)
        return self.poses[hit[0]] if len(hit) else None

    def to_dict(self) -> dict:
        return {
            "frame_index": self.frame_index,
            "t_exposure": self.t_exposure,
            "units": "m, rad (arena frame)" if self.in_arena_frame else "px, rad (image)",
            "robots": [{"id": int(i), "x": float(p[0]), "y": float(p[1]), "heading": float(p[2]),
                        "confidence": float(c), "u_px": float(q[0]), "v_px": float(q[1])}
                       for i, p, c, q in zip(self.ids, self.poses, self.confidence, self.pixels)],
            "landmarks": [{"id": int(i), "x": float(p[0]), "y": float(p[1]), "u_px": float(q[0]), "v_px": float(q[1])}
                          for i, p, q in zip(self.landmark_ids, self.landmark_positions, self.landmark_pixels)],
        }


@dataclass
class RawMarkers:
    """Decoded markers of one image, in pixels (M rows).

    Attributes:
        kind, ids: (M,) ROBOT/LANDMARK and ID.
        centres, shapes: outer ellipses ((M, 2), (M, 3)) px.
        edges: :class:`testbed.vision.detector.EdgeFit` of the rows.
        margin, bit_errors, rms: decoding margin, misread sectors, outer edge RMS (px).
        image_heading: (M,) heading in the image (rad, counter-clockwise as displayed).
    """

    kind: np.ndarray
    ids: np.ndarray
    centres: np.ndarray
    shapes: np.ndarray
    edges: detector.EdgeFit
    margin: np.ndarray
    bit_errors: np.ndarray
    rms: np.ndarray
    image_heading: np.ndarray

    def take(self, keep) -> "RawMarkers":
        return RawMarkers(self.kind[keep], self.ids[keep], self.centres[keep], self.shapes[keep],
                          self.edges.take(keep), self.margin[keep], self.bit_errors[keep], self.rms[keep],
                          self.image_heading[keep])

    def confidence(self) -> np.ndarray:
        """(M,) in [0, 1]: code margin, edge residual and misread sectors combined."""
        c = np.clip(self.margin / 0.35, 0.0, 1.0) * np.exp(-((self.rms / 0.6) ** 2))
        return c * np.where(self.bit_errors > 0, 0.6, 1.0)



def _read_again_from_centres(gray, edges, readings, settings, *, blurred_landmarks: bool):
    """``readings`` with its failed rows read again through the white centre's ellipse (fitted
    to ``edges.inner``), scaled out to the disc by ``detector.CENTRE_RHO``."""
    if readings.valid.all():
        return readings
    again = np.flatnonzero(~readings.valid)
    c_in, s_in, ok_in = geometry.fit_ellipses(edges.inner[again, :, 0], edges.inner[again, :, 1],
                                              edges.inner_w[again])
    again, c_in, s_in = again[ok_in], c_in[ok_in], s_in[ok_in]
    if not len(again):
        return readings
    second = detector.read_patterns(gray, detector.ellipse_mapping(c_in, s_in / detector.CENTRE_RHO),
                                    len(again), settings, blurred_landmarks=blurred_landmarks)
    return readings.replaced(again, second)

def detect_markers(gray: np.ndarray, settings: DetectorSettings, centres=None, shapes=None,
                   from_centre=None, wide_first: bool = False, blurred_landmarks: bool = False) -> RawMarkers:
    """All markers that pass every test, in pixels; candidates from a full search unless given.

    ``blurred_landmarks``: the candidates that fail both readings are read a third time as
    blurred landmarks (:func:`testbed.vision.detector.read_patterns`; for the floor calibration).
    """
    if centres is None:
        centres, shapes, from_centre = detector.find_candidates(gray, settings)
    edges = detector.refine_edges(gray, centres, shapes, settings, from_centre, wide_first)
    keep = np.flatnonzero(edges.valid)
    edges = edges.take(keep)
    readings = detector.read_patterns(gray, detector.ellipse_mapping(edges.centres, edges.shapes),
                                      len(keep), settings)
    # Blur and a dark surround pull the outer ellipse inwards (the card's white margin is thin),
    # which moves the reading of the thin outer ring onto the code: read those again scaled from
    # the white centre's ellipse, whose edge stays sharp.
    readings = _read_again_from_centres(gray, edges, readings, settings, blurred_landmarks=False)
    if blurred_landmarks and (~readings.valid).any():
        again = np.flatnonzero(~readings.valid)
        third = detector.read_patterns(gray, detector.ellipse_mapping(edges.centres[again], edges.shapes[again]),
                                       len(again), settings, blurred_landmarks=True)
        readings = readings.replaced(again, third)
        # and scaled from the white centre's ellipse: the outer edge of a blurred landmark is
        # pulled inwards and off by a fraction of a pixel, which moves the test ring of its thin
        # outer black ring onto the code and the margin
        readings = _read_again_from_centres(gray, edges, readings, settings, blurred_landmarks=True)
    ok = readings.valid
    c, s = edges.centres[ok], edges.shapes[ok]
    rot = readings.rotation[ok]
    # The marker's x axis in the image, through the ellipse's affine frame (with y flipped).
    vx = s[:, 0] * np.cos(rot) - s[:, 1] * np.sin(rot)
    vy = s[:, 1] * np.cos(rot) - s[:, 2] * np.sin(rot)
    raw = RawMarkers(readings.kind[ok], readings.ids[ok], c, s, edges.take(np.flatnonzero(ok)),
                     readings.margin[ok], readings.bit_errors[ok], edges.rms[ok], np.arctan2(-vy, vx))
    return _merge_duplicates(raw)


def _merge_duplicates(raw: RawMarkers) -> RawMarkers:
    """One row per physical marker: of overlapping rows keep the most confident."""
    m = len(raw.ids)
    if m < 2:
        return raw
    size = geometry.shape_size(raw.shapes)
    d = geometry.distances(raw.centres, raw.centres)
    overlap = d < 0.5 * np.maximum(size[:, None], size[None, :])
    order = np.argsort(-raw.confidence(), kind="stable")
    taken = np.zeros(m, bool)
    keep = []
    for i in order:
        if taken[i]:
            continue
        keep.append(i)
        taken |= overlap[i]
    return raw.take(np.sort(np.array(keep)))


def radius_settings(calibration: Calibration, step: int = 40) -> dict:
    """Detector settings sized from a calibration: the expected marker radius over the image.

    The robot marker's black-disc radius (px) is computed on a grid of ``step`` px cells from
    the local scale of the marker plane; the accepted radius range spans the whole image.
    """
    w, h = calibration.image_width, calibration.image_height
    us = np.arange(step / 2, w, step)
    vs = np.arange(step / 2, h, step)
    grid = np.stack(np.meshgrid(us, vs), axis=-1)  # (Gh, Gw, 2)
    z = calibration.marker_height
    p0 = calibration.pixels_to_plane(grid, z)
    px = calibration.pixels_to_plane(grid + [1.0, 0.0], z)
    py = calibration.pixels_to_plane(grid + [0.0, 1.0], z)
    # local area scale (m^2 per px^2) gives the mean metres per pixel
    ex, ey = px - p0, py - p0
    m_per_px = np.sqrt(np.abs(ex[..., 0] * ey[..., 1] - ex[..., 1] * ey[..., 0]))
    radius = markers.ROBOT_GEOMETRY.black_outer / m_per_px
    return {"min_radius_px": max(4.0, 0.6 * float(radius.min())),
            "max_radius_px": 1.6 * detector.LANDMARK_SCALE * float(radius.max()),
            "radius_map": radius, "radius_map_step": step}


@dataclass
class _Tracks:
    """The tracked robot markers, one row each, IDs ascending: ids (N,), image centres (N, 2),
    outer ellipse shapes (N, 3) and velocities (N, 2) px per frame."""

    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    centres: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    shapes: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    velocities: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def __len__(self) -> int:
        return len(self.ids)

    def centre_of(self, marker_id: int) -> np.ndarray | None:
        row = np.flatnonzero(self.ids == marker_id)
        return self.centres[row[0]] if len(row) else None

    def updated(self, ids: np.ndarray, centres: np.ndarray, shapes: np.ndarray) -> "_Tracks":
        """The tracks of the robots seen now (ids (K,) distinct, centres (K, 2), shapes (K, 3)):
        velocity smoothed over the frames where a robot was tracked, zero when it is new.

        The compiled :func:`testbed.vision.track_update.updated_tracks`; :meth:`updated_reference`
        is the array code it is tested against.
        """
        return _Tracks(*track_update.updated_tracks(
            self.ids, self.centres, self.velocities, np.ascontiguousarray(ids, dtype=np.int64),
            np.ascontiguousarray(centres, dtype=np.float64), np.ascontiguousarray(shapes, dtype=np.float64)))

    def updated_reference(self, ids: np.ndarray, centres: np.ndarray, shapes: np.ndarray) -> "_Tracks":
        """:meth:`updated` with array operations."""
        order = np.argsort(ids, kind="stable")
        ids, centres, shapes = ids[order], centres[order], shapes[order]
        velocities = np.zeros_like(centres)
        if len(self.ids) and len(ids):
            row = np.minimum(np.searchsorted(self.ids, ids), len(self.ids) - 1)
            had = self.ids[row] == ids
            velocities[had] = 0.5 * (centres[had] - self.centres[row[had]]) + 0.5 * self.velocities[row[had]]
        return _Tracks(ids, centres, shapes, velocities)


#: Where :meth:`Localiser._read_template_centres` reads again about a template centre that did
#: not read (px): a quarter of a pixel off along x and along y. (The eight points of the 3 x 3
#: grid about it found 94.1 % of the 640x480 hard condition's robots, at twice the reads of
#: these four, which find 93.9 %; four a third of a pixel off, 93.6 %.)
TEMPLATE_READ_OFFSETS = 0.25 * np.array([(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)])

#: (64, 64) bool, True below the diagonal: [i, j] for j < i, the pairs of a peak and a stronger one
#: (:func:`_lower`)
_LOWER = np.tri(64, 64, -1, dtype=bool)


def _lower(n: int) -> np.ndarray:
    """(n, n) bool, True below the diagonal (a view of :data:`_LOWER` for up to 64)."""
    return _LOWER[:n, :n] if n <= len(_LOWER) else np.tri(n, n, -1, dtype=bool)


#: How many frames a tracked robot that was lost (and that the full search after it did not find
#: either) is still looked for where it was last seen, by the tracked frames' reading
#: (:meth:`Localiser._reread`): a marker blurred out of one frame by a fast turn, or covered for a
#: moment, is back in the next frame instead of at the next periodic full search. One second at
#: 30 frames/s; later, only the full searches look for it.
COAST_FRAMES = 30

#: A tracking window's reading less confident than this share of its track's in the last frame
#: is read again from the white centre (:meth:`Localiser._window_checks`), and the more confident
#: reading kept. Under motion a window's fit can settle a pixel off and still read the code.
CONFIDENCE_DROP = 0.7

#: How far beyond its landmarks the arena reaches, for the sweep's unread white centres
#: (:meth:`Localiser._in_arena`): the landmarks' convex hull grown by this factor about its
#: centroid (the landmarks mark the arena's edge; a robot at the edge lies a little beyond).
ARENA_REACH = 1.25

#: The choices of Localiser's ``sweep``.
SWEEP_MODES = ("missing", "always", "off")


def _first_pass_peaks(small: np.ndarray, near_stronger: np.ndarray) -> np.ndarray:
    """(K,) bool: the white-centre peaks the first edge fit of :meth:`Localiser._try_bright_centres`
    starts from, strongest first: every peak of a large marker, and of the small ones (``small``
    (K,): disc radius under detector.HALF_SCALE_MIN_RADIUS_PX) those with no stronger small peak
    near (``near_stronger`` (S, S) bool over the S small peaks in order, [i, j] for j < i within
    detector.BRIGHT_RETRY_TAKEN radii)."""
    return ~small | _strongest_near(near_stronger, small, small)


def _strongest_near(near_stronger: np.ndarray, small: np.ndarray, of: np.ndarray) -> np.ndarray:
    """(K,) bool: the peaks ``of`` (K,) bool, all small (``small`` (K,)), with no stronger peak of
    ``of`` near (``near_stronger`` (S, S) over the small peaks, as in :func:`_first_pass_peaks`)."""
    sub = of[small]
    strongest = np.zeros(len(small), bool)
    strongest[small] = sub & ~(near_stronger & sub[None, :]).any(axis=1)
    return strongest


class Localiser:
    """Robot poses from frames, with tracking windows and a full-search fallback.

    Args:
        calibration: a :class:`Calibration` with a floor homography, or None for pixel output.
        settings: detector tuning (defaults sized from the calibration when given).
        tracking: search only around the markers of the previous frame when possible (a
            robot those windows miss, or read doubtfully, is read again about its predicted
            centre before the whole frame is searched; one lost is looked for where it was last
            seen for :data:`COAST_FRAMES` frames).
        full_search_interval: search the whole image at least every this many frames (to find
            markers that came into view); 1 disables tracking.
        bias_correction: fit the circles on the marker plane (True) or map the image ellipse
            centre through the homography (False; for comparison only).
        marker_height: robot-marker plane height (m); default the calibration's.
        unique_ids: keep one detection per ID (the one nearest its track, else the most
            confident); False reports every marker, for test scenes that repeat IDs (tracking
            then follows one of each).
        threshold_interval: full searches start from the white centres and run the local
            threshold's search only where it can add something, and at least every this many
            frames (:meth:`_search_from_white_centres`), so that a robot only it finds is found
            that soon after coming into view.
        landmark_interval: landmarks do not move, so full searches skip the image regions of
            the landmarks last read and report those, reading them again every this many full
            searches (1: every time). The white-centre search also leaves out the places where
            the calibration saw its landmarks (``Calibration.landmarks``), read or not.
        robot_ids: the IDs of the robots in the arena, when known: a full search then runs the
            local threshold's search (:func:`detector.find_candidates`) in every frame where the
            white centres leave one of them unfound (see :meth:`_search_from_white_centres`);
            and where a full search by the open set's tests leaves some of them unfound, it looks
            again where it found nothing, now judging a blur-aware reading whose best code is
            one of theirs but leads the runner-up of every code too little against the
            runner-up among their codes (and the landmarks') only (marker_measurement.read_pattern;
            the compiled path, with a calibration). Tracking judges its windows' readings by the
            open set first, and reads the rest so (:meth:`_arena_only_windows`). The
            white-centre search's retries (:meth:`_try_bright_centres`) stop once every one of
            them is found: a robot outside the arena that only a retry would find is then not
            looked for.
        sweep: when a tracked frame searches one band of the frame for robots it does not track
            (:meth:`_sweep_band`): ``"missing"`` (the default) while a robot of ``robot_ids`` is
            not tracked, or, without them, while the searches before left a ringed white centre
            in the arena unread (:meth:`_sweeping`), ``"always"`` in every tracked frame,
            ``"off"``.
        sweep_bands: the bands, of the frame's rows, that the sweep searches in turn, one a
            frame (at least 1): a robot that the white centres lead to is found within this
            many tracked frames.

    The detector's least contrast and threshold offset follow the frame's light: each full
    search measures the paper white (:func:`detector.white_level`) and in a dim frame scales
    both (:func:`detector.for_light`); tracking keeps the light of the last full search.
    """

    def __init__(self, calibration: Calibration | None = None, settings: DetectorSettings | None = None,
                 tracking: bool = True, full_search_interval: int = 15, bias_correction: bool = True,
                 marker_height: float | None = None, unique_ids: bool = True, landmark_interval: int = 30,
                 robot_ids=None, threshold_interval: int = 15, sweep: str = "missing", sweep_bands: int = 2):
        if sweep not in SWEEP_MODES:
            raise ValueError(f"sweep must be one of {SWEEP_MODES}, not {sweep!r}")
        if int(sweep_bands) < 1:
            raise ValueError(f"sweep_bands must be at least 1 (one band: the whole frame), not {sweep_bands}")
        self.sweep = sweep
        self.sweep_bands = int(sweep_bands)
        self._swept = 0  # (sweeps so far: the next band is this modulo sweep_bands)
        # (ringed white-centre peaks that the last searches left unread, (U, 2) px: see
        # _sweeping; _peaks_left holds those of the last _try_bright_centres call, none unless
        # _keeps_unread)
        self._unread = np.zeros((0, 2))
        self._peaks_left = np.zeros((0, 2))
        self.frames_swept = 0  # (tracked frames swept since construction: for benchmarks)
        self.calibration = calibration
        self.settings = settings or self._default_settings(calibration)
        # (the settings of the current light, detector.for_light: set at each full search)
        self._settings = self.settings
        self.tracking = tracking
        self.full_search_interval = max(1, int(full_search_interval))
        self.bias_correction = bias_correction
        self.unique_ids = unique_ids
        self.robot_ids = None if robot_ids is None else frozenset(int(i) for i in robot_ids)
        if calibration is not None and marker_height is None:
            marker_height = calibration.marker_height
        self.marker_height = markers.ROBOT_MARKER_HEIGHT if marker_height is None else float(marker_height)
        self._tracks = _Tracks()
        # (robots lost from the tracks, where they were last seen, and the frames since: COAST_FRAMES)
        self._coasting = _Tracks()
        self._coast_age = np.zeros(0, np.int64)
        self._track_confidence = np.zeros(0)
        self._robots_seen = 0  # robots of the last frame, repeated IDs included
        self._frames = 0
        self.landmark_interval = max(1, int(landmark_interval))
        self.threshold_interval = max(1, int(threshold_interval))
        self._threshold_frame = -self.threshold_interval  # the frame of the last threshold search
        self._threshold_requested = False
        self._landmarks: _Found | None = None
        self._landmark_age = 0
        self._full_search_requested = False
        self._measurer = None  # the compiled measurer of (calibration, marker height, arena, gamma) in _measurer_for
        self._measurer_for: tuple = (None, None)
        self._open_measurer = None  # the same without the arena's codes (_plane_measurer)
        self._calibration_landmarks_of: tuple = (None, np.zeros((0, 2)))
        self._arena_of: tuple = (None, None)  # (calibration, the arena's hull: _in_arena)

    @staticmethod
    def _default_settings(calibration: Calibration | None) -> DetectorSettings:
        if calibration is None or not calibration.has_floor:
            return DetectorSettings()
        return DetectorSettings(**radius_settings(calibration))

    def reset(self) -> None:
        """Forget the tracks (the next frame is searched in full)."""
        self._tracks = _Tracks()
        self._coasting = _Tracks()
        self._coast_age = np.zeros(0, np.int64)
        self._track_confidence = np.zeros(0)
        self._robots_seen = 0
        self._frames = 0
        self._threshold_frame = -self.threshold_interval
        self._landmarks = None
        self._swept = 0
        self._unread = np.zeros((0, 2))

    def request_full_search(self) -> None:
        """Search the next frame in full, keeping the tracks (IDs stay matched to them) and the
        landmarks already read; e.g. when a marker that should be in view was not reported.
        That search runs the local threshold's candidates as well as the white centres'."""
        self._full_search_requested = True
        self._threshold_requested = True

    def tracking_request(self) -> "TrackingRequest | None":
        """What the next :meth:`locate` will measure if it tracks (a :class:`TrackingRequest`), so
        that another thread can measure it ahead (:meth:`locate`'s ``measured``); None if the
        next frame will be searched in full, or measured otherwise than by the compiled kernel."""
        tracks = self._tracks
        if (not self.tracking or not len(tracks) or self._frames % self.full_search_interval == 0
                or self._full_search_requested or not self.bias_correction or self.calibration is None
                or not self.calibration.has_floor):
            return None
        return TrackingRequest(tracks, self._settings, _measured_with(self._settings), self.tracking_measurer(),
                               _f64(tracks.centres + tracks.velocities, 2), _f64(tracks.shapes, 3),
                               np.ascontiguousarray(tracks.ids, dtype=np.int64))

    # ------------------------------------------------------------------ main entry
    def locate(self, frame, measured=None) -> Detections:
        """Detections of one frame: an object with ``image`` (and ``t_exposure``, ``index``) or an image array.

        ``measured``: this frame's tracked markers measured ahead, on another thread, for a
        :meth:`tracking_request` (an object with ``request`` and ``arrays``, what the compiled
        kernel returned for it). It is used only if this frame is tracked and nothing the
        measurement depends on has changed since the request (the tracks, the light's settings,
        the calibration); otherwise the frame is measured here as always.
        """
        image = getattr(frame, "image", frame)
        t_exposure = float(getattr(frame, "t_exposure", float("nan")))
        index = int(getattr(frame, "index", -1))
        gray = detector.to_gray(np.asarray(image))
        calibrated = self.calibration is not None and self.calibration.has_floor
        if self.calibration is not None:
            self.calibration.check_image(gray.shape)
        tracks = self._tracks
        full = (not self.tracking or not len(tracks) or self._frames % self.full_search_interval == 0
                or self._full_search_requested)
        self._full_search_requested = False
        self._frames += 1
        found = None
        if full:
            # (the light is measured at each full search and kept while tracking)
            self._settings = detector.for_light(self.settings, detector.white_level(gray))
        if not full:
            centres = tracks.centres + tracks.velocities
            if calibrated:
                # (every row found decodes to its own track's ID, so none was lost if all are found)
                request = None if measured is None else measured.request
                if (request is not None and request.tracks is tracks and request.settings is self._settings
                        and request.measured_with == _measured_with(self._settings) and self.bias_correction
                        and request.measurer is self.tracking_measurer()):
                    found = self._found_of(*measured.arrays)
                else:
                    found = self._measure(gray, centres, tracks.shapes, None, True, tracks.ids, arena=False)
                arena_only = None
                if self.robot_ids is not None and len(found.ids) < len(tracks):
                    found, arena_only = self._arena_only_windows(gray, found, centres, tracks)
                lost = len(found.ids) < len(tracks)
                rereads = self.bias_correction and self._settings.radius_map is not None
                stuck = doubtful = None
                if rereads and len(found.ids):
                    stuck, doubtful = self._window_checks(found, tracks, centres)
                    if arena_only is not None:
                        stuck = arena_only if stuck is None else stuck | arena_only
                if rereads and (lost or stuck is not None or doubtful is not None):
                    found = self._windows_read_again(gray, found, centres, tracks, stuck, doubtful)
                    lost = len(found.ids) < len(tracks)
                if not lost and rereads and len(self._coasting):
                    found = found.plus(self._reread(gray, self._coasting, self._coast_age + 2))
                if not lost and rereads and self._sweeping(found):
                    found = self._sweep_band(gray, found)
            else:
                found = self._in_pixels(detect_markers(gray, self._settings, centres, tracks.shapes,
                                                       np.zeros(len(tracks), bool), wide_first=True))
                lost = not set(tracks.ids.tolist()) <= set(found.ids[found.kind == ROBOT].tolist())
            if lost:
                full = True  # a marker was lost: look everywhere
                # (a full search measures the light, this one too: in the light of an earlier
                # frame it reads otherwise than a full search of this frame would)
                self._settings = detector.for_light(self.settings, detector.white_level(gray))
        if full:
            if calibrated:
                self._peaks_left = np.zeros((0, 2))
                if self._white_centres_first():
                    found, known = self._search_from_white_centres(gray)
                else:
                    found, known = self._search(gray)
                self._unread = self._in_arena(self._peaks_left)
                if known is not None:
                    found = found.plus(known)
                else:
                    self._remember_landmarks(found)
            else:
                found = self._in_pixels(detect_markers(gray, self._settings))
        elif self._landmarks is not None:
            found = found.plus(self._landmarks)
        if len(found.ids) > 1:
            keep = detection_merging.most_confident_apart(found.pixels, found.shapes, found.confidence)
            if not keep.all():
                found = found.take(np.flatnonzero(keep))
        if self.unique_ids:
            found = self._unique_ids(found)
        if len(self._unread):
            self._unread = self._left_unread(self._unread, found)
        self._update_tracks(found)
        return found.detections(t_exposure, index, calibrated, full)

    def _search(self, gray) -> "tuple[_Found, _Found | None]":
        """The full search of a calibrated frame: the markers found and the landmarks last read
        that it left out (None when it read them again; see :meth:`_off_known_landmarks`).

        The local threshold's candidates first (:func:`detector.find_candidates`), then the
        white centres away from what they gave (:meth:`_try_bright_centres`)."""
        centres, shapes, from_centre, reserve = detector.find_candidates(gray, self._settings, with_reserve=True)
        keep = self._off_known_landmarks(centres)
        known = None if keep is None else self._landmarks
        if keep is not None:
            centres, shapes, from_centre, reserve = centres[keep], shapes[keep], from_centre[keep], reserve[keep]
        first = ~reserve
        # (the arena's IDs judge a reading only where no start reads a marker by the open
        # set's test: a reading that leads the other arena codes only, from a poor start,
        # would otherwise keep a later start from reading the marker better)
        found = self._measure(gray, centres[first], shapes[first], from_centre[first], arena=False)
        if reserve.any():
            found = self._try_reserve(gray, found, centres[reserve], shapes[reserve], from_centre[reserve],
                                      arena=False)
        landmarks = None if known is None else known.pixels
        if self._settings.centre_search and not self._arena_found(found):
            found = self._try_bright_centres(gray, found, landmarks, arena=False)
        if self.robot_ids is not None and self.bias_correction and not self._arena_found(found):
            found = self._try_reserve(gray, found, centres, shapes, from_centre)
            if self._settings.centre_search and not self._arena_found(found):
                found = self._try_bright_centres(gray, found, landmarks)
        return found, known

    def _white_centres_first(self) -> bool:
        """Whether full searches start from the white centres (:meth:`_search_from_white_centres`):
        with the compiled measurement and the white-centre search on (it needs the radius map of
        a calibration)."""
        return self._settings.centre_search and self.bias_correction and self._settings.radius_map is not None

    def _search_from_white_centres(self, gray) -> "tuple[_Found, _Found | None]":
        """:meth:`_search` from the white centres first, the local threshold's candidates only
        where they can add something.

        On the independent frames (100 scenes in each of 14 conditions, 640x480 to 1080p) the
        white centres lead to nearly every robot (all at 640x480, 99.4-100 % at 720p and
        1080p), and the readings from a white centre are the better ones (720p nominal 0.053 mm
        RMS against 0.075 from the local threshold's candidates, 1080p 0.029 against 0.046,
        640x480 with 20 robots 0.062 against 0.135). The local threshold's search, half a
        frame's time or more, runs only when the landmarks are to be read again (every ``landmark_interval`` full searches), when
        a robot of the last frame, or of the arena, was not found (or fewer robots than in the
        last frame: repeated IDs), when no robot was, when :meth:`request_full_search` asked for
        it, and at least every ``threshold_interval`` frames; its candidates away from the markers
        found are measured then. A robot that only the local threshold leads to is so found
        within ``threshold_interval`` frames of coming into view (at the next scheduled full
        search when tracking: ``full_search_interval`` is as long), and in the frame after it is
        lost to the white centres.
        """
        reread = self._landmarks is None or self._landmark_age >= self.landmark_interval
        known = None if reread else self._landmarks
        if not reread:
            self._landmark_age += 1
        landmarks = None if known is None else known.pixels
        # (at most 64 peaks, or three times the robots of the last frame: with a hundred robots,
        # 64 would leave a third of them to the local threshold's search in every frame, and
        # the limit is on the peaks before the ring test, where a large blurred marker's peak
        # ringed only at its centroid ranks among the unringed: 216 left one of the hundred out)
        found = self._try_bright_centres(gray, _Found.empty(), landmarks, arena=False,
                                         limit=max(64, 3 * self._robots_seen))
        is_robot = found.kind == ROBOT
        robots = set(found.ids[is_robot].tolist())
        if self.robot_ids is not None:
            missed = not self.robot_ids <= robots
        else:
            missed = (not robots or int(is_robot.sum()) < self._robots_seen
                      or not set(self._tracks.ids.tolist()) <= robots)
        frame = self._frames - 1
        due = frame - self._threshold_frame >= self.threshold_interval or self._threshold_requested
        if not (reread or missed or due):
            return found, known
        self._threshold_frame = frame
        self._threshold_requested = False
        if reread:
            self._landmark_age = 0
        centres, shapes, from_centre, reserve = detector.find_candidates(gray, self._settings, with_reserve=True)
        if known is not None:
            keep = _away_from(centres, known)
            centres, shapes, from_centre, reserve = centres[keep], shapes[keep], from_centre[keep], reserve[keep]
        first = ~reserve
        found = self._try_reserve(gray, found, centres[first], shapes[first], from_centre[first], arena=False)
        if reserve.any():
            found = self._try_reserve(gray, found, centres[reserve], shapes[reserve], from_centre[reserve],
                                      arena=False)
        if self.robot_ids is not None and not self._arena_found(found):
            found = self._try_reserve(gray, found, centres, shapes, from_centre)
            if not self._arena_found(found):
                found = self._try_bright_centres(gray, found, landmarks)
        return found, known

    def _off_known_landmarks(self, centres: np.ndarray) -> np.ndarray | None:
        """(M,) bool: candidates away from the landmarks seen recently (they do not move), or
        None when the landmarks are to be read again (every ``landmark_interval`` full searches)."""
        if self._landmarks is None or self._landmark_age >= self.landmark_interval or not len(centres):
            self._landmark_age = 0
            return None
        self._landmark_age += 1
        return _away_from(centres, self._landmarks)

    def _arena_found(self, *found: "_Found") -> bool:
        """Whether the markers ``found`` (one _Found or more) hold every robot of the arena (False
        when it is not known)."""
        if self.robot_ids is None:
            return False
        seen = set()
        for part in found:
            seen.update(part.ids[part.kind == ROBOT].tolist())
        return self.robot_ids <= seen

    def _try_reserve(self, gray, found: "_Found", centres, shapes, from_centre, arena: bool = True) -> "_Found":
        """``found`` plus what the reserve candidates give where ``found`` has no marker."""
        if len(found.ids):
            d = geometry.distances(centres, found.pixels)
            near = (d < geometry.shape_size(found.shapes)[None, :]).any(axis=1)
            centres, shapes, from_centre = centres[~near], shapes[~near], from_centre[~near]
        if not len(centres):
            return found
        return found.plus(self._measure(gray, centres, shapes, from_centre, arena=arena))

    def _try_bright_centres(self, gray, found: "_Found", landmarks: np.ndarray | None, arena: bool = True,
                            limit: int = 64, rows: tuple[int, int] | None = None) -> "_Found":
        """``found`` plus the markers whose white centres :func:`detector.find_bright_centres`
        finds away from the robots of ``found`` and from every landmark: those of ``found``, the
        known ``landmarks`` (L, 2) px and the calibration's (:meth:`_calibration_landmarks`); in
        the band ``rows`` (top, bottom) px of the frame only, when given."""
        is_landmark = found.kind == LANDMARK
        known = self._calibration_landmarks()
        if landmarks is not None or is_landmark.any():
            remembered = np.zeros((0, 2)) if landmarks is None else landmarks
            known = np.concatenate([found.pixels[is_landmark], known, remembered])
        centres, shapes = detector.find_bright_centres(gray, self._settings, found.pixels[~is_landmark],
                                                       limit=limit, landmarks=known, ringed_only=True, rows=rows)
        self._peaks_left = centres[:0]
        if not len(centres):
            return found
        radius = self._settings.expected_radii(centres[:, 0], centres[:, 1]).astype(np.float64)
        # (a peak within detector.BRIGHT_RETRY_TAKEN radii of a marker found is part of that
        # marker: its card's margin, its code sectors or its robot's top; each would otherwise be
        # retried from up to four starts below)
        taken = detector.BRIGHT_RETRY_TAKEN * radius[:, None]
        # (each small peak against the stronger small ones: centres come strongest first)
        small_peak = radius < detector.HALF_SCALE_MIN_RADIUS_PX
        near_stronger = None
        if np.count_nonzero(small_peak) > 1:
            at_small = centres[small_peak]
            near_stronger = ((geometry.distances(at_small, at_small) < taken[small_peak])
                             & _lower(len(at_small)))
        # The edge fit starts from the strongest peak of each small marker only (disc radius under
        # detector.HALF_SCALE_MIN_RADIUS_PX), and from every peak of the larger ones: a small
        # marker's other peaks are its white code cells and its card's margin, which the kernel
        # skips once the marker is read from its white centre, but where that fails (the small
        # blurred markers that only the retries below read) each is measured and fails in turn.
        # The retries take them up (the rings' template from each), so a marker loses only the
        # edge fit from a code cell: at 640x480 in the hard condition 8 peaks a frame are
        # measured here instead of 22, reading 5.0 markers instead of 5.2 (the retries the other
        # 0.2), the same robots found in all.
        first_starts, first_shapes = centres, shapes
        if near_stronger is not None:
            first = _first_pass_peaks(small_peak, near_stronger)
            first_starts, first_shapes = centres[first], shapes[first]
        more = self._measure(gray, first_starts, first_shapes, np.ones(len(first_starts), bool), arena=arena)
        if self._arena_found(found, more):
            # (the retries below look where nothing was found: with every robot of the arena
            # found they could only add one that is not in it; the unread peaks are kept only
            # without the IDs, _keeps_unread)
            return found.plus(more)
        # Small markers (disc radius under detector.HALF_SCALE_MIN_RADIUS_PX): a white centre
        # of 2-3 px radius is too small a start for the edge fit under blur (the inner edge's
        # gradient then spans the whole centre), so a peak that gave nothing is tried again
        # as a black disc of the radius the calibration expects there, centred on the bright
        # centre's centroid (detector.bright_centroids; the peak pixel is up to a tenth of the
        # radius off), with the edge fit's wide first window: the outer edge, the card's
        # margin, is the wider and sharper start. Larger markers: see below.
        again = np.ones(len(centres), bool)
        if len(more.ids):
            d = geometry.distances(centres, more.pixels)
            again &= ~(d < taken).any(axis=1)
        start = centres.astype(np.float64)
        if again.any():
            start[again] = detector.bright_centroids(gray, centres[again], radius[again])
        large = again & (radius >= detector.HALF_SCALE_MIN_RADIUS_PX)
        if large.any():
            # Larger markers: the peak of the half-resolution response is up to a quarter of
            # the radius off a blurred centre, and the centre start then fails the same way;
            # retried only where a dark inner ring surrounds the centroid all round (the
            # floor's and the card margins' peaks have none), so that a frame whose peaks are
            # all found or plainly no marker costs little more.
            rows = np.flatnonzero(large)
            again[rows] = contour_measures.inner_ring_dark(
                gray, start[rows, 0].copy(), start[rows, 1].copy(), radius[rows], detector._INNER_RING_MID,
                detector.RING_DROP_FRACTION * float(self._settings.min_contrast))
        # Small markers are first tried from the centre of the rings' template about the peak
        # (detector.ring_centres): under blur their white centre's edge holds the edge fit
        # where it starts, and this start is the nearest (a median 0.17 px off, against 0.9 px
        # for the peak pixel and the centroid). (Then, for small markers only, the peak pixel
        # itself with a disc a tenth larger and a tenth smaller, the edge fit's usual window:
        # under blur and a tilt of the view the centroid start still fails for some, and each
        # of these starts finds others.)
        small = again & (radius < detector.HALF_SCALE_MIN_RADIUS_PX)
        # (the rings' template from the strongest peak of each marker first, then from the others
        # away from what that found: the rest of a marker's peaks are its white code cells,
        # further from its centre than the template's reach. On the 640x480 hard and blur frames
        # the strongest peak is the white centre's for 94 % of the markers, and no start from a
        # code cell found a marker, 0 of 257, against 75 of 123 from white centres)
        strongest = small
        if small.sum() > 1:
            strongest = _strongest_near(near_stronger, small_peak, small)
        starts = {"ring": None, "centroid": start, "peak": centres}
        for rows, how, scale, wide in ((strongest, "ring", 1.0, True), (small & ~strongest, "ring", 1.0, True),
                                       (again, "centroid", 1.0, True),
                                       (small, "peak", 1.1, False), (small, "peak", 0.9, False)):
            if len(more.ids) and rows.any():
                d = geometry.distances(centres, more.pixels)
                rows = rows & ~(d < taken).any(axis=1)
            if not rows.any():
                continue
            if self._arena_found(found, more):
                break
            r = scale * radius[rows]
            if how == "ring":
                at = detector.ring_centres(gray, centres[rows], radius[rows])
            else:
                at = starts[how][rows].astype(np.float64)
            discs = self._measure(gray, at, geometry.circle_shapes(r), np.zeros(len(r), bool),
                                  wide, arena=arena)
            if how == "ring":
                # what the edge fit did not place is read at the template's centre itself: the
                # edge fit of a small blurred marker moves it by the noise of a faint inner edge
                # (the template's centre is the nearer: of the markers read from their true pose
                # and missed from this start, a third more read there)
                left = np.ones(len(at), bool)
                if len(discs.ids):
                    left = ~(geometry.distances(at, discs.pixels) < r[:, None]).any(axis=1)
                if left.any() and self.bias_correction and self.plane_measurer() is not None:  # (the compiled path)
                    discs = discs.plus(self._read_template_centres(gray, at[left], r[left], arena))
            if len(discs.ids):
                more = more.plus(discs)
        if self._keeps_unread():
            self._peaks_left = self._left_unread(centres, more, radius)
        if not len(more.ids):
            return found
        return found.plus(more)

    def _keeps_unread(self) -> bool:
        """Whether the searches keep the white centres they leave unread (``_unread``): only the
        sweep without the IDs needs them (:meth:`_sweeping`)."""
        return self.robot_ids is None and self.sweep == "missing"

    def _left_unread(self, peaks: np.ndarray, found: "_Found", radius: np.ndarray | None = None) -> np.ndarray:
        """Of the white-centre peaks ``peaks`` (K, 2) px, those (U, 2) that no marker of ``found``
        explains: none within detector.BRIGHT_RETRY_TAKEN expected disc radii of one (as in
        :meth:`_try_bright_centres`, a peak that near is the marker's own: its code cells, its
        card's margin). ``radius`` (K,): the peaks' expected disc radii, when already known."""
        if not len(peaks) or not len(found.ids):
            return peaks
        if radius is None:
            radius = self._settings.expected_radii(peaks[:, 0], peaks[:, 1]).astype(np.float64)
        d = geometry.distances(peaks, found.pixels)
        return peaks[~(d < detector.BRIGHT_RETRY_TAKEN * radius[:, None]).any(axis=1)]

    def _arena_only_windows(self, gray, windows: "_Found", centres: np.ndarray, tracks: "_Tracks") -> tuple:
        """The windows' readings ``windows`` (by the open set of codes, at ``centres`` (N, 2) px,
        the predictions of ``tracks``) with those of the windows they lack read as the arena's
        codes judge (``robot_ids``), and which rows are those, (M,) bool, or None if none read.

        Such a reading is kept only where no other start reads its robot (``locate`` marks it
        as an unmoved one for :meth:`_windows_read_again`). It leads the runner-up of every code
        too little for the open set: under blur a window's edge fit can settle off the marker and
        still read the right code. On the independent frames of 640x480 under blur 1.5 (10
        scenes, robots moving, 60 tracked frames, the scenes' IDs given) one such reading came
        out 1.82 mm off, at confidence 0.25. Read from the white centres instead, that
        condition's tracked readings are at most 0.64 mm off (0.093 mm RMS, against 0.125), as
        without the IDs.
        """
        unread = np.flatnonzero(~_among(tracks.ids, windows.ids))
        more = self._measure(gray, centres[unread], tracks.shapes[unread], None, True, tracks.ids[unread])
        if not len(more.ids):
            return windows, None
        return windows.plus(more), np.r_[np.zeros(len(windows.ids), bool), np.ones(len(more.ids), bool)]

    def _sweeping(self, found: "_Found") -> bool:
        """Whether this tracked frame, its robots ``found``, is swept (``sweep``; :meth:`_sweep_band`):
        in ``"missing"`` mode, with ``robot_ids`` while one of them is not tracked; without them
        while the searches before left a ringed white-centre peak unread (``_unread``: a marker
        they saw and could not read, which the next frame's noise and motion may let through;
        those that ``found`` now explains are dropped from it here)."""
        if self.sweep == "off" or not self._settings.centre_search:
            return False
        if self.sweep == "always":
            return True
        if self.robot_ids is not None:
            return not self._arena_found(found)
        self._unread = self._left_unread(self._unread, found)
        return len(self._unread) > 0

    def _band_rows(self, band: int, height: int) -> tuple[int, int]:
        """The rows (top, bottom) px of the sweep's band ``band`` of a frame ``height`` px high."""
        return band * height // self.sweep_bands, (band + 1) * height // self.sweep_bands

    def _in_band(self, points: np.ndarray, band: int, height: int) -> np.ndarray:
        """(K,) bool: which peaks ``points`` (K, 2) px a search of band ``band`` looks at (the rows
        of :func:`detector.find_bright_centres` with ``rows``, at its search scale)."""
        return detector.in_band(points, self._band_rows(band, height), detector.bright_search_scale(self._settings),
                                height)

    def _sweep_band(self, gray, found: "_Found") -> "_Found":
        """``found`` plus the markers that the white centres lead to in the next band of the
        frame's rows (``sweep_bands`` of them, in turn), away from those ``found`` and the
        landmarks, read as a full search reads them (:meth:`_try_bright_centres`, the open set).

        Tracking looks only where it has seen a robot: one that the full search missed waits
        for the next full search, which, judged on the independent frames at 640x480 in the hard
        condition (10 scenes of 8 robots, moving, 6 tracked frames each, the scenes' IDs given),
        left tracking at 87.9 % of the robots where a full search of every frame finds 95.0 %.
        Sweeping two bands (and the windows read by the open set first) it found 94.6 %, for
        0.8 ms more a frame (3.18 against 3.91 ms for a full search; some robot of the arena is
        untracked in most frames there). It costs nothing while every robot is tracked.

        Without the IDs the band is the next, in turn, that holds a white centre left unread
        (``_unread``), and the band's unread centres are then those this search leaves. On the
        same frames without the IDs tracking found 87.3 % where a full search of each frame
        finds 94.0; so it finds 94.6 %, sweeping 10 of the 42 tracked frames that did not fall
        back to a full search (3.45 against 2.70 ms a tracked frame, 3.84 and 3.69 ms for a
        full search, one run each). Sharp frames leave nothing unread: 1 and 3 of 60 tracked
        frames swept at 640x480 with 4 and 20 robots.
        """
        h = gray.shape[0]
        band = self._swept % self.sweep_bands
        if self.sweep == "missing" and self.robot_ids is None:
            # (the next band, in turn, that holds a peak left unread)
            held = [b for b in range(self.sweep_bands) if self._in_band(self._unread, b, h).any()]
            if held:
                band = min(held, key=lambda b: (b - band) % self.sweep_bands)
        self._swept = band + 1
        self.frames_swept += 1
        landmarks = None if self._landmarks is None else self._landmarks.pixels
        found = self._try_bright_centres(gray, found, landmarks, arena=False, rows=self._band_rows(band, h))
        left = self._in_arena(self._peaks_left)
        if len(self._unread):
            left = np.concatenate([self._unread[~self._in_band(self._unread, band, h)], left])
        self._unread = left
        return found

    def _in_arena(self, points: np.ndarray) -> np.ndarray:
        """Those of ``points`` (K, 2) px within the arena's reach: the convex hull of the
        calibration's landmarks, grown by :data:`ARENA_REACH` about its centroid (all of them when
        the calibration has fewer than three landmarks).

        Beyond the arena the floor's clutter leaves ringed white peaks that no search reads; on
        the independent frames of 720p in the hard condition, 1 to 19 in half the scenes, at the
        frame's edges, each of them would keep tracking sweeping (:meth:`_sweeping`)."""
        calibration = self.calibration
        if self._arena_of[0] is not calibration:
            hull = None
            corners = self._calibration_landmarks()
            if len(corners) >= 3:
                centre = corners.mean(axis=0)
                grown = centre + ARENA_REACH * (corners - centre)
                hull = cv2.convexHull(grown.astype(np.float32))
                if cv2.contourArea(hull) <= 0.0:
                    hull = None
            self._arena_of = (calibration, hull)
        hull = self._arena_of[1]
        if hull is None or not len(points):
            return points
        inside = [cv2.pointPolygonTest(hull, (float(u), float(v)), False) >= 0 for u, v in points]
        return points[np.array(inside, bool)]

    def _window_checks(self, found: "_Found", tracks: "_Tracks", centres: np.ndarray) -> tuple:
        """Of the tracking windows' readings ``found`` (at ``centres`` (N, 2) px, the predictions
        of ``tracks``): those whose edge fit did not move, the window's ellipse returned as it was
        given, and those whose confidence is below CONFIDENCE_DROP of their track's in the last
        frame; each (M,) bool, or None where there is none.

        An unmoved reading is the code read where the marker was: on a small blurred marker whose
        outer edge hardly shows the fit stays at its start, and the code still reads a pixel or
        two off. On the independent frames of 640x480 under blur 1.5 (20 scenes), the robots
        moved by 3.4 mm, 3 of the 7 such readings were 1.9-2.1 mm off; read again from the white
        centre they are 0.01-0.07 mm off (in the hard condition one of 5, 1.98 mm off, then
        0.25 mm). A reading far less confident than its track was is one whose fit settled a
        pixel off: one of 480 in the sharp 640x480 frames with 20 robots, 1.72 mm off at
        confidence 0.44 (0.87 the median there); read again from the white centre, 0.03 mm.
        """
        stuck, doubtful = track_update.window_checks(found.ids, found.pixels, found.shapes, found.confidence,
                                                     tracks.ids, centres, tracks.shapes, self._track_confidence,
                                                     CONFIDENCE_DROP)
        return (stuck if stuck.any() else None), (doubtful if doubtful.any() else None)

    def _windows_read_again(self, gray, windows: "_Found", centres: np.ndarray, tracks: "_Tracks",
                            stuck: np.ndarray | None, doubtful: np.ndarray | None) -> "_Found":
        """The tracked robots of the windows' readings ``windows``, with the tracks they did not
        read, those that read without moving (``stuck``) and those far less confident than their track
        was (``doubtful``; both :meth:`_window_checks`) read again by
        :meth:`_recovered_tracks`. A stuck window's reading gives way to any other; a doubtful
        one to a more confident one; either stays where no other start read."""
        none = np.zeros(len(windows.ids), bool)
        stuck = none if stuck is None else stuck
        doubtful = none if doubtful is None else doubtful & ~stuck
        again = stuck | doubtful
        kept = windows.take(np.flatnonzero(~again))
        recovered = self._recovered_tracks(gray, kept, centres, tracks)
        if doubtful.any() and len(recovered.ids):
            worse = np.zeros(len(recovered.ids), bool)
            for k in np.flatnonzero(doubtful):
                worse |= (recovered.ids == windows.ids[k]) & (recovered.confidence < windows.confidence[k])
            recovered = recovered.take(np.flatnonzero(~worse))
        found = kept.plus(recovered)
        return found.plus(windows.take(np.flatnonzero(again & ~_among(windows.ids, recovered.ids))))

    def _reread(self, gray, lost: "_Tracks", frames: np.ndarray) -> "_Found":
        """The robots ``lost`` from the tracks, looked for where they were last seen: their
        windows moved on by their velocity for ``frames`` (N,), the frames since, then
        :meth:`_recovered_tracks`, each only as its own ID."""
        centres = lost.centres + lost.velocities * frames[:, None]
        found = self._measure(gray, centres, lost.shapes, None, True, lost.ids)
        if len(found.ids) < len(lost):
            found = found.plus(self._recovered_tracks(gray, found, centres, lost))
        return found

    def _recovered_tracks(self, gray, found: "_Found", centres: np.ndarray, tracks: "_Tracks") -> "_Found":
        """The tracked robots that the tracking windows (predicted ``centres`` (N, 2) px of
        ``tracks``) did not read and ``found`` lacks, read about their predicted centres the ways
        the full search reads small blurred markers, each only as its own track's ID: from the
        white centre's centroid (:func:`detector.bright_centroids`; a white-centre start), then
        from the rings' template (:func:`detector.ring_centres`) as a disc and, where that does
        not read, without an edge fit (:meth:`_read_template_centres`).

        A window's edge fit starts from the last frame's outer ellipse. On a small blurred marker
        the outer edge hardly shows, and a start a pixel off fails: on the independent frames of
        640x480 under blur 1.5 and the hard condition (20 scenes each), every robot moved by
        3.4 mm and turned by 2.6 deg (1-2 px; :func:`imagegen.tags.draw_next_frame`), the windows
        lost 75 of 159 and 86 of 144 tracked robots, and every frame fell back to a full search.
        These starts read 73 and 80 of them again: 2 and 4 of the 20 frames are searched in full.

        With the arena's IDs (``robot_ids``) every start is judged by the open set of codes
        first, and only the reading without an edge fit, about the predicted centre, then by the
        arena's codes, as the full
        search judges its starts: judged by the arena's codes at once, a poor start's reading
        that leads only them was kept. On the independent frames of 640x480 in the hard
        condition (10 scenes of 8 robots moving, 60 tracked frames, the IDs given) two such
        readings were 1.4 and 2.0 mm off; now the tracked readings are at most 0.60 mm off
        (0.188 mm RMS, against 0.218), as a full search of each frame, and tracking finds 95.0 %
        of the robots, as that full search does (94.4 % before), for 0.3 ms more a frame.
        """
        rows = np.flatnonzero(~_among(tracks.ids, found.ids[found.kind == ROBOT]))
        predicted, wanted = centres[rows], tracks.ids[rows]
        recovered = _Found.empty()
        every = ("centroid", "ring", "template")
        # (with the arena's IDs: each start by the open set of codes first, then the reading
        # without an edge fit about the predicted centre by the arena's codes; about the rings'
        # template's centre it found 94.6 % instead of 95.0 in the hard 640x480 condition)
        passes = ((False, every), (True, ("template",))) if self.robot_ids is not None else ((True, every),)
        for arena, stages in passes:
            left = ~_among(wanted, recovered.ids)
            at, ids = predicted[left], wanted[left]
            radius = self._settings.expected_radii(at[:, 0], at[:, 1]).astype(np.float64)
            recovered = recovered.plus(self._recovered_by(gray, at, ids, radius, arena, stages))
        return recovered

    def _recovered_by(self, gray, at: np.ndarray, ids: np.ndarray, radius: np.ndarray, arena: bool,
                      stages: tuple) -> "_Found":
        """Robots ``ids`` (K,) read about ``at`` (K, 2) px, of expected disc radii ``radius`` (K,)
        px, by ``stages`` in turn (of "centroid", "ring", "template"; see
        :meth:`_recovered_tracks`), each only as its own ID, judged by the arena's codes when
        ``arena`` (and they are given)."""
        recovered = _Found.empty()
        for how in stages:
            if not len(ids):
                break
            if how == "centroid":
                more = self._measure(gray, detector.bright_centroids(gray, at, radius),
                                     geometry.circle_shapes(detector.CENTRE_RHO * radius), np.ones(len(ids), bool),
                                     False, ids, arena=arena)
            elif how == "ring":
                at = detector.ring_centres(gray, at, radius)
                more = self._measure(gray, at, geometry.circle_shapes(radius), np.zeros(len(ids), bool), True, ids,
                                     arena=arena)
            else:
                # (about the rings' template's centre after the ring stage; in a pass of this
                # stage alone, about the predicted centre itself)
                more = self._read_template_centres(gray, at, radius, arena)
            # (only a track's own ID, within its disc of where it was looked for)
            keep = np.zeros(len(more.ids), bool)
            for k in range(len(more.ids)):
                j = np.flatnonzero(ids == more.ids[k])
                keep[k] = (more.kind[k] == ROBOT and len(j) > 0
                           and math.hypot(*(more.pixels[k] - at[j[0]])) < radius[j[0]])
            more = more.take(np.flatnonzero(keep))
            recovered = recovered.plus(more)
            left = ~_among(ids, more.ids)
            at, ids, radius = at[left], ids[left], radius[left]
        return recovered

    def _read_template_centres(self, gray, centres: np.ndarray, radii: np.ndarray, arena: bool) -> "_Found":
        """Robot markers read without an edge fit about the rings' template's centres (K, 2) px
        of expected disc radii (K,) px (:func:`detector.ring_centres`), and where one does not
        read, at the points TEMPLATE_READ_OFFSETS off it (the most confident reading of them).

        Read at its true centre, a small blurred marker reads where a point a few tenths of a
        pixel off does not, and the template lands that far off: of the robots missed at 640x480
        hard (100 independent scenes), 19 read at their true centre, and for 17 of them the
        template from a white-centre peak lay 0.1-0.55 px off, where none read; the four points
        a quarter of a pixel off read 14 of them. With them 93.9 % of that condition's robots
        are found instead of 90.4 % (95.7 against 94.0 % with the arena's IDs), no wrong ID.
        """
        measurer = self._plane_measurer(arena)
        use, kind, ids, poses, conf, pixels, _ = measurer.read_robots_at(gray, centres, self._settings)
        read = _Found(kind[use], ids[use], poses[use], conf[use], pixels[use], geometry.circle_shapes(radii[use]))
        rest = np.flatnonzero(~use)
        if not len(rest):
            return read
        n = len(TEMPLATE_READ_OFFSETS)
        around = (centres[rest, None, :] + TEMPLATE_READ_OFFSETS[None, :, :]).reshape(-1, 2)
        use, kind, ids, poses, conf, pixels, _ = measurer.read_robots_at(gray, around, self._settings)
        score = np.where(use, conf, -np.inf).reshape(len(rest), n)
        best = np.argmax(score, axis=1)  # (ties: the first)
        ok = np.isfinite(score[np.arange(len(rest)), best])
        rows = (np.arange(len(rest)) * n + best)[ok]
        return read.plus(_Found(kind[rows], ids[rows], poses[rows], conf[rows], pixels[rows],
                                geometry.circle_shapes(radii[rest[ok]])))

    def _calibration_landmarks(self) -> np.ndarray:
        """(L, 2) px: where the calibration saw its landmarks (none without one). They do not
        move, so they stay landmarks in every frame, read or not: at 640x480 under blur their
        cards are too small to read, and their white parts would each be tried as a robot."""
        calibration = self.calibration
        if self._calibration_landmarks_of[0] is not calibration:
            pixels = np.zeros((0, 2))
            if calibration is not None and calibration.landmarks:
                pixels = np.array([(lm.u, lm.v) for lm in calibration.landmarks], float)
            self._calibration_landmarks_of = (calibration, pixels)
        return self._calibration_landmarks_of[1]

    def _remember_landmarks(self, found: "_Found") -> None:
        rows = np.flatnonzero(found.kind == LANDMARK)
        self._landmarks = found.take(rows)
        self._landmark_age = 0

    def _update_tracks(self, found: "_Found") -> None:
        robots = np.flatnonzero(found.kind == ROBOT)
        self._robots_seen = len(robots)
        if not self.unique_ids and len(robots) > 1:
            # (scenes that repeat IDs: follow the last row of each)
            _, last = np.unique(found.ids[robots][::-1], return_index=True)
            robots = robots[len(robots) - 1 - last]
        before = self._tracks
        self._tracks = before.updated(found.ids[robots], found.pixels[robots], found.shapes[robots])
        # (each track's confidence, in the tracks' order: IDs ascending)
        self._track_confidence = track_update.in_id_order(found.ids[robots], found.confidence[robots])
        if self.tracking and self.unique_ids:
            self._update_coasting(before, found.ids[robots])

    def _update_coasting(self, before: "_Tracks", seen: np.ndarray) -> None:
        """The robots to look for where they were last seen (:data:`COAST_FRAMES`): the tracks of
        ``before`` this frame that it did not see (IDs ``seen``), and those still coasting, a
        frame older; none that was seen."""
        if not len(self._coasting) and len(seen) == len(before.ids) and (seen == before.ids).all():
            return  # (every track seen again, none coasting: most frames)
        gone = ~_among(before.ids, seen) & (COAST_FRAMES > 0)
        keep = ~_among(self._coasting.ids, seen) & (self._coast_age + 1 < COAST_FRAMES) \
            & ~_among(self._coasting.ids, before.ids[gone])
        if not gone.any() and keep.all():
            self._coast_age = self._coast_age + 1
            return
        c = self._coasting
        self._coasting = _Tracks(np.concatenate([c.ids[keep], before.ids[gone]]),
                                 np.concatenate([c.centres[keep], before.centres[gone]]),
                                 np.concatenate([c.shapes[keep], before.shapes[gone]]),
                                 np.concatenate([c.velocities[keep], before.velocities[gone]]))
        self._coast_age = np.concatenate([self._coast_age[keep] + 1, np.zeros(int(gone.sum()), np.int64)])

    def _unique_ids(self, found: "_Found") -> "_Found":
        """One detection per ID: the one nearest its track, else the most confident."""
        keys = (found.kind * 1000 + found.ids).tolist()
        if len(set(keys)) == len(keys):
            return found
        keep = np.ones(len(found.ids), bool)
        for kind in (ROBOT, LANDMARK):
            for marker_id in np.unique(found.ids[found.kind == kind]):
                rows = np.flatnonzero((found.kind == kind) & (found.ids == marker_id))
                if len(rows) < 2:
                    continue
                track = self._tracks.centre_of(int(marker_id)) if kind == ROBOT else None
                if track is not None:
                    best = rows[np.argmin(np.linalg.norm(found.pixels[rows] - track, axis=1))]
                else:
                    best = rows[np.argmax(found.confidence[rows])]
                keep[rows] = False
                keep[best] = True
        return found.take(np.flatnonzero(keep))

    # ------------------------------------------------------------------ geometry
    def _metres_per_pixel(self, z: float) -> float:
        """The calibration's metres per pixel at height z, computed once per calibration."""
        key = (id(self.calibration), z)
        if getattr(self, "_scale_key", None) != key:
            self._scale_key, self._scale = key, self.calibration.metres_per_pixel(z)
        return self._scale

    def _measure(self, gray: np.ndarray, centres: np.ndarray, shapes: np.ndarray, from_centre=None,
                 wide: bool = False, expected_ids: np.ndarray | None = None, arena: bool = True) -> "_Found":
        """Candidate ellipses (M, 2), (M, 3) px to markers on their planes (see :meth:`_on_planes`).

        The compiled per-marker kernel (:func:`testbed.vision.marker_measurement.measure_markers`),
        judging short-lead readings against the arena's codes when ``arena`` (and they are known);
        without the bias correction, the NumPy stages, which also serve as its reference.
        """
        if not self.bias_correction:
            edges = detector.refine_edges(gray, centres, shapes, self._settings, from_centre, wide_first=wide,
                                          final_fit=False)
            return self._on_planes(gray, edges, expected_ids)
        m = len(centres)
        if from_centre is None:
            from_centre = np.zeros(m, bool)
        if expected_ids is None:
            expected_ids = np.full(m, -1, np.int64)
        return self._found_of(*self._plane_measurer(arena)(gray, centres, shapes, from_centre, wide, expected_ids,
                                                           self._settings))

    def plane_measurer(self) -> "marker_measurement.PlaneMeasurer | None":
        """The compiled measurer of the current calibration, marker height and arena (made when
        any of them changes), or None without a floor calibration."""
        calib = self.calibration
        if calib is None or not calib.has_floor:
            return None
        z = self.marker_height
        if (self._measurer is None or self._measurer_for[0] is not calib or self._measurer_for[1] != z
                or self._measurer_for[2] != self.robot_ids or self._measurer_for[3] != calib.gamma):
            self._measurer_for = (calib, z, self.robot_ids, calib.gamma)
            self._measurer = marker_measurement.PlaneMeasurer(
                calib.camera_matrix, calib.distortion, calib.normalised_to_plane(z), calib.plane_to_normalised(z),
                calib.normalised_to_plane(0.0), self._metres_per_pixel(z), self.robot_ids, calib.gamma)
            self._open_measurer = None
        return self._measurer

    def tracking_measurer(self) -> "marker_measurement.PlaneMeasurer | None":
        """The compiled measurer of the tracking windows (:meth:`tracking_request`): the
        :meth:`plane_measurer` judging every reading by the open set of codes (the same one
        without ``robot_ids``; see :meth:`_arena_only_windows`), or None without a floor
        calibration."""
        return self._plane_measurer(False)

    def _plane_measurer(self, arena: bool) -> "marker_measurement.PlaneMeasurer | None":
        """:meth:`plane_measurer`, or when not ``arena`` the same one judging every reading by the
        open set of codes."""
        measurer = self.plane_measurer()
        if arena or self.robot_ids is None or measurer is None:
            return measurer
        if self._open_measurer is None:
            m = measurer
            self._open_measurer = marker_measurement.PlaneMeasurer(m.camera_matrix, m.distortion, m.to_plane, m.to_norm,
                                                                   m.to_floor, m.m_per_px, gamma=m.gamma)
        return self._open_measurer

    @staticmethod
    def _found_of(use, kind, ids, poses, conf, pixels, shapes) -> "_Found":
        """The markers of the compiled kernel's result."""
        if use.all():  # (tracking: every window found its marker) the kernel's own arrays
            return _Found(kind, ids, poses, conf, pixels, shapes)
        return _Found(kind[use], ids[use], poses[use], conf[use], pixels[use], shapes[use])

    def _in_pixels(self, raw: RawMarkers) -> "_Found":
        return _Found(raw.kind, raw.ids, np.column_stack([raw.centres, raw.image_heading]), raw.confidence(),
                      raw.centres, raw.shapes)

    def _on_planes(self, gray: np.ndarray, edges: detector.EdgeFit, expected_ids: np.ndarray | None = None
                   ) -> "_Found":
        """Decode and place candidates on their planes (robot-marker plane, floor for landmarks).

        The outer and inner edge points are undistorted and mapped onto the robot-marker plane,
        where a pair of concentric circles is fitted; the code is read there, around the fitted
        centre and scaled by the fitted radius, which also reads landmarks (whose plane differs
        only slightly in scale). Landmarks are then re-fitted on the floor. With
        ``expected_ids`` (tracking) every row must decode to its track's ID.
        """
        calib = self.calibration
        keep = np.flatnonzero(edges.valid)
        e = edges.take(keep)
        if expected_ids is not None:
            expected_ids = expected_ids[keep]
        m = len(keep)
        z = self.marker_height
        # (both edges undistorted and mapped in one OpenCV call: the per-call cost dominates)
        n_out = e.outer.shape[1]
        edge_pixels = np.concatenate([e.outer, e.inner], axis=1)
        to_plane = calib.normalised_to_plane(z)
        on_plane = geometry.undistort_and_map(edge_pixels, calib.camera_matrix, calib.distortion, to_plane)
        edge_w = np.concatenate([e.outer_w, e.inner_w], axis=1)
        edge_g = np.concatenate([e.outer_g, e.inner_g], axis=1)
        centres, radii, rms = geometry.fit_concentric_circles_joined(on_plane, edge_w, n_out, edge_g)
        to_norm = calib.plane_to_normalised(z)
        g = markers.ROBOT_GEOMETRY
        inner_only = radii[:, 0] == 0.0
        # (marker_measurement.pattern_radius: a robot marker's printed radius, else the fitted one)
        r_pattern = np.where(inner_only, radii[:, 1] * (g.black_outer / g.centre), radii[:, 0])
        r_pattern = np.where(np.abs(r_pattern / g.black_outer - 1) < 0.15, g.black_outer, r_pattern)
        scale = r_pattern[:, None, None]

        def to_pixels(local):
            return calib.distort(geometry.apply_homography(to_norm, centres[:, None, :] + local[None] * scale))

        readings = detector.read_patterns(gray, to_pixels, m, self._settings)
        ok = readings.valid
        if expected_ids is not None:
            ok &= (readings.kind == ROBOT) & (readings.ids == expected_ids)
        robot = ok & (readings.kind == ROBOT)
        robot &= _radii_match(radii, g, inner_only)
        landmark = ok & (readings.kind == LANDMARK)
        xy = centres.copy()
        if not self.bias_correction:
            xy = geometry.apply_homography(to_plane, calib.undistort(e.centres))
        lm = np.flatnonzero(landmark)
        if len(lm):
            floor = calib.normalised_to_plane(0.0)
            on_floor = geometry.undistort_and_map(edge_pixels[lm], calib.camera_matrix, calib.distortion, floor)
            c0, r0, rms0 = geometry.fit_concentric_circles_joined(on_floor, edge_w[lm], n_out, edge_g[lm])
            landmark[lm] = _radii_match(r0, markers.LANDMARK_GEOMETRY, inner_only[lm])
            xy[lm] = c0 if self.bias_correction else geometry.apply_homography(floor, calib.undistort(e.centres[lm]))
            rms[lm] = rms0
        use = np.flatnonzero(robot | landmark)
        # the heading from the signed steps at the decoded code's own sector edges
        # (marker_measurement.refine_rotation), then from the fit of the blurred code
        rotation = readings.rotation.copy()
        if len(use):
            values = detector.sample(gray, to_pixels(detector._PATTERN_LOCAL)[use])
            code = values[:, detector._N_RING:detector._N_RING + detector._N_CODE].reshape(len(use), markers.CODE_RINGS, -1, detector.CODE_SAMPLES)
            rows = np.where(readings.kind[use] == LANDMARK, len(markers.ROBOT_IDS), 0) + readings.ids[use]
            rings = code.mean(axis=2)
            stride = marker_measurement.CODE_FIT_STRIDE
            fit_rings = rings.reshape(len(use), markers.CODE_RINGS, -1, stride).mean(axis=3)
            rotation[use] = detector.refine_rotations(rings, rows, readings.rotation[use])
            # then the rotation and centre that best explain the blurred code (robots' centres only)
            small = r_pattern < marker_measurement.CODE_FIT_BELOW_PX * self._metres_per_pixel(z)
            for k, i in enumerate(use):
                if not small[i]:
                    continue
                fit_ok, rot, dx, dy = marker_measurement.fit_code_pose(
                    np.ascontiguousarray(fit_rings[k], dtype=np.float64), marker_measurement.CODE_RING_RHOS,
                    marker_measurement.CODE_RING_EDGES, marker_measurement.tables().rotated_t, int(rows[k]),
                    float(rotation[i]), marker_measurement.PHI_TABLE, marker_measurement.PDF_TABLE,
                    np.full(2, np.nan), max(marker_measurement.CODE_FIT_PRIOR_LEAST,
                                            marker_measurement.CODE_FIT_PRIOR_PER_RMS * rms[i] / r_pattern[i]))
                if fit_ok:
                    rotation[i] = rot
                    if readings.kind[i] == ROBOT and self.bias_correction:
                        xy[i] -= np.array([dx, dy]) * r_pattern[i]
        m_per_px = self._metres_per_pixel(z)
        conf = (np.clip(readings.margin / 0.35, 0.0, 1.0) * np.exp(-((rms / m_per_px / 0.6) ** 2))
                * np.where(readings.bit_errors > 0, 0.6, 1.0))
        poses = np.column_stack([xy, rotation])
        return _Found(readings.kind[use], readings.ids[use], poses[use], conf[use], e.centres[use], e.shapes[use])


def _radii_match(radii: np.ndarray, g: markers.MarkerGeometry, inner_only: np.ndarray) -> np.ndarray:
    """(M,) bool: fitted radii (M, 2) [outer, inner] m are the printed ones
    (marker_measurement.radii_match)."""
    both = (np.abs(radii[:, 0] / g.black_outer - 1) < 0.15) & (np.abs(radii[:, 1] / g.centre - 1) < 0.25)
    return np.where(inner_only, np.abs(radii[:, 1] / g.centre - 1) < 0.15, both)


def _f64(values, columns: int) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=np.float64).reshape(-1, columns)


def _measured_with(settings: DetectorSettings) -> tuple:
    """The settings the compiled measurement reads: rays, least contrast, bit errors allowed,
    least code margin (as :meth:`marker_measurement.PlaneMeasurer.__call__` passes them)."""
    return (int(settings.rays), float(settings.min_contrast), int(settings.max_bit_errors),
            float(settings.min_code_margin))


@dataclass(frozen=True, eq=False)
class TrackingRequest:
    """The measurement the next tracked frame needs (:meth:`Localiser.tracking_request`): with
    ``measurer`` (a :class:`~testbed.vision.marker_measurement.PlaneMeasurer`) and ``settings``
    (whose values the measurement reads, ``measured_with``: rays, least contrast, bit errors, code
    margin), the windows at ``centres`` (K, 2) px of outer ellipse ``shapes`` (K, 3), each to read
    as ``expected_ids`` (K,), wide first windows and no centre start, as for ``tracks``."""

    tracks: "_Tracks"
    settings: DetectorSettings
    measured_with: tuple
    measurer: object
    centres: np.ndarray
    shapes: np.ndarray
    expected_ids: np.ndarray


def _among(values: np.ndarray, of: np.ndarray) -> np.ndarray:
    """(N,) bool: which of the IDs ``values`` (N,) are among ``of`` (M,) (np.isin, for the few
    IDs of a frame: np.isin costs about 50 us a call, this a few)."""
    if not len(values) or not len(of):
        return np.zeros(len(values), bool)
    return (values[:, None] == of[None, :]).any(axis=1)


def _away_from(centres: np.ndarray, markers_found: "_Found") -> np.ndarray:
    """(M,) bool: the pixels ``centres`` (M, 2) outside the black discs of ``markers_found``."""
    if not len(markers_found.ids) or not len(centres):
        return np.ones(len(centres), bool)
    d = geometry.distances(centres, markers_found.pixels)
    return ~(d < geometry.shape_size(markers_found.shapes)[None, :]).any(axis=1)


@dataclass
class _Found:
    """Markers of one frame: kind, ids (M,), poses (M, 3), confidence (M,), pixel centres and shapes."""

    kind: np.ndarray
    ids: np.ndarray
    poses: np.ndarray
    confidence: np.ndarray
    pixels: np.ndarray
    shapes: np.ndarray

    @staticmethod
    def empty() -> "_Found":
        return _Found(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2)),
                      np.zeros((0, 3)))

    def take(self, rows) -> "_Found":
        return _Found(self.kind[rows], self.ids[rows], self.poses[rows], self.confidence[rows], self.pixels[rows],
                      self.shapes[rows])

    def plus(self, other: "_Found") -> "_Found":
        """These markers, then ``other``'s (written out: tracking joins the landmarks every frame)."""
        concatenate = np.concatenate
        return _Found(concatenate((self.kind, other.kind)), concatenate((self.ids, other.ids)),
                      concatenate((self.poses, other.poses)), concatenate((self.confidence, other.confidence)),
                      concatenate((self.pixels, other.pixels)), concatenate((self.shapes, other.shapes)))

    def detections(self, t_exposure: float, index: int, arena: bool, full: bool) -> Detections:
        # robots (kind 0) then landmarks, each by ID (stable: repeated IDs keep their order)
        order = np.lexsort((self.ids, self.kind))
        n = int(np.count_nonzero(self.kind == ROBOT))
        r = order[:n]
        poses, pixels = self.poses[order], self.pixels[order]
        ids = self.ids[order]
        return Detections(ids[:n], poses[:n], self.confidence[r], t_exposure, pixels[:n],
                          ids[n:], poses[n:, :2], pixels[n:], index, in_arena_frame=arena,
                          full_search=full)


def _merge_overlapping(found: _Found) -> _Found:
    """One row per physical marker: of rows whose image centres overlap keep the most confident.

    The reference of :func:`testbed.vision.detection_merging.most_confident_apart`, which
    :meth:`Localiser.locate` uses (tests/vision/test_localiser_kernels.py compares the two).
    """
    m = len(found.ids)
    if m < 2:
        return found
    size = geometry.shape_size(found.shapes)
    d = geometry.distances(found.pixels, found.pixels)
    overlap = d < 0.5 * np.maximum(size[:, None], size[None, :])
    if not (overlap.sum(axis=1) > 1).any():
        return found
    taken = np.zeros(m, bool)
    keep = []
    for i in np.argsort(-found.confidence, kind="stable"):
        if not taken[i]:
            keep.append(i)
            taken |= overlap[i]
    return found.take(np.sort(np.array(keep)))
