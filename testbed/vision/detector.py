"""Finding and reading the project's circle markers in an image (pixels only).

Stages, each vectorised over all candidates of a frame:

1. :func:`find_candidates`: a local threshold of a minimum image (half resolution where the
   expected marker is large enough, :func:`search_scale`) and the outer contours of dark
   blobs; a blob is kept when its outline is a filled ellipse of plausible size that does not
   touch the image border (markers cut by the border are dropped here). Two more ways in
   where the disc is no blob of its own: the white centres (:func:`find_bright_centres`) and
   the holes of the card's white margin (:func:`find_card_candidates`).
2. :func:`refine_edges`: the outer edge (black disc to white card) and the inner edge (white
   centre to black ring) are located to sub-pixel precision along normals of the current
   ellipse, from the centroid of the squared intensity gradient of the expected polarity,
   then re-fitted (3 rounds, narrowing the window; outlying edge points are dropped, which
   removes the part of a marker hidden by another robot or a cable).
3. :func:`read_patterns`: the pattern is sampled through a caller-supplied mapping from the
   marker's own plane to pixels (the fitted ellipse, or the calibrated homography): black
   rings, white centre, the landmark's dot, and the code ring. The code's sector phase comes
   from the 14-fold circular mean of the ring's edge strengths, the bits are read at the
   sector centres, and the ID and rotation are the best match against every rotation of every
   code (soft decision, at most ``max_bit_errors`` hard errors, and a margin to the runner-up).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from testbed.vision import contour_measures, geometry, marker_measurement, markers, search_mask

#: Radii of the pattern, as fractions of the black disc's radius.
_R = markers.ROBOT_GEOMETRY
CENTRE_RHO = _R.centre / _R.black_outer
INNER_RING_RHO = _R.code_inner / _R.black_outer
CODE_OUTER_RHO = _R.code_outer / _R.black_outer
DOT_RHO = markers.DOT_FRACTION / markers.BLACK_OUTER_FRACTION

ROBOT = 0
LANDMARK = 1

LANDMARK_SCALE = markers.LANDMARK_DIAMETER / markers.ROBOT_MARKER_DIAMETER

CODE_SAMPLES = markers.CODE_BITS * 8
SPLIT_RHO = _R.code_split / _R.black_outer
#: Sampling radii of the code, two about the middle of each ring, the inner ring's first (a
#: one-ring marker reads the same in both rings).
_CODE_RHOS = np.concatenate([0.5 * (INNER_RING_RHO + SPLIT_RHO) + np.array([-0.03, 0.03]),
                             0.5 * (SPLIT_RHO + CODE_OUTER_RHO) + np.array([-0.03, 0.03])])


@dataclass
class DetectorSettings:
    """Tuning of the detector; the defaults suit 640x480 to 1920x1080 cameras.

    Attributes:
        min_radius_px, max_radius_px: accepted radius of the black disc (px).
        downscale: factor of the candidate search image (0: from the expected marker size,
            :func:`search_scale`).
        threshold_block: local-threshold window at the search scale (px, odd; 0: from
            max_radius_px, at most 61).
        threshold_offset: how much darker than its neighbourhood a pixel must be (grey levels);
            a marker's black is ~contrast/2 below its local mean, so 16 keeps markers of
            contrast ~40 and up while floor texture and noise make far fewer blobs to trace
            (lower it for a dim, low-contrast camera).
        rays: edge points per edge.
        min_contrast: least white-minus-black difference of a marker (grey levels).
        max_bit_errors: code sectors that may be misread (the codes are 3 bits apart).
        min_code_margin: least normalised score lead of the best code over any other reading.
    """

    min_radius_px: float = 5.0
    max_radius_px: float = 120.0
    downscale: int = 0
    threshold_block: int = 0
    threshold_offset: float = 16.0
    rays: int = 32
    min_contrast: float = 30.0
    max_bit_errors: int = 1
    min_code_margin: float = 0.25
    #: Optional (Gh, Gw) grid of the robot marker's black-disc radius (px) expected at each
    #: image region (cell size ``radius_map_step`` px), from a calibration; narrows the search.
    radius_map: np.ndarray | None = field(default=None, repr=False)
    radius_map_step: int = 40
    #: With a calibration, also look for markers by their bright white centre
    #: (:func:`find_bright_centres`; blur, dark robot tops): the localiser's full search then
    #: starts from them (``Localiser._search_from_white_centres``); off, it runs the threshold's
    #: blobs alone.
    centre_search: bool = True
    #: Grey level of the frame's paper white (:func:`white_level`) at and above which
    #: ``min_contrast`` and ``threshold_offset`` apply as set; a dimmer frame scales both by
    #: its white level over this one (:func:`for_light`). 0 keeps them fixed. (Well-lit frames
    #: have 165-225, 40 % light 115-145.)
    light_reference: float = 160.0

    def expected_radii(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """:meth:`expected_radius` at many pixels (arrays of one shape)."""
        gh, gw = self.radius_map.shape
        # (np.minimum/np.maximum: np.clip's wrapper costs several times a ufunc call)
        j = np.minimum(np.maximum((np.asarray(u) // self.radius_map_step).astype(int), 0), gw - 1)
        i = np.minimum(np.maximum((np.asarray(v) // self.radius_map_step).astype(int), 0), gh - 1)
        return self.radius_map[i, j]

    def expected_radius(self, u: float, v: float) -> float:
        """Expected robot black-disc radius (px) at pixel (u, v); nan without a map."""
        if self.radius_map is None:
            return float("nan")
        gh, gw = self.radius_map.shape
        j = min(gw - 1, max(0, int(u // self.radius_map_step)))
        i = min(gh - 1, max(0, int(v // self.radius_map_step)))
        return float(self.radius_map[i, j])


def white_level(gray: np.ndarray) -> float:
    """The frame's paper white: the 99.5th percentile grey level of every 8th pixel of every
    8th row (the white of the cards and landmarks, a few per cent of the frame)."""
    hist = cv2.calcHist([np.ascontiguousarray(gray[::8, ::8])], [0], None, [256], [0, 256]).ravel()
    counts = hist.cumsum()
    return float(counts.searchsorted(0.995 * counts[-1]))


#: The last (settings, white level rounded) and the settings for it, as one tuple (see
#: :func:`for_light`).
_LIGHT_SETTINGS: list = [(None, 0, None)]
#: Power of the white level's ratio to the reference that scales the thresholds: the rings of a
#: dim marker lose more depth than its white (they are thin, and noise does not dim), so the
#: ratio alone (0.84 at 40 % light) left 92.5 % of the 720p hard condition's robots found,
#: its power 1.5 (0.77) 95.7 %, 2 no more.
LIGHT_EXPONENT = 1.5


def for_light(settings: DetectorSettings, white: float) -> DetectorSettings:
    """``settings`` for a frame whose paper white is ``white`` (:func:`white_level`).

    In dim light every contrast of a marker shrinks with its white (40 % light: the paper
    white at 130 grey levels, not 200, and the rings 20 grey levels below the floor, not 35),
    while the thresholds are fixed grey levels: a threshold offset of 16 then keeps few of a
    dim marker's rings and a least contrast of 30 rejects its reading. Below
    ``settings.light_reference`` both scale by ``(white / light_reference) ** LIGHT_EXPONENT``
    (the white taken as at least half the reference); at and above it ``settings`` itself is
    returned. The scaled copy is kept for the next frame of the same settings and light (a
    copy costs more than the test).
    """
    ref = settings.light_reference
    if not ref or white >= ref:
        return settings
    level = int(max(white, 0.5 * ref))
    known, known_level, scaled = _LIGHT_SETTINGS[0]
    if known is settings and known_level == level:
        return scaled
    factor = (level / ref) ** LIGHT_EXPONENT
    scaled = DetectorSettings(**{**settings.__dict__, "min_contrast": settings.min_contrast * factor,
                                 "threshold_offset": settings.threshold_offset * factor, "light_reference": 0.0})
    _LIGHT_SETTINGS[0] = (settings, level, scaled)
    return scaled


def to_gray(image: np.ndarray) -> np.ndarray:
    """uint8 (H, W) grey image of an (H, W) or (H, W, 3) BGR image."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8)
    return image


# ----------------------------------------------------------------------------- stage 1


