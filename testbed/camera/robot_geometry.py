"""Where each robot lands in the image during an exposure: sub-poses, outlines, patches, texture maps.

Compiled kernels (``@njit(cache=True, nogil=True)``): per frame the renderer needs, for N robots
and up to K sub-poses each, a few dozen small array operations that NumPy would spend most of
its time dispatching; here they are one call that releases the GIL.

All geometry follows :class:`~testbed.camera.model.CameraModel` (``cv2.projectPoints``' model):
with X_c = R X + t, x = X_c/Z_c, y = Y_c/Z_c, r^2 = x^2 + y^2,
``x' = x(1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)``,
``y' = y(1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y``,
``u = fx x' + s y' + cx``, ``v = fy y' + cy``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _distort(camera_matrix, distortion, x, y):
    """Pixel (u, v) of the normalised pinhole point (x, y)."""
    k1, k2, p1, p2, k3 = distortion[0], distortion[1], distortion[2], distortion[3], distortion[4]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return (camera_matrix[0, 0] * xd + camera_matrix[0, 1] * yd + camera_matrix[0, 2],
            camera_matrix[1, 1] * yd + camera_matrix[1, 2])


@njit(cache=True, nogil=True)
def project_points(points, camera_matrix, distortion, rotation, tvec):
    """Pixels (M, 2) of world points (M, 3) (the camera model above; points in front of the camera)."""
    m = points.shape[0]
    out = np.empty((m, 2))
    for i in range(m):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        xc = rotation[0, 0] * px + rotation[0, 1] * py + rotation[0, 2] * pz + tvec[0]
        yc = rotation[1, 0] * px + rotation[1, 1] * py + rotation[1, 2] * pz + tvec[1]
        zc = rotation[2, 0] * px + rotation[2, 1] * py + rotation[2, 2] * pz + tvec[2]
        out[i, 0], out[i, 1] = _distort(camera_matrix, distortion, xc / zc, yc / zc)
    return out


@njit(cache=True, nogil=True)
def _project(camera_matrix, distortion, rotation, tvec, px, py, pz):
    xc = rotation[0, 0] * px + rotation[0, 1] * py + rotation[0, 2] * pz + tvec[0]
    yc = rotation[1, 0] * px + rotation[1, 1] * py + rotation[1, 2] * pz + tvec[1]
    zc = rotation[2, 0] * px + rotation[2, 1] * py + rotation[2, 2] * pz + tvec[2]
    return _distort(camera_matrix, distortion, xc / zc, yc / zc)


@njit(cache=True, nogil=True)
def _wrap(angle):
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, nogil=True)
def subpose_counts(start, end, camera_matrix, distortion, rotation, tvec, marker_height, radius_px,
                   blur_step_px, max_subposes):
    """Sub-poses (N,) of each robot's motion blur: enough that no image point moves more than
    ``blur_step_px`` between two, at most ``max_subposes``.

    The image motion is bounded by the marker centre's displacement (start (N,3) to end (N,3),
    projected at ``marker_height``) plus the turn times the body radius in pixels
    (``radius_px``).
    """
    n = start.shape[0]
    counts = np.empty(n, dtype=np.int64)
    for i in range(n):
        u0, v0 = _project(camera_matrix, distortion, rotation, tvec, start[i, 0], start[i, 1], marker_height)
        u1, v1 = _project(camera_matrix, distortion, rotation, tvec, end[i, 0], end[i, 1], marker_height)
        turn = abs(_wrap(end[i, 2] - start[i, 2]))
        motion = math.hypot(u1 - u0, v1 - v0) + turn * radius_px
        k = int(math.ceil(motion / blur_step_px))
        counts[i] = min(max(k, 1), max_subposes)
    return counts


@njit(cache=True, nogil=True)
def _convex_hull(xs, ys, count, out):
    """Convex hull of ``count`` points (xs, ys) into ``out`` (>= count + 1 rows, 2), in order
    around it, no repeated end; returns its length. Andrew's monotone chain."""
    order = np.argsort(xs[:count] + 0.0)
    # Equal x ordered by y (the sort leaves equal keys adjacent).
    for a in range(1, count):
        b = a
        while b > 0 and xs[order[b]] == xs[order[b - 1]] and ys[order[b]] < ys[order[b - 1]]:
            order[b], order[b - 1] = order[b - 1], order[b]
            b -= 1
    h = 0
    for r in range(count):
        px, py = xs[order[r]], ys[order[r]]
        while h >= 2 and ((out[h - 1, 0] - out[h - 2, 0]) * (py - out[h - 2, 1])
                          - (out[h - 1, 1] - out[h - 2, 1]) * (px - out[h - 2, 0])) <= 0.0:
            h -= 1
        out[h, 0], out[h, 1] = px, py
        h += 1
    floor = h + 1
    for r in range(count - 2, -1, -1):
        px, py = xs[order[r]], ys[order[r]]
        while h >= floor and ((out[h - 1, 0] - out[h - 2, 0]) * (py - out[h - 2, 1])
                              - (out[h - 1, 1] - out[h - 2, 1]) * (px - out[h - 2, 0])) <= 0.0:
            h -= 1
        out[h, 0], out[h, 1] = px, py
        h += 1
    return h - 1  # the last point is the first again


