"""Frames of the independent generator (imagegen) that the detector and the floor calibration
used to fail: small (640x480), blurred (sigma 1.5 px), dim (40 % light) and motion-blurred
views. Each scene here was refused or missed before the card search, the blurred-landmark
reading, the ranking of white-centre peaks by their inner ring and the outer-ring share of
exact readings; the benchmark (scripts/bench_localiser.py --conditions all) measures the rates."""

import dataclasses

import cv2
import numpy as np
import pytest

from imagegen import conditions, evaluate
from testbed.vision import calibrate, contour_measures, detector, geometry, marker_measurement, markers
from testbed.vision.calibrate import calibrate_floor
from testbed.vision.calibration import CalibrationError
from testbed.vision.detector import LANDMARK, DetectorSettings
from testbed.vision.localiser import Localiser, detect_markers, radius_settings


@pytest.fixture(scope="module")
def scenes():
    """{(condition, seed): Sample}, rendered once per module."""
    chosen = [("vga-4", 7), ("720p-hard", 0), ("720p-hard", 1), ("720p-blur1.5", 4), ("720p-blur1.5", 8),
              ("720p-motion", 3), ("720p-motion", 4)]
    return {key: conditions.draw(*key) for key in chosen}


def _landmark_pixels(sample):
    return sample.project(np.array([[x, y, 0.0] for _, (x, y) in sorted(sample.layout.items())]))


def test_landmarks_of_a_small_view_are_found_through_the_card_margin(scenes):
    # 640x480: the outer black ring (1.6 px) is blurred into the floor's grey, so the dark
    # threshold gives no landmark a disc of its own; the white margin still rings each disc
    s = scenes[("vga-4", 7)]
    gray = detector.to_gray(s.image)
    settings = DetectorSettings()
    assert not (detect_markers(gray, settings).kind == LANDMARK).any()
    centres, shapes = detector.find_card_candidates(gray, settings)
    raw = detect_markers(gray, settings, centres, shapes, np.zeros(len(centres), bool))
    lm = raw.kind == LANDMARK
    assert lm.sum() >= 5 and len(set(raw.ids[lm].tolist())) == lm.sum()
    truth = _landmark_pixels(s)
    assert np.linalg.norm(raw.centres[lm] - truth[raw.ids[lm]], axis=1).max() < 1.0


@pytest.mark.parametrize("key", [("vga-4", 7), ("720p-hard", 1), ("720p-blur1.5", 4)])
def test_calibration_from_small_dim_or_blurred_landmark_frames(scenes, key):
    # each was refused before (640x480: one landmark found; hard: one wall's three; blur: none)
    s = scenes[key]
    calib = calibrate_floor(s.image, s.layout, s.camera_matrix, s.distortion, marker_height=conditions.MARKER_HEIGHT)
    true_error = evaluate.calibration_true_error_mm(calib, s, 0.0)
    assert len(calib.landmarks) >= 5
    assert np.sqrt(np.mean(true_error ** 2)) < 1.0 and true_error.max() < 2.0
    # the reported figures: the residual RMS over every landmark used, and the expected error
    # scaled for the fit's parameters, within a factor of three of the truth below and five
    # above (the landmark centres' errors are now mostly noise, which the least-squares
    # homography of six landmarks averages down: in the hard frame 0.086 mm true against 0.38
    # expected; the median ratio over the benchmark's 100 hard 720p scenes is 1.4)
    assert calib.rms_error_mm == pytest.approx(np.sqrt(np.mean([lm.error_mm ** 2 for lm in calib.landmarks])))
    assert calib.expected_error_mm > calib.rms_error_mm
    assert np.sqrt(np.mean(true_error ** 2)) / 3 < calib.expected_error_mm < 5 * np.sqrt(np.mean(true_error ** 2))


def _found(sample, marker_ids):
    loc = Localiser(evaluate.true_calibration(sample), tracking=False)
    found, pos, _, wrong, false = evaluate._score(loc.locate(sample.image), sample)
    rows = [int(np.flatnonzero(sample.ids == i)[0]) for i in marker_ids]
    return found[rows], pos[rows], wrong, false


def test_white_centres_under_blur_are_not_suppressed_by_brighter_sectors(scenes):
    # blur 1.5 px: beside a grey top, a white code sector or the card's margin responds more
    # than the white centre next to it; robots 18 and 12 were missed for that
    found, pos, wrong, false = _found(scenes[("720p-blur1.5", 8)], [18, 12])
    assert found.all() and pos.max() < 1.0 and wrong == 0 and false == 0


