"""Compiled measurements of traced contours and the quick ring tests of the candidate search.

:func:`contour_measures` gives, for every contour of a ``cv2.findContours`` result at once, what
the candidate tests of :func:`testbed.vision.detector.find_candidates` look at: the bounding
box (as ``cv2.boundingRect``), the polygon area (as ``cv2.contourArea``) and the least-squares
ellipse of the contour's points (the conic fit of :func:`testbed.vision.geometry.fit_ellipses`).
The NumPy versions (``detector._contour_boxes_and_areas``, ``detector._fit_contour_ellipses``)
remain as the reference the kernels are tested against; these loops replace a few dozen array
operations (and one array per contour) with one pass over the points.

:func:`centre_rings_full` and :func:`rings_look_right` are the two ring tests of the candidate
search, sampling the image (bilinear) or the search mask (nearest) one candidate at a time.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from testbed.vision.marker_measurement import _median_of, bilinear, fit_ellipse


@njit(cache=True, nogil=True, error_model="numpy")
def _box_and_area(points, s, n, out):
    """Bounding box x, y, w, h and shoelace area of the contour points[s:s + n] into out[0:5]."""
    x0 = x1 = points[s, 0]
    y0 = y1 = points[s, 1]
    cross = 0.0
    for j in range(n):
        px = points[s + j, 0]
        py = points[s + j, 1]
        x0 = min(x0, px)
        x1 = max(x1, px)
        y0 = min(y0, py)
        y1 = max(y1, py)
        nxt = s + j + 1 if j + 1 < n else s
        cross += float(px) * points[nxt, 1] - float(points[nxt, 0]) * py
    out[0] = x0
    out[1] = y0
    out[2] = x1 - x0 + 1
    out[3] = y1 - y0 + 1
    out[4] = 0.5 * abs(cross)


@njit(cache=True, nogil=True, error_model="numpy")
def _contour_ellipse(points, s, n, xs, ys, ws, out):
    """Ellipse of the contour points[s:s + n] into out[5:10]: cx, cy, full axes (major first; 0
    when degenerate) and the major axis' angle (deg). xs, ys, ws: scratch (>= n,), ws all 1."""
    for j in range(n):
        xs[j] = points[s + j, 0]
        ys[j] = points[s + j, 1]
    cx, cy, a, b, d, valid = fit_ellipse(xs[:n], ys[:n], ws[:n])
    mean = 0.5 * (a + d)
    spread = math.hypot(0.5 * (a - d), b)
    out[5] = cx
    out[6] = cy
    out[7] = 2.0 * (mean + spread) if valid else 0.0
    out[8] = 2.0 * (mean - spread) if valid else 0.0
    out[9] = math.degrees(0.5 * math.atan2(2.0 * b, a - d))


@njit(cache=True, nogil=True, error_model="numpy")
def _fit_buffers(lengths):
    """Work space for the ellipse fit of the longest contour: x, y (empty) and unit weights."""
    longest = 0
    for c in range(lengths.shape[0]):
        longest = max(longest, lengths[c])
    return np.empty(longest), np.empty(longest), np.ones(longest)


@njit(cache=True, nogil=True, error_model="numpy")
def contour_measures(points, starts, lengths):
    """Boxes, areas and ellipses of K contours stored one after another.

    points (N, 2) int (x, y) pixels; starts, lengths (K,). Returns a (K, 10) float array with
    columns x, y, w, h (bounding box), area (shoelace, closed onto the first point), cx, cy
    (ellipse centre), ea, eb (full axes, major first; 0 when the fit is degenerate) and angle
    (deg, of the major axis).
    """
    k = starts.shape[0]
    out = np.zeros((k, 10))
    xs, ys, ws = _fit_buffers(lengths)
    for c in range(k):
        _box_and_area(points, starts[c], lengths[c], out[c])
        _contour_ellipse(points, starts[c], lengths[c], xs, ys, ws, out[c])
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _centre_ring_ok(gray, cx, cy, radius, offsets, min_contrast, vals, scratch):
    """:func:`centre_rings_full` of one candidate; vals (3, S) and scratch (S,) are work space."""
    n_dir = offsets.shape[1]
    for r in range(3):
        for j in range(n_dir):
            vals[r, j] = bilinear(gray, cx + radius * offsets[r, j, 0], cy + radius * offsets[r, j, 1])
    white = _median_of(vals[2], scratch)
    level = white - 0.5 * min_contrast
    for r in range(2):
        dark = 0
        for j in range(n_dir):
            if vals[r, j] < level:
                dark += 1
        if dark / n_dir < 0.93:
            return False
    light = 0
    for j in range(n_dir):
        if vals[2, j] > level:
            light += 1
    return light / n_dir >= 0.6


