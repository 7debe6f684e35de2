import cv2
import numpy as np

from testbed.vision import geometry


def test_distortion_matches_opencv_and_inverts():
    k = np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]])
    dist = np.array([-0.04, 0.02, 0.0005, -0.0003, 0.001])
    xy = np.random.default_rng(0).uniform(-0.6, 0.6, (200, 2))
    px = geometry.distort(xy, k, dist)
    ref, _ = cv2.projectPoints(np.column_stack([xy, np.ones(200)]), np.zeros(3), np.zeros(3), k, dist)
    assert np.abs(px - ref.reshape(-1, 2)).max() < 1e-9
    assert np.abs(geometry.undistort(px, k, dist) - xy).max() < 1e-9


def test_ellipse_fit_recovers_shape_and_flags_degenerate_rows():
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    a, b, phi, c = 7.0, 4.0, 0.6, (30.0, -12.0)
    x = np.full((3, 40), 0.0)
    y = np.full((3, 40), 0.0)
    x[0] = c[0] + a * np.cos(t) * np.cos(phi) - b * np.sin(t) * np.sin(phi)
    y[0] = c[1] + a * np.cos(t) * np.sin(phi) + b * np.sin(t) * np.cos(phi)
    x[2] = np.arange(40.0)  # collinear points
    w = np.ones((3, 40))
    w[1] = 0.0  # no points at all
    centres, shapes, valid = geometry.fit_ellipses(x, y, w)
    assert list(valid) == [True, False, False]
    assert np.allclose(centres[0], c, atol=1e-6)
    expected = geometry.shapes_from_axes(np.array([a]), np.array([b]), np.array([phi]))[0]
    assert np.allclose(shapes[0], expected, atol=1e-6)
    assert np.isfinite(centres).all()


def test_concentric_circles_share_a_centre():
    t = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    rng = np.random.default_rng(1)
    outer = np.stack([0.1 + 0.027 * np.cos(t), -0.2 + 0.027 * np.sin(t)], -1)[None] + rng.normal(0, 1e-5, (1, 32, 2))
    inner = np.stack([0.1 + 0.008 * np.cos(t), -0.2 + 0.008 * np.sin(t)], -1)[None]
    centre, radii, rms = geometry.fit_concentric_circles(outer, np.ones((1, 32)), inner, np.ones((1, 32)))
    assert np.allclose(centre[0], [0.1, -0.2], atol=1e-5)
    assert np.allclose(radii[0], [0.027, 0.008], atol=2e-5)
    assert rms[0] < 3e-5


def test_focal_length_from_a_tilted_view():
    f = 1100.0
    k = np.array([[f, 0, 639.5], [0, f, 359.5], [0, 0, 1]])
    rvec = np.array([np.pi + 0.3, 0.1, 0.05])
    r, _ = cv2.Rodrigues(rvec)
    t = np.array([0.02, -0.1, 1.5])
    h = k @ np.column_stack([r[:, 0], r[:, 1], t])
    assert abs(geometry.focal_from_homography(h, (639.5, 359.5)) - f) < 1e-6 * f


def test_ragged_ellipse_fit_equals_the_padded_fit():
    rng = np.random.default_rng(3)
    sets = []
    for n, (a, b, phi) in zip((12, 40, 77), ((5.0, 3.0, 0.3), (9.0, 8.5, -1.2), (20.0, 11.0, 2.0))):
        t = np.sort(rng.uniform(0, 2 * np.pi, n))
        c = rng.uniform(-50, 50, 2)
        pts = np.column_stack([c[0] + a * np.cos(t) * np.cos(phi) - b * np.sin(t) * np.sin(phi),
                               c[1] + a * np.cos(t) * np.sin(phi) + b * np.sin(t) * np.cos(phi)])
        sets.append(pts + rng.normal(0, 0.05, pts.shape))
    lengths = np.array([len(s) for s in sets])
    x = np.zeros((3, lengths.max()))
    y = np.zeros_like(x)
    w = np.zeros_like(x)
    for k, s in enumerate(sets):
        x[k, :len(s)], y[k, :len(s)], w[k, :len(s)] = s[:, 0], s[:, 1], 1.0
    padded = geometry.fit_ellipses(x, y, w)
    ragged = geometry.fit_ellipses_ragged(np.vstack(sets), lengths)
    assert ragged[2].all()
    for p, r in zip(padded, ragged):
        assert np.allclose(p, r, atol=1e-9)


def test_undistort_and_map_is_undistort_then_homography():
    k = np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]])
    dist = np.array([-0.04, 0.02, 0.0005, -0.0003, 0.001])
    h = np.array([[0.9, 0.1, 0.02], [-0.05, 1.1, -0.01], [0.03, -0.02, 1.0]])
    px = np.random.default_rng(1).uniform(0, 1280, (4, 30, 2))
    expected = geometry.apply_homography(h, geometry.undistort(px, k, dist))
    assert np.abs(geometry.undistort_and_map(px, k, dist, h) - expected).max() < 1e-9
    no_lens = geometry.undistort_and_map(px, k, np.zeros(5), h)
    assert np.abs(no_lens - geometry.apply_homography(h, geometry.undistort(px, k, np.zeros(5)))).max() < 1e-12


def test_distances_and_circle_shapes_give_the_general_paths_values():
    """The localiser's shortcuts must change no result: pairwise distances bit for bit those of
    np.linalg.norm, circle shapes those of shapes_from_axes with equal axes."""
    rng = np.random.default_rng(11)
    for n, m in ((0, 3), (5, 0), (40, 7), (1, 1)):
        a = rng.uniform(-1e3, 1e3, (n, 2)) * rng.uniform(1e-3, 10.0)
        b = rng.uniform(-1e3, 1e3, (m, 2))
        d = geometry.distances(a, b)
        assert d.shape == (n, m) and np.array_equal(d, np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2))
    r = rng.uniform(0.5, 40.0, 25)
    assert np.array_equal(geometry.circle_shapes(r), geometry.shapes_from_axes(r, r, np.zeros(len(r))))
    assert geometry.circle_shapes(np.zeros(0)).shape == (0, 3)