@pytest.mark.parametrize("key", [("720p-motion", 3), ("720p-motion", 4)])
def test_motion_blurred_marker_is_found(scenes, key):
    # 3-6 px of motion in the exposure smears the thin outer ring into the margin on two sides
    s = scenes[key]
    found, pos, wrong, false = _found(s, s.ids[s.special])
    assert found.all() and pos.max() < 1.5 and wrong == 0 and false == 0


def test_search_scale_follows_the_expected_marker_size():
    small = DetectorSettings(radius_map=np.full((12, 16), 11.0))  # a 960x540 camera over a 1 m arena
    large = DetectorSettings(radius_map=np.full((12, 16), 16.0))
    assert detector.search_scale(small) == 1 and detector.search_scale(large) == 2
    # a map whose far tenth is small keeps full resolution
    mixed = np.full((10, 10), 16.0)
    mixed[:2] = 9.0
    assert detector.search_scale(DetectorSettings(radius_map=mixed)) == 1
    assert detector.search_scale(DetectorSettings()) == 1  # no map: the smallest disc accepted (5 px)
    assert detector.search_scale(DetectorSettings(min_radius_px=20.0)) == 2
    assert detector.search_scale(DetectorSettings(downscale=3, radius_map=mixed)) == 3


def test_thresholds_follow_the_light_of_a_dim_frame(scenes):
    # 40 % light: the paper white is ~130 grey levels, and the readings of robots 19 and 11 had
    # less contrast than the fixed least contrast of 30; scaled to the frame's light they are
    # found (robot 2 of scene 1 was the case here until the plane fit's centres improved its
    # reading enough to pass the fixed contrast too)
    s = scenes[("720p-hard", 0)]
    gray = detector.to_gray(s.image)
    white = detector.white_level(gray)
    assert 100 < white < 150
    base = DetectorSettings()
    dim = detector.for_light(base, white)
    assert dim.min_contrast == pytest.approx(
        base.min_contrast * (int(white) / base.light_reference) ** detector.LIGHT_EXPONENT)
    assert dim.threshold_offset < base.threshold_offset
    assert detector.for_light(base, 200.0) is base  # a well-lit frame keeps its settings
    calib = evaluate.true_calibration(s)
    # (an exact reading needs only EXACT_CONTRAST_FRACTION of the least contrast, and the
    # blur-aware reading BLUR_CONTRAST_FRACTION: the fixed setting is scaled up by the smaller,
    # so that every reading is held to the fixed 30 grey levels)
    from testbed.vision import marker_measurement

    least = min(marker_measurement.EXACT_CONTRAST_FRACTION, marker_measurement.BLUR_CONTRAST_FRACTION)
    fixed = Localiser(calib, DetectorSettings(**radius_settings(calib), light_reference=0.0,
                                              min_contrast=base.min_contrast / least), tracking=False)
    found_fixed, _, _, _, _ = evaluate._score(fixed.locate(s.image), s)
    found, pos, wrong, false = _found(s, [19, 11])
    # (robot 19's white centre, retried as a disc from its centroid (Localiser._try_bright_centres),
    # now reads with the fixed contrast too; robot 11 still needs the frame's light)
    assert not found_fixed[np.flatnonzero(s.ids == 11)[0]]
    assert found.all() and pos.max() < 1.5 and wrong == 0 and false == 0


def test_positions_and_headings_under_blur_are_free_of_the_codes_pull(scenes):
    # Under lens blur of 1.5 px the code cell beside each edge of the black ring moves it (a
    # white cell's opposite edge, under 3 px away, overlaps the edge's gradient: up to 0.5 mm
    # against a black cell), and no code is symmetric; the plane fit takes that out with a
    # term in the neighbouring cell's grey, and the heading counts only the decoded code's own
    # sector edges. Before, these frames had robots 0.7-1.0 mm off and headings 0.5-1.1 deg
    # RMS with the true calibration.
    heading = []
    for key in [("720p-blur1.5", 4), ("720p-blur1.5", 8), ("720p-hard", 0), ("720p-hard", 1)]:
        s = scenes[key]
        found, pos, head, wrong, false = evaluate._score(
            Localiser(evaluate.true_calibration(s), tracking=False).locate(s.image), s)
        assert found.mean() >= 0.75 and wrong == 0 and false == 0
        assert pos[found].max() < 0.5  # mm
        heading.extend(head[found])
    assert np.sqrt(np.mean(np.square(heading))) < 0.3  # deg