@njit(cache=True, nogil=True, error_model="numpy")
def centre_rings_full(gray, cx, cy, radius, offsets, min_contrast):
    """(K,) bool: white-centre candidates at full-resolution pixels cx, cy (K,) that look like a
    robot marker's (detector._centre_rings_full): with the expected black-disc radius (K,) px,
    ``offsets`` (3, S, 2) in disc radii (two circles inside the inner black ring, one in the
    white centre), the ring circles must be dark all round and the centre mostly light.
    """
    k = cx.shape[0]
    ok = np.zeros(k, np.bool_)
    vals = np.empty((3, offsets.shape[1]))
    scratch = np.empty(offsets.shape[1])
    for c in range(k):
        ok[c] = _centre_ring_ok(gray, cx[c], cy[c], radius[c], offsets, min_contrast, vals, scratch)
    return ok


@njit(cache=True, nogil=True, error_model="numpy")
def rings_look_right(mask, e, hole_rhos, disc_rhos, directions):
    """(K,) bool: the quick ring test on the search mask (255 = dark) of candidate rows e (K, >= 6)
    [cx, cy, a, b, angle rad, is_hole, ...] at the search scale (detector._rings_look_right).

    Four circles per candidate at radii hole_rhos or disc_rhos (>= 4,) (of the candidate's
    ellipse) along ``directions`` (S, 2): of the first three, at least one dark at 85 % of the
    directions; the fourth light at half of them for a hole, dark at 85 % for a disc.
    """
    h, w = mask.shape
    k = e.shape[0]
    n_dir = directions.shape[0]
    ok = np.zeros(k, np.bool_)
    for c in range(k):
        ca, sa = math.cos(e[c, 4]), math.sin(e[c, 4])
        a, b = e[c, 2], e[c, 3]
        s11 = a * ca * ca + b * sa * sa
        s12 = (a - b) * ca * sa
        s22 = a * sa * sa + b * ca * ca
        hole = e[c, 5] > 0
        rhos = hole_rhos if hole else disc_rhos
        inner = 0
        fifth = 0
        for j in range(n_dir):
            dx = s11 * directions[j, 0] + s12 * directions[j, 1]
            dy = s12 * directions[j, 0] + s22 * directions[j, 1]
            any_dark = False
            for r in range(4):  # (the reference's fifth circle repeats the fourth)
                col = min(max(int(np.rint(e[c, 0] + rhos[r] * dx)), 0), w - 1)
                row = min(max(int(np.rint(e[c, 1] + rhos[r] * dy)), 0), h - 1)
                dark = mask[row, col] > 0
                if r < 3:
                    any_dark = any_dark or dark
                elif dark:
                    fifth += 1
            if any_dark:
                inner += 1
        if inner / n_dir >= 0.85:
            if hole:
                ok[c] = 1.0 - fifth / n_dir >= 0.5
            else:
                ok[c] = fifth / n_dir >= 0.85
    return ok


@njit(cache=True, nogil=True, error_model="numpy")
def _expected_radius(radius_map, step, u, v):
    """DetectorSettings.expected_radius: the map's value at full-resolution pixel (u, v)."""
    gh, gw = radius_map.shape
    j = min(max(int(math.floor(u / step)), 0), gw - 1)
    i = min(max(int(math.floor(v / step)), 0), gh - 1)
    return radius_map[i, j]


