"""Geometry for the localiser: lens distortion, homographies, conics and circle fits.

Pixel convention (OpenCV's): the centre of pixel (column j, row i) is at (u, v) = (j, i).
Distortion follows OpenCV's 5-parameter model (k1, k2, p1, p2, k3); see ``cv2.projectPoints``.
All functions take arrays of many points at once and state their shapes.
"""

from __future__ import annotations

import numpy as np


# ----------------------------------------------------------------------------- distortion
def distort(normalised: np.ndarray, camera_matrix: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Pixels (..., 2) of normalised pinhole coordinates (..., 2) (x = X/Z, y = Y/Z)."""
    k1, k2, p1, p2, k3 = np.asarray(dist, dtype=float).reshape(-1)[:5]
    x = normalised[..., 0]
    y = normalised[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    k = camera_matrix
    return np.stack([k[0, 0] * xd + k[0, 1] * yd + k[0, 2], k[1, 1] * yd + k[1, 2]], axis=-1)


def undistort(pixels: np.ndarray, camera_matrix: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Normalised pinhole coordinates (..., 2) of distorted pixels (..., 2).

    The inverse of :func:`distort`, by OpenCV's iteration run to 1e-10 (for webcam-like
    distortion, a few iterations).
    """
    import cv2

    shape = pixels.shape
    pts = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
    if pts.shape[0] == 0:
        return np.zeros(shape)
    if not np.any(dist):
        k = camera_matrix
        yd = (pts[:, 0, 1] - k[1, 2]) / k[1, 1]
        xd = (pts[:, 0, 0] - k[0, 2] - k[0, 1] * yd) / k[0, 0]
        return np.stack([xd, yd], axis=-1).reshape(shape)
    out = cv2.undistortPoints(pts, camera_matrix, np.asarray(dist, float).reshape(-1), None, None, None,
                              (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-10))
    return out.reshape(shape)


def undistort_and_map(pixels: np.ndarray, camera_matrix: np.ndarray, dist: np.ndarray,
                      homography: np.ndarray) -> np.ndarray:
    """``apply_homography(homography, undistort(pixels, ...))`` (..., 2) in one OpenCV call.

    ``cv2.undistortPoints`` applies its projection argument to the undistorted normalised
    coordinates, with the division, so any 3x3 homography can go there.
    """
    import cv2

    shape = pixels.shape
    if not np.any(dist) or pixels.size == 0:
        return apply_homography(homography, undistort(pixels, camera_matrix, dist))
    pts = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
    out = cv2.undistortPoints(pts, camera_matrix, np.asarray(dist, float).reshape(-1), None,
                              np.asarray(homography, float), None,
                              (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-10))
    return out.reshape(shape)


# ----------------------------------------------------------------------------- homographies
def apply_homography(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (..., 2) mapped by the 3x3 homography ``h``."""
    # element-wise rather than a matrix product (no threaded BLAS start-up on many points)
    x, y = points[..., 0], points[..., 1]
    w = h[2, 0] * x + h[2, 1] * y + h[2, 2]
    return np.stack([(h[0, 0] * x + h[0, 1] * y + h[0, 2]) / w, (h[1, 0] * x + h[1, 1] * y + h[1, 2]) / w], axis=-1)


def pose_from_homography(floor_to_normalised: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera pose ``(R (3,3), t (3,))`` from the homography floor (m) -> normalised image coordinates.

    With X_c = R X_w + t and the floor at z = 0, the homography is proportional to
    [r1 r2 t] (Zhang 2000, eq. 2); the scale makes r1, r2 unit, the sign puts the floor in front
    of the camera (t_z > 0), and an SVD gives the nearest proper rotation.
    """
    m = np.asarray(floor_to_normalised, dtype=float)
    scale = 2.0 / (np.linalg.norm(m[:, 0]) + np.linalg.norm(m[:, 1]))
    if m[2, 2] * scale < 0:
        scale = -scale
    r1, r2, t = m[:, 0] * scale, m[:, 1] * scale, m[:, 2] * scale
    approx = np.column_stack([r1, r2, np.cross(r1, r2)])
    u, _, vt = np.linalg.svd(approx)
    rotation = u @ vt
    if np.linalg.det(rotation) < 0:
        rotation = u @ np.diag([1.0, 1.0, -1.0]) @ vt
    return rotation, t


def plane_homography(rotation: np.ndarray, t: np.ndarray, z: float) -> np.ndarray:
    """Homography plane (x, y) at height z (m) -> normalised image coordinates: [r1 r2 t + z r3]."""
    return np.column_stack([rotation[:, 0], rotation[:, 1], t + z * rotation[:, 2]])


def focal_from_homography(floor_to_pixels: np.ndarray, principal_point: tuple[float, float]) -> float:
    """Focal length (px) from one floor homography, given the principal point, square pixels.

    The two columns h1, h2 of K^-1 H are orthogonal and of equal length (Zhang 2000, eq. 3-4).
    With K = [[f, 0, cx], [0, f, cy], [0, 0, 1]] and u = 1 / f^2 each condition is linear in u:
    (a0 b0 + a1 b1) u + a2 b2 = 0 and (a0^2 + a1^2 - b0^2 - b1^2) u + a2^2 - b2^2 = 0 for the
    shifted columns a, b. Both are solved together by least squares: either alone can be
    degenerate (a camera tilted about one image axis makes a2 b2 nearly zero, and the
    orthogonality condition alone then turns pixel noise into focal errors of tens of percent),
    and a camera looking straight down makes both so (nan is returned when u is not positive).
    """
    cx, cy = principal_point
    shift = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [0.0, 0.0, 1.0]])
    g = shift @ floor_to_pixels
    g = g / np.linalg.norm(g[:, :2])
    a, b = g[:, 0], g[:, 1]
    c1, d1 = a[0] * b[0] + a[1] * b[1], a[2] * b[2]
    c2, d2 = a[0] ** 2 + a[1] ** 2 - b[0] ** 2 - b[1] ** 2, a[2] ** 2 - b[2] ** 2
    den = c1 * c1 + c2 * c2
    if not den > 0:
        return float("nan")
    u = -(c1 * d1 + c2 * d2) / den
    if not u > 0:
        return float("nan")
    return float(1.0 / np.sqrt(u))


