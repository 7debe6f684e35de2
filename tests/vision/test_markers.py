import functools
import hashlib
import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

from testbed.errors import ConfigurationError
from testbed.vision import markers as m


def _raster(shapes, size_m, px=600):
    """Draw shapes top-down at px pixels over size_m metres; returns (image float, scale)."""
    scale = px / size_m
    image = np.zeros((px, px), np.float32)
    for polygon, reflectance in shapes:
        pts = np.round((polygon * [1, -1]) * scale * 16 + px / 2 * 16).astype(np.int32)
        cv2.fillPoly(image, [pts], float(reflectance), lineType=cv2.LINE_AA, shift=4)
    return image, scale


def _read_bits(image, scale, geometry):
    """Cells (2, CODE_BITS) read at the middle of the inner and of the outer code ring."""
    angles = (np.arange(m.CODE_BITS) + 0.5) * 2 * np.pi / m.CODE_BITS
    c = image.shape[0] / 2
    out = []
    for radius in (0.5 * (geometry.code_inner + geometry.code_split), 0.5 * (geometry.code_split + geometry.code_outer)):
        cols = np.round(c + radius * np.cos(angles) * scale).astype(int)
        rows = np.round(c - radius * np.sin(angles) * scale).astype(int)
        out.append(image[rows, cols] > 0.5)
    return np.array(out)


def _all_codes():
    return np.vstack([m.robot_code_table(), m.landmark_code_table()])


def _turns(code):
    return np.stack([np.roll(code, k, axis=1) for k in range(m.CODE_BITS)])  # (14, 2, 14)


def test_enough_ids():
    assert len(m.ROBOT_IDS) >= 100 and len(m.LANDMARK_IDS) >= 24


def test_codes_are_far_apart_under_every_relative_rotation():
    """Exhaustive over all pairs: >= 3 sectors (>= 4 for a two-ring code) and >= 6 cells apart."""
    table = _all_codes()
    turns = np.stack([_turns(c) for c in table])  # (C, 14, 2, 14)
    legacy = np.zeros(len(table), bool)
    legacy[list(m.LEGACY_ROBOT_IDS)] = True
    legacy[len(m.ROBOT_IDS) + np.array(m.LEGACY_LANDMARK_IDS)] = True
    for i, code in enumerate(table):
        diff = turns[i + 1:] != code[None, None]  # (C - i - 1, 14, 2, 14)
        cells = diff.sum(axis=(2, 3)).min(axis=1)
        sectors = diff.any(axis=2).sum(axis=2).min(axis=1)
        assert cells.min(initial=99) >= 6
        assert sectors.min(initial=99) >= 3
        both_legacy = legacy[i] & legacy[i + 1:]
        assert sectors[~both_legacy].min(initial=99) >= 4
    # the helpers agree with the exhaustive check on one pair
    assert m.rotational_distance(table[0], table[1]) >= 6 and m.rotational_sector_distance(table[0], table[1]) >= 3


def test_heading_is_unique_for_every_code():
    """Every code differs from its own rotations in >= 4 sectors and >= 8 cells."""
    for code in _all_codes():
        diff = _turns(code)[1:] != code[None]
        assert diff.any(axis=1).sum(axis=1).min() >= 4
        assert diff.sum(axis=(1, 2)).min() >= 8


def test_one_misread_sector_decodes_right_and_two_never_make_another_id():
    """Exhaustive over every code, rotation and misread sector (any wrong pair of cells): the
    nearest code within one sector is the true one; two misread sectors never give a valid code."""
    table = _all_codes()
    n = m.CODE_BITS
    turns = np.stack([_turns(c) for c in table]).reshape(-1, 2, n)  # (C * 14, 2, 14)
    weights = 1 << np.arange(2 * n, dtype=np.int64)  # inner ring bits 0-13, outer 14-27
    words = turns.reshape(len(turns), -1) @ weights
    valid = set(words.tolist())
    # every misread of one sector: its inner cell, its outer cell, or both
    flips = np.array([(1 << s) * a + (1 << (s + n)) * b for s in range(n) for a, b in ((1, 0), (0, 1), (1, 1))])
    sector_mask = (1 << n) - 1
    for idx, code in enumerate(table):
        reads = int(code.reshape(-1) @ weights) ^ flips  # (42,)
        diff = reads[:, None] ^ words[None, :]  # (42, C * 14) differing cells
        sectors = (diff | (diff >> n)) & sector_mask  # differing sectors
        within_one = (sectors & (sectors - 1)) == 0  # at most one sector differs
        assert (np.flatnonzero(within_one.any(axis=0)) == [idx * n]).all()
        assert within_one[:, idx * n].all()
    # two misread sectors: every pair of sectors, each with its inner cell, its outer cell or both
    # wrong (91 pairs x 9 = 819 readings of every code, all at once), is not a code
    one = np.array([(1 << s) * a + (1 << (s + n)) * b for s in range(n) for a, b in ((1, 0), (0, 1), (1, 1))])
    sector_of = np.repeat(np.arange(n), 3)
    pairs = sector_of[:, None] < sector_of[None, :]
    two = (one[:, None] ^ one[None, :])[pairs]  # (819,)
    reads = (table.reshape(len(table), -1).astype(np.int64) @ weights)[:, None] ^ two[None, :]
    assert not np.isin(reads, words).any()