def test_landmarks_known_from_the_calibration_are_not_tried_as_robots():
    # 640x480 hard: the landmark cards are too small to read, and each white part of an unread
    # card peaked as a white centre and was tried as a robot from five starts. The calibration
    # says where its landmarks are. Scene 56 has a robot 1.63 disc radii from a landmark in the
    # image (the raised marker's parallax at the edge of the view): it is still found.
    measured = {True: 0, False: 0}
    for seed in (0, 56):
        s = conditions.draw("vga-hard", seed)
        with_landmarks = evaluate.true_calibration(s)
        assert len(with_landmarks.landmarks) == 6
        found = {}
        for known in (True, False):
            calib = with_landmarks if known else dataclasses.replace(with_landmarks, landmarks=[])
            loc = Localiser(calib, tracking=False, robot_ids=s.ids.tolist())
            measure = loc._measure

            def counted(gray, centres, *args, **kwargs):
                measured[known] += len(centres)
                return measure(gray, centres, *args, **kwargs)

            loc._measure = counted
            found[known], _, _, wrong, false = evaluate._score(loc.locate(s.image), s)
            assert wrong == false == 0
        assert np.array_equal(found[True], found[False]) and found[True].mean() > 0.8
        if seed == 56:
            assert found[True][2]
    assert measured[True] < 0.5 * measured[False]


@pytest.mark.parametrize("seed, marker_id", [(42, 13), (21, 7)])
def test_the_arenas_ids_do_not_change_a_marker_the_open_set_reads(seed, marker_id):
    # 640x480 hard: with the arena's IDs a first start's short-lead reading was accepted
    # against the arena's codes (2.6 and 1.5 deg, 1.8 and 1.6 mm off) and kept the later start
    # that reads the marker by the open set's test (0.08 and 0.01 deg) from trying
    s = conditions.draw("vga-hard", seed)
    calib = evaluate.true_calibration(s)
    open_set = Localiser(calib, tracking=False).locate(s.image)
    arena = Localiser(calib, tracking=False, robot_ids=s.ids.tolist()).locate(s.image)
    assert open_set.pose_of(marker_id) is not None
    assert np.array_equal(arena.pose_of(marker_id), open_set.pose_of(marker_id))
    found, _, head, wrong, false = evaluate._score(arena, s)
    assert abs(head[np.flatnonzero(s.ids == marker_id)[0]]) < 0.3 and wrong == false == 0
    # the arena's IDs still find the robots that only they read
    assert found.sum() >= evaluate._score(open_set, s)[0].sum()


def test_white_centre_search_measures_only_ringed_peaks():
    # The centre-surround filter of the white-centre search also peaks along the floor sheet's
    # straight edge (most of a 640x480 frame's peaks, none ringed by a dark inner ring). Only
    # ringed peaks are measured, ringed at the peak pixel or at the white centre's centroid: in
    # scene 66 of the dim 640x480 frames robot 12 has the second kind only, and is found (also
    # with the centroid's single round at full resolution; with no centroid test it is lost).
    for condition, seed, marker_id in (("vga-4", 3, None), ("vga-light40", 66, 12)):
        s = conditions.draw(condition, seed)
        calib = evaluate.true_calibration(s)
        loc = Localiser(calib, tracking=False)
        gray = detector.to_gray(s.image)
        settings = detector.for_light(loc.settings, detector.white_level(gray))
        every, _ = detector.find_bright_centres(gray, settings)
        ringed, _ = detector.find_bright_centres(gray, settings, ringed_only=True)
        radius = settings.expected_radii(every[:, 0], every[:, 1]).astype(np.float64)
        drop = detector.RING_DROP_FRACTION * float(settings.min_contrast)
        at_peak = contour_measures.inner_ring_dark(gray, every[:, 0].copy(), every[:, 1].copy(), radius,
                                                   detector._INNER_RING_MID, drop)
        # (one round of the centroid at full resolution, three at half)
        rounds = 1 if detector.bright_search_scale(settings) == 1 else 3
        assert rounds == 1
        centroids = detector.bright_centroids(gray, every, radius, rounds=rounds)
        at_centroid = contour_measures.inner_ring_dark(gray, centroids[:, 0].copy(), centroids[:, 1].copy(), radius,
                                                       detector._INNER_RING_MID, drop)
        assert np.array_equal(ringed, every[at_peak | at_centroid])
        if marker_id is None:
            assert len(ringed) < 0.5 * len(every)
        else:
            truth = s.project(np.column_stack([s.poses[:, :2], np.full(len(s.ids), conditions.MARKER_HEIGHT)]))
            near = np.linalg.norm(every - truth[list(s.ids).index(marker_id)], axis=1) < 0.4 * radius
            assert near.any() and not at_peak[near].any() and at_centroid[near].any()
        found, _, _, wrong, false = evaluate._score(loc.locate(s.image), s)
        assert wrong == false == 0 and (found.all() if marker_id is None else found[list(s.ids).index(marker_id)])


