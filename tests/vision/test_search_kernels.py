"""The compiled candidate-search kernels against the NumPy and OpenCV code they replace."""

import cv2
import numpy as np

from testbed.vision import contour_measures, detector, search_mask
from testbed.vision.localiser import Localiser


def _noisy_mask(seed=0, shape=(200, 260)):
    rng = np.random.default_rng(seed)
    mask = np.where(rng.uniform(0, 1, shape) < 0.12, 255, 0).astype(np.uint8)
    for _ in range(20):
        c = tuple(int(v) for v in rng.uniform((15, 15), (shape[1] - 15, shape[0] - 15)))
        cv2.circle(mask, c, int(rng.uniform(4, 14)), 255, -1)
        cv2.circle(mask, c, int(rng.uniform(1, 3)), 0, -1)
    holes = rng.uniform(0, 1, shape) < 0.05  # pinholes inside the discs
    mask[holes & (mask > 0)] = 0
    return mask


def test_block_minimum_equals_the_erosion_reference():
    rng = np.random.default_rng(1)
    for shape in ((37, 53), (720, 1280), (41, 60)):
        gray = rng.integers(0, 256, shape, dtype=np.uint8)
        for s in (2, 3):
            assert np.array_equal(search_mask.block_minimum(gray, s), detector._min_pool(gray, s))


