"""The compiled per-marker kernels against the NumPy code they replace (same inputs, stated tolerances)."""

import cv2
import numpy as np
import pytest

from testbed.vision import detector, geometry
from testbed.vision import marker_measurement as mm
from testbed.vision.localiser import Localiser


def _bilinear_reference(gray, pts):
    """Exact bilinear interpolation with 0 outside the image, in NumPy."""
    h, w = gray.shape
    x, y = pts[:, 0], pts[:, 1]
    j, i = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - j, y - i

    def at(ii, jj):
        inside = (ii >= 0) & (ii < h) & (jj >= 0) & (jj < w)
        return np.where(inside, gray[np.clip(ii, 0, h - 1), np.clip(jj, 0, w - 1)], 0).astype(float)

    return ((at(i, j) * (1 - fx) + at(i, j + 1) * fx) * (1 - fy)
            + (at(i + 1, j) * (1 - fx) + at(i + 1, j + 1) * fx) * fy)


def test_bilinear_matches_exact_interpolation_and_opencv_inside_and_at_the_border():
    rng = np.random.default_rng(0)
    gray = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    pts = np.column_stack([rng.uniform(-3, 56, 4000), rng.uniform(-3, 40, 4000)])
    got = mm.sample_points(gray, pts)
    assert np.abs(got - _bilinear_reference(gray, pts)).max() < 1e-9
    assert mm.sample_points(gray, np.array([[np.nan, 3.0], [1e30, 2.0], [-1e30, 2.0]])).tolist() == [0, 0, 0]
    # cv2.remap rounds the position to 1/32 px and the value to an integer: on a smooth image
    # (gradient <= 8 grey levels per px) they agree to within a grey level.
    yy, xx = np.mgrid[0:37, 0:53]
    smooth = (128 + 100 * np.sin(xx / 13.0) * np.cos(yy / 11.0)).astype(np.uint8)
    ref = detector.sample(smooth, pts)
    assert np.abs(mm.sample_points(smooth, pts) - ref).max() < 1.0


def test_sampling_without_the_border_tests_is_bilinear_and_kept_off_the_border():
    rng = np.random.default_rng(3)
    gray = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    pts = np.column_stack([rng.uniform(0, 52, 4000), rng.uniform(0, 36, 4000)])
    pts[:4] = [[0.0, 0.0], [51.999, 35.999], [0.0, 35.5], [51.5, 0.0]]
    inside = np.array([mm.bilinear_inside(gray, x, y) for x, y in pts])
    assert np.array_equal(inside, mm.sample_points(gray, pts))
    assert mm.box_inside(gray, 1.0, 50.9, 1.0, 34.9)
    for box in ([0.9, 10, 5, 10], [5, 51.0, 5, 10], [5, 10, 0.99, 10], [5, 10, 5, 35.0], [np.nan, 10, 5, 10],
                [5, 10, 5, np.inf]):
        assert not mm.box_inside(gray, *box), box


