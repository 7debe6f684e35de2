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