def test_fill_pinholes_removes_small_holes_and_keeps_every_candidate_contour():
    mask = _noisy_mask()
    before, _ = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    filled = mask.copy()
    n = search_mask.fill_pinholes(filled)
    after, hierarchy = cv2.findContours(filled, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    assert n > 100 and len(after) < len(before) - 50
    assert ((filled != mask) <= (mask == 0)).all()  # only background pixels change
    assert n == int((filled != mask).sum())
    # every contour a candidate could come from (8 points or more) is unchanged
    long_before = sorted(c.tobytes() for c in before if len(c) >= 8)
    long_after = sorted(c.tobytes() for c in after if len(c) >= 8)
    assert long_before == long_after
    # no hole of one or two pixels is left away from the border
    lengths = np.array([len(c) for c in after])
    inner = np.array([c[:, 0, 0].min() >= 2 and c[:, 0, 1].min() >= 2 and c[:, 0, 0].max() < mask.shape[1] - 2
                      and c[:, 0, 1].max() < mask.shape[0] - 2 for c in after])
    is_hole = hierarchy[0][:, 3] >= 0
    assert not (is_hole & inner & (lengths <= 6)).any()


def test_fill_pinholes_leaves_the_border_band_alone():
    mask = np.full((20, 20), 255, np.uint8)
    mask[1, 5] = 0
    mask[10, 10] = 0
    mask[14, 4:6] = 0
    mask[5, 12:15] = 0  # three pixels: not a pinhole
    out = mask.copy()
    assert search_mask.fill_pinholes(out) == 3
    assert out[1, 5] == 0 and out[10, 10] == 255 and (out[14, 4:6] == 255).all() and (out[5, 12:15] == 0).all()


def test_contour_measures_equal_the_numpy_reference():
    mask = _noisy_mask(2)
    contours, _ = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    contours = [c for c in contours if len(c) >= 5]
    lengths = np.array([len(c) for c in contours])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    got = contour_measures.contour_measures(np.concatenate(contours).reshape(-1, 2), starts, lengths)
    x, y, w, h, areas = detector._contour_boxes_and_areas(contours)
    assert np.array_equal(got[:, :4], np.column_stack([x, y, w, h]))
    assert np.abs(got[:, 4] - areas).max() < 1e-9
    cx, cy, ea, eb, angle = detector._fit_contour_ellipses(contours)
    round_ = eb > 0.5 * ea  # (the angle of a near-circle is ill-defined; compare it on the others)
    # (1e-4 px: the same normal equations, solved by another elimination; contours of 5 to 8
    # points are ill-conditioned)
    assert np.abs(got[:, 5] - cx).max() < 1e-4 and np.abs(got[:, 6] - cy).max() < 1e-4
    assert (np.abs(got[:, 7] - ea) <= 1e-4 * np.maximum(ea, 1)).all()  # (degenerate fits: huge axes)
    assert (np.abs(got[:, 8] - eb) <= 1e-4 * np.maximum(eb, 1)).all()
    elongated = (ea > 1.1 * eb) & round_
    assert np.abs(got[elongated, 9] - angle[elongated]).max() < 1e-3  # deg


def test_ring_tests_match_the_numpy_reference(bench_frames, bench_calibration):
    loc = Localiser(bench_calibration, tracking=False)
    st = loc.settings
    checked = agree = 0
    for frame, _ in bench_frames[:4]:
        gray = detector.to_gray(frame.image)
        small = detector._min_pool(gray, 2)
        mask = cv2.adaptiveThreshold(small, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV, 61, 16)
        contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        contours = [c for c in contours if len(c) >= 8]
        cx, cy, ea, eb, angle = detector._fit_contour_ellipses(contours)
        rows = np.column_stack([cx, cy, 0.5 * ea, 0.5 * eb, np.radians(angle), np.arange(len(cx)) % 2,
                                np.arange(len(cx))])
        rows = rows[eb > 2.0]
        ref = detector._rings_look_right(mask, rows)
        got = contour_measures.rings_look_right(mask, rows, detector._HOLE_RING_RHOS, detector._DISC_RING_RHOS,
                                                detector._RING_DIRECTIONS)
        assert np.array_equal(got, ref)
        # white-centre test: the same decision except where a sample sits within rounding of
        # the threshold (cv2.remap rounds grey values to integers)
        centres = rows[:, :2]
        ref = detector._centre_rings_full(gray, centres, 2, st)
        got = detector._centre_rings_compiled(gray, centres[:, 0], centres[:, 1], 2, st)
        checked += len(ref)
        agree += int((got == ref).sum())
        assert ref.any()
    assert checked > 100 and agree >= 0.98 * checked


def _random_holes_and_discs(rng, k=60, d=25):
    holes = np.column_stack([rng.uniform(0, 200, k), rng.uniform(0, 150, k), rng.uniform(1, 4, k), rng.uniform(1, 4, k)])
    holes[k // 2:, :2] = holes[:k - k // 2, :2] + rng.normal(0, 3, (k - k // 2, 2))  # close pairs
    holes[-3:, 2:4] = holes[:3, 2:4]  # equal scores
    discs = np.column_stack([rng.uniform(0, 200, d), rng.uniform(0, 150, d), rng.uniform(5, 15, d), rng.uniform(5, 15, d)])
    discs[:5, :2] = holes[:5, :2]  # holes at disc centres
    return holes, discs


def test_holes_off_discs_match_the_array_formulation():
    rng = np.random.default_rng(6)
    dropped = 0
    for _ in range(20):
        holes, discs = _random_holes_and_discs(rng)
        marker_sized = rng.uniform(0, 1, len(discs)) < 0.5
        # the array formulation the kernel replaced in find_candidates
        d = np.hypot(holes[:, None, 0] - discs[None, :, 0], holes[:, None, 1] - discs[None, :, 1])
        r_disc = np.sqrt(discs[:, 2] * discs[:, 3])
        inside = (d < 0.95 * r_disc[None, :]) & (d > 0.2 * r_disc[None, :])
        own_centre = (d <= 0.2 * r_disc[None, :]) & marker_sized[None, :]
        ref = ~(inside | own_centre).any(axis=1)
        got = contour_measures.holes_off_discs(holes, discs, marker_sized)
        assert np.array_equal(got, ref)
        dropped += int((~ref).sum())
    assert dropped > 50


def test_one_hole_per_marker_matches_the_reference(bench_calibration):
    st = Localiser(bench_calibration).settings
    rng = np.random.default_rng(7)
    reserved = 0
    for _ in range(20):
        holes, _ = _random_holes_and_discs(rng)
        holes[:, :2] *= 3  # search-scale pixels over the whole 720p image at s = 2
        ref = detector._one_hole_per_marker(holes, 2, st)
        radius = st.expected_radii(holes[:, 0] * 2, holes[:, 1] * 2).astype(float) / 2
        got = contour_measures.one_hole_per_marker(holes, radius)
        assert np.array_equal(got, ref)
        reserved += int((~ref).sum())
    assert reserved > 20


def test_fill_pinholes_word_skipping_and_padded_paths_agree():
    mask = _noisy_mask(3, shape=(200, 264))  # a multiple of 8 wide: the word path
    words = mask.copy()
    n_words = search_mask.fill_pinholes(words)
    wide = np.zeros((200, 272), np.uint8)
    wide[:, :264] = mask
    view = wide[:, :264]  # not contiguous: the padded path
    n_padded = search_mask.fill_pinholes(view)
    assert n_words == n_padded > 100
    assert np.array_equal(words, view) and not wide[:, 264:].any()


def test_centre_surround_from_the_integral_image_is_opencvs_two_box_filters_to_the_bit():
    """The white-centre search's response from one integral image against OpenCV's two box
    filters (each mean rounded, reflect-101 borders, the difference saturating at 0): random,
    smooth and flat frames, narrow ones and ones smaller than the boxes, and surrounds up to the
    largest taken this way, where float32's rounding is nearest to a half-way sum."""
    rng = np.random.default_rng(7)
    smooth = cv2.GaussianBlur(rng.integers(0, 256, (90, 120), dtype=np.uint8), (0, 0), 3)
    frames = [rng.integers(0, 256, (61, 83), dtype=np.uint8), smooth, np.full((40, 50), 255, np.uint8),
              rng.integers(0, 256, (7, 300), dtype=np.uint8), rng.integers(200, 256, (150, 170), dtype=np.uint8),
              rng.integers(0, 256, (3, 3), dtype=np.uint8), rng.integers(0, 256, (1, 12), dtype=np.uint8)]
    sizes = [(1, 2), (2, 5), (3, 7), (5, 11), (9, 20), (1, 3)]
    sizes += [(16, detector.CENTRE_SURROUND_MAX_HALF - 1), (18, detector.CENTRE_SURROUND_MAX_HALF)]
    differing = 0
    for gray in frames:
        for inner, outer in sizes:
            integral = cv2.integral(cv2.copyMakeBorder(gray, outer, outer, outer, outer, cv2.BORDER_REFLECT_101))
            got = np.full(gray.shape, 77, np.uint8)
            contour_measures.centre_surround(integral, outer, inner, outer, got)
            ref = cv2.subtract(cv2.blur(gray, (2 * inner + 1,) * 2), cv2.blur(gray, (2 * outer + 1,) * 2))
            assert np.array_equal(got, ref), (gray.shape, inner, outer)
            differing += int((cv2.blur(gray, (2 * inner + 1,) * 2) != cv2.blur(gray, (2 * outer + 1,) * 2)).any())
    assert differing > 20  # (the two boxes' means differ: the comparison is not of zeros)
    # a sum at each side of every half-way point of the largest box: its mean of 255 x 81^2 values
    box = 2 * detector.CENTRE_SURROUND_MAX_HALF + 1
    area = box * box
    for k in (0, 1, 127, 254):
        for extra in ((area - 1) // 2, (area + 1) // 2):
            flat = np.full(area, k, np.int64)
            flat[:extra] += 1
            gray = rng.permutation(flat).reshape(box, box).astype(np.uint8)
            integral = cv2.integral(cv2.copyMakeBorder(gray, box, box, box, box, cv2.BORDER_REFLECT_101))
            got = np.zeros((box, box), np.uint8)
            contour_measures.centre_surround(integral, box, 0, detector.CENTRE_SURROUND_MAX_HALF, got)
            centre = int(gray[box // 2, box // 2]) - (k + (1 if extra > area / 2 else 0))
            assert got[box // 2, box // 2] == max(centre, 0)


def test_bright_peaks_kernel_matches_the_numpy_reference(bench_frames, bench_calibration):
    """The compiled peak selection of the white-centre search against its NumPy reference:
    bench frames with none, some and all of their markers excluded, and a response with flat
    peaks (ties broken in row order) and points to exclude."""
    loc = Localiser(bench_calibration, tracking=False)
    st = loc.settings
    kept = dropped = 0
    for frame, _ in bench_frames[:4]:
        gray = detector.to_gray(frame.image)
        found = loc.locate(frame).pixels
        everything = detector.find_bright_centres(gray, st, None, limit=1000, compiled=False)[0]
        for exclude in (None, found[::2], found):
            got = detector.find_bright_centres(gray, st, exclude, compiled=True)
            ref = detector.find_bright_centres(gray, st, exclude, compiled=False)
            assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
            kept += len(ref[0])
        # the ring test with ringed_only: the kernel's against the peak and its centroid, tested apart
        got = detector.find_bright_centres(gray, st, found[::2], ringed_only=True)[0]
        ref = detector.find_bright_centres(gray, st, found[::2], ringed_only=True, compiled=False)[0]
        every, _ = detector.find_bright_centres(gray, st, found[::2])
        radius = np.array([contour_measures._expected_radius(st.radius_map, float(st.radius_map_step), x, y)
                           for x, y in every])  # (the peak selection's own look-up)
        drop = detector.RING_DROP_FRACTION * float(st.min_contrast)
        at = detector.bright_centroids(gray, every, radius)
        ringed = (contour_measures.inner_ring_dark(gray, every[:, 0].copy(), every[:, 1].copy(), radius,
                                                   detector._INNER_RING_MID, drop)
                  | contour_measures.inner_ring_dark(gray, at[:, 0].copy(), at[:, 1].copy(), radius,
                                                     detector._INNER_RING_MID, drop))
        assert np.array_equal(got, ref) and np.array_equal(got, every[ringed]) and 0 < len(got) < len(every)
        dropped += len(everything) - len(detector.find_bright_centres(gray, st, found, limit=1000, compiled=False)[0])
    assert kept > 20 and dropped > 0
    rng = np.random.default_rng(4)
    response = rng.integers(0, 20, (120, 160)).astype(np.uint8)
    for _ in range(40):  # square plateaus of equal values, some touching
        x, y, v = int(rng.integers(5, 150)), int(rng.integers(5, 110)), int(rng.integers(20, 60))
        response[y:y + 3, x:x + 3] = v
    radius_map = np.full((3, 4), 6.0)
    found = rng.uniform(0, 300, (7, 2))
    gray = rng.integers(0, 255, (240, 320)).astype(np.uint8)
    above = cv2.findNonZero(cv2.compare(response, 19, cv2.CMP_GT)).reshape(-1, 2)
    def everywhere_peaks():
        return detector._bright_peaks_numpy(response, 19, 9, 6, 2, radius_map, 40.0, np.zeros((0, 2)), np.zeros(0),
                                            np.zeros(0), 0.8, 1000, gray, 0.39, 60.0)[0]
    yy, xx = np.mgrid[:240, :320]
    for x, y in everywhere_peaks()[10:13]:  # three more ringed by a dark inner ring
        d = np.hypot(xx - x, yy - y)
        gray[d < 1.3] = 255
        gray[(d > 1.6) & (d < 3.2)] = 0
    everywhere = everywhere_peaks()
    ringed_all = contour_measures.inner_ring_dark(gray, everywhere[:, 0].copy(), everywhere[:, 1].copy(),
                                                  np.full(len(everywhere), 6.0), 0.39, 60.0)
    # landmarks 2.5 radii from two ringed peaks and two others, and one on a peak: every peak is
    # dropped within 1.5 radii of a landmark, and those not ringed within 4 (found markers:
    # every peak within 2.3)
    on = everywhere[np.r_[np.flatnonzero(ringed_all)[:2], np.flatnonzero(~ringed_all)[:3]]]
    landmarks = on + np.array([15.0, 0.0]) * np.r_[1, 1, 1, 1, 0][:, None]
    exclude = np.concatenate([found, landmarks])
    factors = np.r_[np.full(7, 2.3), np.full(5, 1.5)]
    unringed = np.r_[np.zeros(7), np.full(5, 4.0)]
    for limit in (5, 100):
        # (a grey image whose inner-ring test passes at some peaks and not at others)
        args = (9, 6, 2, radius_map, 40.0, exclude, factors, unringed, 0.8, limit, gray, 0.39, 60.0)
        got = contour_measures.bright_peaks(response, above, *args)
        ref = detector._bright_peaks_numpy(response, 19, *args)
        assert len(ref[0]) == min(limit, len(ref[0])) and len(ref[0]) >= 5
        assert all(np.array_equal(a, b) for a, b in zip(got, ref))
        # none chosen near an excluded point, none within 0.8 radii of another
        d = np.linalg.norm(ref[0][:, None] - exclude[None], axis=2)
        assert (d >= factors * 6.0).all()
        ringed = contour_measures.inner_ring_dark(gray, ref[0][:, 0].copy(), ref[0][:, 1].copy(), ref[1], 0.39, 60.0)
        assert np.array_equal(ringed, ref[2])  # (the ring flags returned are the ring test's)
        assert ringed[(d < unringed * 6.0).any(axis=1)].all()
        d = np.linalg.norm(ref[0][:, None] - ref[0][None], axis=2) + np.eye(len(ref[0])) * 1e9
        assert (d >= 0.8 * 6.0).all()
        # peaks ringed by a dark inner ring come first (strongest first within each group)
        assert ringed.any() and not ringed.all() and not (~ringed[:-1] & ringed[1:]).any()
    # the ringed peaks 2.5 radii from a landmark are kept, the others there and the one on a landmark dropped
    for compiled in (True, False):
        kept = (contour_measures.bright_peaks(response, above, 9, 6, 2, radius_map, 40.0, exclude, factors, unringed,
                                              0.8, 1000, gray, 0.39, 60.0) if compiled else
                detector._bright_peaks_numpy(response, 19, 9, 6, 2, radius_map, 40.0, exclude, factors, unringed,
                                             0.8, 1000, gray, 0.39, 60.0))[0]
        present = [bool((np.linalg.norm(kept - p, axis=1) < 1e-9).any()) for p in on]
        assert present == [True, True, False, False, False]
