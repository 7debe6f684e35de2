"""The blur-aware reading (marker_measurement.read_blurred, blur_models) of readings that fail.

Synthetic markers drawn 4x super-sampled, blurred by a Gaussian and sampled at detector._PATTERN_LOCAL,
and independent frames whose markers the reading once missed."""

import math

import cv2
import numpy as np
import pytest
from numba import njit

from imagegen import conditions, evaluate
from testbed.vision import detector, markers
from testbed.vision import marker_measurement as mm
from testbed.vision.localiser import Localiser

from tests.vision.test_code_reading_cable import read

SIZE = 48  # px


def blurred_values(code, heading, radius_px, sigma_px, noise=0.0, rng=None):
    """Values (P,) at the pattern's sampling points of a robot marker of disc radius radius_px,
    code (2, 14) bool turned by heading, blurred by sigma_px (white 200, black 40, a grey 100
    surround outside the card)."""
    ss = 4
    n = SIZE * ss
    c = (n - 1) / 2.0
    y, x = np.mgrid[0:n, 0:n]
    rho = np.hypot(x - c, y - c) / (radius_px * ss)
    theta = np.arctan2(y - c, x - c)
    sector = (np.floor(((theta - heading) % (2 * np.pi)) / (2 * np.pi / markers.CODE_BITS)).astype(int)
              % markers.CODE_BITS)
    img = np.full((n, n), 40.0)
    img[rho < mm.CENTRE_RHO] = 200.0
    for g, (a, b) in enumerate([(mm.INNER_RING_RHO, mm.SPLIT_RHO), (mm.SPLIT_RHO, mm.CODE_OUTER_RHO)]):
        m = (rho >= a) & (rho < b)
        img[m] = np.where(code[g, sector[m]], 200.0, 40.0)
    img[(rho >= 1.0) & (rho < markers.ROBOT_GEOMETRY.card / markers.ROBOT_GEOMETRY.black_outer)] = 200.0
    img[rho >= markers.ROBOT_GEOMETRY.card / markers.ROBOT_GEOMETRY.black_outer] = 100.0
    img = img.reshape(SIZE, ss, SIZE, ss).mean(axis=(1, 3))
    img = cv2.GaussianBlur(img, (0, 0), sigma_px)
    if noise:
        img = img + rng.normal(0, noise, img.shape)
    gray = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    centre = (SIZE - 1) / 2.0
    local = detector._PATTERN_LOCAL
    return np.array([mm.bilinear(gray, centre + radius_px * p[0], centre + radius_px * p[1]) for p in local])


@pytest.mark.parametrize("robot_id, radius_px", [(3, 10.0), (120, 12.0), (77, 14.0)])
def test_small_blurred_marker_reads_under_blur(robot_id, radius_px):
    # a disc of 10-14 px radius (640x480 to 720p) under a blur of 1.5 px: 2-4 sectors misread at
    # their middles (a one-ring code at 10 px, two-ring codes at 12 and 14 px), so the soft-bit
    # reading refuses it; its blurred profile still fits its own code best
    code = markers.robot_code_table()[robot_id]
    values = blurred_values(code, 0.4, radius_px, 1.5)
    assert not read(values, blur=False)[0]
    ok, row, rotation, _, margin, _, _ = read(values)
    assert ok and row == robot_id and margin > 0
    assert abs(np.angle(np.exp(1j * (rotation - 0.4)))) < 0.1


def test_blurred_readings_never_give_a_wrong_id():
    # every robot code, small and blurred (some beyond what can be read), with noise: its own ID or none
    rng = np.random.default_rng(11)
    table = markers.robot_code_table()
    right = 0
    for robot_id in range(len(table)):
        for radius, sigma in ((10.0, 1.5), (8.0, 2.0)):
            values = blurred_values(table[robot_id], rng.uniform(0, 2 * np.pi), radius, sigma, 3.0, rng)
            ok, row, *_ = read(values)
            assert not ok or row == robot_id, (robot_id, radius, sigma)
            right += ok and radius == 10.0
    assert right >= 0.7 * len(table)  # (243 of the 320 at 10 px)


