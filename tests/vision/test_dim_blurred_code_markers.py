"""Small dim blurred markers (640x480, lens blur 1.5 px, some at 40 % light and JPEG 70) whose
code read right under blur while the test rings' contrast was too low; each was once missed with
the frame's true calibration and is found now.

At the true pose the blur-aware reading (marker_measurement.read_blurred) read each one's code
with a correlation of 0.97-0.99 and a lead of 4-30 (3 asked), but its least contrast was
tested on the white centre's and the outer black ring's medians: on a disc of 8-9 px radius the
blur takes most of the contrast of the white centre (2.7 px radius) and of the 1.5 px black
rings, and these came to 0.24-0.44 of the frame's least contrast, under the 0.4 asked
(BLUR_CONTRAST_FRACTION). The code sectors, the widest parts of the pattern, kept 1.2-2.9 of it;
the blur-aware reading is now held to the larger of the two (marker_measurement.blurred_contrast,
code_spread).

The crops are made by scripts/crop_independent_markers.py (see test_small_blurred_markers.py);
scripts/classify_misses.py classifies the misses they come from.
"""

import dataclasses
import os

import numpy as np
import pytest

from testbed.vision import detector, geometry, marker_measurement as mm
from testbed.vision.detector import DetectorSettings
from testbed.vision.localiser import Localiser, radius_settings
from tests.vision.test_small_blurred_markers import _calibration, assert_every_marker_is_right

# (the crops' sources, condition:seed:robot index, in the file's order)
CASES = ["vga-blur1.5:44:1", "vga-blur1.5:59:1", "vga-blur1.5:80:4", "vga-hard:20:0", "vga-hard:34:7",
         "vga-hard:63:2", "vga-hard:67:3", "vga-hard:26:1"]


def _stored_case(path, i) -> dict:
    """Case i of a file of stored crops: its arrays by name (the file's keys end in _i)."""
    with np.load(path) as stored:
        return {key[: -len(f"_{i}")]: stored[key] for key in stored.files if key.endswith(f"_{i}")}


def _settings(calib, c):
    # the thresholds of the whole frame's light, kept (the crop's own white is another)
    return dataclasses.replace(detector.for_light(DetectorSettings(**radius_settings(calib)), float(c["white"])),
                               light_reference=0.0)


# ... and markers whose white centre's test ring had 3-6 of its 28 samples below the middle grey
# (noise on a blurred, dim centre), over the blur-aware reading's 2 of old (CENTRE_DARK; now
# BLUR_CENTRE_DARK, 7)
NOISY_CASES = ["vga-hard:10:8", "vga-hard:23:4", "vga-hard:69:0", "vga-hard:71:4", "vga-hard:86:4"]
ALL_CASES = [("dim_blurred_code_markers.npz", i, name) for i, name in enumerate(CASES)] + \
    [("noisy_centre_markers.npz", i, name) for i, name in enumerate(NOISY_CASES)]


@pytest.mark.parametrize("data, i, name", ALL_CASES, ids=[c[2] for c in ALL_CASES])
def test_once_missed_dim_blurred_marker_is_found(data, i, name):
    c = _stored_case(os.path.join(os.path.dirname(__file__), "data", data), i)
    assert str(c["source"]) == name
    calib = _calibration(c)
    detections = Localiser(calib, _settings(calib, c), tracking=False).locate(c["image"])
    assert int(c["robot_id"]) in detections.ids.tolist()
    assert_every_marker_is_right(detections, c)


def test_code_spread_is_the_code_rings_contrast_not_their_extremes():
    # a ring of +-0.5 with a few outliers: the spread is 1, not what the outliers span
    q = np.tile(np.where(np.arange(112) % 16 < 8, 0.5, -0.5), (2, 1))
    q[0, :5] = 3.0
    q[1, :5] = -3.0
    assert mm.code_spread(np.ascontiguousarray(q)) == pytest.approx(1.0)
    assert mm.blurred_contrast(0.3, 1.0) == 1.0 and mm.blurred_contrast(2.0, 1.0) == 2.0


# Markers whose blur-aware reading at 640x480 reads the right code with a lead over the runner-up
# of all 344 codes short of the 3 asked (BLUR_LIKELIHOOD_RATIO), and enough over the runner-up
# among the arena's robot codes and the landmarks' (Localiser(robot_ids=...), as a run gives
# them; marker_measurement.read_pattern, _PatternTables.arena).
ARENA_DATA = os.path.join(os.path.dirname(__file__), "data", "arena_judged_markers.npz")
# (the file's crops in its order; two of them are now read in the open set as well, a quarter
# of a pixel off the rings' template's centre: see below)
ARENA_FILE = ["vga-hard:8:1", "vga-hard:45:6", "vga-hard:68:6", "vga-hard:76:1", "vga-blur1.5:13:1"]
ARENA_CASES = ["vga-hard:45:6", "vga-hard:76:1", "vga-blur1.5:13:1"]
OFF_CENTRE_CASES = ["vga-hard:8:1", "vga-hard:68:6"]