@njit(cache=True, nogil=True)
def _invert3(m, out):
    a, b, c = m[0, 0], m[0, 1], m[0, 2]
    d, e, f = m[1, 0], m[1, 1], m[1, 2]
    g, h, k = m[2, 0], m[2, 1], m[2, 2]
    co00, co01, co02 = e * k - f * h, f * g - d * k, d * h - e * g
    det = a * co00 + b * co01 + c * co02
    s = 1.0 / det
    out[0, 0], out[0, 1], out[0, 2] = co00 * s, (c * h - b * k) * s, (b * f - c * e) * s
    out[1, 0], out[1, 1], out[1, 2] = co01 * s, (a * k - c * g) * s, (c * d - a * f) * s
    out[2, 0], out[2, 1], out[2, 2] = co02 * s, (b * g - a * h) * s, (a * e - b * d) * s


@njit(cache=True, nogil=True)
def texture_homography(camera_matrix, distortion, rotation, tvec, x, y, heading, marker_height, texel, half):
    """Texture-to-image homography (3, 3) of a robot's top at pose (x, y, heading).

    Texel (i, j) of a texture with centre index ``half`` shows the marker-plane point
    ((j - half) t, (i - half) t), t = ``texel`` m, u along the heading. The map is the exact
    pinhole image of the marker plane followed by the first-order expansion of the distortion
    about the marker centre, so the centre lands exactly on its projection.
    """
    c, s = math.cos(heading), math.sin(heading)
    au = np.empty(3)
    av = np.empty(3)
    b = np.empty(3)
    for r in range(3):
        au[r] = c * rotation[r, 0] + s * rotation[r, 1]
        av[r] = -s * rotation[r, 0] + c * rotation[r, 1]
        b[r] = rotation[r, 0] * x + rotation[r, 1] * y + rotation[r, 2] * marker_height + tvec[r]
    # Plane (u, v, 1) -> X_c, composed with texel -> plane.
    plane = np.empty((3, 3))
    for r in range(3):
        plane[r, 0] = texel * au[r]
        plane[r, 1] = texel * av[r]
        plane[r, 2] = b[r] - half * texel * (au[r] + av[r])
    xc, yc = b[0] / b[2], b[1] / b[2]
    k1, k2, p1, p2, k3 = distortion[0], distortion[1], distortion[2], distortion[3], distortion[4]
    r2 = xc * xc + yc * yc
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    g = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r^2
    xd = xc * radial + 2.0 * p1 * xc * yc + p2 * (r2 + 2.0 * xc * xc)
    yd = yc * radial + p1 * (r2 + 2.0 * yc * yc) + 2.0 * p2 * xc * yc
    j00 = radial + 2.0 * g * xc * xc + 2.0 * p1 * yc + 6.0 * p2 * xc
    j01 = 2.0 * g * xc * yc + 2.0 * p1 * xc + 2.0 * p2 * yc
    j11 = radial + 2.0 * g * yc * yc + 6.0 * p1 * yc + 2.0 * p2 * xc
    affine = np.zeros((3, 3))
    affine[0, 0], affine[0, 1], affine[1, 0], affine[1, 1] = j00, j01, j01, j11
    affine[0, 2] = xd - (j00 * xc + j01 * yc)
    affine[1, 2] = yd - (j01 * xc + j11 * yc)
    affine[2, 2] = 1.0
    return _matmul3(camera_matrix, _matmul3(affine, plane))