def _blobs(h=120, w=160, seed=5):
    """A smooth frame of bright and dark blobs (any grey at the border, where the tests matter)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.full((h, w), 128.0)
    for _ in range(25):
        cx, cy, r, a = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(3, 15), rng.uniform(-120, 120)
        img += a * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * r * r))
    return np.clip(img, 0, 255).astype(np.uint8)


PAD = 40


def test_kernels_near_the_frame_border_sample_it_as_inside_a_larger_frame():
    # Near the border the kernels sample with bilinear's tests (0 outside); inside, without
    # them (bilinear_inside). A frame padded with zeros is read the same, everywhere inside it:
    # a bound that let a sample past the border would read a neighbouring row or column there.
    gray = _blobs()
    big = np.zeros((gray.shape[0] + 2 * PAD, gray.shape[1] + 2 * PAD), np.uint8)
    big[PAD:-PAD, PAD:-PAD] = gray
    rng = np.random.default_rng(8)
    h, w = gray.shape
    starts = np.column_stack([rng.uniform(-4, w + 4, 300), rng.uniform(-4, h + 4, 300)])
    starts[:150:2, 0] = rng.uniform(-3, 25, 75)  # (near the left and top borders)
    starts[1:150:2, 1] = rng.uniform(h - 25, h + 3, 75)
    radii = rng.uniform(2.5, 20.0, 300)
    fixed = (detector.RING_TEMPLATE_BANDS, detector.RING_TEMPLATE_SPACING, detector.RING_TEMPLATE_REACH,
             detector.RING_TEMPLATE_STEPS)
    near = mm.ring_centres(gray, starts, radii, *fixed)
    far = mm.ring_centres(big, starts + PAD, radii, *fixed) - PAD
    assert np.abs(near - far).max() < 1e-6
    assert (np.abs(near - starts) > 0).any()  # (the searches moved)
    ux, uy = mm._directions(32)
    tone = mm.tone_table(2.2)
    for k in range(300):
        cx, cy = starts[k]
        s11, s22 = radii[k], radii[k] * rng.uniform(0.6, 1.0)
        s12 = rng.uniform(-0.3, 0.3) * radii[k]
        out = [np.empty(32) for _ in range(3)]
        ref = [np.empty(32) for _ in range(3)]
        for t in (tone, tone[:0]):
            mm._edge_round(gray, cx, cy, s11, s12, s22, ux, uy, 3.0, 1.0, 4.0, *out, t)
            mm._edge_round(big, cx + PAD, cy + PAD, s11, s12, s22, ux, uy, 3.0, 1.0, 4.0, *ref, t)
            assert np.allclose(out[0], ref[0] - PAD, atol=1e-6) and np.allclose(out[1], ref[1] - PAD, atol=1e-6)
            assert np.array_equal(out[2], ref[2])
    camera = np.array([[150.0, 0, w / 2], [0, 150.0, h / 2], [0, 0, 1]])
    moved = camera.copy()
    moved[:2, 2] += PAD
    dist = np.array([-0.2, 0.05, 0.001, -0.001, 0.0])
    local = np.ascontiguousarray(detector._PATTERN_LOCAL, dtype=np.float64)
    assert np.abs(local).max() <= mm.PATTERN_REACH
    to_norm = np.eye(3)
    values, ref = np.empty(len(local)), np.empty(len(local))
    for k in range(300):
        x, y = (starts[k] - camera[:2, 2]) / 150.0
        mm._sample_pattern(gray, x, y, radii[k] / 150.0, local, to_norm, camera, dist, values)
        mm._sample_pattern(big, x, y, radii[k] / 150.0, local, to_norm, moved, dist, ref)
        assert np.allclose(values, ref, atol=1e-6), k


def _noisy_ellipses(rng, m, p=32):
    t = np.linspace(0, 2 * np.pi, p, endpoint=False)[None, :] + rng.uniform(0, 0.2, (m, 1))
    a, b = rng.uniform(5, 40, (m, 1)), rng.uniform(3, 30, (m, 1))
    phi = rng.uniform(0, np.pi, (m, 1))
    cx, cy = rng.uniform(0, 1000, (m, 1)), rng.uniform(0, 700, (m, 1))
    x = cx + a * np.cos(t) * np.cos(phi) - b * np.sin(t) * np.sin(phi) + rng.normal(0, 0.1, (m, p))
    y = cy + a * np.cos(t) * np.sin(phi) + b * np.sin(t) * np.cos(phi) + rng.normal(0, 0.1, (m, p))
    w = (rng.uniform(0, 1, (m, p)) > 0.2).astype(float)
    return x, y, w


def test_ellipse_fit_matches_the_batched_numpy_fit():
    rng = np.random.default_rng(1)
    x, y, w = _noisy_ellipses(rng, 200)
    w[3] = 0.0  # no points: invalid in both
    x[4] = np.arange(32.0)  # collinear
    y[4] = 2 * x[4]
    centres, shapes, valid = geometry.fit_ellipses(x, y, w)
    for i in range(len(x)):
        cx, cy, s11, s12, s22, ok = mm.fit_ellipse(x[i], y[i], w[i])
        assert ok == valid[i]
        if ok:
            # (1e-7 px: the same normal equations, solved by a different elimination)
            assert np.abs(np.array([cx, cy]) - centres[i]).max() < 1e-7
            assert np.abs(np.array([s11, s12, s22]) - shapes[i]).max() < 1e-7
    assert not valid[3] and not valid[4]


def test_concentric_circle_fit_matches_numpy():
    rng = np.random.default_rng(2)
    m, p = 50, 32
    t = np.linspace(0, 2 * np.pi, p, endpoint=False)
    c = rng.uniform(-0.5, 0.5, (m, 1, 2))
    r_out, r_in = rng.uniform(0.02, 0.04, (m, 1, 1)), rng.uniform(0.005, 0.012, (m, 1, 1))
    ring = np.stack([np.cos(t), np.sin(t)], -1)[None]
    pts = np.concatenate([c + r_out * ring, c + r_in * ring], axis=1) + rng.normal(0, 2e-5, (m, 2 * p, 2))
    w = (rng.uniform(0, 1, (m, 2 * p)) > 0.15).astype(float)
    # neighbour greys: a code-like pattern that moves the points radially by 5e-6 m per 100 levels
    g = rng.choice([30.0, 200.0], (m, 2 * p)) + rng.normal(0, 3, (m, 2 * p))
    pts += (5e-8 * g)[..., None] * np.concatenate([ring, ring], axis=1)
    w[1, :p] = 0.0  # no outer points (a marker placed by its inner edge alone)
    centres, radii, rms = geometry.fit_concentric_circles_joined(pts, w, p, g)
    for i in range(m):
        cx, cy, ro, ri, e = mm.fit_concentric(pts[i, :, 0].copy(), pts[i, :, 1].copy(), w[i], p, g[i])
        assert np.abs([cx - centres[i, 0], cy - centres[i, 1]]).max() < 1e-10
        assert np.abs([ro - radii[i, 0], ri - radii[i, 1]]).max() < 1e-10
        assert abs(e - rms[i]) < 1e-10
    assert radii[1, 0] == 0.0 and radii[1, 1] > 0.0
    # the centre is the true one within the noise (2e-5 m per point) despite the grey's pull
    assert np.abs(centres - c[:, 0]).max() < 1.5e-5


def test_undistortion_and_projection_match_opencv_and_geometry():
    k = np.array([[1000.0, 0, 640], [0, 990.0, 360], [0, 0, 1]])
    dist = np.array([-0.04, 0.02, 0.0005, -0.0003, 0.001])
    h = np.array([[0.9, 0.05, 0.01], [-0.03, 1.1, -0.02], [0.01, 0.02, 1.0]])
    rng = np.random.default_rng(3)
    px = np.column_stack([rng.uniform(0, 1280, 300), rng.uniform(0, 720, 300)])
    ref = geometry.undistort_and_map(px, k, dist, h)
    got = np.array([mm.undistort_and_map(u, v, k, dist, h) for u, v in px])
    assert np.abs(got - ref).max() < 1e-9
    got0 = np.array([mm.undistort_and_map(u, v, k, np.zeros(5), h) for u, v in px])
    assert np.abs(got0 - geometry.undistort_and_map(px, k, np.zeros(5), h)).max() < 1e-12
    plane = rng.uniform(-0.4, 0.4, (300, 2))
    ref = geometry.distort(geometry.apply_homography(h, plane), k, dist)
    got = np.array([mm.map_and_distort(x, y, h, k, dist) for x, y in plane])
    assert np.abs(got - ref).max() < 1e-9


@pytest.fixture(scope="module")
def candidates(bench_frames, bench_calibration):
    """(localiser, gray, centres, shapes, from_centre) of the first benchmark frames' full searches."""
    loc = Localiser(bench_calibration, tracking=False)
    out = []
    for frame, _ in bench_frames[:4]:
        gray = detector.to_gray(frame.image)
        c, s, fc = detector.find_candidates(gray, loc.settings)
        out.append((gray, c, s, fc))
    return loc, out