def solve_batched(normal: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Solutions (M, n, 1) of normal equations (M, n, n) x = right (M, n, 1).

    A degenerate row (too few or collinear points) gets a tiny ridge scaled to its matrix, so it
    yields a meaningless but finite solution that the caller's validity tests reject, instead
    of stopping the whole batch. (``normal`` is changed in place.)
    """
    n = normal.shape[-1]
    if normal.shape[0] == 0:
        return np.zeros(right.shape)
    normal = np.ascontiguousarray(normal)  # (no copy when it is already; the diagonal below is a view)
    diagonal = normal.reshape(normal.shape[0], -1)[:, ::n + 1]  # a view of each matrix's diagonal
    diagonal += (1e-10 / n) * diagonal.sum(axis=1, keepdims=True) + 1e-12
    try:
        return np.linalg.solve(normal, right)
    except np.linalg.LinAlgError:
        return np.stack([np.linalg.lstsq(a, b, rcond=None)[0] for a, b in zip(normal, right)])


# ----------------------------------------------------------------------------- ellipses
# An ellipse is kept as a centre c (M, 2) and a symmetric positive 2x2 shape S, stored as
# (M, 3) [s11, s12, s22]: its points are c + S u for unit vectors u. S is the symmetric square
# root of the inverse of the conic's quadratic part, so it is unique (no free rotation). The
# component form keeps the batched arithmetic to a few element-wise operations.

def shapes_from_axes(a: np.ndarray, b: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Shapes (M, 3) of ellipses with semi-axes a (along angle, rad) and b, all (M,)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([a * c * c + b * s * s, (a - b) * c * s, a * s * s + b * c * c], axis=1)


def distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (N, M) between points a (N, 2) and b (M, 2): the values of
    ``np.linalg.norm(a[:, None] - b[None], axis=2)``, without its generic path's cost."""
    dx = a[:, None, 0] - b[None, :, 0]
    dy = a[:, None, 1] - b[None, :, 1]
    return np.sqrt(dx * dx + dy * dy)


def circle_shapes(radius: np.ndarray) -> np.ndarray:
    """Shapes (M, 3) of circles of finite radius (M,): :func:`shapes_from_axes` (radius, radius, 0)."""
    radius = np.asarray(radius, dtype=np.float64)
    out = np.zeros((len(radius), 3))
    out[:, 0] = out[:, 2] = radius
    return out


def shape_size(shapes: np.ndarray) -> np.ndarray:
    """Geometric-mean radius sqrt(a b) (M,) of shapes (M, 3)."""
    return np.sqrt(np.abs(shapes[:, 0] * shapes[:, 2] - shapes[:, 1] ** 2))


def fit_ellipses(x: np.ndarray, y: np.ndarray, weights: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares ellipses through point sets, one per row.

    x, y, weights (M, P) (weight 0 drops a point). Fits the conic
    A x^2 + B xy + C y^2 + D x + E y + F = 0 with A + C = 1 (a constraint invariant to rotation
    and translation, never met by a degenerate ellipse) after centring each set. Returns centres
    (M, 2), shapes (M, 3) and valid (M,) bool.
    """
    m, p = x.shape
    total = np.maximum(weights.sum(axis=1), 1e-9)
    mx = (weights * x).sum(axis=1) / total
    my = (weights * y).sum(axis=1) / total
    x = x - mx[:, None]
    y = y - my[:, None]
    # columns of the design matrix, then the right-hand side -y^2: one product gives both
    design = np.empty((m, p, 6))
    yy = y * y
    np.subtract(x * x, yy, out=design[..., 0])
    np.multiply(x, y, out=design[..., 1])
    design[..., 2] = x
    design[..., 3] = y
    design[..., 4] = 1.0
    np.negative(yy, out=design[..., 5])
    products = (design[..., :5] * weights[..., None]).transpose(0, 2, 1) @ design  # (M, 5, 6)
    return _ellipses_from_products(products, mx, my)


def fit_ellipses_ragged(points: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`fit_ellipses` of K point sets of different sizes, stored one after another.

    points (N, 2), lengths (K,) (summing to N, each > 0); every point has weight 1. The sums
    of the normal equations are taken per set with ``np.add.reduceat``, without padding.
    """
    starts = np.cumsum(lengths) - lengths
    x, y = points[:, 0], points[:, 1]
    mx = np.add.reduceat(x, starts) / lengths
    my = np.add.reduceat(y, starts) / lengths
    x = x - np.repeat(mx, lengths)
    y = y - np.repeat(my, lengths)
    design = np.empty((len(x), 6))
    yy = y * y
    np.subtract(x * x, yy, out=design[:, 0])
    np.multiply(x, y, out=design[:, 1])
    design[:, 2] = x
    design[:, 3] = y
    design[:, 4] = 1.0
    np.negative(yy, out=design[:, 5])
    outer = (design[:, :5, None] * design[:, None, :]).reshape(len(x), 30)
    products = np.add.reduceat(outer, starts, axis=0).reshape(-1, 5, 6)
    return _ellipses_from_products(products, mx, my)


def _ellipses_from_products(products: np.ndarray, mx: np.ndarray, my: np.ndarray):
    """Centres, shapes, valid of the ellipse fits with normal equations ``products`` (M, 5, 6) [N | r]."""
    A, B, D, E, F = solve_batched(np.ascontiguousarray(products[..., :5]), products[..., 5:])[..., 0].T
    C = 1.0 - A
    det = 4 * A * C - B * B
    valid = det > 1e-12
    det = np.where(valid, det, 1.0)
    cx = (B * E - 2 * C * D) / det
    cy = (B * D - 2 * A * E) / det
    f0 = -(F + 0.5 * (D * cx + E * cy))
    valid &= f0 > 0
    f0 = np.where(valid, f0, 1.0)
    # Q = [[A, B/2], [B/2, C]] / f0 and S = Q^(-1/2); with M = Q^-1,
    # sqrt(M) = (M + sqrt(det M) I) / sqrt(tr M + 2 sqrt(det M)).
    qdet = (A * C - 0.25 * B * B) / (f0 * f0)
    qdet = np.where(valid, qdet, 1.0)
    ia, ib, ic = C / f0 / qdet, -0.5 * B / f0 / qdet, A / f0 / qdet
    sd = np.sqrt(np.abs(ia * ic - ib * ib))
    norm = np.sqrt(np.abs(ia + ic + 2 * sd))
    norm = np.where(norm > 0, norm, 1.0)
    shapes = np.stack([(ia + sd) / norm, ib / norm, (ic + sd) / norm], axis=1)
    valid &= np.isfinite(shapes).all(axis=1)
    return np.stack([cx + mx, cy + my], axis=1), shapes, valid


def ellipse_points(centres: np.ndarray, shapes: np.ndarray, ux: np.ndarray, uy: np.ndarray):
    """Points on ellipses and unit outward normals: (x, y, nx, ny), each (M, P).

    centres (M, 2), shapes (M, 3), unit directions u = (ux, uy), each (P,).
    """
    sa, sb, sd = shapes[:, 0:1], shapes[:, 1:2], shapes[:, 2:3]
    x = centres[:, 0:1] + sa * ux + sb * uy
    y = centres[:, 1:2] + sb * ux + sd * uy
    nx = sd * ux - sb * uy  # S^-1 u up to a positive factor
    ny = sa * uy - sb * ux
    norm = np.sqrt(nx * nx + ny * ny)
    return x, y, nx / norm, ny / norm


def radial_residuals(centres: np.ndarray, shapes: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Approximate distances (M, P) px of points (x, y each (M, P)) from their ellipses (outside > 0)."""
    sa, sb, sd = shapes[:, 0:1], shapes[:, 1:2], shapes[:, 2:3]
    det = sa * sd - sb * sb
    dx = x - centres[:, 0:1]
    dy = y - centres[:, 1:2]
    lx = (sd * dx - sb * dy) / det
    ly = (sa * dy - sb * dx) / det
    return (np.sqrt(lx * lx + ly * ly) - 1.0) * np.sqrt(np.abs(det))


def shape_apply(shapes: np.ndarray, local: np.ndarray) -> np.ndarray:
    """S @ v for shapes (M, 3) and local vectors (K, 2): (M, K, 2)."""
    sa, sb, sd = shapes[:, 0:1], shapes[:, 1:2], shapes[:, 2:3]
    vx, vy = local[None, :, 0], local[None, :, 1]
    return np.stack([sa * vx + sb * vy, sb * vx + sd * vy], axis=-1)


# ----------------------------------------------------------------------------- circles
def fit_concentric_circles(outer: np.ndarray, outer_w: np.ndarray, inner: np.ndarray,
                           inner_w: np.ndarray, outer_g: np.ndarray | None = None,
                           inner_g: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Common centre of two circles through two point sets, one fit per row.

    outer, inner (M, P, 2) with weights (M, P) and, optionally, the grey values (M, P) of each
    point's neighbouring code cell (detector.EdgeFit.outer_g, inner_g). Kasa's linear fit
    (x^2 + y^2 + D x + E y + F_k = 0, a shared (D, E) and one F per circle) starts a geometric
    least-squares fit in which each point's distance from the centre is its circle's radius
    plus a term linear in its neighbour's grey (see marker_measurement.fit_concentric, the
    compiled form). Returns centres (M, 2), radii (M, 2) [outer, inner] (at the mean neighbour
    grey) and the RMS radial residual (M,).
    """
    g = None
    if outer_g is not None:
        g = np.concatenate([outer_g, inner_g], axis=1)
    return fit_concentric_circles_joined(np.concatenate([outer, inner], axis=1),
                                         np.concatenate([outer_w, inner_w], axis=1), outer.shape[1], g)


def fit_concentric_circles_joined(pts: np.ndarray, w: np.ndarray, n_out: int, g: np.ndarray | None = None
                                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`fit_concentric_circles` of points (M, P, 2), weights (M, P) and neighbour greys
    (M, P) (none: all alike) whose first ``n_out`` columns are the outer circle's and the rest
    the inner circle's."""
    from testbed.vision.marker_measurement import CONCENTRIC_STEPS, NEIGHBOUR_RIDGE

    ref = (pts * w[..., None]).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-12)[:, None]
    p = pts - ref[:, None, :]
    # columns x, y, [outer], [inner], then the right-hand side -(x^2 + y^2): one product
    design = np.zeros(w.shape + (5,))
    design[..., :2] = p
    design[:, :n_out, 2] = 1.0
    design[:, n_out:, 3] = 1.0
    squared = (p * p).sum(axis=2)
    np.negative(squared, out=design[..., 4])
    products = (design[..., :4] * w[..., None]).transpose(0, 2, 1) @ design  # (M, 4, 5)
    sol = solve_batched(np.ascontiguousarray(products[..., :4]), products[..., 4:])[..., 0]
    centre_local = -0.5 * sol[:, :2]
    c2 = (centre_local * centre_local).sum(axis=1)
    radii = np.sqrt(np.maximum(c2[:, None] - sol[:, 2:4], 0.0))  # (M, 2) outer, inner
    # Geometric steps: distance = radius + term * (neighbour grey - its circle's mean)
    m, n = w.shape
    is_out = np.arange(n) < n_out
    w_out, w_in = w[:, :n_out].sum(axis=1), w[:, n_out:].sum(axis=1)
    if g is None:
        g = np.zeros(w.shape)
    g_mean = np.where(is_out[None, :], ((w * g)[:, :n_out].sum(axis=1) / np.maximum(w_out, 1e-12))[:, None],
                      ((w * g)[:, n_out:].sum(axis=1) / np.maximum(w_in, 1e-12))[:, None])
    gc = g - g_mean
    jac = np.zeros((m, n, 6))
    jac[:, :n_out, 2] = 1.0
    jac[:, n_out:, 4] = 1.0
    jac[:, :n_out, 3] = gc[:, :n_out]
    jac[:, n_out:, 5] = gc[:, n_out:]
    beta = np.zeros((m, 2))
    centre = centre_local
    for _ in range(CONCENTRIC_STEPS):
        d = p - centre[:, None, :]
        r = np.sqrt((d * d).sum(axis=2))
        good = r > 0
        wk = np.where(good, w, 0.0)
        jac[..., :2] = d / np.where(good, r, 1.0)[..., None]
        normal = np.einsum("mp,mpi,mpj->mij", wk, jac, jac)
        normal[:, 3, 3] += NEIGHBOUR_RIDGE ** 2 * w_out
        normal[:, 5, 5] += NEIGHBOUR_RIDGE ** 2 * w_in
        right = np.einsum("mp,mpi,mp->mi", wk, jac, r)
        step = solve_batched(normal, right[..., None])[..., 0]
        centre = centre + step[:, :2]
        radii = step[:, [2, 4]]
        beta = step[:, [3, 5]]
    radii[:, 0] = np.where(w_out > 0, radii[:, 0], 0.0)  # (0: no outer points)
    dist = np.sqrt(((p - centre[:, None, :]) ** 2).sum(axis=2))
    dist[:, :n_out] -= radii[:, 0:1] + beta[:, 0:1] * gc[:, :n_out]
    dist[:, n_out:] -= radii[:, 1:2] + beta[:, 1:2] * gc[:, n_out:]
    rms = np.sqrt((dist * dist * w).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-12))
    return centre + ref, radii, rms


def on_line(points: np.ndarray, a: int, b: int, c: int, least_height: float) -> bool:
    """Whether points a, b, c of ``points`` (N, 2) are nearly on one line: their triangle's
    height over its longest side is under ``least_height`` (in the points' units)."""
    p, q, r = points[a], points[b], points[c]
    area2 = abs((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))
    longest = max(np.hypot(*(q - p)), np.hypot(*(r - p)), np.hypot(*(r - q)), 1e-12)
    return area2 / longest < least_height


def general_quad(points: np.ndarray, least_height_fraction: float) -> tuple | None:
    """Four rows of ``points`` (N, 2) no three of which are nearly on one line (:func:`on_line`,
    with ``least_height_fraction`` of the points' extent), or None: four such points, and only
    they, determine a homography."""
    from itertools import combinations

    points = np.asarray(points, float)
    if len(points) < 4:
        return None
    size = max(float(np.max(np.linalg.norm(points[:, None] - points[None], axis=2))), 1e-9)
    for quad in combinations(range(len(points)), 4):
        if not any(on_line(points, *t, least_height_fraction * size) for t in combinations(quad, 3)):
            return quad
    return None