def _min_pool(gray: np.ndarray, s: int) -> np.ndarray:
    """Darkest pixel of each s x s block: thin black rings stay closed at the search scale."""
    if s <= 1:
        return gray
    h, w = (gray.shape[0] // s) * s, (gray.shape[1] // s) * s
    # Erosion with an s x s kernel anchored at the block's first pixel, then every s-th pixel.
    eroded = cv2.erode(gray[:h, :w], np.ones((s, s), np.uint8), anchor=(0, 0),
                       borderType=cv2.BORDER_REPLICATE)
    return np.ascontiguousarray(eroded[0::s, 0::s])


def find_candidates(gray: np.ndarray, settings: DetectorSettings,
                    roi: tuple[int, int, int, int] | None = None, with_reserve: bool = False
                    ) -> tuple[np.ndarray, ...]:
    """Candidate markers: centres (M, 2), shapes (M, 3) px (full resolution), from_centre (M,) bool.

    A candidate is either a dark filled elliptic blob (the black disc; its ellipse is returned)
    or, where the black disc has merged with a dark robot top around the card, a round white
    hole in a dark blob that is not itself a candidate (the white centre; ``from_centre`` is
    True and its ellipse is returned). See :mod:`testbed.vision.geometry` for the shape form of
    an ellipse. ``roi`` (x, y, w, h) limits the search to part of the image.

    ``with_reserve`` adds a fourth array, reserve (M,) bool: white holes next to a likelier
    white centre of the same marker (most often its code sectors), worth refining only if no
    marker is found at that place from the other candidates.
    """
    height, width = gray.shape
    ox = oy = 0
    if roi is not None:
        x0, y0, w, h = roi
        x0, y0 = max(0, x0), max(0, y0)
        x1, y1 = min(width, x0 + w), min(height, y0 + h)
        gray = gray[y0:y1, x0:x1]
        ox, oy = x0, y0
    s = search_scale(settings)
    small = search_mask.block_minimum(gray, s) if s > 1 else gray
    block = settings.threshold_block or int(min(61, 2 * (settings.max_radius_px / s) + 1))
    block = max(3, block | 1)
    mask = cv2.adaptiveThreshold(small, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV,
                                 block, settings.threshold_offset)
    # (pinholes are never candidates, and tracing them was most of the contour time)
    search_mask.fill_pinholes(mask)
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    empty = (np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, bool)) + ((np.zeros(0, bool),) if with_reserve else ())
    if hierarchy is None:
        return empty
    r_min = settings.min_radius_px / s
    r_max = settings.max_radius_px / s
    sh, sw = small.shape
    parents = hierarchy[0][:, 3]
    use_map = settings.radius_map is not None
    lengths = np.array(list(map(len, contours)))
    is_hole = parents >= 0
    lo = np.where(is_hole, r_min * CENTRE_RHO, r_min)
    hi = np.where(is_hole, r_max * CENTRE_RHO, r_max)
    # A closed contour of a blob of radius r has about 5.6 r boundary pixels; the smallest
    # white centre (far side of a tilted view, shrunk by the minimum image) has r >= 1.5.
    plausible = (lengths >= np.where(is_hole, 8, np.maximum(8, 3.0 * lo))) & (lengths <= 8.0 * hi)

    # The plausible contours' points one after another, for the compiled tests (which measure
    # boxes and areas first and fit ellipses only to the contours that pass).
    measured = np.flatnonzero(plausible)
    sizes = lengths[measured]
    starts = np.zeros(len(measured), np.int64)
    np.cumsum(sizes[:-1], out=starts[1:])
    points = (np.concatenate([contours[i] for i in measured]).reshape(-1, 2) if len(measured)
              else np.zeros((0, 2), np.int32))
    measured_hole = is_hole[measured]
    radius_map = settings.radius_map if use_map else np.ones((1, 1))
    radius_map = np.ascontiguousarray(radius_map, dtype=np.float64)
    centre_rho, landmark_scale = float(CENTRE_RHO), float(LANDMARK_SCALE)

    def fit(hole, discs):
        sel = np.flatnonzero(measured_hole == hole)
        return contour_measures.candidate_rows(
            points, starts[sel], sizes[sel], measured[sel].astype(np.int64), hole,
            float(r_min * CENTRE_RHO if hole else r_min), float(r_max * CENTRE_RHO if hole else r_max), s, sw, sh,
            radius_map, float(settings.radius_map_step), use_map, discs, gray, _CENTRE_TEST_OFFSETS,
            float(settings.min_contrast), centre_rho, landmark_scale)

    discs = fit(False, np.zeros((0, 7)))
    holes = fit(True, discs if use_map else np.zeros((0, 7)))
    # The quick ring test of both kinds at once (the disc list used above has not had it: a
    # disc that fails it still marks the code sectors around its centre as such).
    if len(discs) or len(holes):
        both = np.vstack([discs, holes])
        passed = contour_measures.rings_look_right(mask, both, _HOLE_RING_RHOS, _DISC_RING_RHOS, _RING_DIRECTIONS)
        discs, holes = discs[passed[:len(discs)]], holes[passed[len(discs):]]
    # (white code sectors also pass as round holes; the edge fit and the decoding reject them)
    if use_map and len(discs) and len(holes):
        # (Only with a calibration: then the size test has dropped robot tops whose visible
        # side shifts the blob's centre from the marker's.)
        # White holes inside a disc candidate but away from its centre are code sectors: of a
        # landmark or robot marker found whole, or of a marker merged with its robot's top
        # (the card is centred on the robot, so the white centre stays at the blob's centre).
        # A hole at a disc's centre is kept even when it could be that disc's own white centre:
        # a 70 mm robot top and an 80 mm landmark card look alike here; the duplicate is merged
        # after decoding.
        # A disc of the robot marker's own size is neither a robot top nor a landmark card: the
        # hole at its centre is its white centre, a duplicate not worth refining twice.
        marker_sized = np.abs(np.maximum(discs[:, 2], discs[:, 3]) * s
                              / settings.expected_radii(discs[:, 0] * s, discs[:, 1] * s) - 1.0) < 0.15
        holes = holes[contour_measures.holes_off_discs(holes, discs, marker_sized)]
    first = np.ones(len(discs) + len(holes), bool)
    if use_map and len(holes) > 1:
        radius = settings.expected_radii(holes[:, 0] * s, holes[:, 1] * s).astype(np.float64) / s
        first[len(discs):] = contour_measures.one_hole_per_marker(holes, radius)
    e = np.vstack([discs, holes])
    if not len(e):
        return empty
    centres = e[:, :2] * s + (s - 1) / 2.0 + np.array([ox, oy], float)
    shapes = geometry.shapes_from_axes(e[:, 2] * s, e[:, 3] * s, e[:, 4])
    if with_reserve:
        return centres, shapes, e[:, 5] > 0, ~first
    return centres, shapes, e[:, 5] > 0


#: How much darker than a white-centre peak its inner black ring must be all round, as a fraction
#: of the least marker contrast, for the peak to rank before the others in
#: :func:`find_bright_centres` (under blur 1.5 px at 720p the ring is 60-100 grey levels below the
#: centre; a white code sector has white neighbours).
RING_DROP_FRACTION = 0.25


#: Side of the window in which a white-centre peak must be the largest response, in expected
#: disc radii (at the search scale), and how far apart (expected disc radii) two peaks chosen
#: must be. See find_bright_centres.
BRIGHT_PEAK_WINDOW = 0.5
BRIGHT_PEAK_APART = 0.5
#: How far a white-centre peak of find_bright_centres must rise above its surround, as a share of
#: the least marker contrast: half of it, and a third when the frame's median expected disc
#: radius is under 12 px (searched at full resolution). On a 8-9 px disc under 1.5 px of blur at 40 % light the white
#: centre's box (2.5 px across) rises 6-9 grey levels above the surrounding square, whose
#: corners reach into the code ring, against the 7-11 that half the least contrast asks (640x480
#: hard: 13 of 14 robots that read at their true pose and had no candidate).
BRIGHT_PEAK_LEVEL = 0.5
BRIGHT_PEAK_LEVEL_SMALL = 0.33
#: How near a marker already found (expected disc radii) find_bright_centres drops a white-centre
#: peak (its card's margin, its code sectors, its robot's top; two robots' centres are >= 2.6
#: disc radii apart).
BRIGHT_PEAK_TAKEN = 2.3
#: How near a marker that the white-centre search found (expected disc radii) the localiser
#: does not retry a peak that gave no marker (Localiser._try_bright_centres): a peak this near
#: lies on that marker's card (its margin ends at 1.11 radii) or on its robot's top (1.3). No
#: other marker's centre does: two robots' are >= 2.6 radii apart, and a landmark's is as far
#: from a robot's in the arena, but nearer in the image where the raised marker's parallax
#: moves a robot towards a landmark at the edge of the view (2.3 radii was seen to lose a
#: landmark there).
BRIGHT_RETRY_TAKEN = 1.5
#: How near a landmark (expected robot disc radii) find_bright_centres drops every white-centre
#: peak (``landmarks``), and how near it drops those that no dark inner ring surrounds: a
#: landmark's card is the robot marker's drawing scaled by 80/60, so its white parts (the ring
#: about its black dot, its white code cells, its margin) reach 1.48 robot disc radii from its
#: centre, and each peaks; under blur its margin still peaks out to 1.8 radii, never ringed (11
#: of 402 peaks at 1.5-1.8 radii at 640x480 hard). A robot's centre is never on the card, but
#: comes as near as 1.63 radii in the image, where the raised marker's parallax moves it towards
#: a landmark at the edge of the view; its white centre is ringed.
LANDMARK_PEAK_TAKEN = 1.5
LANDMARK_UNRINGED_TAKEN = BRIGHT_PEAK_TAKEN


_EMPTY_POINTS = np.zeros((0, 2))


#: Largest half side (px) of the surround's box that :func:`find_bright_centres` takes from an
#: integral image (:func:`contour_measures.centre_surround`, in float32: exact up to this
#: size, a disc of about 87 px radius at the search scale); OpenCV's box filters beyond it.
CENTRE_SURROUND_MAX_HALF = 40


#: Least median expected black-disc radius (px, full resolution) for the white-centre search
#: (:func:`find_bright_centres`) to run at half resolution: its white centre then stays >= 2 px
#: across there.
BRIGHT_HALF_SCALE_MIN_RADIUS_PX = 12.0


def bright_search_scale(settings: DetectorSettings) -> int:
    """Downscale factor (1 or 2) of :func:`find_bright_centres`' search image: 2 (an area
    mean, never the minimum, which would darken the centre) when the frame's median expected
    disc radius (``settings.radius_map``, which must be set) is at least
    :data:`BRIGHT_HALF_SCALE_MIN_RADIUS_PX`."""
    return 2 if _median_radius(settings.radius_map) >= BRIGHT_HALF_SCALE_MIN_RADIUS_PX else 1