@njit(cache=True, nogil=True, error_model="numpy")
def candidate_rows(points, starts, lengths, contour_index, hole, lo, hi, s, sw, sh, radius_map, step, use_map,
                   discs, gray, centre_offsets, min_contrast, centre_rho, landmark_scale):
    """The shape tests of one kind of candidate (dark blobs or white holes) of find_candidates.

    Contours ``contour_index`` (K,) stored as in :func:`contour_measures` (points, starts,
    lengths), all blobs (``hole`` False) or all holes, at the search scale ``s`` (image
    sw x sh there); their ellipses are fitted only when the box tests pass;
    lo, hi: the accepted radius range (search px). With ``use_map`` the robot marker's radius
    expected at each place (``radius_map`` (Gh, Gw) full-resolution px per ``step`` px cell)
    narrows the sizes, and holes must pass :func:`centre_rings_full` (and lie away from the
    code ring of any disc row in ``discs`` (D, >= 4)). Returns rows (n, 7)
    [cx, cy, a, b, angle rad, hole, contour] of the candidates that pass.
    """
    k = starts.shape[0]
    rows = np.empty((k, 7))
    n = 0
    xs, ys, ws = _fit_buffers(lengths)
    m = np.empty(10)
    vals = np.empty((3, centre_offsets.shape[1]))
    scratch = np.empty(centre_offsets.shape[1])
    n_discs = discs.shape[0]
    for c in range(k):
        _box_and_area(points, starts[c], lengths[c], m)
        x, y, w, h, area = m[0], m[1], m[2], m[3], m[4]
        bx = x + 0.5 * (w - 1)
        by = y + 0.5 * (h - 1)
        big = max(w, h)
        small_side = min(w, h)
        # touching the border: maybe cut
        if not (x > 0 and y > 0 and x + w < sw and y + h < sh):
            continue
        if not (big >= 2 * lo and big <= 2 * hi + 2 and small_side >= 0.3 * big):
            continue
        if use_map:
            r = _expected_radius(radius_map, step, (x + 0.5 * w) * s, (y + 0.5 * h) * s) / s
            if hole:
                # the minimum image shrinks a white centre to about 0.6-0.85 of its area; a
                # single white code sector is a third of that
                rc = centre_rho * r
                if not (0.5 * big > 0.55 * rc and 0.5 * big < 1.5 * landmark_scale * rc
                        and area > 0.45 * math.pi * rc * rc):
                    continue
            elif not (0.5 * big > 0.6 * r and 0.5 * big < 1.45 * landmark_scale * r):
                continue
        if n_discs:
            # code sectors of a disc, told apart before the ellipse tests by their boxes' centres
            sector = False
            for d in range(n_discs):
                dist = math.hypot(bx - discs[d, 0], by - discs[d, 1])
                r_disc = math.sqrt(discs[d, 2] * discs[d, 3])
                if dist < 0.9 * r_disc and dist > 0.3 * r_disc:
                    sector = True
                    break
            if sector:
                continue
        if hole and use_map:
            ux = bx * s + (s - 1) / 2.0
            uy = by * s + (s - 1) / 2.0
            if not _centre_ring_ok(gray, ux, uy, _expected_radius(radius_map, step, ux, uy), centre_offsets,
                                   min_contrast, vals, scratch):
                continue
        _contour_ellipse(points, starts[c], lengths[c], xs, ys, ws, m)
        cx, cy, ea, eb, angle = m[5], m[6], m[7], m[8], m[9]
        major = 0.5 * max(ea, eb)
        minor = 0.5 * min(ea, eb)
        # a circle seen up to ~50 deg off the optical axis; a white centre is small, so its
        # outline is rougher at the search scale
        if not minor >= (0.55 if hole else 0.6) * major:
            continue
        if use_map:
            r = _expected_radius(radius_map, step, cx * s, cy * s) / s
            if hole:
                if not (major > 0.7 * centre_rho * r and major < 1.4 * centre_rho * landmark_scale * r):
                    continue
            elif not (major > 0.75 * r and major < 1.05 * landmark_scale * r):
                continue
        if hole:
            # a hole's contour runs half a pixel outside it, and the minimum image, blur and
            # threshold shrink a small white region by a little more than that
            filled = area / (math.pi * max(0.5 * ea, 0.5) * max(0.5 * eb, 0.5))
            a = 0.5 * ea + 0.25
            b = 0.5 * eb + 0.25
        else:
            # an outer contour runs half a pixel inside, and the minimum image has grown the
            # dark blob by about as much
            filled = area / (math.pi * max(0.5 * ea - 0.5, 0.5) * max(0.5 * eb - 0.5, 0.5))
            a = 0.5 * ea
            b = 0.5 * eb
        if not (filled > 0.8 and filled < 1.2 and min(a, b) > 0.5):
            continue
        if hole and use_map and math.hypot(cx - bx, cy - by) > 0.35:
            # the ring test again where the fitted centre is off the box's centre
            ux = cx * s + (s - 1) / 2.0
            uy = cy * s + (s - 1) / 2.0
            if not _centre_ring_ok(gray, ux, uy, _expected_radius(radius_map, step, ux, uy), centre_offsets,
                                   min_contrast, vals, scratch):
                continue
        rows[n, 0] = cx
        rows[n, 1] = cy
        rows[n, 2] = a
        rows[n, 3] = b
        rows[n, 4] = math.radians(angle)
        rows[n, 5] = 1.0 if hole else 0.0
        rows[n, 6] = contour_index[c]
        n += 1
    return rows[:n]