def test_todays_one_ring_codes_keep_their_ids():
    """The 20 robot and 12 landmark codes printed before the second ring read as the same IDs."""
    legacy_robot = ("00101010100111", "01010111011011", "00010110010101")
    for marker_id, text in enumerate(legacy_robot):
        bits = np.array([c == "1" for c in text])
        np.testing.assert_array_equal(m.robot_marker_code(marker_id), np.stack([bits, bits]))
    assert len(m.LEGACY_ROBOT_IDS) == 20 and len(m.LEGACY_LANDMARK_IDS) == 12
    for marker_id in m.LEGACY_ROBOT_IDS:
        code = m.robot_marker_code(marker_id)
        assert (code[0] == code[1]).all()
    first_new = m.robot_marker_code(len(m.LEGACY_ROBOT_IDS))
    assert (first_new[0] != first_new[1]).any()


def test_printed_ids_keep_their_codes():
    """Robot IDs 0-199 and landmark IDs 0-23 (the table before its extension, on printed cards)
    keep their codes and order: the table only ever grows at its end."""
    robots = ",".join(m._ROBOT_CODES[:200]).encode()
    landmarks = ",".join(m._LANDMARK_CODES[:24]).encode()
    assert hashlib.sha256(robots).hexdigest()[:16] == "6b05c9b6ed1f2913"
    assert hashlib.sha256(landmarks).hexdigest()[:16] == "51d337da2db24535"


