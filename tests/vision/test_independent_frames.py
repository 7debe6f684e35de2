"""The localiser and calibration on frames of the independent generator (imagegen), not the
project's own renderer: a few scenes of the key conditions, with floors that the benchmark
(scripts/bench_localiser.py --conditions all, 100 scenes each) measures with room to spare."""

import numpy as np
import pytest

from imagegen import conditions, evaluate, sheets
from testbed.vision import markers
from testbed.vision.calibrate import calibrate_floor
from testbed.vision.localiser import Localiser


def test_printed_sheets_carry_the_code_table():
    # the generator reads the SVG sheets only; their drawings must be the project's codes
    cards = sheets.all_cards()
    from testbed.camera.patterns import DEFAULT_ROBOT_IDS

    assert sorted(k[1] for k in cards if k[0] == "robot") == list(DEFAULT_ROBOT_IDS)
    assert len([k for k in cards if k[0] == "landmark"]) == len(markers.LANDMARK_IDS)
    angles = (np.arange(markers.CODE_BITS) + 0.5) * 2 * np.pi / markers.CODE_BITS
    middles = (0.5 * (markers.INNER_RING_FRACTION + markers.CODE_SPLIT_FRACTION),
               0.5 * (markers.CODE_SPLIT_FRACTION + markers.CODE_OUTER_FRACTION))
    for (kind, marker_id), card in cards.items():
        code = markers.robot_marker_code(marker_id) if kind == "robot" else markers.landmark_code(marker_id)
        for ring, fraction in enumerate(middles):  # inner, then outer code ring
            r = card.radius * fraction
            bits = card.sample(np.column_stack([r * np.cos(angles), r * np.sin(angles)])) > 0.5
            assert (bits == code[ring]).all(), (kind, marker_id, ring)
        centre_white = card.sample(np.zeros((1, 2)))[0] > 0.5
        assert centre_white == (kind == "robot")


def test_true_calibration_maps_projected_points_back():
    sample = conditions.draw("vga-4", 3)
    truth = evaluate.true_calibration(sample)
    points = np.column_stack([sample.poses[:, :2], np.full(len(sample.ids), conditions.MARKER_HEIGHT)])
    back = truth.pixels_to_plane(sample.project(points), conditions.MARKER_HEIGHT)
    assert np.abs(back - sample.poses[:, :2]).max() < 1e-7


@pytest.fixture(scope="module")
def frames():
    """{condition: [Sample]}: a few scenes of each key condition (rendered once per module)."""
    chosen = {"720p-nominal": (0, 1), "720p-blur1.5": (0, 1), "720p-light40": (0,), "vga-20": (0,),
              "720p-cable": (0,)}
    return {name: [conditions.draw(name, seed) for seed in seeds] for name, seeds in chosen.items()}


def _located(samples):
    found = wrong = false = 0
    total = 0
    pos, head = [], []
    for s in samples:
        loc = Localiser(evaluate.true_calibration(s), tracking=False)
        f, p, h, w, fa = evaluate._score(loc.locate(s.image), s)
        found += f.sum()
        total += len(f)
        wrong += w
        false += fa
        pos += list(p[f])
        head += list(h[f])
    return found / total, wrong, false, np.sqrt(np.mean(np.square(pos))), np.sqrt(np.mean(np.square(head)))


@pytest.mark.parametrize("name, rate, pos_rms_mm, heading_rms_deg", [
    ("720p-nominal", 1.0, 0.3, 0.3), ("720p-blur1.5", 0.85, 1.0, 1.0), ("720p-light40", 0.9, 0.3, 0.3),
    ("vga-20", 0.85, 1.0, 1.0)])
def test_detection_and_accuracy_floors(frames, name, rate, pos_rms_mm, heading_rms_deg):
    found, wrong, false, pos, head = _located(frames[name])
    print(name, found, pos, head)
    assert wrong == 0 and false == 0
    assert found >= rate
    assert pos <= pos_rms_mm
    assert head <= heading_rms_deg


def test_two_ring_markers_printed_on_the_sheets_are_read():
    """Scenes drawn from the printed sheets of the two-ring IDs 20-99 (the generator reads only
    patterns/): found with their IDs, as accurately as the one-ring ones."""
    samples = [conditions.draw("720p-nominal", seed, ids=tuple(range(20, 100))) for seed in (5, 6)]
    assert all(s.ids.min() >= 20 for s in samples)
    found, wrong, false, pos, head = _located(samples)
    assert wrong == 0 and false == 0
    assert found == 1.0 and pos <= 0.3 and head <= 0.3


def test_marker_under_a_cable_is_found(frames):
    s = frames["720p-cable"][0]
    loc = Localiser(evaluate.true_calibration(s), tracking=False)
    found, _, _, wrong, false = evaluate._score(loc.locate(s.image), s)
    assert found[s.special].all() and wrong == 0 and false == 0


def test_calibration_from_an_independent_frame_is_honest(frames):
    s = frames["720p-nominal"][0]
    calib = calibrate_floor(s.image, s.layout, s.camera_matrix, s.distortion, marker_height=conditions.MARKER_HEIGHT)
    true_error = evaluate.calibration_true_error_mm(calib, s, 0.0)
    assert len(calib.landmarks) == 6
    assert np.sqrt(np.mean(true_error ** 2)) < 0.3
    # the leave-one-out figure in the note bounds the true error from above here
    predicted = float(calib.note.split("RMS ")[1].split(" mm")[0])
    assert predicted >= 0.5 * np.sqrt(np.mean(true_error ** 2))