def test_compiled_edges_match_refine_edges(candidates):
    loc, frames = candidates
    count = 0
    for gray, c, s, fc in frames:
        for wide in (False, True):
            ref = detector.refine_edges(gray, c, s, loc.settings, fc, wide_first=wide, final_fit=False)
            outer, outer_w, inner, inner_w, centres, shapes, valid, rms, outer_g, inner_g = mm.refine_edges(
                gray, c, s, fc, wide, loc.settings.rays, 0.5 * loc.settings.min_contrast)
            ok = ref.valid & valid
            # Validity may differ only on a candidate right at a threshold (none on these frames
            # so far; one is allowed so that a change of the renderer's noise does not fail it).
            assert (ref.valid != valid).sum() <= 1
            count += ok.sum()
            # Sub-pixel edges agree to 0.25 px each and 0.015 px RMS (the reference samples
            # through cv2.remap, which rounds positions to 1/32 px and grey values to integers),
            # ellipses to 0.02 px.
            both = ok[:, None] & (ref.outer_w > 0) & (outer_w > 0)
            diff = np.abs(outer - ref.outer)[both]
            assert diff.max() < 0.25 and np.sqrt(np.mean(diff ** 2)) < 0.015
            # (rows placed by the inner edge alone, whose outer edge was washed out, keep the
            # outer ellipse of the wide pass only as a search window)
            full = ok & (outer_w.sum(axis=1) > 0) & (ref.outer_w.sum(axis=1) > 0)
            assert np.abs(centres - ref.centres)[full].max() < 0.02
            assert np.abs(shapes - ref.shapes)[full].max() < 0.02
            # neighbour greys of the points both keep, on the rows whose ellipses agree: the same
            # sampling points but for the edge points' differences (and cv2.remap's rounding)
            go = (outer_g - ref.outer_g)[both & full[:, None]]
            gi = (inner_g - ref.inner_g)[full[:, None] & (ref.inner_w > 0) & (inner_w > 0)]
            assert np.sqrt(np.mean(go ** 2)) < 1.0 and np.sqrt(np.mean(gi ** 2)) < 1.0
            # at most a point or two per edge sits at the outlier limit and flips
            assert (np.abs(outer_w - ref.outer_w)[ok].sum(axis=1) <= 2).all()
            assert (np.abs(inner_w - ref.inner_w)[ok].sum(axis=1) <= 2).all()
    assert count >= 20