def test_the_rings_template_starts_from_each_markers_strongest_peak_first(monkeypatch):
    # 640x480 hard: a marker's white code cells peak too, weaker than its white centre and
    # further from it than the template's reach. The template runs first from the strongest peak
    # among those near each other, then from the others away from every marker found so far.
    s = conditions.draw("vga-hard", 4)
    loc = Localiser(evaluate.true_calibration(s), tracking=False)
    found_so_far, rounds = [], []
    measure, ring_centres = Localiser._measure, detector.ring_centres

    def recording_measure(self, *args, **kwargs):
        result = measure(self, *args, **kwargs)
        found_so_far.append(result.pixels)
        return result

    def recording_ring_centres(gray, starts, radii):
        rounds.append((np.array(starts, float), np.concatenate(found_so_far) if found_so_far else np.zeros((0, 2))))
        return ring_centres(gray, starts, radii)

    monkeypatch.setattr(Localiser, "_measure", recording_measure)
    monkeypatch.setattr(detector, "ring_centres", recording_ring_centres)
    found, _, _, wrong, false = evaluate._score(loc.locate(s.image), s)
    assert wrong == false == 0 and found.sum() >= len(found) - 2
    assert len(rounds) == 2
    (first, _), (second, before) = rounds
    settings = loc._settings
    taken = lambda pts: detector.BRIGHT_RETRY_TAKEN * settings.expected_radii(pts[:, 0], pts[:, 1])
    # the first round's starts are apart (each the strongest of its neighbours) ...
    d = np.linalg.norm(first[:, None] - first[None], axis=2)
    t = taken(first)
    assert len(first) > 1 and all(d[i, j] >= t[i] for i in range(len(first)) for j in range(i))
    # ... every start of the second is near a stronger one of the first, and away from every
    # marker found before it
    near_first = np.linalg.norm(second[:, None] - first[None], axis=2) < taken(second)[:, None]
    assert near_first.any(axis=1).all()
    assert len(before) and not (np.linalg.norm(second[:, None] - before[None], axis=2) < taken(second)[:, None]).any()


def test_the_disc_edge_is_located_in_linear_light():
    # The independent renderer encodes its frames with gamma 2.2. Its bend of each blurred edge
    # towards the dark side moves the black disc's edge by a share of a pixel, which the view's
    # perspective turns into a shift of the centre on the marker plane: on two 1080p scenes
    # (disc radius about 20 px, where the code's fit does not move the centre) the edges located
    # in linear light place the robots at half the error when the edge fit starts from the
    # local threshold's discs, and at less than 0.8 of it from the white centres (the default
    # search, whose start the tone curve bends less).
    for seed in (1, 2):
        s = conditions.draw("1080p-20", seed)
        calib = evaluate.true_calibration(s)
        assert calib.gamma == 2.2
        for centre_search, share in ((False, 0.6), (True, 0.8)):
            scores = []
            for gamma in (1.0, 2.2):
                loc = Localiser(dataclasses.replace(calib, gamma=gamma), tracking=False)
                loc.settings = dataclasses.replace(loc.settings, centre_search=centre_search)
                scores.append(evaluate._score(loc.locate(s.image), s))
            (found_as_is, pos_as_is, *_), (found, pos, _, wrong, false) = scores
            assert found.all() and np.array_equal(found, found_as_is) and wrong == false == 0
            assert np.sqrt(np.mean(pos ** 2)) < share * np.sqrt(np.mean(pos_as_is ** 2))


