"""Tracking's reading of an expected code (marker_measurement._best_two_expecting) gives what the
full reading gives, and low-contrast exact readings (EXACT_CONTRAST_FRACTION)."""

import numpy as np
import pytest

from imagegen import conditions, evaluate
from testbed.vision import markers
from testbed.vision import marker_measurement as mm
from testbed.vision.localiser import Localiser

from tests.vision.test_code_reading_cable import BLACK, SETTINGS, WHITE, pattern_values


def _read(values, expected, min_contrast=SETTINGS.min_contrast, blur=True, look_up=False):
    t = mm.tables()
    nb = t.neighbours() if expected >= 0 or look_up else (t.no_neighbours, t.no_neighbours)
    kernels, energy = (t.blur_kernels, t.blur_inv_energy) if blur else (t.blur_kernels[:0], t.blur_inv_energy[:0])
    return mm.read_pattern(values, t.n_rings, t.ring_len, t.n_code_rhos, t.edge_cos, t.edge_sin, t.sector_centres,
                           t.rotated_t, t.chunks, min_contrast, SETTINGS.max_bit_errors, SETTINGS.min_code_margin,
                           expected, *nb, t.word_index() if look_up else t.no_word_index, kernels, energy,
                           *t.no_arena)


def test_expected_code_reading_matches_the_full_reading():
    # noisy, smeared readings of random codes, expecting their own ID or another: the reading
    # that expects an ID gives what the full one gives (the same acceptance, code, rotation,
    # misread sectors and margin; measure_markers then rejects a code other than the expected)
    rng = np.random.default_rng(5)
    table = markers.robot_code_table()
    accepted = rejected = 0
    for _ in range(600):
        robot_id = int(rng.integers(len(table)))
        values = pattern_values(table[robot_id], rng.uniform(0, 2 * np.pi))
        values = values + rng.normal(0, rng.uniform(5, 70), len(values))
        # (a crude blur: each sample mixed with its neighbour along the ring)
        values = 0.7 * values + 0.3 * np.roll(values, 1)
        expected = robot_id if rng.uniform() < 0.7 else int(rng.integers(len(table)))
        full = _read(values, -1)
        tracked = _read(values, expected)
        assert tracked[:4] == full[:4] and abs(tracked[4] - full[4]) < 1e-9
        # (and so does a full reading that looks its exact signs up, as measure_markers does)
        looked_up = _read(values, -1, look_up=True)
        assert looked_up[:4] == full[:4] and abs(looked_up[4] - full[4]) < 1e-9
        if full[0] and full[1] == expected:
            accepted += 1
        else:
            rejected += 1
    assert accepted > 100 and rejected > 100


def test_exact_reading_needs_less_contrast_than_one_with_a_misread_sector():
    code = markers.robot_code_table()[7]
    values = pattern_values(code, 0.3)
    dim = BLACK + (values - BLACK) * 0.16  # contrast 25.6 grey levels, below the least of 30
    assert _read(dim, -1)[0] and _read(dim, -1)[1] == 7
    assert not _read(dim, -1, min_contrast=25.6 / mm.EXACT_CONTRAST_FRACTION + 1.0, blur=False)[0]
    # (the blur-aware reading, tried when the exact one fails, has its own least contrast)
    blurred = _read(dim, -1, min_contrast=25.6 / mm.EXACT_CONTRAST_FRACTION + 1.0)
    assert blurred[0] and blurred[1] == 7
    assert not _read(dim, -1, min_contrast=25.6 / mm.BLUR_CONTRAST_FRACTION + 1.0)[0]
    # one misread sector (a white cell printed black) needs the full contrast
    broken_code = code.copy()
    broken_code[0, np.flatnonzero(code[0])[0]] = False
    broken = pattern_values(broken_code, 0.3)
    full = _read(broken, -1)
    assert full[0] and full[1] == 7 and full[3] == 1
    # (the blur-aware reading left out: it would accept this one on its own, stricter, terms)
    assert not _read(BLACK + (broken - BLACK) * 0.16, -1, blur=False)[0]


# 720p hard (40 % light, a light gradient, blur 1.5, JPEG 70): five markers at the dark side of
# the frame read exactly (margins 0.18-0.30) with 22-28 grey levels of contrast, under the frame's
# least contrast of 30 (marker_measurement.EXACT_CONTRAST_FRACTION).
@pytest.mark.parametrize("name, seed, robots", [("720p-hard", 29, [0, 3, 4, 5, 6])])
def test_once_missed_dim_markers_are_found(name, seed, robots):
    sample = conditions.draw(name, seed)
    loc = Localiser(evaluate.true_calibration(sample))
    found, position_mm, _, wrong, false = evaluate._score(loc.locate(sample.image), sample)
    assert wrong == 0 and false == 0
    assert found[robots].all() and position_mm[robots].max() < 1.5
    # and tracking (which reads each window expecting its track's ID) finds them again
    again, _, _, wrong, false = evaluate._score(loc.locate(sample.image), sample)
    assert wrong == 0 and false == 0 and again[robots].all()