def test_compiled_pattern_reading_matches_read_patterns(candidates, bench_calibration):
    loc, frames = candidates
    calib = bench_calibration
    z = loc.marker_height
    to_norm = calib.plane_to_normalised(z)
    t = mm.tables()
    read = 0
    for gray, c, s, fc in frames:
        e = detector.refine_edges(gray, c, s, loc.settings, fc, final_fit=False)
        e = e.take(np.flatnonzero(e.valid))
        edge_px = np.concatenate([e.outer, e.inner], axis=1)
        plane = geometry.undistort_and_map(edge_px, calib.camera_matrix, calib.distortion,
                                           calib.normalised_to_plane(z))
        centres, radii, _ = geometry.fit_concentric_circles_joined(
            plane, np.concatenate([e.outer_w, e.inner_w], axis=1), e.outer.shape[1],
            np.concatenate([e.outer_g, e.inner_g], axis=1))

        def to_pixels(local):
            return calib.distort(geometry.apply_homography(to_norm, centres[:, None, :] + local[None] * radii[:, 0:1, None]))

        ref = detector.read_patterns(gray, to_pixels, len(centres), loc.settings)
        ok, code, rotation, errors, margin, contrast = mm.read_patterns_on_plane(
            gray, np.ascontiguousarray(centres), np.ascontiguousarray(radii[:, 0]), t.local, to_norm,
            calib.camera_matrix, calib.distortion, t.n_rings, t.ring_len, t.n_code_rhos, t.edge_cos, t.edge_sin,
            t.sector_centres, t.rotated_t, t.chunks, loc.settings.min_contrast, loc.settings.max_bit_errors,
            loc.settings.min_code_margin, t.blur_kernels, t.blur_inv_energy)
        # the kernel leaves the centre-colour test to its caller; the reference applies it
        agree = ok & ref.valid
        assert (ref.valid <= ok).all()
        assert (t.ids[code][agree] == ref.ids[agree]).all() and (t.kinds[code][agree] == ref.kind[agree]).all()
        assert np.abs(np.angle(np.exp(1j * (rotation - ref.rotation))))[agree].max() < 2e-3  # rad
        assert np.abs(margin - ref.margin)[agree].max() < 0.02
        assert np.abs(contrast - ref.contrast).max() < 1.0  # grey levels
        assert (errors[agree] == ref.bit_errors[agree]).all()
        read += agree.sum()
    assert read >= 20