@pytest.fixture(scope="module")
def blurred_small():
    """A 640x480 frame under 1.5 px of blur whose landmarks the other searches do not find."""
    return conditions.draw("vga-blur1.5", 1)


def test_a_blurred_landmarks_code_reads_where_its_centre_dot_has_washed_out(blurred_small):
    # the dot is 2 px across at 640x480: under blur the code reads, the dot is no darker than
    # the middle grey; without the dot test the radii alone tell a landmark from a robot
    s = blurred_small
    calib = evaluate.true_calibration(s)
    loc = Localiser(calib, tracking=False)
    gray = detector.to_gray(s.image)
    ids = sorted(s.layout)
    at = _landmark_pixels(s)
    radius = loc.settings.expected_radii(at[:, 0], at[:, 1]) * (
        markers.LANDMARK_GEOMETRY.black_outer / markers.ROBOT_GEOMETRY.black_outer)
    shapes = geometry.circle_shapes(marker_measurement.CENTRE_RHO * radius)
    read = {}
    for dot in (True, False):
        measurer = marker_measurement.PlaneMeasurer(
            calib.camera_matrix, calib.distortion, calib.normalised_to_plane(calib.marker_height),
            calib.plane_to_normalised(calib.marker_height), calib.normalised_to_plane(0.0),
            calib.metres_per_pixel(calib.marker_height), None, calib.gamma, landmark_dot=dot)
        use, kind, got, *_ = measurer(gray, at, shapes, np.ones(len(at), bool), True, np.full(len(at), -1),
                                      loc.settings)
        assert (got[use] == np.array(ids)[use]).all() and (kind[use] == LANDMARK).all()
        read[dot] = int(use.sum())
    assert read[False] >= 5 and read[False] >= read[True] + 3


def test_assumed_camera_poses_map_the_floor_as_a_pinhole_camera_would():
    k = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
    for distance, tilt, direction in ((1.5, 0.0, 0.0), (1.2, 20.0, 135.0), (2.4, 10.0, 300.0)):
        h = calibrate.assumed_floor_homography(k, distance, tilt, direction)
        # the principal point looks at the floor's origin, from ``distance`` along the axis
        origin = geometry.apply_homography(h, np.array([[320.0, 240.0]]))[0]
        assert np.abs(origin).max() < 1e-9
        t, p = np.radians(tilt), np.radians(direction)
        axis = np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), -np.cos(t)])
        centre = -distance * axis
        # every pixel's ray from the camera's centre meets the floor where the homography puts it
        pixels = np.array([[0.0, 0.0], [639.0, 0.0], [100.0, 400.0], [639.0, 479.0]])
        floor = np.column_stack([geometry.apply_homography(h, pixels), np.zeros(4)])
        rays = floor - centre
        # (the rays' angles from the axis are the pixels' angles from the principal point)
        off_axis = np.degrees(np.arccos(rays @ axis / np.linalg.norm(rays, axis=1)))
        expected = np.degrees(np.arctan(np.hypot(pixels[:, 0] - 320.0, pixels[:, 1] - 240.0) / 600.0))
        assert np.abs(off_axis - expected).max() < 1e-6


def test_a_blurred_small_landmark_frame_calibrates_from_assumed_camera_poses(blurred_small, monkeypatch):
    # every other search finds fewer than four of its six landmarks; read under assumed camera
    # poses, on a marker plane and blur-aware, all six are found and the fit's checks hold
    s = blurred_small
    monkeypatch.setattr(calibrate, "SEARCH_DISTANCES_M", ())
    with pytest.raises(CalibrationError, match="need at least 4"):
        calibrate_floor(s.image, s.layout, s.camera_matrix, s.distortion, marker_height=conditions.MARKER_HEIGHT,
                        gamma=2.2)
    monkeypatch.undo()
    calib = calibrate_floor(s.image, s.layout, s.camera_matrix, s.distortion, marker_height=conditions.MARKER_HEIGHT,
                            gamma=2.2)
    true_error = evaluate.calibration_true_error_mm(calib, s, 0.0)
    assert len(calib.landmarks) >= 5
    assert np.sqrt(np.mean(true_error ** 2)) < 0.5 and true_error.max() < 1.0
    assert calib.expected_error_mm > calib.rms_error_mm
    assert np.sqrt(np.mean(true_error ** 2)) / 3 < calib.expected_error_mm < 5 * np.sqrt(np.mean(true_error ** 2))
    # and the robots are then found as with the true camera
    found, pos, _, wrong, false = evaluate._score(Localiser(calib, tracking=False).locate(s.image), s)
    truth, *_ = evaluate._score(Localiser(evaluate.true_calibration(s), tracking=False).locate(s.image), s)
    assert wrong == 0 and false == 0 and found.sum() >= truth.sum() - 1 and np.nanmax(pos[found]) < 1.5