@njit(cache=True, nogil=True, error_model="numpy")
def holes_off_discs(holes, discs, disc_marker_sized):
    """(H,) bool: white-hole rows (H, >= 4) [cx, cy, a, b, ...] that are neither inside a disc row
    (D, >= 4) away from its centre (code sectors: 0.2 to 0.95 disc radii off) nor at the centre
    of a disc of the robot marker's own size (``disc_marker_sized`` (D,) bool; its white centre).
    """
    keep = np.ones(holes.shape[0], np.bool_)
    for i in range(holes.shape[0]):
        for d in range(discs.shape[0]):
            dist = math.hypot(holes[i, 0] - discs[d, 0], holes[i, 1] - discs[d, 1])
            r_disc = math.sqrt(discs[d, 2] * discs[d, 3])
            if (dist < 0.95 * r_disc and dist > 0.2 * r_disc) or (dist <= 0.2 * r_disc and disc_marker_sized[d]):
                keep[i] = False
                break
    return keep


@njit(cache=True, nogil=True, error_model="numpy")
def one_hole_per_marker(holes, radius):
    """(K,) bool: detector._one_hole_per_marker, compiled: of hole rows (K, >= 4) closer together
    than 0.75 expected disc radii (``radius`` (K,), search px), the one of highest score
    minor^3 / major (ties: the first)."""
    k = holes.shape[0]
    score = np.empty(k)
    for i in range(k):
        major = max(holes[i, 2], holes[i, 3])
        minor = min(holes[i, 2], holes[i, 3])
        score[i] = minor * minor * minor / major
    first = np.ones(k, np.bool_)
    for i in range(k):
        for j in range(k):
            if j == i or not (score[j] > score[i] or (score[j] == score[i] and j < i)):
                continue
            dx = holes[i, 0] - holes[j, 0]
            dy = holes[i, 1] - holes[j, 1]
            limit = 0.75 * max(radius[i], radius[j])
            if abs(dx) < limit and abs(dy) < limit and math.hypot(dx, dy) < limit:
                first[i] = False
                break
    return first


#: Directions (cos, sin) of the 16 samples of :func:`inner_ring_dark`.
_RING_COS = np.cos(np.arange(16) * (np.pi / 8))
_RING_SIN = np.sin(np.arange(16) * (np.pi / 8))


@njit(cache=True, nogil=True, error_model="numpy")
def _inner_ring_dark_one(gray, cx, cy, radius, rho, drop):
    """:func:`inner_ring_dark` of one point."""
    level = bilinear(gray, cx, cy) - drop
    for j in range(16):
        if bilinear(gray, cx + rho * radius * _RING_COS[j], cy + rho * radius * _RING_SIN[j]) >= level:
            return False
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def inner_ring_dark(gray, cx, cy, radius, rho, drop):
    """(K,) bool: at full-resolution pixels cx, cy (K,), the circle of ``rho`` expected disc
    radii ``radius`` (K,) px (the middle of a robot marker's inner black ring) is darker all
    round, by more than ``drop`` grey levels, than the point itself (bilinear samples).

    A white centre passes even under blur that leaves the ring only a little darker; a white
    code sector or the card's margin beside a dark robot top has white on some side and fails.
    """
    k = cx.shape[0]
    ok = np.zeros(k, np.bool_)
    for c in range(k):
        ok[c] = _inner_ring_dark_one(gray, cx[c], cy[c], radius[c], rho, drop)
    return ok