def test_compiled_measurement_matches_the_numpy_stages(candidates):
    loc, frames = candidates
    n = 0
    for gray, c, s, fc in frames:
        ref = loc._on_planes(gray, detector.refine_edges(gray, c, s, loc.settings, fc, final_fit=False))
        new = loc._measure(gray, c, s, fc)
        assert (new.ids == ref.ids).all() and (new.kind == ref.kind).all()
        # m: 0.01 mm RMS; up to 0.05 mm where an edge point sits at the outlier limit and is
        # kept by one and dropped by the other (the benchmark's error is 0.085 mm RMS)
        d = np.hypot(*(new.poses[:, :2] - ref.poses[:, :2]).T)
        assert d.max() < 5e-5 and np.sqrt(np.mean(d ** 2)) < 1e-5
        assert np.abs(np.angle(np.exp(1j * (new.poses[:, 2] - ref.poses[:, 2])))).max() < 2e-3  # rad
        assert np.abs(new.confidence - ref.confidence).max() < 0.02
        assert np.abs(new.pixels - ref.pixels).max() < 0.02  # px
        n += len(ref.ids)
    assert n >= 20


def test_a_marker_is_measured_once_per_batch(candidates):
    """A start inside a marker the same batch has already read (a white code sector's or the
    card margin's peak) is skipped: the markers and their poses are those of the batch without it."""
    loc, frames = candidates
    n = m = 0
    for gray, c, s, fc in frames:
        alone = loc._measure(gray, c, s, fc)
        r = geometry.shape_size(s)
        again = c + 0.1 * r[:, None] * np.array([1.0, 0.0])
        both = loc._measure(gray, np.concatenate([c, again]), np.concatenate([s, s]), np.concatenate([fc, fc]))
        assert len(both.ids) == len(alone.ids)
        assert (both.ids == alone.ids).all() and (both.kind == alone.kind).all()
        assert np.abs(both.poses - alone.poses).max() < 1e-12
        # (the shifted starts alone read most of the same markers: they were skipped, not unreadable)
        shifted = loc._measure(gray, again, s, fc)
        assert set(shifted.ids.tolist()) <= set(alone.ids.tolist())
        n += len(alone.ids)
        m += len(shifted.ids)
    assert n >= 20 and m >= 0.8 * n


def test_degenerate_candidates_are_rejected_without_errors(candidates):
    loc, frames = candidates
    gray = frames[0][0]
    centres = np.array([[100.0, 100.0], [np.nan, 5.0], [-50.0, 3000.0], [640.0, 360.0], [10.0, 10.0]])
    shapes = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 5.0], [8.0, 0.0, 8.0], [1e9, 0.0, 1e9], [4.0, 4.0, 4.0]])
    found = loc._measure(gray, centres, shapes, np.array([True, False, False, True, False]))
    assert len(found.ids) == 0
    outer, outer_w, inner, inner_w, c, s, valid, rms, outer_g, inner_g = mm.refine_edges(
        gray, centres, shapes, np.zeros(5, bool), True, 32, 15.0)
    assert not valid.any()
    assert mm.fit_ellipse(np.zeros(4), np.zeros(4), np.zeros(4))[5] is False
    empty = loc.locate(np.zeros_like(gray))
    assert len(empty.ids) == 0 and len(empty.landmark_ids) == 0


def test_tone_table_linearises_a_gamma():
    rng = np.random.default_rng(3)
    v = rng.uniform(0.0, 255.0, 500)
    tone = mm.tone_table(2.2)
    out = mm.linearised(v, tone, np.empty_like(v))
    assert np.allclose(out, 255.0 * (v / 255.0) ** 2.2, atol=0.2)
    assert np.all(np.diff(out[np.argsort(v)]) >= 0)
    assert mm.tone_table(1.0).size == 0
    assert mm.linearised(v, mm.tone_table(1.0), np.empty_like(v)) is v
    with pytest.raises(ValueError, match="camera gamma 0.1 is outside"):
        mm.tone_table(0.1)