def test_blur_models_are_normalised_profiles():
    t = mm.tables()
    k, e = t.blur_kernels, t.blur_inv_energy
    assert k.shape[:3] == (len(mm.BLUR_SIGMAS), 2, 2) and e.shape == (len(mm.BLUR_SIGMAS), len(detector._ALL_CODES))
    # a ring's own cells weigh more on its samples than the other ring's, the more so the less blur
    own = k[:, 0, 0].sum(axis=1)
    other = k[:, 0, 1].sum(axis=1)
    assert (own > other).all() and (np.diff(other / own) > 0).all()
    # an all-white or all-black ring has no profile once its mean is removed: a code's norm comes
    # from its black/white edges, and more edges give more of it at every blur
    assert (e > 0).all()


# 640x480, blur 1.5 px: the disc is about 21 px across and a code sector 2.3-3.3 px wide, so the
# soft bits at the sector middles misread 1-3 sectors of robots 0, 2, 3 and 4 (only robot 1 was
# found); their blurred profiles read them (true calibration). Seed 3, robots 1 and 5: the two
# markers that only the one-ring reading at 0.60-0.77 disc radii had found, before the two-ring
# codes needed samples in the inner ring (found by none of the readings since).
@pytest.mark.parametrize("name, seed, robots", [("vga-blur1.5", 1, [0, 2, 3, 4]), ("vga-blur1.5", 3, [1, 5])])
def test_once_missed_blurred_markers_are_found(name, seed, robots):
    sample = conditions.draw(name, seed)
    detections = Localiser(evaluate.true_calibration(sample), tracking=False).locate(sample.image)
    found, position_mm, _, wrong, false = evaluate._score(detections, sample)
    assert wrong == 0 and false == 0
    assert found[robots].all() and position_mm[robots].max() < 2.5


def _read_blurred_reference(q, phase, kernels, inv_energy, rotated_t):
    """read_blurred in array operations: each blur's correlation of every row, then the best blur's
    best row, its correlation and the runner-up's."""
    rings, samples = q.shape
    n_sig, _, _, width = kernels.shape
    n_bits = rotated_t.shape[1] // inv_energy.shape[1]
    spc = samples // n_bits
    pos = phase * samples / (2 * np.pi) + np.arange(samples)
    pos -= np.floor(pos / samples) * samples
    i0 = np.floor(pos).astype(int) % samples
    frac = pos - np.floor(pos)
    aligned = q[:, i0] * (1 - frac) + q[:, (i0 + 1) % samples] * frac
    aligned -= aligned.mean(axis=1, keepdims=True)
    qn = np.linalg.norm(aligned)
    window = (spc * np.arange(n_bits)[:, None] + np.arange(width)[None, :] + mm.BLUR_WINDOW_START) % samples
    best = (-np.inf, -1, -np.inf)
    for s in range(n_sig):
        # f[h, b] = sum over g, l of kernels[s, g, h, l] aligned[g, window[b, l]]
        f = np.einsum("ghl,gbl->hb", kernels[s], aligned[:, window]).ravel()
        corr = (f @ rotated_t) * np.repeat(inv_energy[s], n_bits)
        order = np.argsort(-corr, kind="stable")
        if corr[order[0]] > best[0]:
            best = (corr[order[0]], int(order[0]), corr[order[1]])
    return best[1], best[0] / qn, best[2] / qn