@njit(cache=True, nogil=True, error_model="numpy")
def centre_surround(integral, pad, inner, outer, response):
    """The centre-surround response of :func:`testbed.vision.detector.find_bright_centres`.

    integral (h + 2 pad + 1, w + 2 pad + 1) int32: ``cv2.integral`` of the search image
    bordered by ``pad`` >= ``outer`` px (``cv2.BORDER_REFLECT_101``, OpenCV's box filter's
    border). Writes into ``response`` (h, w) uint8 the mean of the (2 inner + 1)-px box about
    each pixel minus the mean of the (2 outer + 1)-px box, each rounded to the nearest integer
    (no half-way case: the boxes' areas are odd), saturating at 0: the same as
    ``cv2.subtract(cv2.blur(.., inner box), cv2.blur(.., outer box))`` to the last bit, in
    about half their time (the integral image aside), for an ``outer`` of at most
    ``detector.CENTRE_SURROUND_MAX_HALF``.
    """
    h, w = response.shape
    to_inner = np.float32(1.0 / (2 * inner + 1) ** 2)
    to_outer = np.float32(1.0 / (2 * outer + 1) ** 2)
    half = np.float32(0.5)
    zero = np.int32(0)
    a, b = pad - inner, pad + inner + 1
    c, d = pad - outer, pad + outer + 1
    for y in range(h):
        # (row slices that start at the boxes' corners, so that the loop below indexes from 0 and
        # vectorises. float32 is exact for boxes up to detector.CENTRE_SURROUND_MAX_HALF: a sum
        # of 81^2 values stays below 2^24, and its mean at least 1 / (2 x 81^2) from a half-way
        # point, twice the most that float32 rounds a mean up to 255 by)
        i0, i1 = integral[y + a], integral[y + b]
        o0, o1 = integral[y + c], integral[y + d]
        i0a, i0b, i1a, i1b = i0[a:a + w], i0[b:b + w], i1[a:a + w], i1[b:b + w]
        o0c, o0d, o1c, o1d = o0[c:c + w], o0[d:d + w], o1[c:c + w], o1[d:d + w]
        row = response[y]
        for x in range(w):
            box_in = np.int32(i1b[x] - i0b[x] - i1a[x] + i0a[x])
            box_out = np.int32(o1d[x] - o0d[x] - o1c[x] + o0c[x])
            v = (np.int32(np.float32(box_in) * to_inner + half)
                 - np.int32(np.float32(box_out) * to_outer + half))
            row[x] = np.uint8(max(v, zero))