@njit(cache=True, nogil=True)
def _matmul3(a, b):
    """a @ b for 3 x 3 matrices, written out (NumPy's product calls BLAS: slower at this size)."""
    out = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            out[r, c] = a[r, 0] * b[0, c] + a[r, 1] * b[1, c] + a[r, 2] * b[2, c]
    return out


@njit(cache=True, nogil=True)
def robot_patches(start, end, counts, half_sizes, camera_matrix, distortion, rotation, tvec, circle,
                  marker_height, top_height, texel, margin, width, height):
    """Each robot's image patch, body outlines and texture maps over its sub-poses.

    Args:
        start, end: poses (N, 3) at exposure start and end; headings interpolated the short way.
        counts: sub-poses (N,) (:func:`subpose_counts`); sub-pose j of robot i sits at the
            fraction (j + 0.5) / counts[i] of the exposure.
        half_sizes: texture centre index (N,) of each robot's texture.
        circle: the body's outline (V, 2) m about its centre.
        margin: px the lens blur reaches beyond an outline's anti-aliased edge.
        width, height: image size (px).

    Returns:
        ``(lo, hi, hulls, hull_sizes, maps)``: patch bounds [lo, hi) (N, 2) int (u, v), clipped
        to the image; the body outlines (N, K, 2V + 1, 2) px in patch coordinates (the convex hull
        of the projected bottom and top circles, counter-clockwise, ``hull_sizes`` (N, K) points
        each); the patch-to-texture homographies (N, K, 3, 3) (pixel centres at integers). K is
        the largest count; entries past a robot's count are unused.
    """
    n = start.shape[0]
    v = circle.shape[0]
    kmax = 1
    for i in range(n):
        kmax = max(kmax, counts[i])
    lo = np.empty((n, 2), dtype=np.int64)
    hi = np.empty((n, 2), dtype=np.int64)
    hulls = np.zeros((n, kmax, 2 * v + 1, 2))
    hull_sizes = np.zeros((n, kmax), dtype=np.int64)
    maps = np.zeros((n, kmax, 3, 3))
    xs = np.empty(2 * v)
    ys = np.empty(2 * v)
    forward = np.empty((kmax, 3, 3))
    shifted = np.empty((3, 3))
    for i in range(n):
        k = counts[i]
        dx, dy = end[i, 0] - start[i, 0], end[i, 1] - start[i, 1]
        dh = _wrap(end[i, 2] - start[i, 2])
        umin, vmin, umax, vmax = np.inf, np.inf, -np.inf, -np.inf
        for j in range(k):
            f = (j + 0.5) / k
            x, y, heading = start[i, 0] + f * dx, start[i, 1] + f * dy, start[i, 2] + f * dh
            for p in range(v):
                cx, cy = x + circle[p, 0], y + circle[p, 1]
                xs[p], ys[p] = _project(camera_matrix, distortion, rotation, tvec, cx, cy, 0.0)
                xs[v + p], ys[v + p] = _project(camera_matrix, distortion, rotation, tvec, cx, cy, top_height)
            for p in range(2 * v):
                umin, umax = min(umin, xs[p]), max(umax, xs[p])
                vmin, vmax = min(vmin, ys[p]), max(vmax, ys[p])
            hull_sizes[i, j] = _convex_hull(xs, ys, 2 * v, hulls[i, j])
            forward[j] = texture_homography(camera_matrix, distortion, rotation, tvec, x, y, heading,
                                            marker_height, texel, half_sizes[i])
        lo[i, 0] = max(int(math.floor(umin)) - margin - 1, 0)
        lo[i, 1] = max(int(math.floor(vmin)) - margin - 1, 0)
        hi[i, 0] = min(int(math.ceil(umax)) + margin + 2, width)
        hi[i, 1] = min(int(math.ceil(vmax)) + margin + 2, height)
        for j in range(k):
            for p in range(hull_sizes[i, j]):
                hulls[i, j, p, 0] -= lo[i, 0]
                hulls[i, j, p, 1] -= lo[i, 1]
            for c in range(3):
                shifted[0, c] = forward[j, 0, c] - lo[i, 0] * forward[j, 2, c]
                shifted[1, c] = forward[j, 1, c] - lo[i, 1] * forward[j, 2, c]
                shifted[2, c] = forward[j, 2, c]
            _invert3(shifted, maps[i, j])
    return lo, hi, hulls, hull_sizes, maps