def test_blurred_reading_scores_every_row_under_every_blur():
    # the compiled reading scores all blurs in one pass over the rows: the same best row and
    # correlations as scoring each blur's rows on their own, for marker readings and for noise
    t = mm.tables()
    rng = np.random.default_rng(3)
    partial = np.empty((t.chunks.shape[0], 1 << mm.CHUNK_CELLS))
    samples = t.edge_cos.shape[0]
    table = markers.robot_code_table()
    for trial in range(12):
        if trial % 2:
            q = rng.normal(0, 1, (markers.CODE_RINGS, samples))
        else:
            values = blurred_values(table[int(rng.integers(len(table)))], rng.uniform(0, 2 * np.pi),
                                    rng.uniform(9, 14), rng.uniform(0.8, 2.0), 4.0, rng)
            base = t.n_rings * t.ring_len
            code = values[base:base + t.n_code_rhos * samples].reshape(markers.CODE_RINGS, -1, samples).mean(axis=1)
            q = (code - 120.0) / 160.0
        phase = rng.uniform(-np.pi / 14, np.pi / 14)
        row, c1, c2 = mm.read_blurred(np.ascontiguousarray(q), phase, t.blur_kernels, t.blur_inv_energy, t.chunks, partial)
        ref_row, ref_c1, ref_c2 = _read_blurred_reference(q, phase, t.blur_kernels, t.blur_inv_energy, t.rotated_t)
        assert row == ref_row
        assert abs(c1 - ref_c1) < 1e-9 and abs(c2 - ref_c2) < 1e-9
        assert c1 > c2
        # the arena's codes only (a table of other length, as read_pattern passes it)
        codes, arena_chunks, arena_inv_energy = t.arena([int(i) for i in rng.choice(40, 6, replace=False)])
        columns = (codes[:, None] * markers.CODE_BITS + np.arange(markers.CODE_BITS)[None, :]).ravel()
        got = mm.read_blurred(np.ascontiguousarray(q), phase, t.blur_kernels, arena_inv_energy, arena_chunks, partial)
        ref = _read_blurred_reference(q, phase, t.blur_kernels, arena_inv_energy, t.rotated_t[:, columns])
        assert got[0] == ref[0] and abs(got[1] - ref[1]) < 1e-9 and abs(got[2] - ref[2]) < 1e-9


@njit(cache=False)
def _read_blurred_blur_by_blur(q, phase, kernels, inv_energy, chunks, partial):
    """read_blurred as it was first written: each row scored blur by blur, in a loop over the
    blurs (the reference of the one-pass scan, to the last bit)."""
    rings, samples = q.shape
    n_sig, _, _, width = kernels.shape
    rows = chunks.shape[1]
    n_bits = rows // inv_energy.shape[1]
    spc = samples // n_bits
    n_cells = rings * n_bits
    # the rings resampled from the sector phase on (sample i at phase + (i + 0.5) 2 pi / S), each
    # less its mean, and extended by the window so that the filter needs no wrap-around
    ext = np.empty((rings, samples + width))
    qn = 0.0
    aligned = np.empty(samples)
    for g in range(rings):
        mean = 0.0
        for i in range(samples):
            pos = phase * (samples / (2.0 * math.pi)) + i
            pos -= math.floor(pos / samples) * samples
            i0 = int(pos)
            if i0 >= samples:
                i0 -= samples
            frac = pos - i0
            v = q[g, i0] * (1.0 - frac) + q[g, (i0 + 1) % samples] * frac
            aligned[i] = v
            mean += v
        mean /= samples
        for i in range(samples):
            aligned[i] -= mean
            qn += aligned[i] * aligned[i]
        for m in range(samples + width):
            ext[g, m] = aligned[(m + mm.BLUR_WINDOW_START + 2 * samples) % samples]
    qn = math.sqrt(qn)
    if qn < 1e-9:
        return -1, 0.0, 0.0
    f = np.empty(n_cells)
    n_chunks = chunks.shape[0]
    parts = np.empty((n_sig, n_chunks, partial.shape[1]))
    for s in range(n_sig):
        for h in range(rings):
            for b in range(n_bits):
                acc = 0.0
                for g in range(rings):
                    for l in range(width):
                        acc += kernels[s, g, h, l] * ext[g, b * spc + l]
                f[h * n_bits + b] = acc
        mm._chunk_sums(f, n_cells, n_chunks, parts[s], True)
    c1 = np.full(n_sig, -math.inf)
    r1 = np.zeros(n_sig, np.int64)
    c2 = np.full(n_sig, -math.inf)
    for row in range(rows):
        code = row // n_bits
        for s in range(n_sig):
            score = 0.0
            for k in range(n_chunks):
                score += parts[s, k, chunks[k, row]]
            corr = score * inv_energy[s, code]
            if corr > c2[s]:
                if corr > c1[s]:
                    c2[s] = c1[s]
                    c1[s] = corr
                    r1[s] = row
                else:
                    c2[s] = corr
    best_c = -math.inf
    best_row = -1
    best_second = -math.inf
    for s in range(n_sig):
        if c1[s] > best_c:
            best_c = c1[s]
            best_row = r1[s]
            best_second = c2[s]
    return best_row, best_c / qn, best_second / qn