def test_a_frame_of_noise_is_refused_without_the_search_under_assumed_poses(blurred_small, monkeypatch):
    # thousands of tolerant candidates would take the search most of a minute
    s = blurred_small
    noise = np.random.default_rng(0).integers(0, 256, s.image.shape).astype(np.uint8)
    searched = []
    real = calibrate._landmark_readings
    monkeypatch.setattr(calibrate, "_landmark_readings", lambda *a: searched.append(1) or real(*a))
    with pytest.raises(CalibrationError, match="found no landmark"):
        calibrate_floor(noise, s.layout, s.camera_matrix, s.distortion, gamma=2.2)
    assert not searched
    calibrate_floor(s.image, s.layout, s.camera_matrix, s.distortion, gamma=2.2)
    # (a frame under the limit is read under every assumed pose)
    assert len(searched) >= len(calibrate.SEARCH_DISTANCES_M) * (
        1 + (len(calibrate.SEARCH_TILTS_DEG) - 1) * calibrate.SEARCH_TILT_DIRECTIONS)


def test_line_poses_turn_the_floor_about_the_landmarks_line_and_hold_the_true_pose():
    # a pinhole camera 1.6 m up, tilted 15 deg; three landmarks on the far wall
    from types import SimpleNamespace

    k = np.array([[560.0, 0.0, 319.5], [0.0, 560.0, 239.5], [0.0, 0.0, 1.0]])
    a = np.radians(15.0)
    rotation = np.array([[1, 0, 0], [0, -np.cos(a), -np.sin(a)], [0, np.sin(a), -np.cos(a)]])
    centre = np.array([0.05, -1.6 * np.sin(a), 1.6 * np.cos(a)])
    layout = {0: (0.45, 0.45), 4: (0.0, 0.45), 1: (-0.45, 0.45), 2: (-0.45, -0.45)}
    ids = np.array([0, 4, 1])
    points = np.array([[*layout[i], 0.0] for i in ids])
    cam = (points - centre) @ rotation.T
    pixels = cam[:, :2] / cam[:, 2:] * 560.0 + k[:2, 2]
    raw = SimpleNamespace(ids=ids, centres=pixels)
    poses = calibrate._line_poses(raw, np.arange(3), layout, k, np.zeros(5))
    assert len(poses) > 100  # (a sweep, not one pose)
    for r, t in poses:
        back = (points @ r.T + t)
        assert np.abs(back[:, :2] / back[:, 2:] * 560.0 + k[:2, 2] - pixels).max() < 1e-6
        assert (-r.T @ t)[2] > 0  # the camera above the floor
    # the true pose is within half a step of one of them
    turn = [np.degrees(np.arccos(np.clip((np.trace(r @ rotation.T) - 1) / 2, -1, 1))) for r, _ in poses]
    assert min(turn) <= 0.5 * calibrate.LINE_SWEEP_STEP_DEG + 1e-6


def test_landmarks_found_on_one_line_find_the_rest_by_the_rotation_about_it(monkeypatch):
    # a hard 640x480 frame: the searches find only the near wall's three landmarks, 0, 4 and 1,
    # which leave the camera's rotation about their line open; swept through it, the far wall's
    # landmarks read where one of the rotations puts them
    s = conditions.draw("vga-hard", 9)
    args = (s.image, s.layout, s.camera_matrix, s.distortion)
    monkeypatch.setattr(calibrate, "_line_swept_landmarks", lambda gray, settings, raw, *a: raw)
    with pytest.raises(CalibrationError, match=r"found landmark\(s\) \[0, 1, 4\], need at least 4"):
        calibrate_floor(*args, marker_height=conditions.MARKER_HEIGHT, gamma=2.2)
    monkeypatch.undo()
    calib = calibrate_floor(*args, marker_height=conditions.MARKER_HEIGHT, gamma=2.2)
    assert sorted(lm.landmark_id for lm in calib.landmarks) == [0, 1, 2, 3, 4, 5]
    true_error = evaluate.calibration_true_error_mm(calib, s, 0.0)
    assert np.sqrt(np.mean(true_error ** 2)) < 0.5 and true_error.max() < 1.0
    assert calib.error_bound_mm > np.sqrt(np.mean(true_error ** 2))
    found, pos, _, wrong, false = evaluate._score(Localiser(calib, tracking=False).locate(s.image), s)
    assert wrong == 0 and false == 0 and found.all() and np.nanmax(pos[found]) < 1.5


