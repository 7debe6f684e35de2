"""Compiled per-marker measurement: sub-pixel edges, circle fit on the marker plane, code reading.

The same computation as :func:`testbed.vision.detector.refine_edges` (with ``final_fit=False``),
the plane fit of :class:`testbed.vision.localiser.Localiser` and
:func:`testbed.vision.detector.read_patterns`, written as one loop per marker instead of one
array operation per step: on a few markers of 32 edge points each, NumPy's per-call cost
(1-5 us an operation) was almost all of the time. Those NumPy functions stay as the reference
the kernels are tested against (tests/vision/test_marker_measurement.py).

Two deliberate differences from the reference, both small and in the direction of precision:

* grey values are interpolated bilinearly in double precision, where ``cv2.remap`` rounds the
  position to 1/32 px and the value to an integer grey level;
* points are kept in double precision throughout (the reference hands float32 maps to OpenCV).

Kernels are ``@njit(cache=True, nogil=True, error_model="numpy")``: compiled once per machine
(cached next to the module); they release the GIL, so another thread can run while they do;
and a division by zero gives inf or nan as in the NumPy reference (whose validity tests then
reject the candidate) instead of raising. Everything else here is a thin wrapper that
prepares the constant tables once.
"""

from __future__ import annotations

import math
import threading

import numpy as np
from numba import njit

from testbed.vision import markers
from testbed.vision.calibration import GAMMA_RANGE

_R = markers.ROBOT_GEOMETRY
CENTRE_RHO = _R.centre / _R.black_outer
INNER_RING_RHO = _R.code_inner / _R.black_outer
CODE_OUTER_RHO = _R.code_outer / _R.black_outer
DOT_RHO = markers.DOT_FRACTION / markers.BLACK_OUTER_FRACTION
#: Half width of the inner edge's search window, as a fraction of the black disc's radius: it
#: stays clear of the code ring's inner edge (same polarity), (INNER_RING_RHO - CENTRE_RHO) R out.
INNER_LIMIT = 0.45 * (INNER_RING_RHO - CENTRE_RHO)
#: Samples across each edge window (edge_round's ``steps``).
EDGE_STEPS = 9
#: Where each edge point's neighbouring code cell is sampled, along its ray from the ellipse's
#: centre, as a multiple of the edge's radius: the middle of the outer code ring for the outer
#: edge, of the inner code ring for the inner edge. Under blur the code cell next to an edge
#: moves it: the black ring between them is 4.5-5 mm wide, under 3 px at 720p, so the
#: opposite-polarity edge of a white cell overlaps the edge's own gradient and pushes the outer
#: edge out (the inner edge in) by up to 0.5 mm against a black cell at blur 1.5 px; since no
#: code is symmetric that moves the centre (see fit_concentric).
OUTER_NEIGHBOUR_RHO = 0.5 * (_R.code_split + _R.code_outer) / _R.black_outer
INNER_NEIGHBOUR_RHO = 0.5 * (_R.code_inner + _R.code_split) / _R.centre
#: Gauss-Newton steps of the geometric concentric fit after Kasa's linear start (one is within
#: 0.01 mm of converged on the independent frames).
CONCENTRIC_STEPS = 1
#: Ridge (grey levels) on each edge's neighbour term: a neighbour grey that varies by less than
#: this round the ring (one colour all round) leaves the term near zero.
NEIGHBOUR_RIDGE = 2.0
#: Code cells per look-up chunk of the code scoring (read_pattern): 2**7 partial sums per chunk.
CHUNK_CELLS = 7
#: Fraction of the code margin needed by a reading without misread sectors.
EXACT_MARGIN_FRACTION = 0.5
#: Largest share of dark samples on the white centre's test ring: of any reading, and of one
#: without misread sectors (a 3 mm cable across the centre darkens about a quarter of them).
CENTRE_DARK = 0.1
EXACT_CENTRE_DARK = 0.3
#: ... and of a blur-aware reading (read_blurred): on a 8-9 px disc under 1.5 px of blur in dim
#: light the white centre's test ring (1.2 px from the white centre's edge) sits 10-15 grey
#: levels above the middle grey, and JPEG and sensor noise take 3-6 of its 28 samples below it
#: (640x480 hard: 6 of 8 robots whose code reads at their true pose and fail only a test of
#: the rings).
BLUR_CENTRE_DARK = 0.25
#: Least share of dark samples on the inner and outer black rings' test circles; the outer ring
#: of a reading without misread sectors may have fewer (EXACT_OUTER_RING_SHARE): motion blur of
#: a few pixels smears the thin outer ring into the white margin on two sides, and a cable or
#: another robot's edge can cover part of it, while every code sector still reads right.
RING_SHARE = 0.9
EXACT_OUTER_RING_SHARE = 0.7
#: The inner black ring's least share of dark samples for a reading without misread sectors:
#: motion of 3-6 px during the exposure smears the 5 mm inner ring into the white centre and the
#: code's white sectors on the two sides along the motion (20-26 of its 28 samples stay dark),
#: while every code sector still reads right (independent frames: the motion-blurred marker was
#: found in 76 % of frames with 90 % for both rings).
EXACT_INNER_RING_SHARE = 0.7
#: Least share of outer edge points of a marker; with fewer, the inner edge alone (at least
#: INNER_ONLY_SHARE of its points) places it (a dark robot top and blur can wash out the
#: card's thin white margin, while the white centre's edge stays sharp).
OUTER_SHARE = 0.7
INNER_SHARE = 0.6
INNER_ONLY_SHARE = 0.85
#: Rounds of the inner edge around its own ellipse for a marker placed by it alone (refine_one),
#: from a black disc radius of INNER_ONLY_RADIUS px: below it the white centre, under 3.5 px in
#: radius, gives no better window than the outer ellipse (640x480 under blur lost markers).
INNER_ONLY_ROUNDS = 2
INNER_ONLY_RADIUS = 12.0


# ----------------------------------------------------------------------------- sampling
@njit(cache=True, nogil=True, error_model="numpy")
def bilinear(gray, x, y):
    """Grey value at pixel coordinates (x, y) (OpenCV's convention: pixel centres at integers),
    bilinear, with 0 outside the image (as ``cv2.remap`` with a constant 0 border)."""
    h, w = gray.shape
    if not (x > -1.0 and y > -1.0 and x < w and y < h):  # (also false for nan)
        return 0.0
    # floor by truncation of a positive number (x, y > -1 here): cheaper than math.floor
    j = int(x + 1.0) - 1
    i = int(y + 1.0) - 1
    fx = x - j
    fy = y - i
    if j >= 0 and i >= 0 and j + 1 < w and i + 1 < h:
        top = gray[i, j] * (1.0 - fx) + gray[i, j + 1] * fx
        bottom = gray[i + 1, j] * (1.0 - fx) + gray[i + 1, j + 1] * fx
        return top * (1.0 - fy) + bottom * fy
    v00 = float(gray[i, j]) if (i >= 0 and j >= 0) else 0.0
    v01 = float(gray[i, j + 1]) if (i >= 0 and j + 1 < w) else 0.0
    v10 = float(gray[i + 1, j]) if (i + 1 < h and j >= 0) else 0.0
    v11 = float(gray[i + 1, j + 1]) if (i + 1 < h and j + 1 < w) else 0.0
    return (v00 * (1.0 - fx) + v01 * fx) * (1.0 - fy) + (v10 * (1.0 - fx) + v11 * fx) * fy


@njit(cache=True, nogil=True, error_model="numpy")
def bilinear_inside(gray, x, y):
    """:func:`bilinear` at a point known to lie in ``0 <= x < w - 1``, ``0 <= y < h - 1`` (see
    :func:`box_inside`): the same arithmetic as its interior case, without its tests, which took
    half of a sample's time in the loops that sample a few hundred points about one place."""
    j = int(x + 1.0) - 1
    i = int(y + 1.0) - 1
    fx = x - j
    fy = y - i
    top = gray[i, j] * (1.0 - fx) + gray[i, j + 1] * fx
    bottom = gray[i + 1, j] * (1.0 - fx) + gray[i + 1, j + 1] * fx
    return top * (1.0 - fy) + bottom * fy


@njit(cache=True, nogil=True, error_model="numpy")
def box_inside(gray, x0, x1, y0, y1):
    """Whether every point of the box [x0, x1] x [y0, y1] px may be sampled by
    :func:`bilinear_inside` (a pixel's margin kept; false for nan)."""
    return x0 >= 1.0 and y0 >= 1.0 and x1 < gray.shape[1] - 2.0 and y1 < gray.shape[0] - 2.0


@njit(cache=True, nogil=True, error_model="numpy")
def sample_points(gray, points):
    """Bilinear grey values (K,) at pixel coordinates (K, 2); 0 outside the image."""
    out = np.empty(points.shape[0])
    for k in range(points.shape[0]):
        out[k] = bilinear(gray, points[k, 0], points[k, 1])
    return out


# ----------------------------------------------------------------------------- linear algebra
@njit(cache=True, nogil=True, error_model="numpy")
def _solve_ridged(a, b):
    """Solve a x = b in place for a small (n, n) normal matrix ``a`` and (n,) ``b``; returns (x, ok).

    The same tiny ridge as :func:`testbed.vision.geometry.solve_batched` (1e-10 / n of the
    trace, plus 1e-12), then Gaussian elimination with partial pivoting. A singular matrix gives
    ok False (the reference falls back to a least-squares solution that its tests reject).
    """
    n = a.shape[0]
    trace = 0.0
    for i in range(n):
        trace += a[i, i]
    for i in range(n):
        a[i, i] += (1e-10 / n) * trace + 1e-12
    for col in range(n):
        piv = col
        best = abs(a[col, col])
        for r in range(col + 1, n):
            if abs(a[r, col]) > best:
                best = abs(a[r, col])
                piv = r
        if not best > 0.0:
            return b, False
        if piv != col:
            for c in range(n):
                a[col, c], a[piv, c] = a[piv, c], a[col, c]
            b[col], b[piv] = b[piv], b[col]
        d = a[col, col]
        for r in range(col + 1, n):
            f = a[r, col] / d
            if f != 0.0:
                for c in range(col, n):
                    a[r, c] -= f * a[col, c]
                b[r] -= f * b[col]
    for r in range(n - 1, -1, -1):
        s = b[r]
        for c in range(r + 1, n):
            s -= a[r, c] * b[c]
        b[r] = s / a[r, r]
    return b, True


# ----------------------------------------------------------------------------- ellipses
@njit(cache=True, nogil=True, error_model="numpy")
def _weighted_centroid(x, y, w, least_weight):
    """(mx, my, total): weighted mean of points x, y (P,), the total weight at least ``least_weight``."""
    total = 0.0
    mx = 0.0
    my = 0.0
    for k in range(x.shape[0]):
        total += w[k]
        mx += w[k] * x[k]
        my += w[k] * y[k]
    total = max(total, least_weight)
    return mx / total, my / total, total


@njit(cache=True, nogil=True, error_model="numpy")
def fit_ellipse(x, y, w):
    """Weighted least-squares ellipse through points x, y (P,) with weights w (P,).

    As :func:`testbed.vision.geometry.fit_ellipses` (conic with A + C = 1 after centring).
    Returns (cx, cy, s11, s12, s22, valid): the centre and the shape S (points c + S u).
    """
    p = x.shape[0]
    mx, my, total = _weighted_centroid(x, y, w, 1e-9)
    a = np.zeros((5, 5))
    b = np.zeros(5)
    d = np.empty(5)
    for k in range(p):
        wk = w[k]
        if wk == 0.0:
            continue
        xc = x[k] - mx
        yc = y[k] - my
        d[0] = xc * xc - yc * yc
        d[1] = xc * yc
        d[2] = xc
        d[3] = yc
        d[4] = 1.0
        rhs = -yc * yc
        for i in range(5):
            wi = wk * d[i]
            b[i] += wi * rhs
            for j in range(5):
                a[i, j] += wi * d[j]
    sol, ok = _solve_ridged(a, b)
    if not ok:
        return mx, my, 0.0, 0.0, 0.0, False
    return _ellipse_from_conic(sol[0], sol[1], sol[2], sol[3], sol[4], mx, my)


@njit(cache=True, nogil=True, error_model="numpy")
def _ellipse_from_conic(ca, cb, cd, ce, cf, mx, my):
    """Centre and shape of the conic A x^2 + B xy + (1 - A) y^2 + D x + E y + F = 0 (centred at mx, my)."""
    cc = 1.0 - ca
    det = 4.0 * ca * cc - cb * cb
    valid = det > 1e-12
    if not valid:
        det = 1.0
    cx = (cb * ce - 2.0 * cc * cd) / det
    cy = (cb * cd - 2.0 * ca * ce) / det
    f0 = -(cf + 0.5 * (cd * cx + ce * cy))
    valid = valid and f0 > 0.0
    if not valid:
        f0 = 1.0
    qdet = (ca * cc - 0.25 * cb * cb) / (f0 * f0)
    if not valid:
        qdet = 1.0
    ia = cc / f0 / qdet
    ib = -0.5 * cb / f0 / qdet
    ic = ca / f0 / qdet
    sd = math.sqrt(abs(ia * ic - ib * ib))
    norm = math.sqrt(abs(ia + ic + 2.0 * sd))
    if not norm > 0.0:
        norm = 1.0
    s11 = (ia + sd) / norm
    s12 = ib / norm
    s22 = (ic + sd) / norm
    valid = valid and math.isfinite(s11) and math.isfinite(s12) and math.isfinite(s22)
    return cx + mx, cy + my, s11, s12, s22, valid


@njit(cache=True, nogil=True, error_model="numpy")
def _radial_residual(cx, cy, s11, s12, s22, x, y):
    """Approximate distance (px) of (x, y) from the ellipse (outside > 0), as geometry.radial_residuals."""
    det = s11 * s22 - s12 * s12
    dx = x - cx
    dy = y - cy
    lx = (s22 * dx - s12 * dy) / det
    ly = (s11 * dy - s12 * dx) / det
    return (math.sqrt(lx * lx + ly * ly) - 1.0) * math.sqrt(abs(det))


@njit(cache=True, nogil=True, error_model="numpy")
def _drop_outliers(res, w):
    """Zero the weights (in place) of points more than 3 RMS (and 0.3 px) off; returns the weight sum."""
    w_sum = 0.0
    acc = 0.0
    for k in range(w.shape[0]):
        w_sum += w[k]
        acc += res[k] * res[k] * w[k]
    rms = math.sqrt(acc / max(w_sum, 1.0))
    limit = max(3.0 * rms, 0.3)
    total = 0.0
    for k in range(w.shape[0]):
        if not abs(res[k]) <= limit:  # (a nan residual drops its point too)
            w[k] = 0.0
        total += w[k]
    return total


# ----------------------------------------------------------------------------- sub-pixel edges
@njit(cache=True, nogil=True, error_model="numpy")
def _edge_round(gray, cx, cy, s11, s12, s22, ux, uy, half_width, polarity, min_step, xs, ys, ws, tone):
    """Edge points along the normals of one ellipse (one pass of detector._edge_round).

    Writes the points into xs, ys (P,) and their weights (1 when the step of the expected
    polarity across the window exceeds ``min_step``, else 0) into ws (P,). The edge is the
    centroid of the squared positive gradient (polarity +1: dark inside) over the sample
    midpoints of a window of ``EDGE_STEPS`` samples spanning +-half_width px, the gradient of
    the grey values linearised by ``tone`` (:func:`tone_table`, or empty; the step's test stays
    in grey levels). A camera's gamma bends a blurred edge's gradient towards its dark side,
    by a share of a pixel that the marker's perspective turns into a shift of its centre on the
    marker plane.
    """
    steps = EDGE_STEPS
    profile = np.empty(steps)
    linear = np.empty(steps if tone.shape[0] else 0)
    # (every sample lies within the ellipse's bounding box widened by the window)
    rx = math.sqrt(s11 * s11 + s12 * s12) + half_width
    ry = math.sqrt(s12 * s12 + s22 * s22) + half_width
    inside = box_inside(gray, cx - rx, cx + rx, cy - ry, cy + ry)
    for k in range(ux.shape[0]):
        px = cx + s11 * ux[k] + s12 * uy[k]
        py = cy + s12 * ux[k] + s22 * uy[k]
        nx = s22 * ux[k] - s12 * uy[k]
        ny = s11 * uy[k] - s12 * ux[k]
        nn = math.sqrt(nx * nx + ny * ny)
        nx /= nn
        ny /= nn
        for j in range(steps):
            f = -1.0 + 2.0 * j / (steps - 1)
            off = f * half_width
            if inside and nn > 0.0:  # (a degenerate ellipse's normal is nan: bilinear takes it)
                profile[j] = bilinear_inside(gray, px + off * nx, py + off * ny)
            else:
                profile[j] = bilinear(gray, px + off * nx, py + off * ny)
        g2_sum = 0.0
        g_sum = 0.0
        moment = 0.0
        if tone.shape[0] == 0:
            for j in range(steps - 1):
                g = (profile[j + 1] - profile[j]) * polarity
                if g > 0.0:
                    g2 = g * g
                    g_sum += g
                    g2_sum += g2
                    moment += g2 * (-1.0 + (2.0 * j + 1.0) / (steps - 1))
        else:
            lin = linearised(profile, tone, linear)
            for j in range(steps - 1):
                g = (profile[j + 1] - profile[j]) * polarity
                if g > 0.0:
                    g_sum += g
                    gl = (lin[j + 1] - lin[j]) * polarity  # (the tone curve rises: gl > 0 too)
                    g2 = gl * gl
                    g2_sum += g2
                    moment += g2 * (-1.0 + (2.0 * j + 1.0) / (steps - 1))
        shift = moment * (half_width / max(g2_sum, 1e-12))
        xs[k] = px + shift * nx
        ys[k] = py + shift * ny
        ws[k] = 1.0 if g_sum > min_step else 0.0