@njit(cache=True, nogil=True)
def patch_rects(lo, hi, fixed):
    """The regions ``fixed`` (L, 4) followed by the non-empty patches [lo, hi) (N, 2) as
    (row0, row1, col0, col1) rows, and whether any two patches overlap (then their painter's
    order matters)."""
    n = lo.shape[0]
    keep = 0
    for i in range(n):
        if hi[i, 0] > lo[i, 0] and hi[i, 1] > lo[i, 1]:
            keep += 1
    rects = np.empty((fixed.shape[0] + keep, 4), dtype=np.int64)
    rects[:fixed.shape[0]] = fixed
    r = fixed.shape[0]
    overlap = False
    for i in range(n):
        if hi[i, 0] > lo[i, 0] and hi[i, 1] > lo[i, 1]:
            rects[r, 0], rects[r, 1], rects[r, 2], rects[r, 3] = lo[i, 1], hi[i, 1], lo[i, 0], hi[i, 0]
            r += 1
            for j in range(i):
                if lo[i, 0] < hi[j, 0] and lo[j, 0] < hi[i, 0] and lo[i, 1] < hi[j, 1] and lo[j, 1] < hi[i, 1]:
                    overlap = True
    return rects, overlap


@njit(cache=True, nogil=True)
def mid_exposure_markers(start, end, camera_matrix, distortion, rotation, tvec, marker_height, width, height):
    """Poses (N, 3) half-way from ``start`` to ``end`` (heading the short way, wrapped to
    [-pi, pi)), their marker centres' pixels (N, 2) and whether each lies inside the image (N,)."""
    n = start.shape[0]
    mid = np.empty((n, 3))
    centres = np.empty((n, 2))
    inside = np.empty(n, dtype=np.bool_)
    for i in range(n):
        mid[i, 0] = start[i, 0] + 0.5 * (end[i, 0] - start[i, 0])
        mid[i, 1] = start[i, 1] + 0.5 * (end[i, 1] - start[i, 1])
        mid[i, 2] = _wrap(start[i, 2] + 0.5 * _wrap(end[i, 2] - start[i, 2]))
        u, v = _project(camera_matrix, distortion, rotation, tvec, mid[i, 0], mid[i, 1], marker_height)
        centres[i, 0], centres[i, 1] = u, v
        inside[i] = -0.5 <= u <= width - 0.5 and -0.5 <= v <= height - 0.5
    return mid, centres, inside


@njit(cache=True, nogil=True)
def frame_geometry(start, end, half_sizes, camera_matrix, distortion, rotation, tvec, circle, marker_height,
                   top_height, texel, margin, width, height, motion_blur, radius_px, blur_step_px, max_subposes,
                   fixed_rects):
    """:func:`subpose_counts` (1 each without ``motion_blur``), :func:`robot_patches` and
    :func:`patch_rects` in one call: ``(counts, lo, hi, hulls, hull_sizes, maps, rects, overlap)``."""
    if motion_blur:
        counts = subpose_counts(start, end, camera_matrix, distortion, rotation, tvec, marker_height, radius_px,
                                blur_step_px, max_subposes)
    else:
        counts = np.ones(start.shape[0], dtype=np.int64)
    lo, hi, hulls, hull_sizes, maps = robot_patches(start, end, counts, half_sizes, camera_matrix, distortion,
                                                    rotation, tvec, circle, marker_height, top_height, texel,
                                                    margin, width, height)
    rects, overlap = patch_rects(lo, hi, fixed_rects)
    return counts, lo, hi, hulls, hull_sizes, maps, rects, overlap


@njit(cache=True, nogil=True)
def frame_geometry_and_markers(start, end, half_sizes, camera_matrix, distortion, rotation, tvec, circle,
                               marker_height, top_height, texel, margin, width, height, motion_blur, radius_px,
                               blur_step_px, max_subposes, fixed_rects):
    """:func:`frame_geometry` and :func:`mid_exposure_markers` in one call: the former's eight
    results, then ``mid``, ``centres``, ``inside``."""
    counts, lo, hi, hulls, hull_sizes, maps, rects, overlap = frame_geometry(
        start, end, half_sizes, camera_matrix, distortion, rotation, tvec, circle, marker_height, top_height,
        texel, margin, width, height, motion_blur, radius_px, blur_step_px, max_subposes, fixed_rects)
    mid, centres, inside = mid_exposure_markers(start, end, camera_matrix, distortion, rotation, tvec,
                                                marker_height, width, height)
    return counts, lo, hi, hulls, hull_sizes, maps, rects, overlap, mid, centres, inside