@njit(cache=True, nogil=True, error_model="numpy")
def bright_peaks(response, above, size, border, s, radius_map, step, exclude, exclude_factors, unringed_factors,
                 close_factor, limit, gray, ring_rho, ring_drop):
    """The peak selection of :func:`testbed.vision.detector.find_bright_centres`, compiled.

    response (h, w) uint8: the centre-surround response at search scale ``s``; above (N, 2)
    int32: its pixels (x, y) above the level, in row order (``cv2.findNonZero``). Of those, the
    local maxima (no value larger within the ``size`` x ``size`` window) at least ``border`` px
    from the edge, none within ``exclude_factors`` (M,) expected disc radii of its point of
    ``exclude`` (M, 2) full-resolution px, nor within ``unringed_factors`` (M,) of it unless
    ringed by a dark inner ring (below), strongest first (ties in row order), none within
    ``close_factor`` expected radii of a stronger one chosen, at most ``limit``: full-resolution
    centres (K, 2), their expected disc radii (K,) and whether each is ringed (K,). Peaks ringed by a dark inner ring
    (:func:`inner_ring_dark` of ``gray`` (H, W) uint8 with ``ring_rho``, ``ring_drop``) count as
    stronger than any other: under blur a white code sector or the card's margin beside a
    dark top can respond more than the white centre beside it and would suppress it. Same result as
    ``detector._bright_peaks_numpy`` (the reference); one pass over the bright pixels instead
    of a dilation of the whole image, a comparison and two distance matrices.
    """
    h, w = response.shape
    half = size // 2
    cap = 256
    xs = np.empty(cap, np.float64)
    ys = np.empty(cap, np.float64)
    rs = np.empty(cap, np.float64)
    vs = np.empty(cap, np.int64)
    n = 0
    # (the points to exclude in x order: each peak looks only at those within its reach in x)
    by_x = np.argsort(exclude[:, 0], kind="mergesort")
    ex_x = np.ascontiguousarray(exclude[by_x, 0])
    ex_y = np.ascontiguousarray(exclude[by_x, 1])
    ex_f = np.ascontiguousarray(exclude_factors[by_x])
    ex_u = np.ascontiguousarray(np.maximum(unringed_factors[by_x], ex_f))
    m = len(ex_x)
    widest = ex_u.max() if m else 0.0
    offset = (s - 1) / 2.0
    for p in range(above.shape[0]):
        x, y = above[p, 0], above[p, 1]
        if x < border or y < border or x >= w - border or y >= h - border:
            continue
        v = response[y, x]
        # (the four neighbours first: most bright pixels are on the slope of a peak)
        if (response[y, x - 1] > v or response[y, x + 1] > v or response[y - 1, x] > v
                or response[y + 1, x] > v):
            continue
        peak = True
        for yy in range(y - half, y + half + 1):
            for xx in range(x - half, x + half + 1):
                if response[yy, xx] > v:
                    peak = False
                    break
            if not peak:
                break
        if not peak:
            continue
        cx = x * s + offset
        cy = y * s + offset
        r = _expected_radius(radius_map, step, cx, cy)
        far = True
        ringed_only = False
        reach = widest * r
        for k in range(np.searchsorted(ex_x, cx - reach), m):
            dx, dy = cx - ex_x[k], cy - ex_y[k]
            if -dx >= reach:
                break
            if abs(dy) >= ex_u[k] * r:
                continue
            d = math.sqrt(dx ** 2 + dy ** 2)
            if d < ex_f[k] * r:
                far = False
                break
            if d < ex_u[k] * r:
                ringed_only = True
        if not far:
            continue
        ringed = _inner_ring_dark_one(gray, cx, cy, r, ring_rho, ring_drop)
        if ringed_only and not ringed:
            continue
        if n == cap:
            cap *= 2
            xs2, ys2, rs2, vs2 = (np.empty(cap, np.float64), np.empty(cap, np.float64),
                                  np.empty(cap, np.float64), np.empty(cap, np.int64))
            xs2[:n], ys2[:n], rs2[:n], vs2[:n] = xs[:n], ys[:n], rs[:n], vs[:n]
            xs, ys, rs, vs = xs2, ys2, rs2, vs2
        xs[n], ys[n], rs[n] = cx, cy, r
        vs[n] = v + (1024 if ringed else 0)
        n += 1
    order = np.argsort(-vs[:n], kind="mergesort")
    rank = np.empty(n, np.int64)  # (each peak's place in the order)
    rank[order] = np.arange(n)
    centres = np.empty((min(n, limit), 2), np.float64)
    radii = np.empty(min(n, limit), np.float64)
    ringed_out = np.empty(min(n, limit), np.bool_)
    free = np.ones(n, np.bool_)
    k = 0
    for a in range(n):
        if k == limit:
            break
        i = order[a]
        if not free[a]:
            continue
        centres[k, 0], centres[k, 1], radii[k] = xs[i], ys[i], rs[i]
        ringed_out[k] = vs[i] >= 1024  # (the response is uint8: a ringed peak's strength is 1024 more)
        k += 1
        reach = close_factor * rs[i]
        # (the peaks are in row order, ys rising: only those within the reach in y are looked at,
        # and |dx| or |dy| >= reach puts the distance at or beyond it too, as computed: sqrt of
        # the rounded dx^2 plus dy^2 is never below either)
        for j in range(np.searchsorted(ys[:n], ys[i] - reach, side="right"), n):
            dy = ys[i] - ys[j]
            if -dy >= reach:
                break
            b = rank[j]
            dx = xs[i] - xs[j]
            if b > a and free[b] and abs(dx) < reach and math.sqrt(dx ** 2 + dy ** 2) < reach:
                free[b] = False
    return centres[:k], radii[:k], ringed_out[:k]