@njit(cache=True, nogil=True, error_model="numpy")
def _fit_round(gray, e, ux, uy, half_width, polarity, min_step, min_count, xs, ys, ws, res, tone):
    """One round of edge location and ellipse fit on ellipse e = [cx, cy, s11, s12, s22] (updated
    in place when the fit succeeds); returns whether it did."""
    _edge_round(gray, e[0], e[1], e[2], e[3], e[4], ux, uy, half_width, polarity, min_step, xs, ys, ws, tone)
    for k in range(xs.shape[0]):
        res[k] = _radial_residual(e[0], e[1], e[2], e[3], e[4], xs[k], ys[k])
    count = _drop_outliers(res, ws)
    cx, cy, s11, s12, s22, ok = fit_ellipse(xs, ys, ws)
    ok = ok and count >= min_count
    if ok:
        e[0], e[1], e[2], e[3], e[4] = cx, cy, s11, s12, s22
    return ok


@njit(cache=True, nogil=True, error_model="numpy")
def refine_one(gray, e, from_centre, wide, ux, uy, min_step, outer, outer_w, inner, inner_w, outer_g, inner_g,
               tone):
    """Sub-pixel outer and inner edges of one candidate (detector.refine_edges, final_fit False).

    e: [cx, cy, s11, s12, s22] the approximate ellipse (of the black disc, or of the white
    centre when ``from_centre``), replaced by the outer ellipse of the first pass (for a marker
    placed by its inner edge alone, by that edge's ellipse scaled out). Writes the
    outer and inner edge points (P, 2), weights (P,) and the grey values of their neighbouring
    code cells (P,) (OUTER_NEIGHBOUR_RHO, INNER_NEIGHBOUR_RHO). The outer edge is located on
    the grey values linearised by ``tone`` (:func:`tone_table`), the inner edge, the white
    centre's, on the grey values as they are: linearised, a blurred white centre comes out
    smaller than the size tests allow for (6.5 % of the robots refused at 720p hard on the
    independent frames) and its position noisier under blur (0.15 to 0.17 mm RMS at 720p blur
    1.5), though sharper where there is little blur (720p nominal 0.075 to 0.041 mm).
    Returns (valid, outer RMS residual px).
    """
    p = ux.shape[0]
    xs = np.empty(p)
    ys = np.empty(p)
    ws = np.empty(p)
    res = np.empty(p)
    ok = True
    if from_centre:
        size = math.sqrt(abs(e[2] * e[4] - e[3] * e[3])) / CENTRE_RHO
        ok = _fit_round(gray, e, ux, uy, min(2.0, INNER_LIMIT * size + 0.3), -1.0, min_step, 0.6 * p,
                        xs, ys, ws, res, tone[:0])
        e[2] /= CENTRE_RHO
        e[3] /= CENTRE_RHO
        e[4] /= CENTRE_RHO
        wide = True
    size = math.sqrt(abs(e[2] * e[4] - e[3] * e[3]))
    if wide:
        hw = min(5.0, 0.25 * size + 0.3)
    else:
        hw = min(3.0, 0.2 * size + 0.3)
    _fit_round(gray, e, ux, uy, hw, 1.0, min_step, 0.6 * p, xs, ys, ws, res, tone)
    # narrow outer edge, then the inner edge on the outer ellipse scaled down
    hw_out = min(1.5, 0.1 * size + 0.3)
    hw_in = min(1.5, INNER_LIMIT * size + 0.3)
    _edge_round(gray, e[0], e[1], e[2], e[3], e[4], ux, uy, hw_out, 1.0, min_step, xs, ys, ws, tone)
    for k in range(p):
        res[k] = _radial_residual(e[0], e[1], e[2], e[3], e[4], xs[k], ys[k])
    n_out = _drop_outliers(res, ws)
    acc = 0.0
    for k in range(p):
        outer[k, 0] = xs[k]
        outer[k, 1] = ys[k]
        outer_w[k] = ws[k]
        acc += res[k] * res[k] * ws[k]
        outer_g[k] = bilinear(gray, e[0] + OUTER_NEIGHBOUR_RHO * (xs[k] - e[0]),
                              e[1] + OUTER_NEIGHBOUR_RHO * (ys[k] - e[1]))
    rms = math.sqrt(acc / max(n_out, 1.0))
    c = CENTRE_RHO
    _edge_round(gray, e[0], e[1], c * e[2], c * e[3], c * e[4], ux, uy, hw_in, -1.0, min_step, xs, ys, ws,
                tone[:0])
    for k in range(p):
        res[k] = _radial_residual(e[0], e[1], c * e[2], c * e[3], c * e[4], xs[k], ys[k])
    n_in = _drop_outliers(res, ws)
    for k in range(p):
        inner[k, 0] = xs[k]
        inner[k, 1] = ys[k]
        inner_w[k] = ws[k]
    inner_only = n_out < OUTER_SHARE * p
    if inner_only and n_in >= INNER_ONLY_SHARE * p and size >= INNER_ONLY_RADIUS:
        # The inner edge alone places the marker. Its window lay on the outer ellipse scaled
        # down, which the washed-out margin leaves up to a pixel or more off, and the centroid
        # of a blurred edge in a window that narrow is pulled towards the window's middle: the
        # inner edge is located again around its own ellipse, and kept if as many of its points
        # pass (a marker is never lost to the new rounds).
        icx, icy, i11, i12, i22 = e[0], e[1], c * e[2], c * e[3], c * e[4]
        n_new = n_in
        for _ in range(INNER_ONLY_ROUNDS):
            icx, icy, i11, i12, i22, fitted = fit_ellipse(xs, ys, ws)
            if not fitted:
                n_new = 0.0
                break
            _edge_round(gray, icx, icy, i11, i12, i22, ux, uy, hw_in, -1.0, min_step, xs, ys, ws, tone[:0])
            for k in range(p):
                res[k] = _radial_residual(icx, icy, i11, i12, i22, xs[k], ys[k])
            n_new = _drop_outliers(res, ws)
        if n_new >= INNER_ONLY_SHARE * p:
            n_in = n_new
            e[0], e[1], e[2], e[3], e[4] = icx, icy, i11 / c, i12 / c, i22 / c
            for k in range(p):
                inner[k, 0] = xs[k]
                inner[k, 1] = ys[k]
                inner_w[k] = ws[k]
    for k in range(p):
        inner_g[k] = bilinear(gray, e[0] + INNER_NEIGHBOUR_RHO * (inner[k, 0] - e[0]),
                              e[1] + INNER_NEIGHBOUR_RHO * (inner[k, 1] - e[1]))
    if inner_only:
        # the outer points (few, likely biased) get no weight; below INNER_ONLY_RADIUS the
        # inner edge is held only to the share of any marker's (INNER_SHARE): there the card's
        # white margin is a pixel wide and any blur washes it out, so a small marker is placed by
        # its inner edge as a rule, not as an exception, and its white centre (2.5-3.5 px in
        # radius) under 1.5 px of blur gives a step above min_step on only 20-27 of 32 rays
        ok = ok and n_in >= (INNER_ONLY_SHARE if size >= INNER_ONLY_RADIUS else INNER_SHARE) * p
        for k in range(p):
            outer_w[k] = 0.0
    ok = ok and n_in >= INNER_SHARE * p
    return ok, rms


@njit(cache=True, nogil=True, error_model="numpy")
def refine_edges(gray, centres, shapes, from_centre, wide, rays, min_step):
    """:func:`testbed.vision.detector.refine_edges` with ``final_fit=False``, compiled.

    centres (M, 2), shapes (M, 3), from_centre (M,) bool. Returns outer (M, P, 2), outer_w
    (M, P), inner (M, P, 2), inner_w (M, P), centres (M, 2), shapes (M, 3), valid (M,), rms (M,),
    outer_g (M, P), inner_g (M, P) (the neighbouring code cells' grey values).
    """
    m = centres.shape[0]
    ux, uy = _directions(rays)
    no_tone = np.zeros(0)  # (the NumPy reference's edges: grey values as they are)
    outer = np.empty((m, rays, 2))
    inner = np.empty((m, rays, 2))
    outer_w = np.empty((m, rays))
    inner_w = np.empty((m, rays))
    outer_g = np.empty((m, rays))
    inner_g = np.empty((m, rays))
    out_c = np.empty((m, 2))
    out_s = np.empty((m, 3))
    valid = np.empty(m, np.bool_)
    rms = np.empty(m)
    e = np.empty(5)
    for i in range(m):
        e[0], e[1] = centres[i, 0], centres[i, 1]
        e[2], e[3], e[4] = shapes[i, 0], shapes[i, 1], shapes[i, 2]
        valid[i], rms[i] = refine_one(gray, e, from_centre[i], wide, ux, uy, min_step,
                                      outer[i], outer_w[i], inner[i], inner_w[i], outer_g[i], inner_g[i], no_tone)
        out_c[i, 0], out_c[i, 1] = e[0], e[1]
        out_s[i, 0], out_s[i, 1], out_s[i, 2] = e[2], e[3], e[4]
    return outer, outer_w, inner, inner_w, out_c, out_s, valid, rms, outer_g, inner_g


@njit(cache=True, nogil=True, error_model="numpy")
def _directions(rays):
    ux = np.empty(rays)
    uy = np.empty(rays)
    for k in range(rays):
        a = k * (2.0 * math.pi / rays)
        ux[k] = math.cos(a)
        uy[k] = math.sin(a)
    return ux, uy


# ----------------------------------------------------------------------------- camera model
@njit(cache=True, nogil=True, error_model="numpy")
def undistort_and_map(u, v, k, dist, h):
    """Point on a plane (x, y) of distorted pixel (u, v): undistorted, then homography h (3, 3).

    The normalised point whose distorted image is (u, v), found by Newton's method (two or
    three steps where OpenCV's fixed-point iteration takes ten or more), to within 1e-10 px as
    with the criteria of :func:`testbed.vision.geometry.undistort_and_map`; skew is ignored, as
    ``cv2.undistortPoints`` does, so the numbers are the same to 1e-9.
    """
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    xd0 = (u - cx) / fx
    yd0 = (v - cy) / fy
    x = xd0
    y = yd0
    if k1 != 0.0 or k2 != 0.0 or p1 != 0.0 or p2 != 0.0 or k3 != 0.0:
        # start from the radial model's first-order inverse: a step or two fewer than from the
        # distorted point itself
        r2 = x * x + y * y
        start = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        if start > 0.1:
            x /= start
            y /= start
        for _ in range(20):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            ex = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd0
            ey = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd0
            if (ex * fx) * (ex * fx) + (ey * fy) * (ey * fy) < 1e-20:
                break
            dr = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))  # d radial / dx = x dr
            j11 = radial + x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x
            j12 = x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y
            j21 = j12
            j22 = radial + y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x
            det = j11 * j22 - j12 * j21
            if not abs(det) > 1e-12:
                break
            x -= (j22 * ex - j12 * ey) / det
            y -= (j11 * ey - j21 * ex) / det
    inv = 1.0 / (h[2, 0] * x + h[2, 1] * y + h[2, 2])
    return (h[0, 0] * x + h[0, 1] * y + h[0, 2]) * inv, (h[1, 0] * x + h[1, 1] * y + h[1, 2]) * inv


@njit(cache=True, nogil=True, error_model="numpy")
def map_and_distort(x, y, h, k, dist):
    """Pixel (u, v) of plane point (x, y): homography h (3, 3) to normalised coordinates, then
    the lens (OpenCV's 5-parameter model, as :func:`testbed.vision.geometry.distort`)."""
    inv = 1.0 / (h[2, 0] * x + h[2, 1] * y + h[2, 2])
    xn = (h[0, 0] * x + h[0, 1] * y + h[0, 2]) * inv
    yn = (h[1, 0] * x + h[1, 1] * y + h[1, 2]) * inv
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    r2 = xn * xn + yn * yn
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
    return k[0, 0] * xd + k[0, 1] * yd + k[0, 2], k[1, 1] * yd + k[1, 2]


# ----------------------------------------------------------------------------- circles
@njit(cache=True, nogil=True, error_model="numpy")
def fit_concentric(px, py, w, n_out, g):
    """Common centre of two circles, as geometry.fit_concentric_circles_joined.

    px, py, w, g (P,): points, weights and their neighbouring code cells' grey values, the
    first ``n_out`` of the outer circle, the rest of the inner one. Kasa's linear fit starts
    CONCENTRIC_STEPS Gauss-Newton steps of the geometric fit: each point's distance from the
    centre is its circle's radius plus that circle's term linear in the neighbour grey (its
    circle's weighted mean taken off), which takes out the code's pull on the blurred edges
    (OUTER_NEIGHBOUR_RHO). The geometric fit weighs both circles' points alike, where Kasa's
    weighs each by its circle's squared radius (the outer, 27 mm against 8 mm, 11 times the
    inner). Returns (cx, cy, r_outer, r_inner, rms): the radii at the mean neighbour grey.
    """
    n = px.shape[0]
    rx, ry, total = _weighted_centroid(px, py, w, 1e-12)
    a = np.zeros((6, 6))
    b = np.zeros(6)
    d = np.zeros(4)
    w_out = 0.0
    g_out = 0.0
    g_in = 0.0
    for k in range(n):
        wk = w[k]
        if wk == 0.0:
            continue
        if k < n_out:
            w_out += wk
            g_out += wk * g[k]
        else:
            g_in += wk * g[k]
        x = px[k] - rx
        y = py[k] - ry
        d[0] = x
        d[1] = y
        d[2] = 1.0 if k < n_out else 0.0
        d[3] = 0.0 if k < n_out else 1.0
        rhs = -(x * x + y * y)
        for i in range(4):
            wi = wk * d[i]
            b[i] += wi * rhs
            for j in range(4):
                a[i, j] += wi * d[j]
    sol, ok = _solve_ridged(a[:4, :4], b[:4])
    if not ok:
        return rx, ry, 0.0, 0.0, math.inf
    cx = -0.5 * sol[0]
    cy = -0.5 * sol[1]
    c2 = cx * cx + cy * cy
    r_out = math.sqrt(max(c2 - sol[2], 0.0))
    r_in = math.sqrt(max(c2 - sol[3], 0.0))
    w_in = total - w_out
    g_out /= max(w_out, 1e-12)
    g_in /= max(w_in, 1e-12)
    beta_out = 0.0
    beta_in = 0.0
    for _ in range(CONCENTRIC_STEPS):
        # unknowns: centre step (2), outer radius and term, inner radius and term; the normal
        # equations from sums over each circle's points (unit vectors u from the centre,
        # distances r, centred neighbour greys h)
        sxx = sxy = syy = sxr = syr = 0.0
        ow = ox = oy = oh = ohx = ohy = ohh = orr = ohr = 0.0
        iw = ix = iy = ih = ihx = ihy = ihh = irr = ihr = 0.0
        for k in range(n):
            wk = w[k]
            if wk == 0.0:
                continue
            dx = px[k] - rx - cx
            dy = py[k] - ry - cy
            r = math.sqrt(dx * dx + dy * dy)
            if not r > 0.0:
                continue
            ux = dx / r
            uy = dy / r
            wx = wk * ux
            wy = wk * uy
            sxx += wx * ux
            sxy += wx * uy
            syy += wy * uy
            sxr += wx * r
            syr += wy * r
            if k < n_out:
                h = g[k] - g_out
                wh = wk * h
                ow += wk
                ox += wx
                oy += wy
                oh += wh
                ohx += wh * ux
                ohy += wh * uy
                ohh += wh * h
                orr += wk * r
                ohr += wh * r
            else:
                h = g[k] - g_in
                wh = wk * h
                iw += wk
                ix += wx
                iy += wy
                ih += wh
                ihx += wh * ux
                ihy += wh * uy
                ihh += wh * h
                irr += wk * r
                ihr += wh * r
        a[0, 0], a[0, 1], a[1, 1] = sxx, sxy, syy
        a[0, 2], a[1, 2], a[0, 3], a[1, 3] = ox, oy, ohx, ohy
        a[0, 4], a[1, 4], a[0, 5], a[1, 5] = ix, iy, ihx, ihy
        a[2, 2], a[2, 3], a[3, 3] = ow, oh, ohh + NEIGHBOUR_RIDGE * NEIGHBOUR_RIDGE * w_out
        a[4, 4], a[4, 5], a[5, 5] = iw, ih, ihh + NEIGHBOUR_RIDGE * NEIGHBOUR_RIDGE * w_in
        a[2, 4] = a[2, 5] = a[3, 4] = a[3, 5] = 0.0
        for i in range(6):
            for j in range(i):
                a[i, j] = a[j, i]
        b[0], b[1], b[2], b[3], b[4], b[5] = sxr, syr, orr, ohr, irr, ihr
        step, ok = _solve_ridged(a, b)
        if not ok:
            break
        cx += step[0]
        cy += step[1]
        r_out, beta_out, r_in, beta_in = step[2], step[3], step[4], step[5]
    if not w_out > 0.0:
        r_out = 0.0  # (0: no outer points)
    acc = 0.0
    for k in range(n):
        dx = px[k] - rx - cx
        dy = py[k] - ry - cy
        if k < n_out:
            dd = math.sqrt(dx * dx + dy * dy) - r_out - beta_out * (g[k] - g_out)
        else:
            dd = math.sqrt(dx * dx + dy * dy) - r_in - beta_in * (g[k] - g_in)
        acc += dd * dd * w[k]
    return cx + rx, cy + ry, r_out, r_in, math.sqrt(acc / total)


