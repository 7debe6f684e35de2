"""Reading a code under a cable across the card (marker_measurement.margin_chord, read_under_cable).

Synthetic patterns (sharp, white 200, black 40) at the sampling points of detector._PATTERN_LOCAL,
and independent frames whose cabled marker the reading once missed."""

import numpy as np
import pytest

from imagegen import conditions, evaluate
from testbed.vision import detector, markers
from testbed.vision import marker_measurement as mm
from testbed.vision.localiser import Localiser

WHITE, BLACK, CABLE = 200.0, 40.0, 25.0
SETTINGS = detector.DetectorSettings()


def pattern_values(code, heading, cables=(), margin_cables=None):
    """Grey values (P,) at detector._PATTERN_LOCAL of a robot marker with code (2, 14) bool turned
    by heading (rad), crossed by lines ``cables`` [(normal angle, distance, half width)] (disc
    radii); ``margin_cables`` (default: the same) are the lines drawn on the card's margin."""
    local = detector._PATTERN_LOCAL
    rho = np.hypot(local[:, 0], local[:, 1])
    theta = np.arctan2(local[:, 1], local[:, 0])
    sector = (np.floor(((theta - heading) % (2 * np.pi)) / (2 * np.pi / markers.CODE_BITS)).astype(int)
              % markers.CODE_BITS)
    v = np.full(len(local), BLACK)
    v[rho < mm.CENTRE_RHO] = WHITE
    inner = (rho >= mm.INNER_RING_RHO) & (rho < mm.SPLIT_RHO)
    outer = (rho >= mm.SPLIT_RHO) & (rho < mm.CODE_OUTER_RHO)
    v[inner] = np.where(code[0, sector[inner]], WHITE, BLACK)
    v[outer] = np.where(code[1, sector[outer]], WHITE, BLACK)
    margin = rho >= 1.0
    v[margin] = WHITE
    for lines, where in ((cables, ~margin), (cables if margin_cables is None else margin_cables, margin)):
        for a, d, w in lines:
            v[where & (np.abs(rho * np.cos(theta - a) - d) <= w)] = CABLE
    return v


def read(values, blur=True):
    """read_pattern of values; ``blur=False``: without the blur-aware reading of a failed one."""
    t = mm.tables()
    kernels, energy = (t.blur_kernels, t.blur_inv_energy) if blur else (t.blur_kernels[:0], t.blur_inv_energy[:0])
    return mm.read_pattern(values, t.n_rings, t.ring_len, t.n_code_rhos, t.edge_cos, t.edge_sin, t.sector_centres,
                           t.rotated_t, t.chunks, SETTINGS.min_contrast, SETTINGS.max_bit_errors,
                           SETTINGS.min_code_margin, -1, t.no_neighbours, t.no_neighbours, t.no_word_index, kernels,
                           energy, *t.no_arena)


def without_margin(values):
    return values[:len(values) - mm.MARGIN_SAMPLES]


CABLE_HALF = 1.5e-3 / markers.ROBOT_GEOMETRY.black_outer  # a 3 mm cable, in disc radii


@pytest.mark.parametrize("robot_id", [3, 150])
def test_cable_off_the_white_centre_reads_with_its_cells_left_out(robot_id):
    # a one-ring and a two-ring code; the line misses the white centre's test ring, so the
    # white centre gives no hint of it, and it crosses the code band on both sides
    # (half width 0.09: the 3 mm cable widened by about 1 px of blur at 720p)
    code = markers.robot_code_table()[robot_id]
    values = pattern_values(code, 0.7, [(0.2, 0.36, 0.09)])
    ok, row, rotation, errors, margin, _, _ = read(values)
    assert ok and row == robot_id and errors >= 2
    assert abs(np.angle(np.exp(1j * (rotation - 0.7)))) < 0.05
    # without the card margin's ring (and without the blur-aware reading: the reading before
    # either) the two misread sectors reject it
    ok_old, _, _, errors_old, *_ = read(without_margin(values), blur=False)
    assert not ok_old and errors_old == 2


def test_margin_chord_finds_the_line_and_refuses_other_shapes():
    angles = mm.RING_ANGLE0 + np.arange(mm.MARGIN_SAMPLES) * 2 * np.pi / mm.MARGIN_SAMPLES
    p = mm.MARGIN_RHO * np.column_stack([np.cos(angles), np.sin(angles)])
    a, d = 0.4, 0.3
    ring = np.where(np.abs(p @ [np.cos(a), np.sin(a)] - d) <= 0.06, CABLE, WHITE)
    chord = np.zeros(2)
    assert mm.margin_chord(ring, BLACK, WHITE - BLACK, chord)
    assert abs(np.angle(np.exp(1j * (chord[0] - a)))) < 0.05 and abs(chord[1] - d) < 0.03
    # one dark run (a neighbour's edge), a long one, three, or a dark margin: no line
    one = np.where(np.abs(angles - 2.0) < 0.15, CABLE, WHITE)
    long = np.where(np.abs(angles - 2.0) < 0.5, CABLE, WHITE)
    three = np.where(np.min(np.abs(angles[:, None] - [1.0, 3.0, 5.0]), axis=1) < 0.06, CABLE, WHITE)
    dark = np.where(ring == CABLE, CABLE, BLACK + 20.0)
    for bad in (one, long, three, dark, np.full(mm.MARGIN_SAMPLES, WHITE)):
        assert not mm.margin_chord(bad, BLACK, WHITE - BLACK, chord)


def test_cables_never_give_a_wrong_id():
    # every robot code under cables of every direction and offset (and decoys: the margin shows
    # another line than the one across the code) reads as itself or not at all
    rng = np.random.default_rng(3)
    table = markers.robot_code_table()
    right = total = 0
    for robot_id in range(len(table)):
        for _ in range(6):
            a, d, h = rng.uniform(0, 2 * np.pi), rng.uniform(0.0, 0.45), rng.uniform(0, 2 * np.pi)
            w = CABLE_HALF * rng.uniform(1.0, 1.6)
            decoy = [(rng.uniform(0, 2 * np.pi), rng.uniform(0.0, 0.9), w)] if rng.uniform() < 0.3 else None
            ok, row, *_ = read(pattern_values(table[robot_id], h, [(a, d, w)], decoy))
            assert not ok or row == robot_id, (robot_id, a, d, h, decoy)
            right += ok and decoy is None
            total += decoy is None
    assert right >= 0.9 * total


# A 3 mm cable across the marker, once missed: the line missed the white centre's test ring (or
# crossed it in one run at its edge), so the misread sectors (one or two) had no explanation; the
# card margin's ring shows the line (read_under_cable).
CASES = [("720p-cable", 13, 2), ("720p-cable", 34, 0), ("720p-cable", 73, 2)]


@pytest.mark.parametrize("name, seed, robot", CASES)
def test_once_missed_cabled_marker_is_found(name, seed, robot):
    sample = conditions.draw(name, seed)
    assert sample.special[robot]
    for loc in (Localiser(evaluate.true_calibration(sample), tracking=False),
                Localiser(evaluate.true_calibration(sample), tracking=False, bias_correction=False)):  # NumPy stages
        found, position_mm, _, wrong, false = evaluate._score(loc.locate(sample.image), sample)
        assert wrong == 0 and false == 0
        assert found[robot], f"robot ID {sample.ids[robot]} not found"
        assert position_mm[robot] < 1.0