@njit(cache=True, nogil=True, error_model="numpy")
def bright_centroids(gray, cx, cy, radius, grid, rounds):
    """:func:`testbed.vision.detector.bright_centroids` compiled: centres (K, 2) from peaks
    cx, cy (K,) px of expected disc radius ``radius`` (K,) px, with ``grid`` (P, 2) the sample
    offsets in disc radii; ``rounds`` times the centroid of the bilinear grey values above their
    mean (a round with no value above it keeps the point).

    The grid's points lie on a few columns and rows: each is placed once per round, and a point's
    bilinear weights come from its column's and its row's (the same values as :func:`bilinear`
    of each point; 40 centroids of the 109-point grid took 71 instead of 98 us). (One function,
    its steps written out: each compiled function adds to a first run's compile time.)
    """
    h, w = gray.shape
    k = cx.shape[0]
    p = grid.shape[0]
    # the grid's distinct offsets along each axis, in order of first use, and each point's
    ux = np.empty(p)
    uy = np.empty(p)
    col = np.empty(p, np.int64)
    row = np.empty(p, np.int64)
    nx = ny = 0
    for j in range(p):
        a = 0
        while a < nx and ux[a] != grid[j, 0]:
            a += 1
        if a == nx:
            ux[nx] = grid[j, 0]
            nx += 1
        b = 0
        while b < ny and uy[b] != grid[j, 1]:
            b += 1
        if b == ny:
            uy[ny] = grid[j, 1]
            ny += 1
        col[j], row[j] = a, b
    xs, fxs, js = np.empty(nx), np.empty(nx), np.zeros(nx, np.int64)
    ys, fys, is_ = np.empty(ny), np.empty(ny), np.zeros(ny, np.int64)
    values = np.empty(p)
    out = np.empty((k, 2))
    for c in range(k):
        qx, qy, r = cx[c], cy[c], radius[c]
        for _ in range(rounds):
            # each column's and row's coordinate, pixel and fraction as bilinear takes them, and
            # whether every point has its four neighbours in the image
            inside = True
            for a in range(nx):
                v = qx + r * ux[a]
                xs[a] = v
                if not (v > -1.0 and v < w):
                    inside = False
                    continue
                i = int(v + 1.0) - 1
                js[a] = i
                fxs[a] = v - i
                if i < 0 or i + 1 >= w:
                    inside = False
            for b in range(ny):
                v = qy + r * uy[b]
                ys[b] = v
                if not (v > -1.0 and v < h):
                    inside = False
                    continue
                i = int(v + 1.0) - 1
                is_[b] = i
                fys[b] = v - i
                if i < 0 or i + 1 >= h:
                    inside = False
            if inside:
                for j in range(p):
                    i0, j0, fx, fy = is_[row[j]], js[col[j]], fxs[col[j]], fys[row[j]]
                    top = gray[i0, j0] * (1.0 - fx) + gray[i0, j0 + 1] * fx
                    bottom = gray[i0 + 1, j0] * (1.0 - fx) + gray[i0 + 1, j0 + 1] * fx
                    values[j] = top * (1.0 - fy) + bottom * fy
            else:  # (near the border: each point as bilinear takes it)
                for j in range(p):
                    values[j] = bilinear(gray, xs[col[j]], ys[row[j]])
            med = 0.0
            for j in range(p):
                med += values[j]
            med /= p
            total = sx = sy = 0.0
            for j in range(p):
                wgt = values[j] - med
                if wgt > 0.0:
                    total += wgt
                    sx += wgt * xs[col[j]]
                    sy += wgt * ys[row[j]]
            if total > 0.0:
                qx, qy = sx / total, sy / total
        out[c, 0] = qx
        out[c, 1] = qy
    return out