def test_headings_of_gamma_encoded_frames_read_from_linearised_values():
    # With gamma 2.2 and blur, each blurred step of a code bends towards its dark side and the
    # bends of close edges do not cancel: read at their true centres, the markers' headings are
    # a quarter worse unless the code's values are linearised first, and then as good as on
    # linear frames.
    from testbed.loop.rendered import calibration_of
    from testbed.vision import benchset

    rms = {}
    for frame_gamma in (1.0, 2.2):
        camera = benchset.bench_camera(3, {"psf_sigma": 1.2, "width": 640, "height": 480, "noise": 0.0,
                                           "gamma": frame_gamma})
        frames = list(benchset.generate(20, seed=5, robots=(8, 8), camera=camera))
        z = camera.renderer.marker_height
        for read_gamma in (1.0, 2.2):
            loc = Localiser(calibration_of(camera.model, z, gamma=read_gamma), tracking=False)
            measurer, errors = loc.plane_measurer(), []
            assert measurer.gamma == read_gamma
            for frame, truth in frames:
                pixels = camera.model.project(np.column_stack([truth.poses[:, :2], np.full(len(truth.ids), z)]))
                use, _, ids, poses, _, _, _ = measurer.read_robots_at(detector.to_gray(frame.image), pixels,
                                                                       loc.settings)
                assert np.array_equal(ids[use], truth.ids[use]) and use.mean() > 0.9
                errors += list(np.angle(np.exp(1j * (poses[use, 2] - truth.poses[use, 2]))))
            rms[frame_gamma, read_gamma] = np.sqrt(np.mean(np.square(np.degrees(errors))))
    assert rms[2.2, 2.2] < 0.85 * rms[2.2, 1.0]
    assert rms[2.2, 2.2] < 1.05 * rms[1.0, 1.0]


def test_found_robots_reach_covers_their_card_margin_and_top_for_white_centre_starts_only():
    found = np.array([0, 1])
    pix = np.array([[50.0, 50.0], [150.0, 50.0], [0.0, 0.0]])
    shp = np.array([[10.0, 0.0, 10.0], [10.0, 0.0, 10.0], [0.0, 0.0, 0.0]])  # disc radius 10 px
    kind = np.array([0, 1, -1])  # a robot, a landmark
    reach = mm.FOUND_ROBOT_REACH
    assert 1.3 < reach < 2.6 / 2 + 0.3  # (beyond the robot's top, 1.3 radii; short of another robot's centre)
    for x, y, inside_wide, inside_disc in ((59.0, 50.0, True, True), (50.0, 63.0, True, False),
                                           (50.0 + 10 * reach + 0.5, 50.0, False, False),
                                           (163.0, 50.0, False, False), (159.0, 50.0, True, True)):
        assert mm._inside_found(x, y, found, 2, pix, shp, kind, reach) == inside_wide
        assert mm._inside_found(x, y, found, 2, pix, shp, kind, 1.0) == inside_disc
    assert not mm._inside_found(59.0, 50.0, found, 0, pix, shp, kind, reach)  # (none found yet)


def test_white_centre_starts_on_a_read_robots_card_margin_are_not_measured(candidates, monkeypatch):
    """A white-centre start 1.2 disc radii from a robot the same batch has read (where its card's
    white margin gives a peak) is skipped before its edge fit; the same start as a disc candidate
    is measured. (The measurement runs as Python here, its edge fit counted.)"""
    loc, frames = candidates
    measurer = loc.plane_measurer()
    starts = []
    refine = mm.refine_one

    def counted(gray, e, *args):
        starts.append((e[0], e[1]))
        return refine(gray, e, *args)

    monkeypatch.setattr(mm, "measure_markers", mm.measure_markers.py_func)
    monkeypatch.setattr(mm, "refine_one", counted)
    skipped = 0
    for gray, c, s, fc in frames[:2]:
        use, kind, ids, _, _, pix, shp = measurer(gray, c, s, fc, False, np.full(len(c), -1), loc.settings)
        robots = use & (kind == 0)
        r = geometry.shape_size(shp[robots])
        margin = pix[robots] + 1.2 * r[:, None] * np.array([0.6, 0.8])
        centres = np.concatenate([c, margin])
        shapes = np.concatenate([s, geometry.circle_shapes(r)])
        for white in (True, False):
            starts.clear()
            from_centre = np.concatenate([fc, np.full(len(margin), white)])
            use2, _, ids2, _, _, _, _ = measurer(gray, centres, shapes, from_centre, False,
                                                 np.full(len(centres), -1), loc.settings)
            assert (use2[:len(c)] == use).all() and (ids2[:len(c)] == ids).all()
            tried = {tuple(m) for m in margin} & set(starts)
            assert len(tried) == (0 if white else len(margin))
        skipped += len(margin)
    assert skipped >= 10