@njit(cache=True, nogil=True, error_model="numpy")
def _fit_on_plane(outer, outer_w, inner, inner_w, outer_g, inner_g, k, dist, to_plane, qx, qy, qw, qg):
    """Both edges mapped onto a plane and the concentric fit there: (cx, cy, r_out, r_in, rms)."""
    p = outer.shape[0]
    for j in range(p):
        qx[j], qy[j] = undistort_and_map(outer[j, 0], outer[j, 1], k, dist, to_plane)
        qw[j] = outer_w[j]
        qg[j] = outer_g[j]
        qx[p + j], qy[p + j] = undistort_and_map(inner[j, 0], inner[j, 1], k, dist, to_plane)
        qw[p + j] = inner_w[j]
        qg[p + j] = inner_g[j]
    return fit_concentric(qx, qy, qw, p, qg)


@njit(cache=True, nogil=True, error_model="numpy")
def pattern_radius(r_out, r_in, robot_radii):
    """Black-disc radius (m) to scale the pattern reading by, from the fitted radii.

    A fit within 15 % of the robot marker's printed radius is a robot marker's (a landmark's is
    a third larger): its printed radius is exact, while blur and a dark surround bias the
    fitted outer edge inwards by several per cent, which moves the reading of the thin outer
    ring onto the code. Without outer points (r_out 0) the inner radius scales.
    """
    if r_out == 0.0:
        r_out = r_in * (robot_radii[0] / robot_radii[1])
    if abs(r_out / robot_radii[0] - 1.0) < 0.15:
        return robot_radii[0]
    return r_out


@njit(cache=True, nogil=True, error_model="numpy")
def radii_match(r_out, r_in, printed, inner_only):
    """Whether fitted radii (m) are the printed (black disc, white centre) ones: within 15 % and
    25 %, or the inner one within 15 % when the outer edge was not used."""
    if inner_only:
        return abs(r_in / printed[1] - 1.0) < 0.15
    return abs(r_out / printed[0] - 1.0) < 0.15 and abs(r_in / printed[1] - 1.0) < 0.25