def test_blurred_reading_is_to_the_last_bit_the_blur_by_blur_scan():
    # readings, noise and half-turn symmetric patterns of whole cells at the sector phase (a
    # code's rotations half a turn apart then score alike: a runner-up equal to the best), on the
    # whole table and on an arena's
    t = mm.tables()
    rng = np.random.default_rng(9)
    partial = np.empty((t.chunks.shape[0], 1 << mm.CHUNK_CELLS))
    samples = t.edge_cos.shape[0]
    spc = samples // markers.CODE_BITS
    codes, arena_chunks, arena_inv_energy = t.arena([2, 7, 11, 23, 31])
    ties = 0
    for trial in range(30):
        if trial % 3 == 0:
            q = rng.normal(0, 1, (markers.CODE_RINGS, samples))
            phase = rng.uniform(-np.pi / 14, np.pi / 14)
        elif trial % 3 == 1:
            half = rng.choice([-1.0, 1.0], (markers.CODE_RINGS, markers.CODE_BITS // 2))
            q, phase = np.repeat(np.concatenate([half, half], axis=1), spc, axis=1), 0.0
        else:
            cells = t.rotated_t[:, int(rng.integers(t.rotated_t.shape[1]))].reshape(markers.CODE_RINGS, -1)
            q = np.repeat(cells, spc, axis=1) * rng.uniform(0.3, 1.0) + rng.normal(0, 0.2, (markers.CODE_RINGS, samples))
            phase = rng.uniform(-np.pi / 14, np.pi / 14)
        q = np.ascontiguousarray(q)
        for inv_energy, chunks in ((t.blur_inv_energy, t.chunks), (arena_inv_energy, arena_chunks)):
            got = mm.read_blurred(q, phase, t.blur_kernels, inv_energy, chunks, partial)
            assert got == _read_blurred_blur_by_blur(q, phase, t.blur_kernels, inv_energy, chunks, partial)
            ties += got[0] >= 0 and got[1] == got[2]
    assert ties > 0
    with pytest.raises(ValueError, match="five blurs"):
        mm.read_blurred(q, 0.0, t.blur_kernels[:4], t.blur_inv_energy[:4], t.chunks, partial)
    with pytest.raises(ValueError, match="four chunks"):
        mm.read_blurred(q, 0.0, t.blur_kernels, t.blur_inv_energy, np.ascontiguousarray(t.chunks[:3]), partial)


def test_the_exact_reading_scores_every_row_as_the_code_table_does():
    # _best_two scores each row by four look-ups of chunk sums: the same best row, score and
    # runner-up as the products of the soft bits with every row of the +-1 table
    t = mm.tables()
    rng = np.random.default_rng(5)
    partial = np.empty((t.chunks.shape[0], 1 << mm.CHUNK_CELLS))
    assert t.chunks.dtype == np.uint8 and t.chunks.shape[0] == 4
    for _ in range(200):
        if rng.uniform() < 0.5:
            soft = rng.normal(size=t.rotated_t.shape[0])
        else:  # (a code's row with noise: a clear best)
            soft = t.rotated_t[:, int(rng.integers(t.rotated_t.shape[1]))] + rng.normal(0, 0.3, t.rotated_t.shape[0])
        scores = soft @ t.rotated_t
        order = np.argsort(-scores, kind="stable")
        best, row, second = mm._best_two(soft, t.chunks, partial)
        assert row == order[0] and np.isclose(best, scores[order[0]]) and np.isclose(second, scores[order[1]])
    with pytest.raises(ValueError, match="four chunks"):
        mm._best_two(soft, np.ascontiguousarray(t.chunks[:3]), partial)