def test_pose_sized_starts_have_the_landmark_discs_radius_under_the_pose():
    k = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
    h = calibrate.assumed_floor_homography(k, 1.5, 0.0, 0.0)
    radius = markers.LANDMARK_GEOMETRY.black_outer * 600.0 / 1.5  # 14.4 px straight down
    centres = np.array([[320.0, 240.0], [100.0, 100.0], [400.0, 300.0], [500.0, 50.0]])
    sizes = np.array([0.7, 1.05, 0.1, 1.3]) * radius  # a code ring's blob, the disc, a speck, a card
    c, sh, fc = calibrate._pose_sized(centres, geometry.circle_shapes(sizes), np.ones(4, bool), h)
    assert len(c) == 6 and np.array_equal(c[:4], centres) and fc[:4].all() and not fc[4:].any()
    assert np.allclose(c[4:], centres[[0, 3]])
    assert np.allclose(geometry.shape_size(sh[4:]), radius, rtol=1e-6)


def test_a_blurred_landmark_whose_blob_is_its_code_ring_reads_from_a_start_of_the_poses_size(monkeypatch):
    # 640x480 under blur 1.5: the tolerant searches' blobs of five landmarks are a quarter
    # smaller than their discs, and the edge fit from that size fails under every assumed pose
    s = conditions.draw("vga-blur1.5", 27)
    args = (s.image, s.layout, s.camera_matrix, s.distortion)
    monkeypatch.setattr(calibrate, "_pose_sized", lambda c, sh, fc, h: (c, sh, fc))
    with pytest.raises(CalibrationError, match=r"found landmark\(s\) \[2\], need at least 4"):
        calibrate_floor(*args, marker_height=conditions.MARKER_HEIGHT, gamma=2.2)
    monkeypatch.undo()
    calib = calibrate_floor(*args, marker_height=conditions.MARKER_HEIGHT, gamma=2.2)
    assert len(calib.landmarks) == 6
    true_error = evaluate.calibration_true_error_mm(calib, s, 0.0)
    assert np.sqrt(np.mean(true_error ** 2)) < 0.3 and true_error.max() < 0.6


def test_p3p_from_shifted_pixels_recovers_the_root_noise_made_complex(monkeypatch):
    # a hard 640x480 frame's three landmarks as the searches found them: from those pixels P3P has
    # two roots, 35 and 108 px off the fourth landmark; the true pose's root, with its twin, has
    # turned complex under half a pixel of noise. Solved again with one landmark moved a pixel,
    # and refined on the pixels as found, it is back.
    from types import SimpleNamespace

    from imagegen import render

    condition = conditions.CONDITIONS["vga-hard"]
    lens, pose = conditions.camera_for(condition, np.random.default_rng([33, sum(map(ord, condition.name))]))
    layout = {lid: (x, y) for lid, x, y in conditions.LANDMARKS}
    raw = SimpleNamespace(ids=np.array([3, 4, 5]), centres=np.array(
        [[462.682, 413.048], [315.688, 97.954], [297.255, 402.567]]), shapes=geometry.circle_shapes(np.full(3, 13.0)))
    k, dist = lens.camera_matrix, lens.distortion
    true_0 = render.project(lens, pose, np.array([[*layout[0], 0.0]]))[0]

    def off_0(poses):
        return [np.linalg.norm(cv2.projectPoints(np.array([[*layout[0], 0.0]]), r, t, k, dist)[0].reshape(2) - true_0)
                for r, t in poses]

    monkeypatch.setattr(calibrate, "P3P_SHIFTS_PX", np.zeros((1, 3, 2)))
    assert min(off_0(calibrate._poses_of(raw, np.arange(3), layout, k, dist))) > 30.0
    monkeypatch.undo()
    assert min(off_0(calibrate._poses_of(raw, np.arange(3), layout, k, dist))) < 6.0
