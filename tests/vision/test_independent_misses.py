"""Markers of independent frames (imagegen) that the localiser once missed, each found now.

Each case names the frame (condition, seed) and the robot (its index in the sample) with the
cause of the miss; the localiser, given the frame's true calibration, must report that robot
with its own ID within 1 mm, and nothing wrong or false in the frame."""

import numpy as np
import pytest

from imagegen import conditions, evaluate
from testbed.vision.calibrate import calibrate_floor
from testbed.vision.localiser import Localiser

CASES = [
    # Lens blur 1.5 px, dark robot tops (reflectance 0.06 and 0.25): the disc merges with the
    # top, so only the white-centre search can find the marker; its centre's response peak lay
    # within 0.8 disc radii of a stronger peak of a white code sector or of the card's margin,
    # which suppressed it (detector.BRIGHT_PEAK_WINDOW, BRIGHT_PEAK_APART).
    ("720p-blur1.5", 8, 6),
    ("720p-blur1.5", 1, 8),
    # The marker moved 3-6 px during the exposure: its code read without a misread sector, but
    # the motion smeared the thin inner black ring into the white centre and the code's white
    # sectors on two sides, so 22-25 of its 28 test samples were dark, under the 90 % asked
    # (marker_measurement.EXACT_INNER_RING_SHARE).
    ("720p-motion", 8, 3),
    ("720p-motion", 24, 0),
    # A 3 mm cable across the marker: one code sector misread where the cable crosses the code
    # ring, with too little margin for a reading with a misread sector, and the white centre
    # split by the cable (3-5 dark samples of 28, over the 10 % allowed then). The cable's line,
    # from the two dark runs on the white centre, explains the misread sector
    # (marker_measurement.cable_explains).
    ("720p-cable", 11, 6),
    ("720p-cable", 19, 1),
]


@pytest.mark.parametrize("name, seed, robot", CASES)
def test_once_missed_marker_is_found(name, seed, robot):
    sample = conditions.draw(name, seed)
    detections = Localiser(evaluate.true_calibration(sample), tracking=False).locate(sample.image)
    found, position_mm, _, wrong, false = evaluate._score(detections, sample)
    assert wrong == 0 and false == 0
    assert found[robot], f"robot ID {sample.ids[robot]} not found"
    assert position_mm[robot] < 1.0


def test_dim_landmark_frame_calibrates_with_an_honest_error():
    # 720p hard (40 % light, blur 1.5, JPEG 70): with the thresholds of a well-lit frame only
    # landmarks 3 and 5 were found and the calibration was refused; scaled to the frame's light
    # (as the localiser's full search does) it finds enough, and its expected error must be
    # within a factor of two of the true floor error
    sample = conditions.draw("720p-hard", 25)
    calib = calibrate_floor(sample.image, sample.layout, sample.camera_matrix, sample.distortion,
                            marker_height=conditions.MARKER_HEIGHT)
    true_rms = float(np.sqrt(np.mean(evaluate.calibration_true_error_mm(calib, sample, 0.0) ** 2)))
    assert true_rms < 1.0
    assert 0.5 * true_rms <= calib.expected_error_mm <= 2.0 * true_rms


def _centre_ring(dark_angles, width):
    """28 test-ring samples (white 200) dark (40) within ``width`` rad of any of ``dark_angles``."""
    from testbed.vision import marker_measurement as mm

    angles = mm.RING_ANGLE0 + np.arange(28) * 2 * np.pi / 28
    ring = np.full(28, 200.0)
    for a in dark_angles:
        ring[np.abs(np.angle(np.exp(1j * (angles - a)))) < width] = 40.0
    return ring


def test_cable_explains_only_a_sector_under_the_line():
    from testbed.vision import marker_measurement as mm

    # a line through the centre at 30 deg: dark at 30 and 210 deg on the centre ring; it crosses
    # the code ring at 30 and 210 deg too, and nowhere else
    ring = _centre_ring([np.radians(30), np.radians(210)], 0.2)
    assert mm.cable_explains(ring, 120.0, np.radians(30))
    assert mm.cable_explains(ring, 120.0, np.radians(215))
    assert not mm.cable_explains(ring, 120.0, np.radians(120))
    # one dark run (a reading centred off the white centre, the inner ring on one side): no cable
    assert not mm.cable_explains(_centre_ring([np.radians(30)], 0.6), 120.0, np.radians(30))
    # a line off the centre: dark at 0 and 90 deg, its normal at 45 deg, 0.154 disc radii out;
    # it crosses the code ring's middle (0.655 radii) at 45 +- 76 deg
    ring = _centre_ring([0.0, np.pi / 2], 0.2)
    d = mm.CENTRE_TEST_RHO * np.cos(np.pi / 4)
    half = np.arccos(d / mm.CODE_MID_RHO)
    assert mm.cable_explains(ring, 120.0, np.pi / 4 + half)
    assert mm.cable_explains(ring, 120.0, np.pi / 4 - half)
    assert not mm.cable_explains(ring, 120.0, np.pi / 4)
    assert not mm.cable_explains(ring, 120.0, np.pi / 4 + np.pi)


def test_far_dim_landmarks_found_where_the_pose_puts_them():
    # 720p hard, every card >= 30 px across: landmarks 0, 2, 3 and 5 read, 1 and 4 on the far
    # side did not (contrast 18 under the least 20; a centre dot the blur washed out), so the
    # calibration was refused. Where the pose from the four puts them, they read as blurred
    # landmark 1 reads as a blurred landmark (five in all, each checked against the others' fit).
    sample = conditions.draw("720p-hard", 101)
    calib = calibrate_floor(sample.image, sample.layout, sample.camera_matrix, sample.distortion,
                            marker_height=conditions.MARKER_HEIGHT)
    true_rms = float(np.sqrt(np.mean(evaluate.calibration_true_error_mm(calib, sample, 0.0) ** 2)))
    used = {r.landmark_id for r in calib.landmarks}
    assert {0, 1, 2, 3, 5} <= used
    assert true_rms < 0.6


def test_blurred_landmark_read_from_its_white_centre():
    # 720p, blur 1.5 px: landmark 4's outer edge came out 4 % small and 0.3 px off, where the
    # test ring of its thin outer black ring fell onto the margin, so neither reading passed and
    # the calibration was refused (landmarks 0, 2, 3, 5: three on one wall). Read as a blurred
    # landmark around its white centre's ellipse (localiser.detect_markers), it is found.
    sample = conditions.draw("720p-blur1.5", 44)
    calib = calibrate_floor(sample.image, sample.layout, sample.camera_matrix, sample.distortion,
                            marker_height=conditions.MARKER_HEIGHT)
    assert 4 in {r.landmark_id for r in calib.landmarks}
    true_rms = float(np.sqrt(np.mean(evaluate.calibration_true_error_mm(calib, sample, 0.0) ** 2)))
    assert true_rms < 1.0
