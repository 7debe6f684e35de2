"""A full search's reading whose code fit moved the centre too far for one fit
(marker_measurement.CODE_FIT_RETRY_OFFSET): sampled again where the fit went, and fitted there."""

import numpy as np

from imagegen import evaluate, tags
from testbed.vision.localiser import Localiser


def test_a_reading_whose_code_fit_went_too_far_is_fitted_again_where_it_went():
    # 640x480 hard, scene 21's next frame: the edge fit of robot 10 (disc radius 8.1 px) stayed
    # 0.6 px off its centre, where its code still reads; the fit from there asked for more than
    # CODE_FIT_MAX_OFFSET, and the reading kept the edge fit's centre, 2.1 mm and 3.9 deg off
    _, truth = tags.draw_families("vga-hard", 21, families=("ours",))
    later, later_truth = tags.draw_next_frame("vga-hard", 21)
    calibration = evaluate.true_calibration(truth)
    det = Localiser(calibration, tracking=False).locate(later)
    k = int(np.flatnonzero(later_truth.ids == 10)[0])
    j = np.flatnonzero(det.ids == 10)
    assert len(j) == 1
    pose = det.poses[j[0]]
    error_mm = 1e3 * np.hypot(*(pose[:2] - later_truth.poses[k, :2]))
    heading_deg = np.degrees(np.angle(np.exp(1j * (pose[2] - later_truth.poses[k, 2]))))
    assert error_mm < 0.3 and abs(heading_deg) < 1.0, (error_mm, heading_deg)
    # the edge fit's centre is where the search put it, well off the marker's centre
    true_pixel = calibration.plane_to_pixels(later_truth.poses[k:k + 1, :2], 0.053)[0]
    assert np.hypot(*(det.pixels[j[0]] - true_pixel)) > 0.4