@functools.lru_cache(maxsize=1)
def _search_script():
    path = Path(__file__).resolve().parents[2] / "scripts" / "make_marker_codes.py"
    spec = importlib.util.spec_from_file_location("make_marker_codes", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    return script


def test_search_script_reproduces_the_table():
    """scripts/make_marker_codes.py gives the committed code_table.py byte for byte, so the
    extension is the same greedy search continued, not a hand-made list."""
    script = _search_script()
    robot, landmark = script.search(len(m.ROBOT_IDS), len(m.LANDMARK_IDS))
    assert script.render(robot, landmark) == script.TABLE.read_text()


def test_no_code_is_more_alike_under_blur_than_the_first_version_allowed():
    """Under each blur the blur-aware reading models, the blurred ring profile of every code added
    after the first version correlates with every other code's, under every rotation, no more than
    the first version's two most alike codes do; and those reach the search's bounds within 0.001."""
    script = _search_script()
    table = _all_codes()
    first = np.zeros(len(table), bool)
    first[:200] = True
    first[len(m.ROBOT_IDS):] = True
    turns = np.stack([_turns(c) for c in table]).reshape(-1, 2, m.CODE_BITS)  # (C * 14, 2, 14)
    for sigma, most in script.BLUR:
        p = script.blur_profiles(table, sigma)
        corr = np.einsum("ip,jkp->ijk", p, script.blur_profiles(turns, sigma).reshape(len(table), m.CODE_BITS, -1))
        corr = corr.max(axis=2)
        np.fill_diagonal(corr, -1.0)
        assert corr[~first].max() <= most
        assert most - 0.001 <= corr[np.ix_(first, first)].max() <= most


def test_two_ring_codes_pass_the_search_filters():
    """Every two-ring code: no isolated cell (blur washes it out first), >= 4 black/white edges in
    each ring (the sector phase), rings that differ, and >= 8 cells from every one-ring code under
    every rotation (a damaged one-ring reading must not come near it)."""
    table = _all_codes()
    legacy = np.zeros(len(table), bool)
    legacy[list(m.LEGACY_ROBOT_IDS)] = True
    legacy[len(m.ROBOT_IDS) + np.array(m.LEGACY_LANDMARK_IDS)] = True
    new = table[~legacy]
    assert len(new) == len(table) - 32
    left = new != np.roll(new, 1, axis=2)
    right = new != np.roll(new, -1, axis=2)
    across = new != new[:, ::-1]
    assert not (left & right & across).any()
    assert left.sum(axis=2).min() >= 4
    assert (new[:, 0] != new[:, 1]).any(axis=1).all()
    old_turns = np.stack([_turns(c) for c in table[legacy]]).reshape(-1, 2, m.CODE_BITS)  # (32 * 14, 2, 14)
    cells = (new[:, None] != old_turns[None]).sum(axis=(2, 3))
    assert cells.min() >= 8


def test_black_part_stays_connected():
    """Every code has a sector black in both rings, joining the inner and outer black rings."""
    for code in _all_codes():
        assert (~code[0] & ~code[1]).any()


@pytest.mark.parametrize("marker_id", list(m.ROBOT_IDS[:24]) + list(m.ROBOT_IDS[-4:]))
def test_robot_shapes_draw_their_code(marker_id):
    image, scale = _raster(m.robot_marker_shapes(marker_id), m.ROBOT_MARKER_DIAMETER)
    np.testing.assert_array_equal(_read_bits(image, scale, m.ROBOT_GEOMETRY), m.robot_marker_code(marker_id))
    c = image.shape[0] // 2
    assert image[c, c] > 0.5  # white centre
    assert m.ROBOT_MARKER_DIAMETER <= 0.060


@pytest.mark.parametrize("landmark_id", list(m.LANDMARK_IDS))
def test_landmark_shapes_draw_code_and_dot(landmark_id):
    image, scale = _raster(m.landmark_shapes(landmark_id), m.LANDMARK_DIAMETER)
    np.testing.assert_array_equal(_read_bits(image, scale, m.LANDMARK_GEOMETRY), m.landmark_code(landmark_id))
    c = image.shape[0] // 2
    assert image[c, c] < 0.5  # black dot where a robot marker is white


def test_shapes_follow_contract():
    for polygon, reflectance in m.robot_marker_shapes(3) + m.landmark_shapes(2):
        assert polygon.ndim == 2 and polygon.shape[1] == 2 and polygon.dtype == float
        assert 0.0 <= reflectance <= 1.0
    circle = m.robot_marker_shapes(0)[0][0]
    assert len(circle) >= 96
    assert np.allclose(np.hypot(*circle.T), m.ROBOT_MARKER_DIAMETER / 2)


def test_bad_id_names_the_range():
    with pytest.raises(ConfigurationError, match="from 0 to"):
        m.robot_marker_shapes(len(m.ROBOT_IDS))
    with pytest.raises(ConfigurationError):
        m.landmark_shapes(-1)


def test_synthetic_frames_of_two_ring_ids_decode_right(bench_camera, bench_calibration):
    """The benchmark's hard camera (tilt, lens, blur, noise, motion) with two-ring robot IDs only:
    every visible robot found with its ID, as accurately as the one-ring IDs."""
    from testbed.vision import benchset
    from testbed.vision.localiser import Localiser

    new_ids = tuple(i for i in m.ROBOT_IDS if i not in m.LEGACY_ROBOT_IDS)
    frames = list(benchset.generate(10, seed=41, robots=(8, 12), camera=bench_camera, ids=new_ids))
    assert sum(int(i) >= 200 for _, t in frames for i in t.ids) > 30  # the codes added last, too
    score = benchset.Score()
    localiser = Localiser(bench_calibration, tracking=False)
    for frame, truth in frames:
        score.add(localiser.locate(frame), truth)
    s = score.summary()
    assert s["visible"] > 80
    assert s["detected"] == s["visible"]
    assert s["id_errors"] == 0 and s["false_detections"] == 0
    assert s["position_rms_mm"] < 0.5 and s["heading_rms_deg"] < 0.5


def test_two_ring_landmarks_calibrate_a_camera():
    """A camera calibrated from landmarks 12-23 only: each is found, none mistaken for a robot."""
    from testbed.vision import benchset
    from testbed.vision.localiser import Localiser

    spots = [(0.45, 0.45), (-0.45, 0.45), (-0.45, -0.45), (0.45, -0.45), (0.0, 0.45), (0.0, -0.45)]
    ids = [i for i in m.LANDMARK_IDS if i not in m.LEGACY_LANDMARK_IDS][:6]
    camera = benchset.bench_camera(seed=3, settings={"landmarks": [{"id": i, "x": x, "y": y}
                                                                   for i, (x, y) in zip(ids, spots)]})
    calibration = benchset.calibrate_bench_camera(camera)
    frame, _ = camera.snapshot([], [], t=0.0)
    d = Localiser(calibration, tracking=False).locate(frame)
    assert sorted(d.landmark_ids) == sorted(ids)
    assert len(d.ids) == 0