def _arena_case(source):
    c = _stored_case(ARENA_DATA, ARENA_FILE.index(source))
    assert str(c["source"]) == source
    return c


@pytest.mark.parametrize("source", ARENA_CASES)
def test_marker_judged_among_the_arenas_codes_is_found_only_with_its_ids(source):
    c = _arena_case(source)
    calib = _calibration(c)
    settings = _settings(calib, c)
    robot = int(c["robot_id"])
    arena = [int(x) for x in c["ids"]]

    def located(robot_ids):
        detections = Localiser(calib, settings, tracking=False, robot_ids=robot_ids).locate(c["image"])
        for marker_id, pose in zip(detections.ids, detections.poses):
            d = np.hypot(*(c["poses"][:, :2] - pose[:2]).T)
            nearest = int(np.argmin(d))
            assert d[nearest] < 0.02 and int(c["ids"][nearest]) == int(marker_id)  # no wrong ID, no false one
            if marker_id == robot:
                assert d[nearest] < 1e-3
        return detections.ids.tolist()

    assert robot not in located(None)  # (the open set: the lead over all codes is short)
    assert robot in located(arena)
    # an arena without this robot: its code is not among the arena's, and nothing else is read there
    assert robot not in located([x for x in arena if x != robot])
    # (and tracking's next frame reports it too, as imagegen.evaluate counts a tracking loss)
    tracker = Localiser(calib, settings, tracking=True, robot_ids=arena)
    assert robot in tracker.locate(c["image"]).ids.tolist()
    assert robot in tracker.locate(c["image"]).ids.tolist()


@pytest.mark.parametrize("source", OFF_CENTRE_CASES)
def test_marker_read_a_quarter_pixel_off_the_template_centre_is_found_in_the_open_set(source, monkeypatch):
    """Markers that read at their true pose but not at the rings' template's centre, a few tenths
    of a pixel off it: the open set of codes finds them at one of the four points a quarter of a
    pixel off the template's centre (localiser.TEMPLATE_READ_OFFSETS), right, and not without."""
    from testbed.vision import localiser

    c = _arena_case(source)
    calib = _calibration(c)
    settings = _settings(calib, c)
    robot = int(c["robot_id"])
    arena = [int(x) for x in c["ids"]]

    def located(robot_ids=None):
        detections = Localiser(calib, settings, tracking=False, robot_ids=robot_ids).locate(c["image"])
        assert_every_marker_is_right(detections, c)
        return detections.ids.tolist()

    assert robot in located()
    assert robot in located(arena)
    # read again at the template's centre only: not found
    monkeypatch.setattr(localiser, "TEMPLATE_READ_OFFSETS", np.zeros((1, 2)))
    assert robot not in located()


def test_arena_tables_hold_the_arenas_robot_codes_and_every_landmark():
    t = mm.tables()
    codes, chunks, energy = t.arena([5, 2, 2, 10 ** 6])  # (an ID without a code is left out)
    robots = np.flatnonzero(t.kinds == detector.ROBOT)
    landmarks = np.flatnonzero(t.kinds != detector.ROBOT)
    assert codes.tolist() == [robots[t.ids[robots] == 2][0], robots[t.ids[robots] == 5][0]] + landmarks.tolist()
    n_bits = len(t.sector_centres)
    assert np.array_equal(chunks[:, n_bits:2 * n_bits], t.chunks[:, codes[1] * n_bits:(codes[1] + 1) * n_bits])
    assert np.array_equal(energy, t.blur_inv_energy[:, codes])
    assert all(a.size == 0 for a in t.arena(None))


# Markers that read at their true pose but gave no candidate: the white-centre search's peak at
# the white centre rose 6-9 grey levels above its surround, under the half of the least contrast
# asked (7-11); markers under 12 px of disc radius are now asked a third
# (detector.BRIGHT_PEAK_LEVEL_SMALL).
FAINT_DATA = os.path.join(os.path.dirname(__file__), "data", "faint_centre_markers.npz")
FAINT_CASES = ["vga-hard:6:6", "vga-hard:30:2", "vga-hard:59:2", "vga-hard:97:1", "vga-hard:41:0", "vga-hard:70:4"]


@pytest.mark.parametrize("i", range(len(FAINT_CASES)), ids=FAINT_CASES)
def test_marker_with_a_faint_white_centre_is_found(i):
    c = _stored_case(FAINT_DATA, i)
    assert str(c["source"]) == FAINT_CASES[i]
    calib = _calibration(c)
    settings = _settings(calib, c)
    detections = Localiser(calib, settings, tracking=False).locate(c["image"])
    assert int(c["robot_id"]) in detections.ids.tolist()
    assert_every_marker_is_right(detections, c)
    # (a white-centre peak there now, none before)
    peaks, _ = detector.find_bright_centres(c["image"], settings)
    pixel = calib.distort(geometry.apply_homography(calib.plane_to_normalised(calib.marker_height),
                                                    c["pose"][None, :2]))[0]
    assert len(peaks) and np.linalg.norm(peaks - pixel, axis=1).min() < 2.0