def find_bright_centres(gray: np.ndarray, settings: DetectorSettings, exclude: np.ndarray | None = None,
                        limit: int = 64, compiled: bool = True,
                        landmarks: np.ndarray | None = None, ringed_only: bool = False,
                        rows: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """White-centre candidates found by brightness alone: centres (K, 2), shapes (K, 3) px.

    The second way into a marker, for the cases where its black disc does not come out of the
    local threshold as a blob of its own: blur or a dark robot top washing out the card's thin
    white margin, so that the disc merges with the top and the robot's visible side. The white
    centre, a bright disc inside the inner black ring, stays the sharpest part of a marker. A
    centre-surround filter (mean of a box inside the white centre minus the mean of the
    surrounding square, which lies in the inner black ring) at the expected marker size peaks
    there; its local maxima above :data:`BRIGHT_PEAK_LEVEL` of the least marker contrast (a
    third, :data:`BRIGHT_PEAK_LEVEL_SMALL`, when the frame's median expected disc radius is under
    12 px) are returned, at most
    ``limit``, strongest first (those ringed by a dark inner ring before all others), none
    within BRIGHT_PEAK_TAKEN expected disc radii of a point of ``exclude`` (M, 2) (markers already
    found) or LANDMARK_PEAK_TAKEN of a point of ``landmarks`` (L, 2) (landmarks' centres, read or
    known from the calibration: an unread landmark's white parts give a dozen peaks, each of them
    otherwise tried as a robot), nor within LANDMARK_UNRINGED_TAKEN of one unless ringed by a dark
    inner ring. With ``ringed_only``, only the peaks that a dark inner ring surrounds, at the
    peak pixel or at its white centre's centroid (:func:`bright_centroids`; a large blurred
    marker's peak is up to a quarter of its radius off; one round of the centroid at full
    resolution, where the peak is at most about a pixel off: on 100 scenes of each 640x480
    condition every detection is the same as with three rounds, and 431 fewer peaks in 500
    frames are measured, at a third of the centroid's time): the box filter answers as well to the
    straight edge of a bright floor sheet or a lit patch of floor, which no ring surrounds, and
    those were most peaks of a frame (84 % at 640x480, against 7 markers in 5,600 on the
    independent frames that only an unringed peak led to). Needs ``settings.radius_map`` (a
    calibration).
    ``rows`` (top, bottom) px: only the peaks of that band of the frame's rows (at the search
    scale, the rows from ``top // s`` to ``bottom // s``, the last band to the frame's foot), the
    same peaks as the whole frame's there when ``limit`` leaves none out (the response is
    computed over the band and a margin that holds every window and neighbour a peak in the band
    is compared with). Bands that split the frame's rows between them split its peaks; a
    tracking localiser searches one band a frame (:meth:`Localiser._sweep_band`).
    ``compiled`` selects the peak selection's kernel (:func:`contour_measures.bright_peaks`)
    or its NumPy reference (``_bright_peaks_numpy``); both give the same result.
    """
    if settings.radius_map is None:
        return np.zeros((0, 2)), np.zeros((0, 3))
    radius = _median_radius(settings.radius_map)
    s = bright_search_scale(settings)
    small = gray if s == 1 else cv2.resize(gray, (gray.shape[1] // s, gray.shape[0] // s), interpolation=cv2.INTER_AREA)
    r = radius / s
    inner = max(1, int(round(0.2 * r)))  # half side of a box inside the white centre (0.3 r)
    outer = max(inner + 1, int(round(0.46 * r)))  # half side of a box inside the inner ring (0.48 r)
    a_in, a_out = (2 * inner + 1) ** 2, (2 * outer + 1) ** 2
    # centre mean minus the mean of the square ring around it is a_out / (a_out - a_in) times
    # the difference of the two box means (uint8, saturating at 0: only bright centres count)
    # (a peak must rise BRIGHT_PEAK_LEVEL of the least contrast above its surround; less for
    # small markers searched at full resolution: see BRIGHT_PEAK_LEVEL_SMALL)
    share = BRIGHT_PEAK_LEVEL if s > 1 else BRIGHT_PEAK_LEVEL_SMALL
    level = int(np.ceil(settings.min_contrast * share * (a_out - a_in) / a_out))
    size = max(3, int(round(BRIGHT_PEAK_WINDOW * r)) | 1)
    border = int(np.ceil(1.1 * r)) + 1
    exclude = _EMPTY_POINTS if exclude is None else np.asarray(exclude, dtype=np.float64).reshape(-1, 2)
    landmarks = _EMPTY_POINTS if landmarks is None else np.asarray(landmarks, dtype=np.float64).reshape(-1, 2)
    m = len(exclude)
    points = np.empty((m + len(landmarks), 2))
    points[:m], points[m:] = exclude, landmarks
    factors, unringed = np.empty(len(points)), np.zeros(len(points))
    factors[:m], factors[m:], unringed[m:] = BRIGHT_PEAK_TAKEN, LANDMARK_PEAK_TAKEN, LANDMARK_UNRINGED_TAKEN
    exclude = points
    # (around a marker found, its card's white margin and the floor beside a dark robot also
    # peak; two robots' centres are >= 2.6 disc radii apart, a landmark's card is 1.5 robot
    # disc radii wide. The markers found are masked out before the strongest peaks are
    # chosen: with a hundred robots, theirs would otherwise be all the strongest.)
    args = (size, border, s, np.ascontiguousarray(settings.radius_map, dtype=np.float64),
            float(settings.radius_map_step), exclude, factors, unringed, BRIGHT_PEAK_APART, int(limit), gray,
            _INNER_RING_MID, RING_DROP_FRACTION * float(settings.min_contrast))
    h = small.shape[0]
    top, bottom, p0, p1, a0, a1 = 0, h, 0, h, 0, h
    if rows is not None:
        top, bottom = _band_at_scale(rows, s, gray.shape[0])
        # (a peak's nearest stronger one may lie outside the band, up to BRIGHT_PEAK_APART radii
        # off; the response there needs its boxes, and the local-maximum test its window)
        reach = int(np.ceil(BRIGHT_PEAK_APART * float(np.max(settings.radius_map)) / s)) + 1
        a0, a1 = max(0, top - reach), min(h, bottom + reach)
        margin = size // 2 + 2 * outer + 2
        p0, p1 = max(0, a0 - margin), min(h, a1 + margin)
    part = small[p0:p1]
    if compiled and outer <= CENTRE_SURROUND_MAX_HALF:
        # (the same response from one integral image, in about half the time of the two box
        # filters)
        integral = cv2.integral(cv2.copyMakeBorder(part, outer, outer, outer, outer, cv2.BORDER_REFLECT_101))
        response = np.empty(small.shape, np.uint8) if rows is None else np.zeros(small.shape, np.uint8)
        contour_measures.centre_surround(integral, outer, inner, outer, response[p0:p1])
    else:
        response = np.zeros(small.shape, np.uint8)
        response[p0:p1] = cv2.subtract(cv2.blur(part, (2 * inner + 1, 2 * inner + 1)),
                                       cv2.blur(part, (2 * outer + 1, 2 * outer + 1)))
    if not compiled:
        centres, expected, ringed = _bright_peaks_numpy(response, level, *args)
    else:
        # (every pixel above the level: the kernel tests each against its four neighbours, then
        # its window, faster than a dilation of the whole response)
        above = cv2.findNonZero(cv2.compare(response[a0:a1], level, cv2.CMP_GT))
        if above is None:
            return np.zeros((0, 2)), np.zeros((0, 3))
        above = above.reshape(-1, 2)
        if a0:
            above = above + np.array([0, a0], above.dtype)
        centres, expected, ringed = contour_measures.bright_peaks(response, above, *args)
    if rows is not None and len(centres):
        inside = in_band(centres, rows, s, gray.shape[0])
        centres, expected, ringed = centres[inside], expected[inside], ringed[inside]
    if ringed_only and len(centres):
        drop = RING_DROP_FRACTION * float(settings.min_contrast)
        unringed = np.flatnonzero(~ringed)
        if len(unringed):
            at = bright_centroids(gray, centres[unringed], expected[unringed], rounds=1 if s == 1 else 3)
            ringed[unringed] = contour_measures.inner_ring_dark(gray, at[:, 0].copy(), at[:, 1].copy(),
                                                                expected[unringed], _INNER_RING_MID, drop)
        centres, expected = centres[ringed], expected[ringed]
    r_centre = CENTRE_RHO * expected
    return centres, geometry.circle_shapes(r_centre)


def _band_at_scale(rows: tuple[int, int], scale: int, height: int) -> tuple[int, int]:
    """The rows (top, bottom) of the search image at ``scale`` that the band ``rows`` (top,
    bottom) px of a frame ``height`` px high covers (the last band to the image's foot)."""
    h = height // scale
    top = min(h, max(0, int(rows[0]) // scale))
    bottom = h if int(rows[1]) >= height else min(h, max(top, int(rows[1]) // scale))
    return top, bottom


def in_band(points: np.ndarray, rows: tuple[int, int], scale: int, height: int) -> np.ndarray:
    """(K,) bool: which peaks ``points`` (K, 2) px, found at the search ``scale``
    (:func:`bright_search_scale`) in a frame ``height`` px high, :func:`find_bright_centres`
    gives for the band ``rows`` (top, bottom) px."""
    top, bottom = _band_at_scale(rows, scale, height)
    row = np.round((np.asarray(points, np.float64).reshape(-1, 2)[:, 1] - (scale - 1) / 2.0) / scale)
    return (row >= top) & (row < bottom)


#: Sample grid of :func:`bright_centroids` (P, 2), in units of the black disc's radius: the
#: points of a 0.075-spaced square grid within 1.5 white-centre radii (the centre and the
#: inner side of the inner black ring, so that the weights fall to 0 on both sides of the edge;
#: 0.75-1.1 px apart at the disc radii that need it).
_CENTROID_GRID = (lambda g: g[np.hypot(g[:, 0], g[:, 1]) <= 1.5 * CENTRE_RHO])(
    np.stack(np.meshgrid(np.arange(-6, 7) * 0.075, np.arange(-6, 7) * 0.075), axis=-1).reshape(-1, 2))


def bright_centroids(gray: np.ndarray, centres: np.ndarray, radii: np.ndarray, rounds: int = 3,
                     compiled: bool = True) -> np.ndarray:
    """Sub-pixel white-centre positions (K, 2) px from peaks ``centres`` (K, 2) of markers of
    expected black-disc radius ``radii`` (K,) px.

    :func:`find_bright_centres` gives the peak pixel of a box filter, at the search scale: on a
    small blurred marker (disc radius 8-11 px) it is up to 0.9 px, a tenth of the radius, off
    the centre, enough for the edge fit started from there to settle on the code ring in about
    a third of the markers. The centroid of the grey values above their mean, within 1.5
    white-centre radii (the centre and the inner ring's inner half), is the bright centre's
    middle; a few rounds bring it there.
    ``compiled`` selects the kernel (:func:`contour_measures.bright_centroids`) or this NumPy
    reference; both give the same result.
    """
    q = np.asarray(centres, np.float64).copy()
    if not len(q):
        return q
    if compiled:
        return contour_measures.bright_centroids(gray, np.ascontiguousarray(q[:, 0]), np.ascontiguousarray(q[:, 1]),
                                                 np.ascontiguousarray(radii, dtype=np.float64), _CENTROID_GRID,
                                                 int(rounds))
    grid = _CENTROID_GRID[None, :, :] * np.asarray(radii, np.float64)[:, None, None]  # (K, P, 2)
    for _ in range(rounds):
        pts = q[:, None, :] + grid
        v = sample(gray, pts.astype(np.float32))
        w = np.maximum(v - v.mean(axis=1, keepdims=True), 0.0)
        total = w.sum(axis=1)
        ok = total > 0
        q[ok] = (w[ok, :, None] * pts[ok]).sum(axis=1) / total[ok, None]
    return q


#: :func:`ring_centres`: the pattern's bands (inner and outer radius in disc radii, sign): the
#: white centre, the inner black ring, the outer black ring (the code ring, whose cells differ
#: by code, is left out); the radial and angular spacing of the sample points (px); the reach of
#: the search about the start (px) and its steps (px): a climb on the first, then one 3 x 3 grid
#: of each of the others.
RING_TEMPLATE_BANDS = np.array([(0.0, CENTRE_RHO, 1.0), (CENTRE_RHO, INNER_RING_RHO, -1.0), (CODE_OUTER_RHO, 1.0, -1.0)])
RING_TEMPLATE_SPACING = 0.5
RING_TEMPLATE_REACH = 1.5
RING_TEMPLATE_STEPS = np.array([0.5, 0.25, 0.125])


def ring_centres(gray: np.ndarray, starts: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Centres (K, 2) px of small robot markers near ``starts`` (K, 2) px, of expected black-disc
    radius ``radii`` (K,) px: where the grey of the white centre less that of the two black
    rings, each ring averaged over its area, is largest. From the start a climb on a 3 x 3 grid
    of RING_TEMPLATE_STEPS[0] px (within RING_TEMPLATE_REACH px of the start, on a template of
    points twice as far apart), then one 3 x 3 grid of each finer step
    (:func:`marker_measurement.ring_centres`, compiled).

    On a small marker under blur (disc radius 8-10 px, blur 1.5 px, 640x480) the white centre is
    2.5-3 px in radius: the peak pixel of :func:`find_bright_centres` is 0.3-1.3 px off its
    middle (median 0.9 px) and :func:`bright_centroids` no nearer, while the white centre's own
    edge gives a step on only part of its rays, so that an edge fit started there stays where it
    started. The rings' template uses every pixel of the three bands and no code cell: on the
    once-missed markers of the 640x480 hard condition it lands a median 0.17 px from the true
    centre (98 % within 0.5 px).
    """
    return marker_measurement.ring_centres(
        np.ascontiguousarray(gray), np.ascontiguousarray(starts, dtype=np.float64).reshape(-1, 2),
        np.ascontiguousarray(radii, dtype=np.float64), RING_TEMPLATE_BANDS, RING_TEMPLATE_SPACING,
        RING_TEMPLATE_REACH, RING_TEMPLATE_STEPS)


#: How much brighter than its neighbourhood the card's white margin must be in
#: :func:`find_card_candidates` (grey levels): lower than the dark threshold's offset, since the
#: margin is thin and blur takes half its contrast; 5-12 find the same landmarks.
CARD_THRESHOLD_OFFSET = 8.0


def find_card_candidates(gray: np.ndarray, settings: DetectorSettings, min_radius_px: float | None = None,
                         max_radius_px: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Black-disc candidates found through the card's white margin: centres (K, 2), shapes (K, 3) px.

    The third way into a marker, for a small or blurred view where the outer black ring (4.5 mm
    of a robot marker's 27 mm radius, 1.6-2 px at 640x480) is blurred with the white margin
    outside it and the white code sectors inside until it is no darker than the floor: the
    dark threshold then gives no disc blob, only the black code sectors. The white margin
    around the disc stays the brightest ring of the card, brighter than the floor and than
    the washed-out ring, so a threshold of the bright parts (``CARD_THRESHOLD_OFFSET`` above
    the local mean) makes it a closed bright ring whose hole is the black disc. Holes of
    bright regions that are filled ellipses of a plausible radius (``min_radius_px`` to
    ``max_radius_px``, default the settings'), away from the image border, are returned as
    disc candidates (``from_centre`` False); the edge fit and the decoding then test them as
    any other.
    """
    r_lo = settings.min_radius_px if min_radius_px is None else min_radius_px
    r_hi = settings.max_radius_px if max_radius_px is None else max_radius_px
    height, width = gray.shape
    block = max(3, (settings.threshold_block or int(min(61, 2 * r_hi + 1))) | 1)
    mask = cv2.adaptiveThreshold(gray, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, block,
                                 -CARD_THRESHOLD_OFFSET)
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    none = (np.zeros((0, 2)), np.zeros((0, 3)))
    if hierarchy is None:
        return none
    lengths = np.array(list(map(len, contours)))
    # holes only (the disc inside the margin), with about 2 pi r boundary pixels
    keep = np.flatnonzero((hierarchy[0][:, 3] >= 0) & (lengths >= max(12, 4.0 * r_lo)) & (lengths <= 8.0 * r_hi))
    if not len(keep):
        return none
    chosen = [contours[i] for i in keep]
    x, y, w, h, areas = _contour_boxes_and_areas(chosen)
    cx, cy, ea, eb, angle = _fit_contour_ellipses(chosen)
    major, minor = 0.5 * np.maximum(ea, eb), 0.5 * np.minimum(ea, eb)
    ok = (minor >= r_lo) & (major <= r_hi) & (minor >= 0.5 * major)
    # a filled ellipse (not a crescent or a blob with bays), clear of the image border
    ok &= np.abs(areas / np.maximum(np.pi * major * minor, 1e-9) - 1.0) < 0.2
    ok &= (x >= 2) & (y >= 2) & (x + w <= width - 2) & (y + h <= height - 2)
    if not ok.any():
        return none
    # (the hole's boundary pixels are the margin's, half a pixel outside the disc)
    a, b = np.maximum(ea[ok] * 0.5 - 0.5, 1.0), np.maximum(eb[ok] * 0.5 - 0.5, 1.0)
    return np.column_stack([cx[ok], cy[ok]]), geometry.shapes_from_axes(a, b, np.radians(angle[ok]))


#: The last radius maps (the objects themselves), each with its median and its 10th
#: percentile as one tuple (appended whole and dropped oldest first, never reordered, so that
#: localisers on two threads never pair one map with another's figures).
_STATS_OF_MAP: list = []  # (radius_map, median, 10th percentile), the oldest first
_STATS_KEPT = 32


def _map_stats(radius_map: np.ndarray) -> tuple[float, float]:
    """Median and 10th percentile of a radius map (px), computed again only for a map object
    not among the last :data:`_STATS_KEPT` (a median of the map costs as much as the rest of
    the white-centre search's bookkeeping; maps are not changed in place; several localisers,
    one per camera or scene, each keep their own)."""
    for known, median, low in list(_STATS_OF_MAP):
        if known is radius_map:
            return median, low
    median, low = (float(v) for v in np.percentile(radius_map, [50.0, 10.0]))
    _STATS_OF_MAP.append((radius_map, median, low))
    if len(_STATS_OF_MAP) > _STATS_KEPT:
        del _STATS_OF_MAP[:-_STATS_KEPT]
    return median, low


def _median_radius(radius_map: np.ndarray) -> float:
    """Median of a radius map (px) (see :func:`_map_stats`)."""
    return _map_stats(radius_map)[0]


#: Least expected black-disc radius (px, full resolution) for the candidate search to run at
#: half resolution. The white centre's radius is 0.30 of the disc's, and a hole must keep
#: about 2 px of radius in the half-resolution minimum image (which thins it by half a
#: pixel) for its contour to pass the candidate tests: 13 px. Below it (640x480, 960x540, or
#: a high camera) the search runs at full resolution.
HALF_SCALE_MIN_RADIUS_PX = 13.0


def search_scale(settings: DetectorSettings) -> int:
    """Downscale factor (1 or 2) of the candidate search image, from the marker's expected size.

    ``settings.downscale`` when set; else 2 when nine tenths of the image expect a robot
    marker's black disc of at least ``HALF_SCALE_MIN_RADIUS_PX`` (the radius map of a
    calibration), or, without a map, when even the smallest accepted disc
    (``settings.min_radius_px``) is that large; else 1. (The image width says nothing about
    the marker size: a 960x540 camera over a 1 m arena sees 11 px discs, which half
    resolution loses.)
    """
    if settings.downscale:
        return int(settings.downscale)
    if settings.radius_map is not None:
        smallest = _map_stats(settings.radius_map)[1]
    else:
        smallest = settings.min_radius_px
    return 2 if smallest >= HALF_SCALE_MIN_RADIUS_PX else 1


def _bright_peaks_numpy(response, level, size, border, s, radius_map, step, exclude, exclude_factors,
                        unringed_factors, close_factor, limit, gray, ring_rho, ring_drop):
    """NumPy and OpenCV reference of :func:`contour_measures.bright_peaks`: centres (K, 2), radii (K,),
    ringed (K,)."""
    peaks = cv2.compare(response, cv2.dilate(response, np.ones((size, size), np.uint8)), cv2.CMP_GE)
    peaks &= cv2.compare(response, level, cv2.CMP_GT)
    peaks[:border], peaks[-border:], peaks[:, :border], peaks[:, -border:] = 0, 0, 0, 0
    points = cv2.findNonZero(peaks)
    if points is None:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool)
    points = points.reshape(-1, 2)
    centres = points.astype(np.float64) * s + (s - 1) / 2.0
    gh, gw = radius_map.shape
    j = np.minimum(np.maximum(np.floor(centres[:, 0] / step).astype(int), 0), gw - 1)
    i = np.minimum(np.maximum(np.floor(centres[:, 1] / step).astype(int), 0), gh - 1)
    expected = radius_map[i, j]
    keep = np.ones(len(centres), bool)
    ringed_only = np.zeros(len(centres), bool)
    if len(exclude):
        d = np.sqrt(((centres[:, None, :] - exclude[None, :, :]) ** 2).sum(axis=2))
        keep &= ~(d < np.asarray(exclude_factors)[None, :] * expected[:, None]).any(axis=1)
        ringed_only = (d < np.maximum(unringed_factors, exclude_factors)[None, :] * expected[:, None]).any(axis=1)
    ringed = contour_measures.inner_ring_dark(gray, centres[:, 0].copy(), centres[:, 1].copy(),
                                              expected.astype(np.float64), ring_rho, ring_drop)
    keep &= ringed | ~ringed_only
    strength = response[points[:, 1], points[:, 0]].astype(np.int64)[keep]
    centres, expected = centres[keep], expected[keep]
    # (peaks ringed by a dark inner ring first)
    ringed = ringed[keep]
    strength += 1024 * ringed
    order = np.argsort(-strength, kind="stable")
    centres, expected, ringed = centres[order], expected[order], ringed[order]
    # strongest first, none within close_factor disc radii of a stronger one (plateaus of equal values)
    close = np.sqrt(((centres[:, None, :] - centres[None, :, :]) ** 2).sum(axis=2)) < close_factor * expected[:, None]
    chosen = np.zeros(len(centres), bool)
    free = np.ones(len(centres), bool)
    for a in range(len(centres)):
        if chosen.sum() == limit:
            break
        if free[a]:
            chosen[a] = True
            free &= ~close[a]
    return centres[chosen], expected[chosen], ringed[chosen]


def _one_hole_per_marker(holes: np.ndarray, s: int, settings: DetectorSettings) -> np.ndarray:
    """(K,) bool: of white-hole candidates closer together than one marker allows, the one
    that looks most like a white centre (the others are most likely code sectors of it).

    Two markers' centres are at least two card radii apart, so holes within 0.75 black-disc
    radii belong to one marker. A white centre is round and the largest white part inside
    the rings; a code sector is an annular piece, and the minimum image thins it. The score
    is the hole's area times its roundness; the holes not chosen are kept in reserve.
    """
    r = settings.expected_radii(holes[:, 0] * s, holes[:, 1] * s) / s
    d = np.hypot(holes[:, None, 0] - holes[None, :, 0], holes[:, None, 1] - holes[None, :, 1])
    close = d < 0.75 * np.maximum(r[:, None], r[None, :])
    np.fill_diagonal(close, False)
    if not close.any():
        return np.ones(len(holes), bool)
    major, minor = np.maximum(holes[:, 2], holes[:, 3]), np.minimum(holes[:, 2], holes[:, 3])
    score = minor * minor * minor / major
    order = np.arange(len(holes))
    better = (score[None, :] > score[:, None]) | ((score[None, :] == score[:, None]) & (order[None, :] < order[:, None]))
    return ~(close & better).any(axis=1)


def _fit_contour_ellipses(contours: list) -> tuple[np.ndarray, ...]:
    """Least-squares ellipses of K contours at once: centres cx, cy, full axes ea, eb, angle (deg), each (K,).

    One batched fit (:func:`testbed.vision.geometry.fit_ellipses_ragged`) instead of one
    ``cv2.fitEllipse`` call per contour. A degenerate fit gets zero axes (rejected by the
    callers' size tests).
    """
    lengths = np.array([len(c) for c in contours])
    pts = np.concatenate(contours).reshape(-1, 2).astype(np.float64)
    centres, shapes, valid = geometry.fit_ellipses_ragged(pts, lengths)
    a, b, d = shapes.T
    # semi-axes are the eigenvalues of the symmetric shape matrix
    mean, spread = 0.5 * (a + d), np.hypot(0.5 * (a - d), b)
    major, minor = np.where(valid, mean + spread, 0.0), np.where(valid, mean - spread, 0.0)
    angle = np.degrees(0.5 * np.arctan2(2 * b, a - d))
    return centres[:, 0], centres[:, 1], 2 * major, 2 * minor, angle


def _contour_boxes_and_areas(contours: list) -> tuple[np.ndarray, ...]:
    """Bounding boxes x, y, w, h and polygon areas (K,) of K contours, in a few array operations.

    The same values as ``cv2.boundingRect`` and ``cv2.contourArea`` per contour, without one
    OpenCV call per contour (the call overhead, not the pixels, is the cost).
    """
    lengths = np.array([len(c) for c in contours])
    pts = np.concatenate(contours).reshape(-1, 2).astype(np.float64)
    starts = np.zeros(len(lengths), np.intp)
    np.cumsum(lengths[:-1], out=starts[1:])
    px, py = pts[:, 0], pts[:, 1]
    x0, y0 = np.minimum.reduceat(px, starts), np.minimum.reduceat(py, starts)
    x1, y1 = np.maximum.reduceat(px, starts), np.maximum.reduceat(py, starts)
    # shoelace formula, each contour closed onto its own first point
    following = np.arange(1, len(px) + 1)
    following[starts + lengths - 1] = starts
    cross = px * py[following] - px[following] * py
    areas = 0.5 * np.abs(np.add.reduceat(cross, starts))
    return x0, y0, x1 - x0 + 1, y1 - y0 + 1, areas


#: Test points of :func:`_centre_rings_full` around a white centre, (3, 16, 2) in units of the
#: black disc's radius: two circles in the inner black ring and one in the white centre.
_CENTRE_TEST_OFFSETS = (np.array([CENTRE_RHO + 0.25 * (INNER_RING_RHO - CENTRE_RHO),
                                  CENTRE_RHO + 0.75 * (INNER_RING_RHO - CENTRE_RHO), 0.4 * CENTRE_RHO])[:, None, None]
                        * np.stack([np.cos(np.arange(16) * (np.pi / 8)), np.sin(np.arange(16) * (np.pi / 8))], axis=-1))


def _centre_rings_full(gray: np.ndarray, holes: np.ndarray, s: int, settings: DetectorSettings) -> np.ndarray:
    """(K,) bool: white centre candidates (search-scale rows) that look like a robot marker's.

    Around a robot marker's white centre, on two circles inside the inner black ring at the
    radii the calibration predicts, the image is dark all round, and light near the middle.
    This rejects noise and most holes that are not markers; a white code sector often passes
    and is rejected by the edge fit or the decoding. (A landmark is found by its disc: it does
    not sit inside a robot top.)
    """
    cx = holes[:, 0] * s + (s - 1) / 2.0
    cy = holes[:, 1] * s + (s - 1) / 2.0
    r = settings.expected_radii(cx, cy)
    pts = np.empty((len(cx), 3, 16, 2), np.float32)
    pts[..., 0] = cx[:, None, None] + r[:, None, None] * _CENTRE_TEST_OFFSETS[..., 0]
    pts[..., 1] = cy[:, None, None] + r[:, None, None] * _CENTRE_TEST_OFFSETS[..., 1]
    values = sample(gray, pts)
    white = np.partition(values[:, 2], (7, 8), axis=1)[:, 7:9].mean(axis=1)  # median of 16
    level = white - 0.5 * settings.min_contrast
    dark = (values[:, :2] < level[:, None, None]).mean(axis=2).min(axis=1)
    return (dark >= 0.93) & ((values[:, 2] > level[:, None]).mean(axis=1) >= 0.6)


def _centre_rings_compiled(gray, bx, by, s, settings):
    """:func:`_centre_rings_full` of search-scale centres bx, by (K,), compiled."""
    cx = bx * s + (s - 1) / 2.0
    cy = by * s + (s - 1) / 2.0
    return contour_measures.centre_rings_full(gray, cx, cy, settings.expected_radii(cx, cy).astype(np.float64),
                                              _CENTRE_TEST_OFFSETS, float(settings.min_contrast))


_RING_DIRECTIONS = np.column_stack([np.cos(np.arange(16) * np.pi / 8 + 0.2),
                                    np.sin(np.arange(16) * np.pi / 8 + 0.2)])


_INNER_RING_MID = 0.5 * (CENTRE_RHO + INNER_RING_RHO)
#: Radii (pattern units, black disc = 1) of the five circles of the quick ring test, for holes
#: (in units of the white centre's radius) and for discs.
_HOLE_RING_RHOS = np.array([0.85 * _INNER_RING_MID, _INNER_RING_MID, 1.15 * _INNER_RING_MID, 0.4 * CENTRE_RHO,
                            0.4 * CENTRE_RHO]) / CENTRE_RHO
_DISC_RING_RHOS = np.array([_INNER_RING_MID, _INNER_RING_MID, _INNER_RING_MID, 0.5 * (CODE_OUTER_RHO + 1.0),
                            0.5 * (CODE_OUTER_RHO + 1.0)])


def _rings_look_right(mask: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Quick test on the search mask (255 = dark) of candidate rows [cx, cy, a, b, angle, is_hole, ...].

    A marker's inner and outer black rings must be dark all round, its white centre light.
    White centre candidates: the inner ring is tested on a band of three radii (its place is
    known only to a pixel from a few-pixel hole), and the middle must be light; the outer ring
    is too far out to place from so small a hole. Discs: their outline gives their size well,
    so the inner ring is tested at one radius (a robot top merged with its marker, a dark disc
    1.3 times the marker's, puts that radius on the code ring and fails) and the outer ring too;
    a landmark's centre dot makes a light test meaningless for discs.
    """
    shapes = geometry.shapes_from_axes(e[:, 2], e[:, 3], e[:, 4])
    hole = e[:, 5] > 0
    rhos = np.where(hole[:, None], _HOLE_RING_RHOS[None, :], _DISC_RING_RHOS[None, :])  # (K, 5)
    d = _RING_DIRECTIONS
    sa, sb, sd = shapes[:, 0:1, None], shapes[:, 1:2, None], shapes[:, 2:3, None]
    r = rhos[:, :, None]
    h, w = mask.shape
    cols = np.minimum(np.maximum(np.rint(e[:, 0:1, None] + r * (sa * d[:, 0] + sb * d[:, 1])).astype(np.intp), 0), w - 1)
    rows = np.minimum(np.maximum(np.rint(e[:, 1:2, None] + r * (sb * d[:, 0] + sd * d[:, 1])).astype(np.intp), 0), h - 1)
    dark = mask[rows, cols] > 0  # (K, 5, 16)
    inner_ok = dark[:, :3].any(axis=1).mean(axis=1) >= 0.85
    fifth = dark[:, 3].mean(axis=1)
    ok = inner_ok & np.where(hole, (1.0 - fifth) >= 0.5, fifth >= 0.85)
    return ok


# ----------------------------------------------------------------------------- sampling
def sample(gray: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear grey values (...,) at pixel coordinates (..., 2); 0 outside the image."""
    shape = points.shape[:-1]
    if points.size == 0:
        return np.zeros(shape)
    # The points themselves are the remap's map (rows x last axis), without a copy when they
    # are float32 already; a map side is limited to 32767.
    maps = points.reshape(-1, shape[-1] if len(shape) > 1 else 1, 2)
    if maps.shape[0] >= 32767 or maps.shape[1] >= 32767:
        n = maps.shape[0] * maps.shape[1]
        rows = -(-n // 1024)
        pad = np.full((rows * 1024, 2), -10.0, np.float32)
        pad[:n] = maps.reshape(-1, 2)
        maps = pad.reshape(rows, 1024, 2)
    elif maps.dtype != np.float32:
        maps = maps.astype(np.float32)
    values = cv2.remap(gray, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return values.reshape(-1)[:int(np.prod(shape))].astype(np.float64).reshape(shape)


_STEP_FRACTIONS = {}


# ----------------------------------------------------------------------------- stage 2
@dataclass
class EdgeFit:
    """Sub-pixel edges of M candidates.

    Attributes:
        outer, inner: edge points (M, P, 2) px (distorted image) of the black disc's outline
            and of the white centre's outline.
        outer_w, inner_w: their weights (M, P); 0 for rejected points.
        centres, shapes: the fitted outer ellipses ((M, 2), (M, 3)).
        valid: (M,) bool; rms: outer edge RMS residual (M,) px.
        outer_g, inner_g: (M, P) grey values of each edge point's neighbouring code cell
            (marker_measurement.OUTER_NEIGHBOUR_RHO, INNER_NEIGHBOUR_RHO), for the plane fit
            (geometry.fit_concentric_circles_joined).
    """

    outer: np.ndarray
    outer_w: np.ndarray
    inner: np.ndarray
    inner_w: np.ndarray
    centres: np.ndarray
    shapes: np.ndarray
    valid: np.ndarray
    rms: np.ndarray
    outer_g: np.ndarray
    inner_g: np.ndarray

    FIELDS = ("outer", "outer_w", "inner", "inner_w", "centres", "shapes", "valid", "rms", "outer_g", "inner_g")

    def take(self, keep: np.ndarray) -> "EdgeFit":
        return EdgeFit(*(getattr(self, f)[keep] for f in self.FIELDS))


def _edge_round(gray, centres, shapes, ux, uy, half_widths, polarity, min_step, steps=9):
    """Edge points x, y (M, P) and weights (M, P) along ellipse normals (one refinement round).

    half_widths (M,) px: the search window on each side of the current ellipse; polarity +1
    (dark inside) or -1 (light inside), one for all or (M,).
    """
    x, y, nx, ny = geometry.ellipse_points(centres, shapes, ux, uy)
    fractions = _STEP_FRACTIONS.get(steps)
    if fractions is None:
        f = np.linspace(-1.0, 1.0, steps)
        fractions = _STEP_FRACTIONS.setdefault(steps, (f[None, :], 0.5 * (f[1:] + f[:-1])))
    offsets = fractions[0] * half_widths[:, None]  # (M, S)
    pts = np.empty(x.shape + (steps, 2), np.float32)
    pts[..., 0] = x[..., None] + offsets[:, None, :] * nx[..., None]
    pts[..., 1] = y[..., None] + offsets[:, None, :] * ny[..., None]
    profile = sample(gray, pts)
    g = profile[..., 1:] - profile[..., :-1]
    if np.ndim(polarity):
        g *= np.asarray(polarity)[:, None, None]
    elif polarity < 0:
        g = -g
    np.maximum(g, 0.0, out=g)
    g2 = g * g
    # centroid of g^2 over the sample midpoints, in units of the half width
    shift = (g2 * fractions[1]).sum(axis=2) * (half_widths[:, None] / np.maximum(g2.sum(axis=2), 1e-12))
    weights = (g.sum(axis=2) > min_step).astype(float)  # the step height across the window
    return x + shift * nx, y + shift * ny, weights


def _drop_outliers(residuals, weights):
    """Zero the weights of edge points far from the fit (more than 3 RMS and 0.3 px)."""
    w_sum = np.maximum(weights.sum(axis=1), 1.0)
    rms = np.sqrt((residuals * residuals * weights).sum(axis=1) / w_sum)
    limit = np.maximum(3.0 * rms, 0.3)
    return weights * (np.abs(residuals) <= limit[:, None])


def _fit_round(gray, centres, shapes, ux, uy, half_widths, polarity, min_step, min_count, steps):
    """One round of edge location and ellipse fit: points (M, P, 2), weights, centres, shapes, ok."""
    x, y, w = _edge_round(gray, centres, shapes, ux, uy, half_widths, polarity, min_step, steps)
    w = _drop_outliers(geometry.radial_residuals(centres, shapes, x, y), w)
    new_c, new_s, ok = geometry.fit_ellipses(x, y, w)
    ok &= w.sum(axis=1) >= min_count
    centres = np.where(ok[:, None], new_c, centres)
    shapes = np.where(ok[:, None], new_s, shapes)
    return x, y, w, centres, shapes, ok


def refine_edges(gray: np.ndarray, centres: np.ndarray, shapes: np.ndarray, settings: DetectorSettings,
                 from_centre: np.ndarray | None = None, wide_first: bool = False,
                 final_fit: bool = True) -> EdgeFit:
    """Sub-pixel outer and inner edges of candidates with approximate ellipses ((M, 2), (M, 3)).

    ``from_centre`` (M,) marks candidates whose ellipse is the white centre's rather than the
    black disc's: their inner edge is located first and scaled out to start the outer edge.
    ``wide_first`` widens the first search window (for predicted ellipses while tracking).
    ``final_fit`` False keeps the ellipses of the first pass (a tenth of a pixel from the
    final ones) and skips the last ellipse fit: for callers that fit the edge points
    themselves on the marker plane.

    Two sampling passes for all candidates at once: a first outer edge and ellipse fit, then
    the narrow outer edge and the inner edge together in one pass around that ellipse.
    """
    p = settings.rays
    angles = np.arange(p) * (2 * np.pi / p)
    ux, uy = np.cos(angles), np.sin(angles)
    min_step = 0.5 * settings.min_contrast
    # Windows stay clear of neighbouring edges of the same polarity: the code ring's inner
    # edge is (INNER_RING_RHO - CENTRE_RHO) R from the white centre's edge.
    inner_limit = 0.45 * (INNER_RING_RHO - CENTRE_RHO)
    m = len(centres)
    ok = np.ones(m, bool)
    wide = bool(wide_first)
    if from_centre is not None and from_centre.any():
        centres = centres.copy()
        shapes = shapes.copy()
        wide = np.full(m, wide)
        sel = np.flatnonzero(from_centre)
        c0, s0 = centres[sel], shapes[sel]
        size = geometry.shape_size(s0) / CENTRE_RHO
        _, _, _, c0, s0, ok0 = _fit_round(gray, c0, s0, ux, uy, np.minimum(2.0, inner_limit * size + 0.3),
                                          -1.0, min_step, 0.6 * p, 9)
        centres[sel], shapes[sel] = c0, s0 / CENTRE_RHO
        ok[sel] &= ok0
        wide[sel] = True
    size = geometry.shape_size(shapes)
    # Outer edge (black disc to white card); the card's own outer edge and the code ring's
    # outer edge have the other polarity and are ignored. Only the last round must succeed.
    hw = np.minimum(np.where(wide, 5.0, 3.0), np.where(wide, 0.25, 0.2) * size + 0.3)
    _, _, _, c, s, _ = _fit_round(gray, centres, shapes, ux, uy, hw, +1.0, min_step, 0.6 * p, 9)
    # Narrow outer edge and inner edge (white centre to black ring, on the outer ellipse
    # scaled down) in one sampling pass: rows 0..m-1 outer, m..2m-1 inner.
    hw_out = np.minimum(1.5, 0.1 * size + 0.3)
    hw_in = np.minimum(1.5, inner_limit * size + 0.3)
    both_c = np.concatenate([c, c])
    both_s = np.concatenate([s, s * CENTRE_RHO])
    polarity = np.concatenate([np.ones(m), -np.ones(m)])
    x, y, w = _edge_round(gray, both_c, both_s, ux, uy, np.concatenate([hw_out, hw_in]), polarity, min_step, 9)
    res = geometry.radial_residuals(both_c, both_s, x, y)
    w = _drop_outliers(res, w)
    xo, yo, outer_w = x[:m], y[:m], w[:m]
    # the grey of each edge point's neighbouring code cell, along its ray from the centre
    outer_g = sample(gray, c[:, None, :] + marker_measurement.OUTER_NEIGHBOUR_RHO
                     * (np.stack([xo, yo], axis=2) - c[:, None, :]))
    if final_fit:
        new_c, new_s, ok2 = geometry.fit_ellipses(xo, yo, outer_w)
        ok2 &= outer_w.sum(axis=1) >= 0.7 * p
        c = np.where(ok2[:, None], new_c, c)
        s = np.where(ok2[:, None], new_s, s)
        res = geometry.radial_residuals(c, s, xo, yo)
        outer_w = _drop_outliers(res, outer_w)
    else:
        res = res[:m]
        ok2 = True
    rms = np.sqrt((res * res * outer_w).sum(axis=1) / np.maximum(outer_w.sum(axis=1), 1))
    xi, yi, inner_w = x[m:], y[m:], w[m:]
    # With too few outer points (a dark robot top and blur wash out the card's thin white
    # margin) the inner edge alone places the marker; the outer points get no weight, and the
    # inner edge is located again around its own ellipse (see marker_measurement.refine_one).
    inner_only = outer_w.sum(axis=1) < marker_measurement.OUTER_SHARE * p
    outer_w = np.where(inner_only[:, None], 0.0, outer_w)
    sel = np.flatnonzero(inner_only & (inner_w.sum(axis=1) >= marker_measurement.INNER_ONLY_SHARE * p)
                         & (size >= marker_measurement.INNER_ONLY_RADIUS))
    if len(sel):
        # (kept only where as many points pass as a marker needs, as in the kernel)
        xs, ys, ws = xi[sel], yi[sel], inner_w[sel]
        fitted = np.ones(len(sel), bool)
        for _ in range(marker_measurement.INNER_ONLY_ROUNDS):
            ci, si, ok_fit = geometry.fit_ellipses(xs, ys, ws)
            fitted &= ok_fit
            with np.errstate(invalid="ignore", divide="ignore"):  # (the failed rows' nan)
                xs, ys, ws = _edge_round(gray, ci, si, ux, uy, hw_in[sel], -1.0, min_step, 9)
                ws = _drop_outliers(geometry.radial_residuals(ci, si, xs, ys), ws)
        keep = fitted & (ws.sum(axis=1) >= marker_measurement.INNER_ONLY_SHARE * p)
        rows = sel[keep]
        xi, yi, inner_w, c, s = xi.copy(), yi.copy(), inner_w.copy(), c.copy(), s.copy()
        xi[rows], yi[rows], inner_w[rows] = xs[keep], ys[keep], ws[keep]
        c[rows], s[rows] = ci[keep], si[keep] / CENTRE_RHO
    inner_g = sample(gray, c[:, None, :] + marker_measurement.INNER_NEIGHBOUR_RHO
                     * (np.stack([xi, yi], axis=2) - c[:, None, :]))
    ok &= ok2 & (inner_w.sum(axis=1) >= marker_measurement.INNER_SHARE * p)
    # (below INNER_ONLY_RADIUS the inner edge alone needs only INNER_SHARE: see
    # marker_measurement.refine_one)
    ok &= ~inner_only | (inner_w.sum(axis=1) >= np.where(size >= marker_measurement.INNER_ONLY_RADIUS,
                                                          marker_measurement.INNER_ONLY_SHARE,
                                                          marker_measurement.INNER_SHARE) * p)
    return EdgeFit(np.stack([xo, yo], axis=2), outer_w, np.stack([xi, yi], axis=2), inner_w, c, s, ok, rms,
                   outer_g, inner_g)


def refine_rotations(code: np.ndarray, rows: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Rotations (M,) rad of decoded patterns from the signed steps at their own codes' sector
    edges (the NumPy reference of marker_measurement.refine_rotation).

    code: (M, CODE_RINGS, S) grey values of each code ring (the mean over its sampling radii,
    at read_patterns' code angles); rows: (M,) rows of the code table (robots, then landmarks);
    rotation: (M,) the readings' rotations.
    """
    n_bits = markers.CODE_BITS
    samples = code.shape[2]
    sector, step = 2 * np.pi / n_bits, 2 * np.pi / samples
    # each gap after a code sample, and its nearest sector boundary under the rotation
    a = (np.arange(samples) + 0.5 - _SECTOR_CENTRE_SAMPLES[0]) * step + 0.5 * sector - rotation[:, None]
    b = np.floor(a / sector + 0.5).astype(int) % n_bits  # (M, S)
    cells = np.where(_ALL_CODES[rows], 1.0, -1.0)  # (M, rings, 14)
    idx = np.broadcast_to(b[:, None, :], code.shape)
    change = (np.take_along_axis(cells, idx, axis=2) - np.take_along_axis(cells, (idx - 1) % n_bits, axis=2))
    steps = (change * (np.roll(code, -1, axis=2) - code)).sum(axis=1)  # (M, S)
    pc, ps = (steps * _EDGE_COS).sum(axis=1), (steps * _EDGE_SIN).sum(axis=1)
    delta = np.angle(np.exp(1j * (np.arctan2(ps, pc) - n_bits * rotation)))
    return np.where(np.hypot(pc, ps) > 0, np.angle(np.exp(1j * (rotation + delta / n_bits))), rotation)


# ----------------------------------------------------------------------------- stage 3
@dataclass
class Readings:
    """What the pattern of M candidates says.

    Attributes:
        kind: (M,) ROBOT or LANDMARK (-1 if neither).
        ids: (M,) decoded ID within its kind (-1 if none).
        rotation: (M,) marker x axis angle in the sampling frame (rad).
        bit_errors: (M,) sectors that disagree with the decoded code.
        margin: (M,) normalised score lead over the best other reading.
        contrast: (M,) white minus black grey level.
        valid: (M,) all tests passed.
    """

    kind: np.ndarray
    ids: np.ndarray
    rotation: np.ndarray
    bit_errors: np.ndarray
    margin: np.ndarray
    contrast: np.ndarray
    valid: np.ndarray

    def replaced(self, rows: np.ndarray, other: "Readings") -> "Readings":
        """These readings with rows ``rows`` taken from ``other`` (len(rows) rows) where it is valid."""
        rows = rows[other.valid]
        fields = ("kind", "ids", "rotation", "bit_errors", "margin", "contrast", "valid")
        out = {f: getattr(self, f).copy() for f in fields}
        for f in fields:
            out[f][rows] = getattr(other, f)[other.valid]
        return Readings(**out)


def _code_rotations(table: np.ndarray) -> np.ndarray:
    """(C, 14, 2 * 14) +-1: [c, r, ring * 14 + j] = cell (ring, (j - r) mod 14) of code c (C, 2, 14),
    i.e. the code turned by r sectors, its rings one after the other."""
    n = table.shape[2]
    signs = np.where(table, 1.0, -1.0)
    idx = (np.arange(n)[None, :] - np.arange(n)[:, None]) % n
    return signs[:, :, idx].transpose(0, 2, 1, 3).reshape(len(table), n, -1)


_ALL_CODES = np.vstack([markers.robot_code_table(), markers.landmark_code_table()])
_ALL_KINDS = np.array([ROBOT] * len(markers.ROBOT_IDS) + [LANDMARK] * len(markers.LANDMARK_IDS))
_ALL_IDS = np.concatenate([np.arange(len(markers.ROBOT_IDS)), np.arange(len(markers.LANDMARK_IDS))])
_ROTATED = _code_rotations(_ALL_CODES)
_ROTATED_FLAT_T = np.ascontiguousarray(_ROTATED.reshape(-1, _ROTATED.shape[2]).T)  # (2 * 14, C * 14)


def pattern_points(to_pixels, rhos: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Pixels (M, len(rhos), len(angles), 2) of polar points of the marker plane.

    ``to_pixels(plane_points (M, K, 2)) -> (M, K, 2)`` maps points of each marker's own plane,
    in units of its black disc radius with its centre at the origin, to pixels.
    """
    rr, aa = np.meshgrid(rhos, angles, indexing="ij")
    local = np.stack([rr * np.cos(aa), rr * np.sin(aa)], axis=-1).reshape(-1, 2)
    px = to_pixels(local)
    return px.reshape(px.shape[0], len(rhos), len(angles), 2)


_CODE_ANGLES = (np.arange(CODE_SAMPLES) + 0.5) * (2 * np.pi / CODE_SAMPLES)
_RING_ANGLES = np.arange(28) * (2 * np.pi / 28) + marker_measurement.RING_ANGLE0
#: Radii of the test rings: white centre (between dot and edge), inner ring, outer ring, dot.
_TEST_RHOS = np.array([0.5 * (CENTRE_RHO + DOT_RHO), 0.5 * (CENTRE_RHO + INNER_RING_RHO),
                       0.5 * (CODE_OUTER_RHO + 1.0), 0.45 * DOT_RHO])


def _polar(rhos, angles):
    rr, aa = np.meshgrid(rhos, angles, indexing="ij")
    return np.stack([rr * np.cos(aa), rr * np.sin(aa)], axis=-1).reshape(-1, 2)


#: Angles of the card margin's ring (marker_measurement.margin_chord: a cable across the card).
_MARGIN_ANGLES = (np.arange(marker_measurement.MARGIN_SAMPLES) * (2 * np.pi / marker_measurement.MARGIN_SAMPLES)
                  + marker_measurement.RING_ANGLE0)
#: All sampling points of a pattern reading in marker units: test rings, the code ring, then the
#: card margin's ring.
_PATTERN_LOCAL = np.vstack([_polar(_TEST_RHOS, _RING_ANGLES), _polar(_CODE_RHOS, _CODE_ANGLES),
                            _polar(np.array([marker_measurement.MARGIN_RHO]), _MARGIN_ANGLES)])
_N_RING = len(_TEST_RHOS) * len(_RING_ANGLES)
_N_CODE = len(_CODE_RHOS) * CODE_SAMPLES
_EDGE_ANGLES = markers.CODE_BITS * (_CODE_ANGLES + 0.5 * (2 * np.pi / CODE_SAMPLES))
_EDGE_COS, _EDGE_SIN = np.cos(_EDGE_ANGLES), np.sin(_EDGE_ANGLES)
#: Code-ring sample index (fractional) of each sector centre at phase 0.
_SECTOR_CENTRE_SAMPLES = (np.arange(markers.CODE_BITS) + 0.5) * (CODE_SAMPLES / markers.CODE_BITS) - 0.5


#: The blurred-landmark reading of :func:`read_patterns`: least share of the outer ring's
#: samples darker than the middle level (a thin ring flanked by the card's thin margin keeps only
#: part of its depth under blur), and how much darker than the white centre the centre dot
#: must be, as a fraction of the contrast (a dot 2 px across is blurred to a shallow dip).
BLURRED_OUTER_SHARE = 0.7
BLURRED_DOT_DROP = 0.1


def read_patterns(gray: np.ndarray, to_pixels, count: int, settings: DetectorSettings,
                  blurred_landmarks: bool = False) -> Readings:
    """Test and decode the patterns of ``count`` candidates through ``to_pixels`` (see :func:`pattern_points`).

    ``blurred_landmarks`` reads landmarks only, with the tests that the thin parts of the
    pattern fail under blur made to fit it (for the floor calibration, whose landmarks must
    also be in the layout and agree with each other's fit): the outer black ring need be
    darker than the middle level on ``BLURRED_OUTER_SHARE`` of its samples, the centre dot
    darker than the white centre by ``BLURRED_DOT_DROP`` of the contrast, and the contrast is
    the code ring's (its sectors are the widest parts of the pattern), while the code must be
    read without a misread sector and with the full margin.
    """
    if count == 0:
        z = np.zeros(0)
        return Readings(np.zeros(0, int), np.zeros(0, int), z, np.zeros(0, int), z, z, np.zeros(0, bool))
    n_bits = markers.CODE_BITS
    sector = 2 * np.pi / n_bits
    values = sample(gray, to_pixels(_PATTERN_LOCAL))  # (M, rings + code)
    rings = values[:, :_N_RING].reshape(count, len(_TEST_RHOS), len(_RING_ANGLES))
    rings_n = markers.CODE_RINGS
    code = values[:, _N_RING:_N_RING + _N_CODE].reshape(count, rings_n, -1, CODE_SAMPLES).mean(axis=2)  # (M, rings, S)
    margin_ring = values[:, _N_RING + _N_CODE:]
    # the median of the 28 samples of each ring (np.median costs several times more)
    half = len(_RING_ANGLES) // 2
    ordered = np.partition(rings, (half - 1, half), axis=2)
    levels = 0.5 * (ordered[..., half - 1] + ordered[..., half])  # (M, 4)
    white, black, dot = levels[:, 0], levels[:, 2], levels[:, 3]
    contrast = white - black
    mid = 0.5 * (white + black)
    scale = np.maximum(contrast, 1e-6)
    below = (rings < mid[:, None, None]).sum(axis=2)  # samples darker than mid, of 28 per ring
    n_ring = len(_RING_ANGLES)
    if blurred_landmarks:
        # (the code's darkest and lightest tenth: its black and white sectors)
        ordered_code = np.sort(code.reshape(count, -1), axis=1)
        tenth = ordered_code.shape[1] // 10
        ok = (ordered_code[:, -tenth] - ordered_code[:, tenth]) >= settings.min_contrast
        ok &= contrast > 0
        ok &= below[:, 1] >= 0.9 * n_ring
        ok &= below[:, 2] >= BLURRED_OUTER_SHARE * n_ring
        centre_dark = dot < white - BLURRED_DOT_DROP * contrast
    else:
        # (less contrast for a reading with no misread sector: see marker_measurement.read_pattern)
        ok = contrast >= marker_measurement.EXACT_CONTRAST_FRACTION * settings.min_contrast
        # inner black ring (less of it when the code is exact, see marker_measurement)
        ok &= below[:, 1] >= marker_measurement.EXACT_INNER_RING_SHARE * n_ring
        # outer black ring (see marker_measurement.RING_SHARE: less of it when the code is exact)
        ok &= below[:, 2] >= marker_measurement.EXACT_OUTER_RING_SHARE * n_ring
        centre_dark = dot < mid
    q = (code - mid[:, None, None]) / scale[:, None, None]
    # Sector phase: sector edges lie at phase + k * sector, so 14 x edge angle is constant.
    grad = np.abs(np.concatenate([q[..., 1:], q[..., :1]], axis=2) - q).sum(axis=1)  # both rings
    # (element-wise products rather than a complex matrix product, which can be slow to start)
    pc, ps = (grad * _EDGE_COS).sum(axis=1), (grad * _EDGE_SIN).sum(axis=1)
    phase = np.arctan2(ps, pc) / n_bits
    ok &= np.hypot(pc, ps) > 0.5  # there are edges at all
    # (the blur-aware reading's own, looser tests of the centre and rings: see
    # marker_measurement.BLUR_CONTRAST_FRACTION)
    # (its least contrast is tested once its code is fitted: marker_measurement.blurred_contrast)
    blur_ok = (np.hypot(pc, ps) > marker_measurement.BLUR_LEAST_PHASE_STRENGTH) \
        & (below[:, 1] >= marker_measurement.BLUR_RING_SHARE * n_ring) \
        & (below[:, 2] >= marker_measurement.BLUR_RING_SHARE * n_ring)
    # Soft bits at the sector centres, by linear interpolation around the ring.
    # (sample index of each sector centre: phase + (k + 0.5) sector, samples at (j + 0.5) K / 2 pi)
    pos = (phase[:, None] * (CODE_SAMPLES / (2 * np.pi)) + _SECTOR_CENTRE_SAMPLES) % CODE_SAMPLES
    pos[pos >= CODE_SAMPLES] -= CODE_SAMPLES  # (a tiny negative position wraps to exactly CODE_SAMPLES)
    i0 = pos.astype(int)  # (pos >= 0)
    frac = pos - i0
    rows = np.arange(count)[:, None]
    rows3 = rows[:, :, None]
    ring_idx = np.arange(rings_n)[None, :, None]
    soft = (q[rows3, ring_idx, i0[:, None, :]] * (1 - frac[:, None, :])
            + q[rows3, ring_idx, (i0[:, None, :] + 1) % CODE_SAMPLES] * frac[:, None, :]).reshape(count, -1)
    # einsum rather than a BLAS product: a threaded BLAS can take milliseconds on such small
    # matrices when the machine is busy
    scores = np.einsum("mj,jk->mk", soft, _ROTATED_FLAT_T) / np.maximum(np.abs(soft).sum(axis=1), 1e-9)[:, None]
    flat = scores.reshape(count, -1)
    best = np.argmax(flat, axis=1)
    code_idx, rot = np.divmod(best, n_bits)
    best_score = flat[rows[:, 0], best]
    flat[rows[:, 0], best] = -np.inf
    margin = best_score - flat.max(axis=1)  # over the runner-up
    hard = np.sign(soft)
    expected = _ROTATED[code_idx, rot]
    # misread sectors: a sector is wrong when either of its cells is
    errors = (hard != expected).reshape(count, rings_n, n_bits).any(axis=1).sum(axis=1)
    base_ok = ok.copy()
    ok &= errors <= settings.max_bit_errors
    if not blurred_landmarks:
        ok &= (contrast >= settings.min_contrast) | (errors == 0)
    # (a single misread sector under a cable across the white centre counts as exact: see
    # marker_measurement.read_pattern and cable_explains)
    exact = errors == 0
    for i in np.flatnonzero(errors == 1):
        b = int(np.flatnonzero((hard[i] != expected[i]).reshape(rings_n, n_bits).any(axis=0))[0])  # its sector
        exact[i] = marker_measurement.cable_explains(np.ascontiguousarray(rings[i, 0], dtype=np.float64),
                                                     float(mid[i]), float(phase[i] + (b + 0.5) * sector))
    # (less margin for a reading with no misread sector: see marker_measurement.read_pattern)
    ok &= margin >= np.where(exact, marker_measurement.EXACT_MARGIN_FRACTION, 1.0) * settings.min_code_margin
    if blurred_landmarks:
        ok &= (errors == 0) & (margin >= settings.min_code_margin) & (_ALL_KINDS[code_idx] == LANDMARK)
    # white centre (see marker_measurement.read_pattern: a cable across it, when the code is exact)
    ok &= below[:, 0] <= np.where(exact, marker_measurement.EXACT_CENTRE_DARK,
                                  marker_measurement.CENTRE_DARK) * n_ring
    if not blurred_landmarks:
        ok &= (errors == 0) | ((below[:, 1] >= marker_measurement.RING_SHARE * n_ring)
                               & (below[:, 2] >= marker_measurement.RING_SHARE * n_ring))
    if not blurred_landmarks:
        # a reading that fails may still read with the cells under a cable across the card left
        # out (marker_measurement.read_under_cable)
        again = base_ok & ~ok & (contrast >= settings.min_contrast) & (below[:, 1] >= marker_measurement.RING_SHARE * n_ring) \
            & (below[:, 2] >= marker_measurement.RING_SHARE * n_ring)
        t = marker_measurement.tables()
        partial = np.empty((t.chunks.shape[0], 1 << marker_measurement.CHUNK_CELLS))
        for i in np.flatnonzero(again):
            row, m = marker_measurement.read_under_cable(
                np.ascontiguousarray(soft[i], dtype=np.float64), float(phase[i]),
                np.ascontiguousarray(rings[i, 0], dtype=np.float64), float(mid[i]),
                np.ascontiguousarray(margin_ring[i], dtype=np.float64), float(black[i]), float(contrast[i]),
                t.rotated_t, t.chunks, float(settings.min_code_margin), -1, t.no_neighbours, t.no_neighbours, partial)
            if row >= 0:
                ok[i] = True
                code_idx[i], rot[i] = divmod(row, n_bits)
                margin[i] = m
                errors[i] = int((hard[i] != _ROTATED[code_idx[i], rot[i]]).reshape(rings_n, n_bits).any(axis=0).sum())
        # and one that still fails, under blur (marker_measurement.read_blurred)
        for i in np.flatnonzero(blur_ok & ~ok & (below[:, 0] <= marker_measurement.BLUR_CENTRE_DARK * n_ring)):
            qi = np.ascontiguousarray(q[i], dtype=np.float64)
            if marker_measurement.blurred_contrast(float(contrast[i]), marker_measurement.code_spread(qi) * float(scale[i])) \
                    < marker_measurement.BLUR_CONTRAST_FRACTION * settings.min_contrast:
                continue
            row, c1, c2 = marker_measurement.read_blurred(qi, float(phase[i]), t.blur_kernels, t.blur_inv_energy,
                                                          t.chunks, partial)
            if row >= 0 and marker_measurement.blurred_accepted(c1, c2):
                ok[i] = True
                code_idx[i], rot[i] = divmod(row, n_bits)
                margin[i] = c1 - c2
                errors[i] = int((hard[i] != _ROTATED[code_idx[i], rot[i]]).reshape(rings_n, n_bits).any(axis=0).sum())
    kind = _ALL_KINDS[code_idx]
    # The centre must agree with the code: white for a robot, the black dot for a landmark.
    ok &= np.where(kind == LANDMARK, centre_dark, ~centre_dark)
    rotation = phase + rot * sector
    ids = _ALL_IDS[code_idx]
    return Readings(np.where(ok, kind, -1), np.where(ok, ids, -1), np.angle(np.exp(1j * rotation)),
                    errors, margin, contrast, ok)


def ellipse_mapping(centres: np.ndarray, shapes: np.ndarray):
    """A ``to_pixels`` for :func:`read_patterns` that uses the fitted outer ellipses.

    Angles are taken counter-clockwise as the image is displayed (rows grow downwards), which
    is counter-clockwise seen from above for a camera looking down. Under perspective the
    affine frame of an ellipse is only close to the marker's frame: good for the ID, not for a
    precise heading.
    """
    def to_pixels(local):
        flipped = local * np.array([1.0, -1.0])
        return centres[:, None, :] + geometry.shape_apply(shapes, flipped)

    return to_pixels