# ----------------------------------------------------------------------------- code reading
@njit(cache=True, nogil=True, error_model="numpy")
def _median_of(values, scratch):
    """Median of values (n,) (the mean of the two middle ones for even n), sorted by insertion
    into scratch (>= n,): for a ring of 28 samples several times quicker than np.sort."""
    n = values.shape[0]
    for i in range(n):
        v = values[i]
        j = i - 1
        while j >= 0 and scratch[j] > v:
            scratch[j + 1] = scratch[j]
            j -= 1
        scratch[j + 1] = v
    return 0.5 * (scratch[(n - 1) // 2] + scratch[n // 2])


#: Code rings, and the middle radius of each (inner, outer; disc radii).
CODE_RINGS = markers.CODE_RINGS
SPLIT_RHO = _R.code_split / _R.black_outer
CODE_RING_RHOS = np.array([0.5 * (INNER_RING_RHO + SPLIT_RHO), 0.5 * (SPLIT_RHO + CODE_OUTER_RHO)])
#: A reading with no misread sector needs only this share of the least contrast: dim light, blur
#: and JPEG at the dark side of a frame whose paper white sets min_contrast leave markers there
#: 20-30 % below it (hard 720p: 12 of 45 misses, read exactly at margins 0.14-0.30).
EXACT_CONTRAST_FRACTION = 0.6
#: The card margin's ring (the white card outside the outer black ring, whatever the code):
#: radius (disc radii), samples, longest dark run of a cable's crossing (a 3 mm cable is 1
#: sample of 56 at the 28.5 mm ring, 2-4 with blur and an oblique crossing), and the share of
#: the way from black to the ring's median below which a sample is dark; a ring whose median is
#: less than MARGIN_LEAST x contrast above black (washed out, or a dark surround) shows nothing.
MARGIN_RHO = 0.5 * (1.0 + _R.card / _R.black_outer)
MARGIN_SAMPLES = 56
MARGIN_RUN = 6
MARGIN_DARK = 0.5
MARGIN_LEAST = 0.4
#: Half width (disc radii) of the band along a cable's line whose code cells are left out: the
#: 3 mm cable (0.056), a blur of about 1 px at 720p (0.07) and the spread of a cell's sampling
#: points about its middle (0.03).
CABLE_HALF_WIDTH = 0.17
#: The blur-aware reading (read_blurred), for readings that fail: the blurs tried (Gaussian
#: sigma, disc radii: 0.5-2.1 px at 640x480's 10 px disc radius, 0.7-3 px at 720p), the window of
#: samples (about a cell's middle, in code samples) over which a cell's blurred profile is
#: kept, the least correlation of the best code with the rings, and how much more of the rings'
#: variance it must explain than the runner-up, as a multiple of what it leaves unexplained
#: ((c1^2 - c2^2) / (1 - c1^2)). At the true pose of every marker of 30 scenes of seven
#: conditions, and 0.5-4 mm off it, no wrong code reached 1.7 (one-ring codes) or 1.2
#: (two-ring codes).
BLUR_SIGMAS = (0.05, 0.09, 0.13, 0.17, 0.21)
BLUR_WINDOW_START = -24
BLUR_WINDOW_END = 32
BLUR_LEAST_CORRELATION = 0.8
BLUR_LIKELIHOOD_RATIO = 3.0
#: The blur-aware reading's own tests of the white centre and the two black rings, looser than
#: an exact reading's (EXACT_CONTRAST_FRACTION, EXACT_INNER_RING_SHARE, EXACT_OUTER_RING_SHARE):
#: on a small disc (radius 8-10 px at 640x480) a blur of 1.5 px takes half the white centre's
#: contrast (its radius is 2.7 px) and leaves only 16-19 of each thin black ring's 28 samples
#: (1.5-1.7 px wide) below the middle grey. The code's correlation with its blurred profile
#: (BLUR_LEAST_CORRELATION, BLUR_LIKELIHOOD_RATIO) is what tells the code, and a pattern without
#: the rings does not reach it.
BLUR_CONTRAST_FRACTION = 0.4
BLUR_RING_SHARE = 0.55
#: ... and its least strength of the sector phase (the 14-fold circular sum of the code rings'
#: absolute steps, in contrasts; 0.5 for the other readings): a blur of 1.5 px spreads each
#: sector edge of a 9 px disc's code ring over most of a sector (2.4 px there), so that the
#: steps of the rings all but fill the circle evenly and the sum falls to 0.13-0.5 on markers
#: that the blur-aware reading reads with a lead of 3-15 at that phase.
BLUR_LEAST_PHASE_STRENGTH = 0.1

#: Step (disc radii) of the exact points from which _sample_pattern expands the plane -> pixel map.
SAMPLE_STEP = 0.05
#: Bound (disc radii) on either coordinate of the pattern's sample points (detector._PATTERN_LOCAL,
#: the outermost at 1.054: the card's white margin).
PATTERN_REACH = 1.1

#: Angle of the first sample of each test ring (rad; detector._RING_ANGLES).
RING_ANGLE0 = 0.05
#: Radius of the white centre's test ring, and the code ring's middle radius, in disc radii.
CENTRE_TEST_RHO = 0.5 * (CENTRE_RHO + DOT_RHO)
CODE_MID_RHO = 0.5 * (INNER_RING_RHO + CODE_OUTER_RHO)
#: Longest run of dark samples (of the white centre's 28) that a cable's crossing makes: a 3 mm
#: cable crosses the 5.9 mm test ring over 2-4 samples, more where it runs nearly along it.
CABLE_RUN = 7
#: How near (in sectors) to a cable's crossing of the code ring a misread sector's centre must
#: lie for the cable to explain it: within the sector, or at its edge, where the cable darkens
#: part of it.
CABLE_SECTOR_REACH = 0.75


@njit(cache=True, nogil=True, error_model="numpy")
def _two_run_chord(ring, dark, max_run, rho, chord):
    """Whether ``ring`` (n samples at radius ``rho`` disc radii, sample k at RING_ANGLE0 +
    k 2 pi / n) is darker than ``dark`` in exactly two runs of at most ``max_run`` samples, as
    where a line (a cable) crosses it. On success chord[0], chord[1] = the normal angle (rad) and
    the distance from the centre (disc radii) of the line through the two runs' middles."""
    n = len(ring)
    start = -1
    for k in range(n):  # a light sample to start the circular scan from
        if ring[k] >= dark:
            start = k
            break
    if start < 0:
        return False
    runs = 0
    mids = np.zeros(2)
    length = 0
    step = 2.0 * math.pi / n
    for i in range(1, n + 1):
        k = (start + i) % n
        if ring[k] < dark:
            length += 1
            continue
        if length:
            if runs == 2 or length > max_run:
                return False
            # middle of the run that ended at sample k - 1
            mids[runs] = RING_ANGLE0 + (start + i - 1 - 0.5 * (length - 1)) * step
            runs += 1
            length = 0
    if runs != 2:
        return False
    mx = 0.5 * rho * (math.cos(mids[0]) + math.cos(mids[1]))
    my = 0.5 * rho * (math.sin(mids[0]) + math.sin(mids[1]))
    d = math.hypot(mx, my)
    chord[0] = math.atan2(my, mx) if d > 1e-9 else mids[0] + 0.5 * math.pi
    chord[1] = d
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def cable_explains(centre_ring, mid, angle):
    """Whether a dark line across the white centre (a cable) also crosses the code ring at
    ``angle`` (rad, in the sampling frame): the explanation of a misread sector there.

    centre_ring (ring_len,): the white centre's test ring (at CENTRE_TEST_RHO, sample k at
    RING_ANGLE0 + k 2 pi / ring_len); ``mid``: the grey level between the marker's white and
    black. A line crossing the centre makes exactly two runs of dark samples, each at most
    CABLE_RUN long (a misplaced reading makes one run, on the side of the inner black ring).
    The line through the two runs' middles crosses the code ring's middle circle at two angles;
    ``angle`` must be within CABLE_SECTOR_REACH sectors of one.
    """
    chord = np.empty(2)
    if not _two_run_chord(centre_ring, mid, CABLE_RUN, CENTRE_TEST_RHO, chord):
        return False
    normal, d = chord[0], chord[1]  # the line's normal angle and distance from the centre
    half = math.acos(min(1.0, d / CODE_MID_RHO))
    sector = 2.0 * math.pi / 14.0
    for sign in (-1.0, 1.0):
        delta = angle - (normal + sign * half)
        delta = math.atan2(math.sin(delta), math.cos(delta))
        if abs(delta) <= CABLE_SECTOR_REACH * sector:
            return True
    return False


@njit(cache=True, nogil=True, error_model="numpy")
def margin_chord(margin, black, contrast, chord):
    """Whether the card margin's ring shows a dark line across the marker (a cable), and where.

    margin (MARGIN_SAMPLES,): the ring at MARGIN_RHO, sample k at RING_ANGLE0 + k 2 pi / n, in the
    sampling frame; black, contrast: the marker's black level and white - black. The margin is
    white whatever the code, so a line across the card darkens it in exactly two short runs (at
    most MARGIN_RUN samples, darker than MARGIN_DARK of the way from black to the ring's own
    median level); the line joins the two runs' middles. A ring whose median is within
    MARGIN_LEAST x contrast of black (a washed-out margin, a dark surround) shows nothing.
    On success chord[0], chord[1] = the line's normal angle (rad) and distance from the centre
    (disc radii).
    """
    n = len(margin)
    level = _median_of(margin, np.empty(n))
    if level - black < MARGIN_LEAST * contrast:
        return False
    return _two_run_chord(margin, black + MARGIN_DARK * (level - black), MARGIN_RUN, MARGIN_RHO, chord)


@njit(cache=True, nogil=True, error_model="numpy")
def _near_chord(rho, angle, chord):
    """Whether the point (rho, angle) (disc radii, rad) lies within CABLE_HALF_WIDTH of the chord."""
    return abs(rho * math.cos(angle - chord[0]) - chord[1]) <= CABLE_HALF_WIDTH


@njit(cache=True, nogil=True, error_model="numpy")
def _best_two(soft, chunks, partial):
    """(best score, its row, runner-up score) of soft (cells,) over every row of the chunked table.

    score of row = sum_b soft[b] rotated_t[b, row], by chunks of CHUNK_CELLS cells: the sum over
    a chunk depends only on its CHUNK_CELLS-bit word, so it is tabulated once per reading (128
    entries per chunk, in partial (K, 128)) and each row is a few look-ups instead of 28 products,
    which with 200+ codes x 14 rotations is most of a reading's time.
    """
    n_cells = soft.shape[0]
    n_chunks = chunks.shape[0]
    if n_chunks != 4:
        raise ValueError("_best_two scores rows of four chunks")
    _chunk_sums(soft, n_cells, n_chunks, partial, True)
    best = -math.inf
    best_row = 0
    second = -math.inf
    # (the four look-ups written out, each chunk's words and sums one row of their own: a loop
    # over the chunks took more than twice the time; the sum adds them in the same order)
    p0, p1, p2, p3 = partial[0], partial[1], partial[2], partial[3]
    w0, w1, w2, w3 = chunks[0], chunks[1], chunks[2], chunks[3]
    for row in range(chunks.shape[1]):
        score = 0.0 + p0[w0[row]]
        score += p1[w1[row]]
        score += p2[w2[row]]
        score += p3[w3[row]]
        # (the first test fails for almost every row: no mispredicted branches)
        if score > second:
            if score > best:
                second = best
                best = score
                best_row = row
            else:
                second = score
    return best, best_row, second


@njit(cache=True, nogil=True, error_model="numpy")
def _chunk_sums(cells, n_cells, n_chunks, partial, signed):
    """partial[k, word] = sum over the CHUNK_CELLS cells of chunk k of cells[c] x (+1 where bit c of
    word is set, else -1 when ``signed``, else 0)."""
    for k in range(n_chunks):
        lo = k * CHUNK_CELLS
        width = min(CHUNK_CELLS, n_cells - lo)
        acc = 0.0
        if signed:
            for i in range(width):
                acc -= cells[lo + i]
        partial[k, 0] = acc
        for i in range(width):
            step = 1 << i
            add = (2.0 if signed else 1.0) * cells[lo + i]
            for m in range(step):
                partial[k, m + step] = partial[k, m] + add


@njit(cache=True, nogil=True, error_model="numpy")
def _best_two_expecting(soft, expected, rotated_t, nb_masks, nb_pop, partial):
    """:func:`_best_two` when only code ``expected`` is acceptable (tracking), without scoring
    every row: (best, its row, runner-up) as the full scan gives them when ``expected`` (at its
    best rotation T) is the best code, else best_row -1.

    Any other row R scores score(T) - 2 sum_{c in D(R, T)} a_c, a_c = soft_c T_c, D the cells where
    R and T differ. nb_masks[expected] (R - 1,) holds D of every other row as a cell mask in
    T's own frame, sorted by its size nb_pop; a mask of p cells cannot beat the sum of the p
    smallest a_c, so the scan stops as soon as that bound (the least over all larger p) is no
    better than the best runner-up found.
    """
    n_cells = soft.shape[0]
    rings = CODE_RINGS
    n_bits = n_cells // rings
    base = expected * n_bits
    best = -math.inf
    best_r = 0
    for r in range(n_bits):
        s = 0.0
        for c in range(n_cells):
            s += soft[c] * rotated_t[c, base + r]
        if s > best:
            best = s
            best_r = r
    # a_c in T's unrotated frame: cell (g, j') of the code is cell (g, j' + r) of the reading
    a = np.empty(n_cells)
    for g in range(rings):
        for j in range(n_bits):
            c = g * n_bits + (j + best_r) % n_bits
            a[g * n_bits + j] = soft[c] * rotated_t[c, base + best_r]
    ordered = np.empty(n_cells)
    _ = _median_of(a, ordered)  # (sorts a into ordered)
    bound = np.empty(n_cells + 1)
    acc = 0.0
    bound[0] = 0.0
    for k in range(n_cells):
        acc += ordered[k]
        bound[k + 1] = acc
    for k in range(n_cells - 1, -1, -1):  # least over every larger mask size
        bound[k] = min(bound[k], bound[k + 1])
    n_chunks = partial.shape[0]
    _chunk_sums(a, n_cells, n_chunks, partial, False)
    least = math.inf
    masks = nb_masks[expected]
    pops = nb_pop[expected]
    for i in range(masks.shape[0]):
        if bound[pops[i]] >= least:
            break
        m = masks[i]
        d = 0.0
        for k in range(n_chunks):
            d += partial[k, (m >> (k * CHUNK_CELLS)) & ((1 << CHUNK_CELLS) - 1)]
        if d < least:
            least = d
    if not least > 0.0:  # another row scores as well or better: the full scan would not give T
        return best, -1, best
    return best, base + best_r, best - 2.0 * least


@njit(cache=True, nogil=True, error_model="numpy")
def _exact_row(soft, word_index):
    """The row whose cells have exactly the signs of soft (cells,) (-1: none, or a cell of 0):
    word_index (2, R) from :meth:`_PatternTables.word_index`, searched by bisection."""
    word = 0
    for c in range(soft.shape[0]):
        if soft[c] > 0.0:
            word |= 1 << c
        elif not soft[c] < 0.0:
            return -1
    lo = 0
    hi = word_index.shape[1]
    while lo < hi:
        mid = (lo + hi) // 2
        if word_index[0, mid] < word:
            lo = mid + 1
        else:
            hi = mid
    if lo < word_index.shape[1] and word_index[0, lo] == word:
        return word_index[1, lo]
    return -1


@njit(cache=True, nogil=True, error_model="numpy")
def _misread_sectors(soft, rotated_t, row, n_bits, skip):
    """(misread sectors, the last of them) of soft against row: a sector is wrong when either of
    its cells is (cells with skip[c] set are not counted)."""
    code_rings = soft.shape[0] // n_bits
    errors = 0
    misread = 0
    for b in range(n_bits):
        wrong = False
        for g in range(code_rings):
            c = g * n_bits + b
            if skip[c]:
                continue
            s = 1.0 if soft[c] > 0.0 else (-1.0 if soft[c] < 0.0 else 0.0)
            if s != rotated_t[c, row]:
                wrong = True
        if wrong:
            errors += 1
            misread = b
    return errors, misread


@njit(cache=True, nogil=True, error_model="numpy")
def read_under_cable(soft, phase, centre_ring, mid, margin_ring, black, contrast, rotated_t, chunks, min_code_margin,
                     expected, nb_masks, nb_pop, partial):
    """The code row and margin of soft bits (cells,) read with the cells under a cable left out,
    or (-1, 0) when there is no cable or the rest does not read exactly.

    The cable is the line across the card margin's ring (:func:`margin_chord`; margin_ring, black,
    contrast as there). A cable only darkens, so the code cells near the line (their sample
    point within CABLE_HALF_WIDTH) that read dark carry no information and are left out (soft 0);
    a cell that reads white under it keeps its value. The white centre's test ring (centre_ring,
    mid: as in :func:`cable_explains`) may be dark only under the line (at most CENTRE_DARK of it
    elsewhere), the other cells must read with no misread sector, and the margin over the
    runner-up (over the cells kept) must be that of an exact reading. phase: the sector phase
    (rad); expected, nb_masks, nb_pop, partial: as in :func:`read_pattern`.
    """
    n_cells = soft.shape[0]
    n_bits = rotated_t.shape[0] // CODE_RINGS
    chord = np.empty(2)
    if not margin_chord(margin_ring, black, contrast, chord):
        return -1, 0.0
    ring_len = centre_ring.shape[0]
    unexplained = 0
    for j in range(ring_len):
        if centre_ring[j] < mid and not _near_chord(CENTRE_TEST_RHO, RING_ANGLE0 + j * (2.0 * math.pi / ring_len),
                                                    chord):
            unexplained += 1
    if unexplained > CENTRE_DARK * ring_len:
        return -1, 0.0
    erased = np.zeros(n_cells, np.bool_)
    soft2 = soft.copy()
    any_erased = False
    for b in range(n_bits):
        angle = phase + (b + 0.5) * (2.0 * math.pi / n_bits)
        for g in range(n_cells // n_bits):
            c = g * n_bits + b
            if soft[c] < 0.0 and _near_chord(CODE_RING_RHOS[g], angle, chord):
                erased[c] = True
                soft2[c] = 0.0
                any_erased = True
    if not any_erased:
        return -1, 0.0
    norm = 0.0
    for c in range(n_cells):
        norm += abs(soft2[c])
    norm = max(norm, 1e-9)
    row = -1
    if expected >= 0:
        best, row, second = _best_two_expecting(soft2, expected, rotated_t, nb_masks, nb_pop, partial)
    if row < 0:
        best, row, second = _best_two(soft2, chunks, partial)
    errors, _ = _misread_sectors(soft2, rotated_t, row, n_bits, erased)
    margin = (best - second) / norm
    if errors != 0 or margin < EXACT_MARGIN_FRACTION * min_code_margin:
        return -1, 0.0
    return row, margin


@njit(cache=True, nogil=True, error_model="numpy")
def blurred_accepted(c1, c2):
    """Whether a blur-aware reading of correlation c1 over a runner-up's c2 is accepted."""
    return c1 >= BLUR_LEAST_CORRELATION and c1 * c1 - c2 * c2 >= BLUR_LIKELIHOOD_RATIO * (1.0 - c1 * c1)


@njit(cache=True, nogil=True, error_model="numpy")
def code_spread(q):
    """The code rings' own contrast, in q's units: their lightest tenth's least value less
    their darkest tenth's greatest (q (rings, S); the widest parts of the pattern, its code
    sectors, as detector.read_patterns measures a blurred landmark's contrast)."""
    ordered = np.sort(q.ravel())
    tenth = ordered.shape[0] // 10
    return ordered[ordered.shape[0] - tenth] - ordered[tenth]


@njit(cache=True, nogil=True, error_model="numpy")
def blurred_contrast(rings, code):
    """The contrast (grey levels) a blur-aware reading is held to: the larger of the test
    rings' (the white centre's median less the outer black ring's) and the code rings'
    (:func:`code_spread`, in grey levels). On a small disc (radius 8-10 px at 640x480) a blur
    of 1.5 px takes most of the white centre's and the thin black rings' contrast (1.5-3 px
    wide) and much less of the code sectors' (3.5-4 px): in dim light the rings then fall
    below BLUR_CONTRAST_FRACTION of the least contrast while the code reads with a
    correlation of 0.95-0.99."""
    return max(rings, code)


@njit(cache=True, nogil=True, error_model="numpy")
def read_blurred(q, phase, kernels, inv_energy, chunks, partial):
    """The code row that best explains the code rings q under blur: (row, correlation, the
    runner-up's correlation); row -1 for a flat reading.

    q (CODE_RINGS, S): the code rings' normalised samples (as in :func:`read_pattern`), phase:
    the sector phase (rad). kernels (5, CODE_RINGS, CODE_RINGS, L): for each of the five blurs
    of BLUR_SIGMAS, kernels[s, g, h, l] is what cell (h, b) adds to the sample of ring g at
    b * S / CODE_BITS + l + BLUR_WINDOW_START of the phase-aligned ring (the printed cell, a
    box in radius and angle, blurred by a Gaussian; :func:`blur_models`); inv_energy
    (5, C): 1 / the norm of each code's blurred ring profile (after each ring's mean is
    removed; the same for every rotation). Each code row's correlation with the aligned,
    mean-removed rings is (f . row) inv_energy / |q|, f the kernels' matched filter of q: the
    least-squares fit of gain and offset per ring, so a narrow cell that blur washes out counts
    as little as it shows (a reading of soft bits at the sector centres treats it as a misread).
    The blur that fits best (the highest correlation) is taken. chunks, partial: as in
    :func:`_best_two`. A row is scored only where a bound of its five scores can beat a blur's
    runner-up (the result is the same to the last bit as scoring every row).
    """
    rings, samples = q.shape
    n_sig, _, _, width = kernels.shape
    if n_sig != 5 or inv_energy.shape[0] != 5:
        raise ValueError("read_blurred scores a row under five blurs at once")
    rows = chunks.shape[1]
    if chunks.shape[0] != 4:
        raise ValueError("read_blurred scores rows of four chunks")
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
            i1 = i0 + 1 if i0 + 1 < samples else 0  # (no division a sample)
            v = q[g, i0] * (1.0 - frac) + q[g, i1] * frac
            aligned[i] = v
            mean += v
        mean /= samples
        for i in range(samples):
            aligned[i] -= mean
            qn += aligned[i] * aligned[i]
        src = (BLUR_WINDOW_START + 2 * samples) % samples
        for m in range(samples + width):
            ext[g, m] = aligned[src]
            src = src + 1 if src + 1 < samples else 0
    qn = math.sqrt(qn)
    if qn < 1e-9:
        return -1, 0.0, 0.0
    f = np.empty(n_cells)
    n_chunks = chunks.shape[0]
    n_words = partial.shape[1]
    # every blur's chunk sums, then side by side ([chunk, word, blur]), so that one pass over the
    # rows scores each under the five blurs at once (the same sums in the same order as one
    # pass per blur: the same result to the last bit)
    parts = np.empty((n_chunks, n_words))
    lanes = np.empty((n_chunks, n_words, 5))
    # (the ext samples each sector's filter takes, sector last: every sector's sum then gains a
    # term in one pass, fourteen independent sums instead of one chain of additions, each in the
    # same order as its own chain)
    taps = np.empty((rings, width, n_bits))
    for g in range(rings):
        for l in range(width):
            for b in range(n_bits):
                taps[g, l, b] = ext[g, b * spc + l]
    acc = np.empty(n_bits)
    for s in range(n_sig):
        for h in range(rings):
            acc[:] = 0.0
            for g in range(rings):
                for l in range(width):
                    kv = kernels[s, g, h, l]
                    row_taps = taps[g, l]
                    for b in range(n_bits):
                        acc[b] += kv * row_taps[b]
            for b in range(n_bits):
                f[h * n_bits + b] = acc[b]
        _chunk_sums(f, n_cells, n_chunks, parts, True)
        for k in range(n_chunks):
            for w in range(n_words):
                lanes[k, w, s] = parts[k, w]
    c1 = np.full(n_sig, -math.inf)
    r1 = np.zeros(n_sig, np.int64)
    c2 = np.full(n_sig, -math.inf)
    # A row's score under blur s, e_s(code) sum_k lanes[k, w_k, s], is at most e'(code) u(row):
    # u the sum of its chunks' greatest lane scaled by scale_s (top below), e' the greatest of its
    # code's e_s / scale_s when u is positive, the least when it is negative. A row whose bound
    # lies below every blur's runner-up cannot change a result and is not scored: with scale_s
    # one code's e_s, the blurs' sums are alike and the bound is close (about 93 % of the rows
    # skipped on blurred 640x480 markers). ``slack`` keeps a row whose bound and the runner-up
    # differ by rounding only (the scores are at most qn).
    scale = np.empty(n_sig)
    for s in range(n_sig):
        scale[s] = inv_energy[s, 0]
    top = np.empty((n_chunks, n_words))
    for k in range(n_chunks):
        for w in range(n_words):
            v = lanes[k, w, 0] * scale[0]
            for s in range(1, n_sig):
                v = max(v, lanes[k, w, s] * scale[s])
            top[k, w] = v
    slack = 1e-9 * qn
    floor = -math.inf
    e0 = e1 = e2 = e3 = e4 = 0.0
    e_hi = e_lo = 0.0
    code = -1
    next_code = 0
    # (the four chunks written out, as in _best_two; each blur's sum adds them in order)
    l0, l1, l2, l3 = lanes[0], lanes[1], lanes[2], lanes[3]
    t0, t1, t2, t3 = top[0], top[1], top[2], top[3]
    w0, w1, w2, w3 = chunks[0], chunks[1], chunks[2], chunks[3]
    for row in range(rows):
        if row == next_code:  # (a code's rows are consecutive; no division per row)
            code += 1
            next_code += n_bits
            e0, e1, e2, e3, e4 = (inv_energy[0, code], inv_energy[1, code], inv_energy[2, code],
                                  inv_energy[3, code], inv_energy[4, code])
            e_hi = max(max(max(e0 / scale[0], e1 / scale[1]), max(e2 / scale[2], e3 / scale[3])), e4 / scale[4])
            e_lo = min(min(min(e0 / scale[0], e1 / scale[1]), min(e2 / scale[2], e3 / scale[3])), e4 / scale[4])
        i0, i1, i2, i3 = w0[row], w1[row], w2[row], w3[row]
        u = t0[i0] + t1[i1] + t2[i2] + t3[i3]
        if u * (e_hi if u >= 0.0 else e_lo) + slack < floor:
            continue
        a, b, c, d = l0[i0], l1[i1], l2[i2], l3[i3]
        s0 = 0.0 + a[0]
        s0 += b[0]
        s0 += c[0]
        s0 += d[0]
        s1 = 0.0 + a[1]
        s1 += b[1]
        s1 += c[1]
        s1 += d[1]
        s2 = 0.0 + a[2]
        s2 += b[2]
        s2 += c[2]
        s2 += d[2]
        s3 = 0.0 + a[3]
        s3 += b[3]
        s3 += c[3]
        s3 += d[3]
        s4 = 0.0 + a[4]
        s4 += b[4]
        s4 += c[4]
        s4 += d[4]
        s0 *= e0
        s1 *= e1
        s2 *= e2
        s3 *= e3
        s4 *= e4
        # (almost every row scored is below every blur's runner-up: one test, rarely taken)
        if (s0 > c2[0]) | (s1 > c2[1]) | (s2 > c2[2]) | (s3 > c2[3]) | (s4 > c2[4]):
            scores = (s0, s1, s2, s3, s4)
            for s in range(n_sig):
                corr = scores[s]
                if corr > c2[s]:
                    if corr > c1[s]:
                        c2[s] = c1[s]
                        c1[s] = corr
                        r1[s] = row
                    else:
                        c2[s] = corr
            floor = min(min(min(c2[0], c2[1]), min(c2[2], c2[3])), c2[4])
    best_c = -math.inf
    best_row = -1
    best_second = -math.inf
    for s in range(n_sig):
        if c1[s] > best_c:
            best_c = c1[s]
            best_row = r1[s]
            best_second = c2[s]
    return best_row, best_c / qn, best_second / qn


def blur_models(code_rhos: np.ndarray, samples: int, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(kernels (n_sigma, R, R, L), inv_energy (n_sigma, C)) of :func:`read_blurred` for the code
    sampling radii code_rhos (R * per ring, inner ring's first; disc radii), S = ``samples`` per
    ring and codes (C, R, CODE_BITS) bool.

    A cell (ring h, sector b) is a box in radius (its ring's edges) and angle (b's); blurred by a
    Gaussian of sigma (disc radii) it adds, at radius rho and angle offset t from the cell's
    middle, 1/2 [Phi((r1 - rho) / sigma) - Phi((r0 - rho) / sigma)] x
    [Phi((t + w / 2) / (sigma / rho)) - Phi((t - w / 2) / (sigma / rho))] (w the sector's
    angle), averaged over the ring's sampling radii.
    """
    rings, n_bits = codes.shape[1], codes.shape[2]
    per_ring = len(code_rhos) // rings
    edges = [INNER_RING_RHO, SPLIT_RHO, CODE_OUTER_RHO]
    spc = samples // n_bits
    width = BLUR_WINDOW_END - BLUR_WINDOW_START
    sector = 2.0 * math.pi / n_bits
    step = 2.0 * math.pi / samples

    def phi(x):
        x = np.asarray(x, dtype=np.float64)
        return 0.5 * (1.0 + np.array([math.erf(v) for v in (x / math.sqrt(2.0)).ravel()]).reshape(x.shape))

    kernels = np.zeros((len(BLUR_SIGMAS), rings, rings, width))
    # (sample i of the aligned ring lies at (i + 0.5) step, the middle of cell b at (b + 0.5) sector)
    offsets = (np.arange(BLUR_WINDOW_START, BLUR_WINDOW_END) + 0.5 - 0.5 * spc) * step
    for s, sigma in enumerate(BLUR_SIGMAS):
        for g in range(rings):
            for rho in code_rhos[g * per_ring:(g + 1) * per_ring]:
                ang = phi((offsets + 0.5 * sector) * rho / sigma) - phi((offsets - 0.5 * sector) * rho / sigma)
                for h in range(rings):
                    rad = float(phi((edges[h + 1] - rho) / sigma) - phi((edges[h] - rho) / sigma))
                    kernels[s, g, h] += 0.5 * rad * ang / per_ring
    signs = np.where(codes, 1.0, -1.0).reshape(len(codes), -1)  # (C, cells), unrotated
    inv_energy = np.empty((len(BLUR_SIGMAS), len(codes)))
    # sample rows of each cell's window (the window is shorter than the ring: no sample twice)
    rows = (spc * np.arange(n_bits)[:, None] + np.arange(BLUR_WINDOW_START, BLUR_WINDOW_END)[None, :]) % samples
    for s in range(len(BLUR_SIGMAS)):
        w = np.zeros((rings, samples, rings, n_bits))  # the whole blurred profile of each cell
        for g in range(rings):
            for h in range(rings):
                w[g, rows, h, np.arange(n_bits)[:, None]] = kernels[s, g, h][None, :]
        w -= w.mean(axis=1, keepdims=True)
        # (einsum rather than a BLAS product, whose start can cost tens of milliseconds)
        profile = np.einsum("ci,ri->cr", signs, w.reshape(rings * samples, -1))  # (C, rings * samples)
        inv_energy[s] = 1.0 / np.maximum(np.sqrt((profile * profile).sum(axis=1)), 1e-12)
    return kernels, inv_energy


@njit(cache=True, nogil=True, error_model="numpy")
def read_pattern(values, n_rings, ring_len, n_code_rhos, edge_cos, edge_sin, sector_centres,
                 rotated_t, chunks, min_contrast, max_bit_errors, min_code_margin, expected, nb_masks, nb_pop,
                 word_index, blur_kernels, blur_inv_energy, arena_codes, arena_chunks, arena_inv_energy):
    """Test and decode one pattern from its grey values (one row of detector.read_patterns).

    values: (n_rings * ring_len + n_code_rhos * S + MARGIN_SAMPLES,) samples at
    detector._PATTERN_LOCAL (the test rings: white centre, inner ring, outer ring, dot; then the
    code ring at S angles and ``n_code_rhos`` radii, split evenly between the code rings, inner
    first; then the card margin's ring). edge_cos, edge_sin (S,): cos, sin of CODE_BITS times the
    angle of each gap between code samples; sector_centres (CODE_BITS,): fractional code-sample
    index of each sector centre at phase 0; rotated_t (CODE_RINGS * CODE_BITS, C * CODE_BITS) +-1:
    every code under every rotation, column c * CODE_BITS + r, its rings one after the other;
    chunks (K, C * CODE_BITS) int: the same table as CHUNK_CELLS-bit words, bit i of
    chunks[k, row] set where rotated_t[k * CHUNK_CELLS + i, row] is +1 (:func:`code_chunks`).
    Bit errors count misread sectors. With ``expected`` >= 0 (a code row // CODE_BITS) only that
    code is accepted, and the runner-up is found from nb_masks, nb_pop
    (:func:`_best_two_expecting`, :class:`_PatternTables`) instead of by scoring every row; so is
    a reading whose signs are exactly a robot code's row (word_index (2, R): every row's cells as
    a bit word, sorted, and its row; (2, 1): not looked up).

    A reading that fails may still be read under a cable: when the card margin shows a line
    across the marker (:func:`margin_chord`), the cells along it that read dark carry no
    information (a cable only darkens) and are left out; the rest must then read with no misread
    sector and the margin of an exact reading. One that fails still is read under blur
    (:func:`read_blurred` with blur_kernels, blur_inv_energy; empty: not): the best code must
    correlate with the rings by at least BLUR_LEAST_CORRELATION and explain BLUR_LIKELIHOOD_RATIO
    times more than the runner-up (its margin is then the lead in correlation), with the white
    centre white all round (BLUR_CENTRE_DARK). When the arena's codes are given (arena_codes (A,) code
    rows: its robots' and every landmark's; arena_chunks, arena_inv_energy: chunks' and
    blur_inv_energy's columns of those codes, :meth:`_PatternTables.arena`; (0,): none), a
    blur-aware reading whose best code is one of them and whose lead over the runner-up of all
    codes falls short is judged again against the runner-up among the arena's codes only.

    Returns (ok, code row, rotation rad in (-pi, pi], bit errors, margin, contrast, centre dark).
    """
    n_bits = sector_centres.shape[0]
    samples = edge_cos.shape[0]
    code_rings = rotated_t.shape[0] // n_bits
    rhos_per_ring = n_code_rhos // code_rings
    levels = np.empty(n_rings)
    scratch = np.empty(ring_len)
    for r in range(n_rings):
        levels[r] = _median_of(values[r * ring_len:(r + 1) * ring_len], scratch)
    white, black, dot = levels[0], levels[2], levels[3]
    contrast = white - black
    mid = 0.5 * (white + black)
    scale = max(contrast, 1e-6)
    below = np.zeros(3, np.int64)
    for r in range(3):
        for j in range(ring_len):
            if values[r * ring_len + j] < mid:
                below[r] += 1
    ok = contrast >= EXACT_CONTRAST_FRACTION * min_contrast
    ok = ok and below[1] >= EXACT_INNER_RING_SHARE * ring_len and below[2] >= EXACT_OUTER_RING_SHARE * ring_len
    centre_dark = dot < mid
    base = n_rings * ring_len
    # code rings (inner first), each the mean of its sampling radii
    q = np.empty((code_rings, samples))
    for g in range(code_rings):
        for j in range(samples):
            acc = 0.0
            for r in range(g * rhos_per_ring, (g + 1) * rhos_per_ring):
                acc += values[base + r * samples + j]
            q[g, j] = (acc * (1.0 / rhos_per_ring) - mid) / scale
    pc = 0.0
    ps = 0.0
    for g in range(code_rings):  # edges of both rings
        for j in range(samples):
            d = abs(q[g, j + 1 if j + 1 < samples else 0] - q[g, j])
            pc += d * edge_cos[j]
            ps += d * edge_sin[j]
    phase = math.atan2(ps, pc) / n_bits
    edges_seen = math.hypot(pc, ps)  # (how much of the code's steps fall on a 14-fold grid)
    ok = ok and edges_seen > 0.5  # there are edges at all
    # (the blur-aware reading's least contrast is tested once its code is fitted: see below)
    ok_blur = edges_seen > BLUR_LEAST_PHASE_STRENGTH \
        and below[1] >= BLUR_RING_SHARE * ring_len and below[2] >= BLUR_RING_SHARE * ring_len
    n_cells = code_rings * n_bits
    soft = np.empty(n_cells)
    norm = 0.0
    for b in range(n_bits):
        pos = phase * (samples / (2.0 * math.pi)) + sector_centres[b]
        pos -= math.floor(pos / samples) * samples
        if pos >= samples:  # (a tiny negative position wraps to exactly ``samples``)
            pos -= samples
        i0 = int(pos)
        if i0 >= samples:
            i0 -= samples
        frac = pos - i0
        for g in range(code_rings):
            v = q[g, i0] * (1.0 - frac) + q[g, (i0 + 1) % samples] * frac
            soft[g * n_bits + b] = v
            norm += abs(v)
    norm = max(norm, 1e-9)
    partial = np.empty((chunks.shape[0], 1 << CHUNK_CELLS))
    none = np.zeros(n_cells, np.bool_)
    # The exact reading (and the reading under a cable, which needs its tests too) can pass only
    # when the rings' tests above did: a pattern that fails them skips the scoring of every code,
    # most of a reading's time, and is left to the blur-aware reading below. (A reading that does
    # not pass reports code row 0, no misread sector and no margin.)
    best_row = 0
    margin = 0.0
    errors = 0
    exact = False
    if ok:
        expect = expected
        if expect < 0 and word_index.shape[1] > 1:
            # a reading whose signs are exactly a robot code's row: that row is the best, and only
            # its runner-up need be found, as in tracking (most readings of a full search)
            row = _exact_row(soft, word_index)
            if row >= 0 and row // n_bits < nb_masks.shape[0]:
                expect = row // n_bits
        if expect >= 0:
            best, best_row, second = _best_two_expecting(soft, expect, rotated_t, nb_masks, nb_pop, partial)
        else:
            best, best_row, second = _best_two(soft, chunks, partial)
        if best_row < 0:  # (tracking: the expected code is not the best; read as the full search does)
            best, best_row, second = _best_two(soft, chunks, partial)
        margin = (best - second) / norm
        errors, misread = _misread_sectors(soft, rotated_t, best_row, n_bits, none)
        # A single misread sector where a cable across the white centre also crosses the code
        # ring is an erasure, not an error: the reading is then held to the tests of an exact one.
        covered = errors == 1 and cable_explains(values[:ring_len], mid,
                                                 phase + (misread + 0.5) * (2.0 * math.pi / n_bits))
        exact = errors == 0 or covered
    # (a reading with no misread sector needs less margin: blur shrinks the narrow sectors' soft
    # bits, and with every sector right another code is at least 3 flips away; and less contrast:
    # dim light and blur at the far side of a frame whose light sets min_contrast)
    passed = ok and errors <= max_bit_errors
    passed = passed and contrast >= (EXACT_CONTRAST_FRACTION * min_contrast if errors == 0 else min_contrast)
    passed = passed and margin >= (EXACT_MARGIN_FRACTION * min_code_margin if exact else min_code_margin)
    # the white centre must be white all round, but for a cable or a shadow across it when the
    # code reads without a misread sector (or with one, under that cable)
    passed = passed and below[0] <= (EXACT_CENTRE_DARK if exact else CENTRE_DARK) * ring_len
    passed = passed and (errors == 0 or (below[1] >= RING_SHARE * ring_len and below[2] >= RING_SHARE * ring_len))
    margin_base = base + n_code_rhos * samples
    if not passed and ok and values.shape[0] > margin_base and contrast >= min_contrast \
            and below[1] >= RING_SHARE * ring_len and below[2] >= RING_SHARE * ring_len:
        row2, margin2 = read_under_cable(soft, phase, values[:ring_len], mid, values[margin_base:], black, contrast,
                                         rotated_t, chunks, min_code_margin, expected, nb_masks, nb_pop, partial)
        if row2 >= 0:
            passed = True
            best_row = row2
            margin = margin2
            errors, _ = _misread_sectors(soft, rotated_t, row2, n_bits, none)
    # (the contrast before the code is fitted, which costs most: the rings' first, the code's
    # only when they fall short)
    if not passed and ok_blur and blur_kernels.shape[0] > 0 and below[0] <= BLUR_CENTRE_DARK * ring_len \
            and (contrast >= BLUR_CONTRAST_FRACTION * min_contrast
                 or blurred_contrast(contrast, code_spread(q) * scale) >= BLUR_CONTRAST_FRACTION * min_contrast):
        row3, c1, c2 = read_blurred(q, phase, blur_kernels, blur_inv_energy, chunks, partial)
        accepted = row3 >= 0 and blurred_accepted(c1, c2)
        if row3 >= 0 and not accepted and arena_codes.shape[0] > 0:
            # (the runner-up among the codes that can be there: the same best code, at the same
            # blur and rotation, when it is one of them)
            row_a, c1a, c2a = read_blurred(q, phase, blur_kernels, arena_inv_energy, arena_chunks, partial)
            accepted = row_a >= 0 and arena_codes[row_a // n_bits] == row3 // n_bits and blurred_accepted(c1a, c2a)
        if accepted:
            passed = True
            best_row = row3
            margin = c1 - c2
            errors, _ = _misread_sectors(soft, rotated_t, row3, n_bits, none)
    rotation = phase + (best_row % n_bits) * (2.0 * math.pi / n_bits)
    rotation = math.atan2(math.sin(rotation), math.cos(rotation))
    return passed, best_row // n_bits, rotation, errors, margin, contrast, centre_dark


@njit(cache=True, nogil=True, error_model="numpy")
def read_patterns_on_plane(gray, plane_centres, radii, pattern_local, to_norm, k, dist, n_rings, ring_len,
                           n_code_rhos, edge_cos, edge_sin, sector_centres, rotated, chunks, min_contrast,
                           max_bit_errors, min_code_margin, blur_kernels, blur_inv_energy):
    """Patterns read around plane centres (M, 2) scaled by radii (M,), through to_norm and the lens.

    The batched form of :func:`read_pattern` for tests against detector.read_patterns. Returns
    ok (M,), code rows (M,), rotation (M,), bit errors (M,), margin (M,), contrast (M,).
    """
    m = plane_centres.shape[0]
    ok = np.empty(m, np.bool_)
    code = np.empty(m, np.int64)
    rotation = np.empty(m)
    errors = np.empty(m, np.int64)
    margin = np.empty(m)
    contrast = np.empty(m)
    values = np.empty(pattern_local.shape[0])
    no_nb = np.zeros((1, 1), np.int64)
    no_words = np.zeros((2, 1), np.int64)
    no_arena = np.zeros(0, np.int64)
    for i in range(m):
        _sample_pattern(gray, plane_centres[i, 0], plane_centres[i, 1], radii[i], pattern_local, to_norm, k, dist,
                        values)
        o, c, rot, err, mar, con, dark = read_pattern(values, n_rings, ring_len, n_code_rhos, edge_cos, edge_sin,
                                                      sector_centres, rotated, chunks, min_contrast, max_bit_errors,
                                                      min_code_margin, -1, no_nb, no_nb, no_words,
                                                      blur_kernels, blur_inv_energy, no_arena, chunks[:, :0],
                                                      blur_inv_energy[:, :0])
        ok[i], code[i], rotation[i], errors[i], margin[i], contrast[i] = o, c, rot, err, mar, con
    return ok, code, rotation, errors, margin, contrast


@njit(cache=True, nogil=True, error_model="numpy")
def _sample_pattern(gray, cx, cy, radius, pattern_local, to_norm, k, dist, values):
    """Grey values (P,) at pattern_local (P, 2) (disc radii) about the plane point (cx, cy) scaled
    by radius (m), through to_norm and the lens.

    The map from the marker plane to pixels is taken as its second-order Taylor expansion about
    the centre, from nine exact points SAMPLE_STEP radii apart: within 0.004 px of the exact map
    over the whole card (independent frames from 640x480 to 1080p, k1 down to -0.3, 20 deg tilt;
    cv2.remap of the NumPy reference rounds positions to 0.03 px), for a third of the cost of a
    sample.
    """
    e = SAMPLE_STEP * radius
    u0, v0 = map_and_distort(cx, cy, to_norm, k, dist)
    u1, v1 = map_and_distort(cx + e, cy, to_norm, k, dist)
    u2, v2 = map_and_distort(cx - e, cy, to_norm, k, dist)
    u3, v3 = map_and_distort(cx, cy + e, to_norm, k, dist)
    u4, v4 = map_and_distort(cx, cy - e, to_norm, k, dist)
    u5, v5 = map_and_distort(cx + e, cy + e, to_norm, k, dist)
    u6, v6 = map_and_distort(cx + e, cy - e, to_norm, k, dist)
    u7, v7 = map_and_distort(cx - e, cy + e, to_norm, k, dist)
    u8, v8 = map_and_distort(cx - e, cy - e, to_norm, k, dist)
    f = 1.0 / SAMPLE_STEP  # (per disc radius of the pattern's coordinates)
    ux, vx = 0.5 * (u1 - u2) * f, 0.5 * (v1 - v2) * f
    uy, vy = 0.5 * (u3 - u4) * f, 0.5 * (v3 - v4) * f
    uxx, vxx = 0.5 * (u1 - 2.0 * u0 + u2) * f * f, 0.5 * (v1 - 2.0 * v0 + v2) * f * f
    uyy, vyy = 0.5 * (u3 - 2.0 * u0 + u4) * f * f, 0.5 * (v3 - 2.0 * v0 + v4) * f * f
    uxy, vxy = 0.25 * (u5 - u6 - u7 + u8) * f * f, 0.25 * (v5 - v6 - v7 + v8) * f * f
    # (the pattern's points lie within PATTERN_REACH disc radii of the centre in each coordinate;
    # a pixel's margin more than the expansion's terms can add up to)
    c = PATTERN_REACH
    du = c * (abs(ux) + c * (abs(uxx) + abs(uxy))) + c * (abs(uy) + c * abs(uyy)) + 1.0
    dv = c * (abs(vx) + c * (abs(vxx) + abs(vxy))) + c * (abs(vy) + c * abs(vyy)) + 1.0
    inside = box_inside(gray, u0 - du, u0 + du, v0 - dv, v0 + dv)
    for j in range(pattern_local.shape[0]):
        a = pattern_local[j, 0]
        b = pattern_local[j, 1]
        u = u0 + a * (ux + a * uxx + b * uxy) + b * (uy + b * uyy)
        v = v0 + a * (vx + a * vxx + b * vxy) + b * (vy + b * vyy)
        values[j] = bilinear_inside(gray, u, v) if inside else bilinear(gray, u, v)


# ----------------------------------------------------------------------------- tone curve
def tone_table(gamma: float) -> np.ndarray:
    """(256,) float64: the linear light, in grey levels, of each grey level of a camera whose
    output gamma is ``gamma`` (grey = 255 (light / 255) ** (1 / gamma)), or an empty array for
    gamma 1 (linear frames, nothing to undo).

    :func:`refine_rotation` and :func:`fit_code_pose` take the blur as linear: the step at a
    sector edge is the printed one blurred. A camera's gamma bends each blurred step towards
    its dark side, and where a code's edges lie close together the bends no longer cancel in
    pairs: with gamma 2.2 (sRGB, as webcams deliver) and 1.5 px of blur at 720p the heading
    RMS on our own renderer's frames went from 0.08 to 0.19 deg, some codes 0.2 deg off on
    average. The code's values are linearised before those fits (:func:`linearised`), and the
    disc's outer edge is located on linearised values (:func:`_edge_round`, :func:`refine_one`).
    """
    gamma = float(gamma)
    if not GAMMA_RANGE[0] <= gamma <= GAMMA_RANGE[1]:
        raise ValueError(f"camera gamma {gamma:g} is outside [{GAMMA_RANGE[0]:g}, {GAMMA_RANGE[1]:g}]: give the "
                         "camera's output gamma (1 for linear frames, about 2.2 for a webcam's sRGB frames)")
    if gamma == 1.0:
        return np.zeros(0)
    return 255.0 * (np.arange(256) / 255.0) ** gamma


@njit(cache=True, nogil=True, error_model="numpy")
def linearised(values, tone, out):
    """``values`` (N,) grey levels (bilinear samples, 0-255) through ``tone`` (:func:`tone_table`,
    read with linear interpolation) into ``out`` (N,), which is returned; ``values`` itself when
    ``tone`` is empty."""
    if tone.shape[0] == 0:
        return values
    last = tone.shape[0] - 1
    for j in range(values.shape[0]):
        v = min(max(values[j], 0.0), float(last))
        i = min(int(v), last - 1)
        f = v - i
        out[j] = tone[i] + f * (tone[i + 1] - tone[i])
    return out


# ----------------------------------------------------------------------------- whole markers
@njit(cache=True, nogil=True, error_model="numpy")
def refine_rotation(values, n_rings, ring_len, n_code_rhos, edge_cos, edge_sin, sector_centres, rotated_t, row,
                    rotation):
    """The rotation (rad, in (-pi, pi]) of a decoded pattern, from the signed steps at its own
    code's sector edges.

    values, n_rings, ring_len, n_code_rhos, edge_cos, edge_sin, sector_centres, rotated_t: as
    :func:`read_pattern`; row, rotation: its code row and rotation. The reading's phase is the
    14-fold circular mean of every gap's absolute step, so each gap between code samples adds
    its noise, always positive, where no sector edge is. Here each gap belongs to the sector
    boundary nearest to it under ``rotation``; only the boundaries where the decoded code
    changes colour count, each gap's step signed by the colour change expected there, so that
    noise averages out (on the hard 720p frames the heading error at the true centre halves).
    """
    n_bits = sector_centres.shape[0]
    samples = edge_cos.shape[0]
    code_rings = rotated_t.shape[0] // n_bits
    per_ring = n_code_rhos // code_rings
    base = n_rings * ring_len
    sector = 2.0 * math.pi / n_bits
    step = 2.0 * math.pi / samples
    per_sector = samples / n_bits
    col = row * n_bits  # (the code at rotation 0)
    pc = 0.0
    ps = 0.0
    for b in range(n_bits):
        # boundary b, between sectors b - 1 and b, at rotation + b sector; the gap after code
        # sample j (fractional sample index j + 0.5) lies at (j + 0.5 - sector_centres[0]) step
        # + sector / 2: the gaps nearest to the boundary are those within half a sector of it
        at = (rotation + (b - 0.5) * sector) / step + sector_centres[0] - 0.5
        first = int(math.ceil(at - 0.5 * per_sector))
        last = int(math.ceil(at + 0.5 * per_sector))
        for g in range(code_rings):
            change = rotated_t[g * n_bits + b, col] - rotated_t[g * n_bits + (b - 1) % n_bits, col]
            if change == 0.0:
                continue
            for jj in range(first, last):
                j = jj % samples
                nxt = (j + 1) % samples
                d = 0.0
                for r in range(g * per_ring, (g + 1) * per_ring):
                    d += values[base + r * samples + nxt] - values[base + r * samples + j]
                pc += change * d * edge_cos[j]
                ps += change * d * edge_sin[j]
    if not math.hypot(pc, ps) > 0.0:
        return rotation
    delta = math.atan2(ps, pc) - n_bits * rotation
    delta = math.atan2(math.sin(delta), math.cos(delta))
    out = rotation + delta / n_bits
    return math.atan2(math.sin(out), math.cos(out))


# ----------------------------------------------------------------------------- code pose fit
#: The matched fit of the decoded code (fit_code_pose): Gauss-Newton steps, the blur it starts
#: from (Gaussian sigma, disc radii; 1.3 px at 640x480's 10 px disc) and the range it may take,
#: the prior on the centre offset (disc radii): CODE_FIT_CENTRE_PRIOR for a centre placed
#: without an edge fit (read_robots_at), else CODE_FIT_PRIOR_PER_RMS times the edge fit's RMS
#: residual (in disc radii), at least CODE_FIT_PRIOR_LEAST. (The edge fit's residual understates
#: its error under blur, where the error is a bias: on the independent 640x480 frames a prior
#: of half the residual kept 0.43 mm of the 0.60 mm RMS, three times it lets the code's edges
#: take it to 0.23 mm.) Then the largest centre offset and rotation change the fit may apply
#: (beyond them it is taken as lost: a cable, another robot's edge or a motion smear across
#: the code), and the factor on the residual variance for the correlation of neighbouring
#: samples.
CODE_FIT_STEPS = 3
#: The fit runs on markers whose pattern (the robot marker's disc radius in the image) is under
#: this many pixels. Above it the signed steps of refine_rotation already place the heading
#: within 0.1 deg on the independent frames, and the fit's 23 us a marker would be most of a
#: tracked frame's time.
CODE_FIT_BELOW_PX = 13.0
#: Neighbouring code samples averaged into one sample of the fit (112 a ring is 2-3 a pixel at
#: 640x480, about 1.2 at 1080p: pairs halve the fit's time for no measurable loss).
CODE_FIT_STRIDE = 2
CODE_FIT_SIGMA = 0.13
CODE_FIT_SIGMA_RANGE = (0.03, 0.3)
CODE_FIT_CENTRE_PRIOR = 0.03
CODE_FIT_PRIOR_PER_RMS = 3.0
CODE_FIT_PRIOR_LEAST = 0.003
CODE_FIT_MAX_OFFSET = 0.06
CODE_FIT_MAX_TURN = 0.1
#: A full search's robot reading whose code fit moved the centre beyond CODE_FIT_MAX_OFFSET, but
#: within this many disc radii, is sampled again about the centre the fit reached and fitted once
#: more from there (:func:`measure_markers`). An edge fit that stayed where a small blurred
#: marker's start put it (0.6 px off at 8 px radius) leaves the code's fit too far to take in one
#: go: the reading then kept the edge fit's centre and its heading, 2.1 mm and 3.9 deg off.
#: Tracking windows are left as they were: a window that stayed put is read again from the white
#: centre (Localiser._window_checks).
CODE_FIT_RETRY_OFFSET = 0.2
CODE_FIT_CORRELATED = 3.0
#: Residuals beyond this many times the fit's RMS residual count less (Huber weights).
CODE_FIT_HUBER = 2.0
#: Tables of the standard normal's distribution and density for the fit (x from -PHI_RANGE to
#: PHI_RANGE in PHI_STEPS steps, read with linear interpolation: within 1e-5 of math.erf).
PHI_RANGE = 6.0
PHI_STEPS = 1536
_PHI_X = np.linspace(-PHI_RANGE, PHI_RANGE, PHI_STEPS + 1)
PHI_TABLE = np.array([0.5 * (1.0 + math.erf(x / math.sqrt(2.0))) for x in _PHI_X])
PDF_TABLE = np.exp(-0.5 * _PHI_X * _PHI_X) / math.sqrt(2.0 * math.pi)
#: sin and cos of the fit's sample angles (8 code samples a sector, CODE_FIT_STRIDE of them a
#: fit sample), computed once.
_FIT_ANGLES = (np.arange(markers.CODE_BITS * 8 // CODE_FIT_STRIDE) + 0.5) * (2.0 * math.pi * CODE_FIT_STRIDE
                                                                          / (markers.CODE_BITS * 8))
FIT_SIN, FIT_COS = np.sin(_FIT_ANGLES), np.cos(_FIT_ANGLES)


@njit(cache=True, nogil=True, error_model="numpy")
def _normal(x, cdf, pdf):
    """(Phi(x), phi(x)) of the standard normal, from the tables cdf, pdf (PHI_TABLE, PDF_TABLE)."""
    pos = (x + PHI_RANGE) * (PHI_STEPS / (2.0 * PHI_RANGE))
    if pos <= 0.0:
        return 0.0, 0.0
    if pos >= PHI_STEPS:
        return 1.0, 0.0
    i = int(pos)
    f = pos - i
    return cdf[i] + f * (cdf[i + 1] - cdf[i]), pdf[i] + f * (pdf[i + 1] - pdf[i])


@njit(cache=True, nogil=True, error_model="numpy")
def _solve_small(a, b):
    """x of a x = b for a small symmetric positive definite a (n, n), by Cholesky; nan if not."""
    n = b.shape[0]
    low = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            if i == j:
                if not s > 0.0:
                    return np.full(n, np.nan)
                low[i, i] = math.sqrt(s)
            else:
                low[i, j] = s / low[j, j]
    y = np.empty(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= low[i, k] * y[k]
        y[i] = s / low[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= low[k, i] * x[k]
        x[i] = s / low[i, i]
    return x


@njit(cache=True, nogil=True, error_model="numpy")
def fit_code_pose(q, ring_rhos, ring_edges, rotated_t, row, rotation, cdf, pdf, chord, prior):
    """The rotation (rad, in (-pi, pi]) and centre offset (dx, dy; disc radii, on the marker
    plane: where the sampling centre lies from the printed one) of a decoded pattern that best
    explain its code rings: (ok, rotation, dx, dy).

    q (CODE_RINGS, S): each code ring's grey values (the mean over its sampling radii) at the
    angles (j + 0.5) 2 pi / S from the sampling centre; ring_rhos (CODE_RINGS,): the rings'
    middle radii, ring_edges (CODE_RINGS + 1,): their edges (disc radii); rotated_t, row: the
    code table and the decoded row (:func:`read_pattern`); rotation: the start (rad, e.g.
    :func:`refine_rotation`'s); cdf, pdf: PHI_TABLE, PDF_TABLE; chord (2,): a cable's line across
    the marker (:func:`margin_chord`), whose samples within CABLE_HALF_WIDTH are left out (a
    distance of nan: no cable).

    The model of ring g is a_g + b_g M_g: M_g the decoded code, each cell a box in radius and
    angle, blurred by a Gaussian of sigma s (disc radii) as in :func:`blur_models` (the other
    ring's cells reach it through the radial blur), and seen from a centre off by (dx, dy): a
    sample at angle t then sees the printed angle t + (-dx sin t + dy cos t) / rho. Gauss-Newton
    on (a_g, b_g, rotation, dx, dy, s) from the start, with a prior of ``prior`` (disc radii,
    one standard deviation) on the offset. Against the signed steps at the sector edges (refine_rotation) this is the
    least-squares fit of the whole blurred profile, so every sample counts by how much it tells;
    and it takes out the centre's error, which leaks into the edge angles as
    (d x edge direction) / rho and, with the few colour changes of one code, does not cancel:
    at 640x480 under blur that leak was most of the heading error, while the code's edges place
    the centre 3x better than the disc's edge fit there. ok is False where the fit moves the
    centre by more than CODE_FIT_MAX_OFFSET or the rotation by more than CODE_FIT_MAX_TURN, or
    fails; dx, dy are then 0, but for a centre moved too far: then the offset it had reached
    (:func:`measure_markers` may sample the code again there).
    """
    rings, samples = q.shape
    if rings != 2:
        return False, rotation, 0.0, 0.0  # (the model below is written out for two code rings)
    n_bits = rotated_t.shape[0] // rings
    col = row * n_bits
    sector = 2.0 * math.pi / n_bits
    step = 2.0 * math.pi / samples
    n_par = 2 * rings + 4  # a_g, b_g per ring, then rotation, dx, dy, sigma
    # colour changes: delta[h, k] at boundary k (between sectors k - 1 and k), cells[h, b]
    cells = np.empty((rings, n_bits))
    delta = np.empty((rings, n_bits))
    for h in range(rings):
        for b in range(n_bits):
            cells[h, b] = rotated_t[h * n_bits + b, col]
    for h in range(rings):
        for b in range(n_bits):
            delta[h, b] = cells[h, b] - cells[h, (b - 1) % n_bits]
    if samples == FIT_SIN.shape[0]:
        sin_t, cos_t = FIT_SIN, FIT_COS
    else:
        sin_t = np.empty(samples)
        cos_t = np.empty(samples)
        for j in range(samples):
            sin_t[j] = math.sin((j + 0.5) * step)
            cos_t[j] = math.cos((j + 0.5) * step)
    cable = np.zeros((rings, samples), np.bool_)
    kept = rings * samples
    if chord[1] == chord[1]:
        for g in range(rings):
            for j in range(samples):
                cable[g, j] = _near_chord(ring_rhos[g], (j + 0.5) * step, chord)
                kept -= cable[g, j]
    psi, dx, dy, sigma = rotation, 0.0, 0.0, CODE_FIT_SIGMA
    spread = math.inf
    a = np.zeros(rings)
    b = np.zeros(rings)
    rad = np.empty((rings, rings))
    drad = np.empty((rings, rings))
    model = np.empty((rings, samples))
    d_t = np.empty((rings, samples))  # dM / d(printed angle)
    d_s = np.empty((rings, samples))  # dM / d sigma
    jtj = np.empty((n_par, n_par))
    jtr = np.empty(n_par)
    for it in range(CODE_FIT_STEPS):
        for g in range(rings):
            for h in range(rings):
                u1 = (ring_edges[h + 1] - ring_rhos[g]) / sigma
                u0 = (ring_edges[h] - ring_rhos[g]) / sigma
                p1, f1 = _normal(u1, cdf, pdf)
                p0, f0 = _normal(u0, cdf, pdf)
                rad[g, h] = p1 - p0
                drad[g, h] = -(f1 * u1 - f0 * u0) / sigma
        for g in range(rings):
            rho = ring_rhos[g]
            scale = rho / sigma
            for j in range(samples):
                ta = (j + 0.5) * step + (-dx * sin_t[j] + dy * cos_t[j]) / rho - psi
                ta -= math.floor(ta / (2.0 * math.pi)) * (2.0 * math.pi)
                sb = int(ta / sector)
                if sb >= n_bits:
                    sb = n_bits - 1
                # each ring's cells: the sector's colour, then the blurred steps at the four
                # nearest boundaries (each Phi and phi once for both rings: the boundaries are
                # the same angles)
                v0 = cells[0, sb]
                v1 = cells[1, sb]
                dv0 = dv1 = sv0 = sv1 = 0.0
                for kk in range(sb - 1, sb + 3):
                    kb = kk + n_bits if kk < 0 else (kk - n_bits if kk >= n_bits else kk)
                    d0 = delta[0, kb]
                    d1 = delta[1, kb]
                    if d0 == 0.0 and d1 == 0.0:
                        continue
                    x = (ta - kk * sector) * scale
                    p, f = _normal(x, cdf, pdf)
                    p -= 1.0 if kk <= sb else 0.0
                    fs = f * scale
                    fx = -f * x / sigma
                    v0 += d0 * p
                    v1 += d1 * p
                    dv0 += d0 * fs
                    dv1 += d1 * fs
                    sv0 += d0 * fx
                    sv1 += d1 * fx
                model[g, j] = rad[g, 0] * v0 + rad[g, 1] * v1
                d_t[g, j] = rad[g, 0] * dv0 + rad[g, 1] * dv1
                d_s[g, j] = drad[g, 0] * v0 + drad[g, 1] * v1 + rad[g, 0] * sv0 + rad[g, 1] * sv1
        if it == 0:
            # the gains and offsets alone at the start (a linear fit per ring)
            for g in range(rings):
                s0 = s1 = s2 = t0 = t1 = 0.0
                for j in range(samples):
                    if cable[g, j]:
                        continue
                    s0 += 1.0
                    s1 += model[g, j]
                    s2 += model[g, j] * model[g, j]
                    t0 += q[g, j]
                    t1 += q[g, j] * model[g, j]
                det = s0 * s2 - s1 * s1
                if not det > 1e-9:
                    return False, rotation, 0.0, 0.0
                b[g] = (s0 * t1 - s1 * t0) / det
                a[g] = (t0 - b[g] * s1) / s0
            # (and the first step from the same model: the start's parameters are unchanged)
        jtj[:, :] = 0.0
        jtr[:] = 0.0
        sse = 0.0
        # Huber weights from the last step's residual scale (none in the first): a cable or
        # another body across the code ring leaves a band of samples far off the model
        cut = CODE_FIT_HUBER * spread if it > 0 else math.inf
        # The normal equations' sums, one variable each (the Jacobian's row is zero but for ring
        # g's gain and offset, 0 and 1, and the four shared parameters, 2-5: only those products
        # are summed). Each adds the same products in the same order as jtj's entry would, so the
        # fit is the same to the last bit, in a seventh less time than with the entries indexed
        # in the loop.
        h22 = h32 = h33 = h42 = h43 = h44 = h52 = h53 = h54 = h55 = 0.0
        e2 = e3 = e4 = e5 = 0.0
        for g in range(rings):
            rho = ring_rhos[g]
            h00 = h10 = h11 = h20 = h21 = h30 = h31 = h40 = h41 = h50 = h51 = 0.0
            e0 = e1 = 0.0
            ag, bg = a[g], b[g]
            for j in range(samples):
                if cable[g, j]:
                    continue
                mj = model[g, j]
                r = q[g, j] - ag - bg * mj
                sse += r * r
                w = 1.0 if abs(r) <= cut else cut / abs(r)
                bd = bg * d_t[g, j]
                j2 = -bd
                j3 = -bd * sin_t[j] / rho
                j4 = bd * cos_t[j] / rho
                j5 = bg * d_s[g, j]
                w0 = w * 1.0
                w1 = w * mj
                w2 = w * j2
                w3 = w * j3
                w4 = w * j4
                w5 = w * j5
                e0 += w0 * r
                e1 += w1 * r
                e2 += w2 * r
                e3 += w3 * r
                e4 += w4 * r
                e5 += w5 * r
                h00 += w0 * 1.0
                h10 += w1 * 1.0
                h11 += w1 * mj
                h20 += w2 * 1.0
                h21 += w2 * mj
                h22 += w2 * j2
                h30 += w3 * 1.0
                h31 += w3 * mj
                h32 += w3 * j2
                h33 += w3 * j3
                h40 += w4 * 1.0
                h41 += w4 * mj
                h42 += w4 * j2
                h43 += w4 * j3
                h44 += w4 * j4
                h50 += w5 * 1.0
                h51 += w5 * mj
                h52 += w5 * j2
                h53 += w5 * j3
                h54 += w5 * j4
                h55 += w5 * j5
            c0, c1 = 2 * g, 2 * g + 1
            jtr[c0] = e0
            jtr[c1] = e1
            jtj[c0, c0] = h00
            jtj[c1, c0] = h10
            jtj[c1, c1] = h11
            base = 2 * rings
            jtj[base, c0], jtj[base, c1] = h20, h21
            jtj[base + 1, c0], jtj[base + 1, c1] = h30, h31
            jtj[base + 2, c0], jtj[base + 2, c1] = h40, h41
            jtj[base + 3, c0], jtj[base + 3, c1] = h50, h51
        base = 2 * rings
        jtr[base], jtr[base + 1], jtr[base + 2], jtr[base + 3] = e2, e3, e4, e5
        jtj[base, base] = h22
        jtj[base + 1, base], jtj[base + 1, base + 1] = h32, h33
        jtj[base + 2, base], jtj[base + 2, base + 1], jtj[base + 2, base + 2] = h42, h43, h44
        jtj[base + 3, base], jtj[base + 3, base + 1], jtj[base + 3, base + 2], jtj[base + 3, base + 3] = h52, h53, h54, h55
        for p1 in range(n_par):
            for p2 in range(p1):
                jtj[p2, p1] = jtj[p1, p2]  # (the columns are in ascending order: the lower triangle is summed)
        spread = math.sqrt(sse / max(kept, 1))
        # the prior on the offset, against the residual variance (neighbouring samples correlate)
        var = CODE_FIT_CORRELATED * sse / max(kept - n_par, 1)
        lam = var / (prior * prior)
        jtj[2 * rings + 1, 2 * rings + 1] += lam
        jtj[2 * rings + 2, 2 * rings + 2] += lam
        jtr[2 * rings + 1] -= lam * dx
        jtr[2 * rings + 2] -= lam * dy
        jtj[2 * rings + 3, 2 * rings + 3] += 1e-9 + 1e-6 * jtj[2 * rings + 3, 2 * rings + 3]
        x = _solve_small(jtj, jtr)
        if not np.isfinite(x).all():
            return False, rotation, 0.0, 0.0
        for g in range(rings):
            a[g] += x[2 * g]
            b[g] += x[2 * g + 1]
        psi += x[2 * rings]
        dx += x[2 * rings + 1]
        dy += x[2 * rings + 2]
        sigma = min(max(sigma + x[2 * rings + 3], CODE_FIT_SIGMA_RANGE[0]), CODE_FIT_SIGMA_RANGE[1])
        turn = math.atan2(math.sin(psi - rotation), math.cos(psi - rotation))
        if abs(turn) > CODE_FIT_MAX_TURN:
            return False, rotation, 0.0, 0.0
        if math.hypot(dx, dy) > CODE_FIT_MAX_OFFSET:
            return False, rotation, dx, dy
    ok = True
    for g in range(rings):
        ok = ok and b[g] > 0.0  # (the code's own colours, not their inverse)
    if not ok:
        return False, rotation, 0.0, 0.0
    return True, math.atan2(math.sin(psi), math.cos(psi)), dx, dy


#: Edges of the code rings (disc radii): inner ring from the first to the second, outer from the
#: second to the third.
CODE_RING_EDGES = np.array([INNER_RING_RHO, SPLIT_RHO, CODE_OUTER_RHO])


@njit(cache=True, nogil=True, error_model="numpy")
def code_rings(values, base, n_code_rhos, rings, samples, q):
    """Fill q (rings, samples // CODE_FIT_STRIDE) with each code ring's grey values, the mean
    over its sampling radii and over each CODE_FIT_STRIDE neighbouring angles, from a pattern's
    values (``samples`` a ring, the code's from ``base`` on, inner ring's radii first;
    :func:`read_pattern`)."""
    per_ring = n_code_rhos // rings
    for g in range(rings):
        for j in range(samples // CODE_FIT_STRIDE):
            acc = 0.0
            for r in range(g * per_ring, (g + 1) * per_ring):
                for i in range(CODE_FIT_STRIDE):
                    acc += values[base + r * samples + j * CODE_FIT_STRIDE + i]
            q[g, j] = acc / (per_ring * CODE_FIT_STRIDE)


@njit(cache=True, nogil=True, error_model="numpy")
def fitted_pose(values, n_rings, ring_len, n_code_rhos, rotated_t, row, rotation, q, prior):
    """(ok, rotation, dx, dy) of :func:`fit_code_pose` on a pattern's values (:func:`read_pattern`'s
    layout), q (CODE_RINGS, S) its scratch."""
    base = n_rings * ring_len
    samples = q.shape[1] * CODE_FIT_STRIDE
    code_rings(values, base, n_code_rhos, q.shape[0], samples, q)
    # a cable across the card (margin_chord): its samples are left out of the fit
    chord = np.full(2, np.nan)
    margin_base = base + n_code_rhos * samples
    if values.shape[0] > margin_base:
        scratch = np.empty(ring_len)
        white = _median_of(values[:ring_len], scratch)
        black = _median_of(values[2 * ring_len:3 * ring_len], scratch)
        if not margin_chord(values[margin_base:], black, white - black, chord):
            chord[1] = np.nan
    return fit_code_pose(q, CODE_RING_RHOS, CODE_RING_EDGES, rotated_t, row, rotation, PHI_TABLE, PDF_TABLE, chord,
                         prior)


@njit(cache=True, nogil=True, error_model="numpy")
def measure_markers(gray, centres, shapes, from_centre, wide, expected_ids, rays, min_step,
                    k, dist, to_plane, to_norm, to_floor, pattern_local, n_rings, ring_len, n_code_rhos,
                    edge_cos, edge_sin, sector_centres, rotated, chunks, code_kinds, code_ids, min_contrast,
                    max_bit_errors, min_code_margin, robot_radii, landmark_radii, m_per_px, nb_masks, nb_pop,
                    word_index, blur_kernels, blur_inv_energy, arena_codes, arena_chunks, arena_inv_energy, tone,
                    landmark_dot):
    """Candidates (M) to markers on their planes: Localiser._on_planes after refine_edges, compiled.

    For each candidate ellipse (centres (M, 2), shapes (M, 3) px; from_centre (M,) bool; all
    widened first windows when ``wide``): sub-pixel edges (:func:`refine_one`), both edges
    undistorted and mapped onto the robot-marker plane (``to_plane``, normalised -> plane m) and
    a pair of concentric circles fitted there, the code read around that centre through
    ``to_norm`` (plane -> normalised) and the lens, and for landmarks the circles fitted again on
    the floor (``to_floor``). Robots must have the printed radii ``robot_radii`` (black disc,
    white centre; m) within 15 % and 25 %, landmarks ``landmark_radii``; with expected_ids (M,)
    >= 0 (tracking) a candidate must read as that robot (nb_masks, nb_pop: the neighbour tables
    of :func:`read_pattern` for it, :meth:`_PatternTables.neighbours`, and word_index its look-up
    of exact readings, :meth:`_PatternTables.word_index`; blur_kernels,
    blur_inv_energy: its blur-aware reading, :func:`blur_models`; arena_codes, arena_chunks,
    arena_inv_energy: the arena's codes, :meth:`_PatternTables.arena`, or empty; tone: the
    camera's tone curve, :func:`tone_table`, through which the grey values are linearised for
    the disc's outer edge (:func:`refine_one`), the rotation and the code's fit). A landmark's
    centre dot must read dark only with ``landmark_dot``: without it the code and the landmark's
    radii alone make a landmark (a dot 2 px across washes out under blur, where the code still
    reads; the radii tell a landmark from a robot, 36 mm against 27 mm).

    A candidate whose start lies within the black disc of a marker read from an earlier
    candidate of the same call is skipped (not used): it is that marker's code sector (two
    markers' centres are never that close); so is a white-centre start (``from_centre``) within
    FOUND_ROBOT_REACH disc radii of a robot read: that robot's card margin or top.

    Returns use (M,) bool, kind (M,), ids (M,), poses (M, 3) [x, y, heading], confidence (M,),
    pixel centres (M, 2) and shapes (M, 3) of the outer ellipses.
    """
    m = centres.shape[0]
    ux, uy = _directions(rays)
    outer = np.empty((rays, 2))
    inner = np.empty((rays, 2))
    outer_w = np.empty(rays)
    inner_w = np.empty(rays)
    outer_g = np.empty(rays)
    inner_g = np.empty(rays)
    qx = np.empty(2 * rays)
    qy = np.empty(2 * rays)
    qw = np.empty(2 * rays)
    qg = np.empty(2 * rays)
    values = np.empty(pattern_local.shape[0])
    linear = np.empty(pattern_local.shape[0])
    q = np.empty((rotated.shape[0] // sector_centres.shape[0], edge_cos.shape[0] // CODE_FIT_STRIDE))
    e = np.empty(5)
    use = np.zeros(m, np.bool_)
    kind = np.full(m, -1, np.int64)
    ids = np.full(m, -1, np.int64)
    poses = np.zeros((m, 3))
    conf = np.zeros(m)
    pix = np.zeros((m, 2))
    shp = np.zeros((m, 3))
    found = np.empty(m, np.int64)
    n_found = 0
    for i in range(m):
        e[0], e[1] = centres[i, 0], centres[i, 1]
        e[2], e[3], e[4] = shapes[i, 0], shapes[i, 1], shapes[i, 2]
        pix[i, 0], pix[i, 1] = e[0], e[1]
        shp[i, 0], shp[i, 1], shp[i, 2] = e[2], e[3], e[4]
        if _inside_found(e[0], e[1], found, n_found, pix, shp, kind, FOUND_ROBOT_REACH if from_centre[i] else 1.0):
            continue
        valid, _ = refine_one(gray, e, from_centre[i], wide, ux, uy, min_step, outer, outer_w, inner, inner_w,
                              outer_g, inner_g, tone)
        pix[i, 0], pix[i, 1] = e[0], e[1]
        shp[i, 0], shp[i, 1], shp[i, 2] = e[2], e[3], e[4]
        if not valid:
            continue
        cx, cy, r_out, r_in, rms = _fit_on_plane(outer, outer_w, inner, inner_w, outer_g, inner_g, k, dist, to_plane,
                                                 qx, qy, qw, qg)
        inner_only = r_out == 0.0
        r_out = pattern_radius(r_out, r_in, robot_radii)
        r_pattern = r_out  # (the landmark's floor fit below replaces r_out)
        _sample_pattern(gray, cx, cy, r_out, pattern_local, to_norm, k, dist, values)
        ok, row, rotation, errors, margin, _, centre_dark = read_pattern(
            values, n_rings, ring_len, n_code_rhos, edge_cos, edge_sin, sector_centres, rotated, chunks, min_contrast,
            max_bit_errors, min_code_margin, expected_ids[i], nb_masks, nb_pop, word_index, blur_kernels,
            blur_inv_energy, arena_codes, arena_chunks, arena_inv_energy)
        if not ok:
            continue
        kd = code_kinds[row]
        # the centre must agree with the code: white for a robot, the black dot for a landmark
        if centre_dark != (kd == 1) and (kd == 0 or landmark_dot):
            continue
        if expected_ids[i] >= 0 and (kd != 0 or code_ids[row] != expected_ids[i]):
            continue
        if kd == 0:
            if not radii_match(r_out, r_in, robot_radii, inner_only):
                continue
        else:
            cx, cy, r_out, r_in, rms = _fit_on_plane(outer, outer_w, inner, inner_w, outer_g, inner_g, k, dist,
                                                     to_floor, qx, qy, qw, qg)
            if not radii_match(r_out, r_in, landmark_radii, inner_only):
                continue
        lin = linearised(values, tone, linear)
        rotation = refine_rotation(lin, n_rings, ring_len, n_code_rhos, edge_cos, edge_sin, sector_centres, rotated,
                                   row, rotation)
        # the rotation and the centre that best explain the blurred code (fit_code_pose); a
        # landmark's centre stays its floor fit's. Gate and prior take the pattern's radius on
        # the marker plane, as m_per_px is (a landmark's floor fit has r_out 0 without outer
        # edge points)
        prior = max(CODE_FIT_PRIOR_LEAST, CODE_FIT_PRIOR_PER_RMS * rms / r_pattern)
        fit_ok = False
        if r_pattern < CODE_FIT_BELOW_PX * m_per_px:
            fit_ok, fit_rotation, dx, dy = fitted_pose(lin, n_rings, ring_len, n_code_rhos, rotated, row, rotation,
                                                       q, prior)
            offset = math.hypot(dx, dy)
            # (CODE_FIT_RETRY_OFFSET: once more about the centre the fit reached)
            if not fit_ok and kd == 0 and expected_ids[i] < 0 and 0.0 < offset <= CODE_FIT_RETRY_OFFSET:
                cx2, cy2 = cx - dx * r_out, cy - dy * r_out
                _sample_pattern(gray, cx2, cy2, r_out, pattern_local, to_norm, k, dist, values)
                lin = linearised(values, tone, linear)
                fit_ok, fit_rotation, dx2, dy2 = fitted_pose(lin, n_rings, ring_len, n_code_rhos, rotated, row,
                                                             rotation, q, prior)
                if fit_ok:
                    dx, dy = dx + dx2, dy + dy2
        if fit_ok:
            rotation = fit_rotation
            if kd == 0:
                cx -= dx * r_out
                cy -= dy * r_out
        use[i] = True
        found[n_found] = i
        n_found += 1
        kind[i] = kd
        ids[i] = code_ids[row]
        poses[i, 0], poses[i, 1], poses[i, 2] = cx, cy, rotation
        t = rms / m_per_px / 0.6
        conf[i] = min(max(margin / 0.35, 0.0), 1.0) * math.exp(-t * t) * (0.6 if errors > 0 else 1.0)
    return use, kind, ids, poses, conf, pix, shp


#: How near a robot read (its disc radii) :func:`measure_markers` skips a white-centre start: the
#: robot's card margin ends at 1.11 radii and its top at 1.3, where the white margin and a light
#: top give peaks of their own (at 640x480 with 20 robots, six a frame, each measured and failed
#: at about a robot's reading's time), and another robot's centre is at least 2.6 radii away
#: (detector.BRIGHT_RETRY_TAKEN, the same reach between the localiser's calls).
FOUND_ROBOT_REACH = 1.5


@njit(cache=True, nogil=True, error_model="numpy")
def _inside_found(x, y, found, n_found, pix, shp, kind, robot_reach):
    """Whether pixel (x, y) lies within the black disc (the geometric-mean radius of its outer
    ellipse, rows of pix (M, 2), shp (M, 3)) of one of the first ``n_found`` markers ``found``,
    or within ``robot_reach`` such radii of one whose ``kind`` (M,) is a robot's (0)."""
    reach2 = robot_reach * robot_reach
    for a in range(n_found):
        j = found[a]
        dx, dy = x - pix[j, 0], y - pix[j, 1]
        r2 = abs(shp[j, 0] * shp[j, 2] - shp[j, 1] * shp[j, 1])
        if dx * dx + dy * dy < (reach2 * r2 if kind[j] == 0 else r2):
            return True
    return False


@njit(cache=True, nogil=True, error_model="numpy")
def _ring_response(gray, x, y, px, py, pw, n, inside):
    """The rings' template (points px, py (n,) about (x, y), weights pw) on gray (``inside``:
    every point may be sampled by :func:`bilinear_inside`)."""
    acc = 0.0
    for j in range(n):
        u, v = x + px[j], y + py[j]
        acc += pw[j] * (bilinear_inside(gray, u, v) if inside else bilinear(gray, u, v))
    return acc


@njit(cache=True, nogil=True, error_model="numpy")
def _ring_points(radius, bands, spacing, px, py, pw):
    """Fills px, py, pw (>= P,) with the template points of detector.ring_centres for a disc of
    ``radius`` px, ``spacing`` px apart, each band's weights summing to its sign; returns P."""
    n = 0
    for b in range(bands.shape[0]):
        lo, hi, sign = bands[b, 0] * radius, bands[b, 1] * radius, bands[b, 2]
        first = n
        if bands[b, 0] == 0.0:
            px[n], py[n] = 0.0, 0.0
            n += 1
        rho = lo + 0.5 * spacing
        if rho >= hi:
            rho = 0.5 * (lo + hi)  # (a band thinner than the spacing: its middle circle)
        while rho < hi or n == first:
            m = max(6, int(2.0 * math.pi * rho / spacing))
            for a in range(m):
                t = a * (2.0 * math.pi / m)
                px[n], py[n] = rho * math.cos(t), rho * math.sin(t)
                n += 1
            rho += spacing
        for j in range(first, n):
            pw[j] = sign / (n - first)
    return n


@njit(cache=True, nogil=True, error_model="numpy")
def _ring_points_bound(radius, bands, spacing):
    """An upper bound of the points :func:`_ring_points` gives for ``radius`` and ``spacing``."""
    total = 0
    for b in range(bands.shape[0]):
        lo, hi = bands[b, 0] * radius, bands[b, 1] * radius
        circles = int((hi - lo) / spacing) + 2
        total += circles * (max(6, int(2.0 * math.pi * hi / spacing)) + 1) + 1
    return total


@njit(cache=True, nogil=True, error_model="numpy")
def ring_centres(gray, starts, radii, bands, spacing, reach, steps):
    """Compiled search of detector.ring_centres: for each start (K, 2) px of radius radii (K,)
    px (skipped under 2 px), a climb on a 3 x 3 grid of steps[0] px (template points 2 spacing
    apart) while the best is not the middle, at most ``reach`` px from the start, then one 3 x 3
    grid of each finer step (points ``spacing`` apart). Returns the centres (K, 2)."""
    k = starts.shape[0]
    out = starts.copy()
    cap = 4096
    px = np.empty(cap)
    py = np.empty(cap)
    pw = np.empty(cap)
    climb = 8 * (int(2.0 * reach / steps[0]) + 1) + 1  # (the points a climb can take)
    seen_x = np.empty(climb)
    seen_y = np.empty(climb)
    seen_v = np.empty(climb)
    for i in range(k):
        r = radii[i]
        if not r >= 2.0 or r > 60.0:
            continue
        need = _ring_points_bound(r, bands, spacing)
        if need > px.shape[0]:
            px = np.empty(need)
            py = np.empty(need)
            pw = np.empty(need)
        x, y = starts[i, 0], starts[i, 1]
        # (every point sampled lies within the disc's radius of a centre within the reach and
        # the finer steps of the start)
        d = r + reach + steps[1:].sum()
        inside = box_inside(gray, x - d, x + d, y - d, y + d)
        n = 0
        best = 0.0
        for stage in range(steps.shape[0]):
            if stage <= 1:  # (the finer stages share one template: its points are most of their cost)
                n = _ring_points(r, bands, 2.0 * spacing if stage == 0 else spacing, px, py, pw)
            step = steps[stage]
            rounds = int(2.0 * reach / step) + 1 if stage == 0 else 1
            if stage <= 1:  # (later stages start where the last ended, on the same template: at its best)
                best = _ring_response(gray, x, y, px, py, pw, n, inside)
            n_seen = 0
            if stage == 0:  # (the climb's grids overlap: each point is taken once)
                seen_x[0], seen_y[0], seen_v[0] = x, y, best
                n_seen = 1
            for _ in range(rounds):
                bx, by = x, y
                for dj in range(-1, 2):
                    for di in range(-1, 2):
                        if di == 0 and dj == 0:
                            continue
                        cx, cy = x + di * step, y + dj * step
                        if stage == 0 and (cx - starts[i, 0]) ** 2 + (cy - starts[i, 1]) ** 2 > reach * reach + 1e-9:
                            continue
                        at = -1
                        for a in range(n_seen):
                            if seen_x[a] == cx and seen_y[a] == cy:
                                at = a
                                break
                        if at >= 0:
                            v = seen_v[at]
                        else:
                            v = _ring_response(gray, cx, cy, px, py, pw, n, inside)
                            if stage == 0:
                                seen_x[n_seen], seen_y[n_seen], seen_v[n_seen] = cx, cy, v
                                n_seen += 1
                        if v > best:
                            best, bx, by = v, cx, cy
                if bx == x and by == y:
                    break
                x, y = bx, by
        out[i, 0], out[i, 1] = x, y
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def read_robots_at(gray, pixels, k, dist, to_plane, to_norm, pattern_local, n_rings, ring_len, n_code_rhos,
                   edge_cos, edge_sin, sector_centres, rotated, chunks, code_kinds, code_ids, min_contrast,
                   max_bit_errors, min_code_margin, robot_radius, nb_masks, nb_pop, word_index, blur_kernels,
                   blur_inv_energy, arena_codes, arena_chunks, arena_inv_energy, tone):
    """Robot markers read about given centres, without an edge fit: pixels (M, 2) px.

    Each pixel is undistorted and mapped onto the robot-marker plane (``to_plane``), and the
    pattern read there at the printed black-disc radius ``robot_radius`` (m) as
    :func:`measure_markers` reads it (the same tests: a robot code, its white centre white);
    for centres placed by the rings' template (detector.ring_centres), whose white centre's edge
    is too faint to fit. Returns what :func:`measure_markers` returns (pixel centres as given,
    shapes zero); the confidence counts as that of a reading with a misread sector (no edge
    residual vouches for the centre). tone: as :func:`measure_markers`.
    """
    m = pixels.shape[0]
    values = np.empty(pattern_local.shape[0])
    linear = np.empty(pattern_local.shape[0])
    q = np.empty((rotated.shape[0] // sector_centres.shape[0], edge_cos.shape[0] // CODE_FIT_STRIDE))
    use = np.zeros(m, np.bool_)
    kind = np.full(m, -1, np.int64)
    ids = np.full(m, -1, np.int64)
    poses = np.zeros((m, 3))
    conf = np.zeros(m)
    pix = np.zeros((m, 2))
    shp = np.zeros((m, 3))
    for i in range(m):
        pix[i, 0], pix[i, 1] = pixels[i, 0], pixels[i, 1]
        cx, cy = undistort_and_map(pixels[i, 0], pixels[i, 1], k, dist, to_plane)
        _sample_pattern(gray, cx, cy, robot_radius, pattern_local, to_norm, k, dist, values)
        ok, row, rotation, errors, margin, _, centre_dark = read_pattern(
            values, n_rings, ring_len, n_code_rhos, edge_cos, edge_sin, sector_centres, rotated, chunks, min_contrast,
            max_bit_errors, min_code_margin, -1, nb_masks, nb_pop, word_index, blur_kernels, blur_inv_energy,
            arena_codes, arena_chunks, arena_inv_energy)
        if not ok or code_kinds[row] != 0 or centre_dark:
            continue
        lin = linearised(values, tone, linear)
        rotation = refine_rotation(lin, n_rings, ring_len, n_code_rhos, edge_cos, edge_sin, sector_centres, rotated,
                                   row, rotation)
        fit_ok, fit_rotation, dx, dy = fitted_pose(lin, n_rings, ring_len, n_code_rhos, rotated, row, rotation, q,
                                                   CODE_FIT_CENTRE_PRIOR)
        if fit_ok:
            rotation = fit_rotation
            cx -= dx * robot_radius
            cy -= dy * robot_radius
        use[i] = True
        kind[i] = 0
        ids[i] = code_ids[row]
        poses[i, 0], poses[i, 1], poses[i, 2] = cx, cy, rotation
        conf[i] = min(max(margin / 0.35, 0.0), 1.0) * 0.6
    return use, kind, ids, poses, conf, pix, shp


@njit(cache=True, nogil=True, error_model="numpy")
def _neighbour_table(words, own_rows):
    """(masks, sizes) (E, R - 1) of :meth:`_PatternTables.neighbours`: for the row own_rows[e] of
    each code e, words[row] ^ words[own] of every other row (words (R,): cell c at bit c), sorted
    by its bits set (a counting sort: stable)."""
    rows = words.shape[0]
    masks = np.empty((own_rows.shape[0], rows - 1), np.int64)
    sizes = np.empty((own_rows.shape[0], rows - 1), np.int64)
    pop = np.empty(rows, np.int64)
    for e in range(own_rows.shape[0]):
        own = words[own_rows[e]]
        counts = np.zeros(66, np.int64)
        for r in range(rows):
            m = words[r] ^ own
            c = 0
            while m:
                m &= m - 1
                c += 1
            pop[r] = c
            counts[c + 1] += 1
        counts[1] -= 1  # (the code itself, the only row of no differing cell, is left out)
        for c in range(1, 66):
            counts[c] += counts[c - 1]
        for r in range(rows):
            c = pop[r]
            if c == 0:
                continue
            i = counts[c]
            masks[e, i] = words[r] ^ own
            sizes[e, i] = c
            counts[c] += 1
    return masks, sizes


# ----------------------------------------------------------------------------- callers' entry
_NEIGHBOURS_LOCK = threading.Lock()


def stored_neighbour_table(words: np.ndarray, own_rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_neighbour_table` (words (R,), own_rows (E,) int64), kept on disk beside the kernels.

    Building it takes 35-45 ms of a run's start (plus loading its kernel), for a table that
    depends only on the code table; so it is kept in the kernel cache folder
    (:mod:`testbed.kernel_cache`) under a hash of its inputs, and mapped from there by later
    processes (a private, copy-on-write mapping: the arrays are ordinary writeable int64 arrays,
    so the kernels keep their signatures). Its 25 MB are then read from the file only where a
    reading looks (the rows of the codes it expects), instead of being written in fresh memory
    at every start, which this machine's page faults made cost 3 to 170 ms. Any failure to read
    or write the file computes the table as before; a file of another length is not used.
    """
    import hashlib
    import mmap
    import os
    from pathlib import Path

    from testbed import kernel_cache

    words = np.ascontiguousarray(words, dtype=np.int64)
    own_rows = np.ascontiguousarray(own_rows, dtype=np.int64)
    folder = kernel_cache._state.get("folder")
    shape = (own_rows.shape[0], words.shape[0] - 1)
    cells = shape[0] * shape[1]
    path = None
    if folder:
        key = hashlib.sha1(words.tobytes() + b"|" + own_rows.tobytes()).hexdigest()[:20]
        # the masks then the sizes, raw int64: the shapes follow from the inputs
        path = Path(folder) / "tables" / f"neighbours-{key}.int64"
        try:
            with open(path, "rb") as file:
                if cells and os.fstat(file.fileno()).st_size == 16 * cells:
                    mapped = mmap.mmap(file.fileno(), 16 * cells, access=mmap.ACCESS_COPY)
                    both = np.frombuffer(mapped, dtype=np.int64).reshape(2, *shape)
                    return both[0], both[1]
        except (OSError, ValueError):
            pass
    masks, sizes = _neighbour_table(words, own_rows)
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError:
            return masks, sizes
        import tempfile

        partial = None
        try:
            # a file of its own (two writers of one pid in other namespaces, or two threads, never
            # share it), on disk before it takes the table's name: whole or not at all
            handle, name = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".")
            partial = Path(name)
            with os.fdopen(handle, "wb") as out:
                out.write(masks.tobytes())
                out.write(sizes.tobytes())
                out.flush()
                os.fsync(out.fileno())
            partial.replace(path)
            partial = None
        except OSError:
            pass
        finally:
            if partial is not None:
                partial.unlink(missing_ok=True)
    return masks, sizes


def code_chunks(rotated_t: np.ndarray) -> np.ndarray:
    """(K, R) uint8 of a (cells, R) +-1 code table: bit i of [k, row] set where cell
    k * CHUNK_CELLS + i of that row is +1 (the look-up form :func:`read_pattern` scores with;
    a byte a word keeps the table, 19 KB for 344 codes, in the first-level cache)."""
    cells, rows = rotated_t.shape
    n_chunks = -(-cells // CHUNK_CELLS)
    out = np.zeros((n_chunks, rows), np.uint8)
    for b in range(cells):
        out[b // CHUNK_CELLS] |= (rotated_t[b] > 0).astype(np.uint8) << (b % CHUNK_CELLS)
    return out


class _PatternTables:
    """The reading tables of testbed.vision.detector, in the dtypes and layout the kernels take."""

    def __init__(self):
        from testbed.vision import detector

        self.local = np.ascontiguousarray(detector._PATTERN_LOCAL, dtype=np.float64)
        self.n_rings = len(detector._TEST_RHOS)
        self.ring_len = len(detector._RING_ANGLES)
        self.n_code_rhos = len(detector._CODE_RHOS)
        self.edge_cos = np.ascontiguousarray(detector._EDGE_COS, dtype=np.float64)
        self.edge_sin = np.ascontiguousarray(detector._EDGE_SIN, dtype=np.float64)
        self.sector_centres = np.ascontiguousarray(detector._SECTOR_CENTRE_SAMPLES, dtype=np.float64)
        self.rotated_t = np.ascontiguousarray(detector._ROTATED_FLAT_T, dtype=np.float64)
        self.chunks = code_chunks(self.rotated_t)
        self.kinds = np.ascontiguousarray(detector._ALL_KINDS, dtype=np.int64)
        self.ids = np.ascontiguousarray(detector._ALL_IDS, dtype=np.int64)
        g, gl = markers.ROBOT_GEOMETRY, markers.LANDMARK_GEOMETRY
        self.robot_radii = np.array([g.black_outer, g.centre])
        self.landmark_radii = np.array([gl.black_outer, gl.centre])
        self.no_neighbours = np.zeros((1, 1), np.int64)
        self.no_word_index = np.zeros((2, 1), np.int64)
        self._word_index = None
        self.blur_kernels, self.blur_inv_energy = blur_models(
            np.asarray(detector._CODE_RHOS, dtype=np.float64), detector.CODE_SAMPLES, detector._ALL_CODES)
        self._neighbours = None
        self.no_arena = (np.zeros(0, np.int64), np.ascontiguousarray(self.chunks[:, :0]),
                         np.ascontiguousarray(self.blur_inv_energy[:, :0]))

    def arena(self, robot_ids) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(codes (A,), chunks (K, A CODE_BITS), inv_energy (n_sigma, A)) of :func:`read_pattern` for
        the arena's robot IDs ``robot_ids`` (the robot codes of those IDs and every landmark code;
        IDs without a code are left out), or :attr:`no_arena` for None."""
        if robot_ids is None:
            return self.no_arena
        from testbed.vision import detector

        robots = np.flatnonzero(self.kinds == detector.ROBOT)
        wanted = {int(i) for i in robot_ids}
        codes = np.concatenate([robots[np.isin(self.ids[robots], sorted(wanted))],
                                np.flatnonzero(self.kinds != detector.ROBOT)]).astype(np.int64)
        n_bits = len(self.sector_centres)
        rows = (codes[:, None] * n_bits + np.arange(n_bits)[None, :]).ravel()
        return (np.ascontiguousarray(codes), np.ascontiguousarray(self.chunks[:, rows]),
                np.ascontiguousarray(self.blur_inv_energy[:, codes]))

    def neighbours(self) -> tuple[np.ndarray, np.ndarray]:
        """(masks, sizes), each (robot codes, rows - 1) int64, built on first use (tracking): for
        robot code e, the cells in which every other row of rotated_t differs from e unrotated (a
        bit mask, cell c at bit c), sorted by the number of cells (see :func:`_best_two_expecting`)."""
        if self._neighbours is None:
            with _NEIGHBOURS_LOCK:  # (one build or file read, whichever thread asks first)
                if self._neighbours is None:
                    from testbed.vision import detector

                    n_bits = markers.CODE_BITS
                    words = self.words()
                    robots = np.flatnonzero(self.kinds == detector.ROBOT)
                    self._neighbours = stored_neighbour_table(
                        words, np.ascontiguousarray(robots * n_bits, dtype=np.int64))
        return self._neighbours

    def words(self) -> np.ndarray:
        """(R,) int64: each row of rotated_t as a bit word (cell c at bit c, set where +1)."""
        cells = self.rotated_t.shape[0]
        return ((self.rotated_t > 0).astype(np.int64) << np.arange(cells, dtype=np.int64)[:, None]).sum(axis=0)

    def word_index(self) -> np.ndarray:
        """(2, R) int64: the rows' bit words sorted, and the row of each (:func:`_exact_row`)."""
        if self._word_index is None:
            words = self.words()
            order = np.argsort(words, kind="stable")
            self._word_index = np.ascontiguousarray(np.vstack([words[order], order]).astype(np.int64))
        return self._word_index


_TABLES: _PatternTables | None = None


def tables() -> _PatternTables:
    """The pattern tables (built on first use)."""
    global _TABLES
    if _TABLES is None:
        _TABLES = _PatternTables()
    return _TABLES


def _f64(a, shape_tail):
    return np.ascontiguousarray(a, dtype=np.float64).reshape((-1,) + shape_tail)


class PlaneMeasurer:
    """:func:`measure_markers` for one calibration and marker height, its arrays converted once.

    camera_matrix (3, 3), distortion (5,); to_plane, to_norm, to_floor (3, 3) (normalised ->
    marker plane, marker plane -> normalised, normalised -> floor); m_per_px: metres per pixel
    on the marker plane; robot_ids: the arena's robot IDs, when known (:meth:`_PatternTables.arena`);
    gamma: the camera's output gamma (:func:`tone_table`); landmark_dot: whether a landmark's centre
    dot must read dark (:func:`measure_markers`).
    """

    def __init__(self, camera_matrix, distortion, to_plane, to_norm, to_floor, m_per_px, robot_ids=None,
                 gamma: float = 1.0, landmark_dot: bool = True):
        self.camera_matrix = _f64(camera_matrix, (3,))
        self.distortion = _f64(distortion, ())[:5].copy()
        self.to_plane = _f64(to_plane, (3,))
        self.to_norm = _f64(to_norm, (3,))
        self.to_floor = _f64(to_floor, (3,))
        self.m_per_px = float(m_per_px)
        self.gamma = float(gamma)
        self.landmark_dot = bool(landmark_dot)
        self.tone = tone_table(gamma)
        self.tables = tables()
        # (the arena's robot IDs, when known: read_pattern's runner-up among their codes)
        self.arena = self.tables.arena(robot_ids)

    def __call__(self, gray, centres, shapes, from_centre, wide, expected_ids, settings):
        """Markers of candidates: gray uint8 (H, W); centres (M, 2), shapes (M, 3) px; from_centre
        (M,) bool; expected_ids (M,) (-1: any). Returns what :func:`measure_markers` returns."""
        fixed = self._fixed
        if fixed is None:
            fixed = self._fixed = self._fixed_arguments()
        calib, tables_args, tail = fixed
        # (the kernel's 40 arguments: those of the calibration and of the tables are put together
        # once, the settings' read at every call, as a caller may change them between frames)
        return measure_markers(
            np.ascontiguousarray(gray), _f64(centres, (2,)), _f64(shapes, (3,)),
            np.ascontiguousarray(from_centre, dtype=np.bool_), bool(wide),
            np.ascontiguousarray(expected_ids, dtype=np.int64), int(settings.rays),
            0.5 * float(settings.min_contrast), *calib, *tables_args, float(settings.min_contrast),
            int(settings.max_bit_errors), float(settings.min_code_margin), *tail)

    _fixed = None

    def _fixed_arguments(self) -> tuple:
        """The arguments of :func:`measure_markers` that do not change between calls, in three runs
        (before the settings' least contrast, between it and the code margin, after it)."""
        t = self.tables
        nb_masks, nb_pop = t.neighbours()
        calib = (self.camera_matrix, self.distortion, self.to_plane, self.to_norm, self.to_floor)
        tables_args = (t.local, t.n_rings, t.ring_len, t.n_code_rhos, t.edge_cos, t.edge_sin, t.sector_centres,
                       t.rotated_t, t.chunks, t.kinds, t.ids)
        tail = (t.robot_radii, t.landmark_radii, self.m_per_px, nb_masks, nb_pop, t.word_index(), t.blur_kernels,
                t.blur_inv_energy, *self.arena, self.tone, self.landmark_dot)
        return calib, tables_args, tail

    def read_robots_at(self, gray, pixels, settings):
        """Robot markers read about pixel centres (M, 2) without an edge fit
        (:func:`read_robots_at`); returns what :func:`measure_markers` returns."""
        t = self.tables
        nb_masks, nb_pop = t.neighbours()
        return read_robots_at(
            np.ascontiguousarray(gray), _f64(pixels, (2,)), self.camera_matrix, self.distortion, self.to_plane,
            self.to_norm, t.local, t.n_rings, t.ring_len, t.n_code_rhos, t.edge_cos, t.edge_sin, t.sector_centres,
            t.rotated_t, t.chunks, t.kinds, t.ids, float(settings.min_contrast), int(settings.max_bit_errors),
            float(settings.min_code_margin), float(t.robot_radii[0]), nb_masks, nb_pop, t.word_index(),
            t.blur_kernels, t.blur_inv_energy, *self.arena, self.tone)
