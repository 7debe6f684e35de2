"""Per-frame pixel work of the renderer: robots' layers laid over the frame, noise in their patches.

Compiled kernels (``@njit(cache=True, nogil=True)``): a frame's robots are drawn by one call
that releases the GIL, so another thread (the loop localising the previous frame) runs meanwhile.

Images here are (H, W, C) arrays (C = 1 for grey: pass ``image[:, :, None]``), pixel centres at
integer (u, v) = (column, row), as in OpenCV.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from testbed.camera.robot_geometry import frame_geometry_and_markers

#: Sub-scanlines per pixel row of the outline coverage: each is cut exactly along x, so the
#: coverage is the exact area to within about 1/SUBROWS^2 of a pixel.
SUBROWS = 16


@njit(cache=True, nogil=True)
def outline_coverage(hulls, hull_sizes, count, ph, pw, subrows):
    """Area coverage (ph, pw) float32 of convex polygons, averaged over the first ``count``.

    Args:
        hulls: polygons (K, P, 2) px, (u, v) in patch coordinates, vertices in order around.
        hull_sizes: vertices of each (K,).
        count: how many polygons to average (the sub-poses of the motion blur).
        ph, pw: patch size (rows, columns).
        subrows: sub-scanlines per pixel row.

    Pixel (i, j) is the square [j - 0.5, j + 0.5] x [i - 0.5, i + 0.5]. Each sub-scanline's
    span [x_left, x_right] of a polygon is cut exactly at the pixel edges; the sub-scanlines sit
    at the middle of their slab, so the area is exact where an edge is straight within the slab.
    """
    out = np.empty((ph, pw), dtype=np.float32)
    lines = ph * subrows
    outline_coverage_into(hulls, hull_sizes, count, ph, pw, subrows, np.empty(count * lines),
                          np.empty(count * lines), np.empty(pw + 1), np.empty(pw + 1), out, 0)
    return out


@njit(cache=True, nogil=True)
def outline_coverage_into(hulls, hull_sizes, count, ph, pw, subrows, left, right, partial, runs, out, col0):
    """:func:`outline_coverage` written to ``out[:ph, col0:col0 + pw]``, with scratch ``left``
    and ``right`` (>= count ph subrows,) and row buffers ``partial``, ``runs`` (>= pw + 1,)."""
    lines = ph * subrows
    step = 1.0 / subrows
    for j in range(count):
        base = j * lines
        left[base:base + lines] = np.inf
        right[base:base + lines] = -np.inf
        m = hull_sizes[j]
        for e in range(m):
            ax, ay = hulls[j, e, 0], hulls[j, e, 1]
            bx, by = hulls[j, (e + 1) % m, 0], hulls[j, (e + 1) % m, 1]
            if ay == by:
                continue
            if ay > by:
                ax, ay, bx, by = bx, by, ax, ay
            # Sub-scanline g sits at y = (g + 0.5) / subrows - 0.5; the edge covers [ay, by).
            g0 = max(int(math.ceil((ay + 0.5) * subrows - 0.5)), 0)
            g1 = min(int(math.ceil((by + 0.5) * subrows - 0.5)), lines)
            slope = (bx - ax) / (by - ay)
            x = ax + ((g0 + 0.5) * step - 0.5 - ay) * slope
            dx = slope * step
            for g in range(base + g0, base + g1):
                left[g] = min(left[g], x)
                right[g] = max(right[g], x)
                x += dx
    weight = 1.0 / (subrows * count)
    for row in range(ph):
        partial[:pw + 1] = 0.0
        runs[:pw + 1] = 0.0
        for j in range(count):
            for g in range(j * lines + row * subrows, j * lines + (row + 1) * subrows):
                if not left[g] < right[g]:
                    continue
                a = min(max(left[g] + 0.5, 0.0), float(pw))  # pixel x spans [x, x + 1] here
                b = min(max(right[g] + 0.5, 0.0), float(pw))
                ja, jb = int(a), int(b)
                if ja == jb:
                    partial[ja] += weight * (b - a)
                else:
                    partial[ja] += weight * (ja + 1 - a)
                    runs[ja + 1] += weight
                    runs[jb] -= weight
                    partial[jb] += weight * (b - jb)
        target = out[row]
        run = 0.0
        for x in range(pw):
            run += runs[x]
            target[col0 + x] = partial[x] + run


@njit(cache=True, nogil=True)
def separable_blur(image, taps):
    """``image`` (h, w) float32 convolved with ``taps`` (2R+1,) along both axes; zero outside."""
    h, w = image.shape
    r = (taps.shape[0] - 1) // 2
    padded = np.zeros((h, w + 2 * r), dtype=np.float32)
    padded[:, r:r + w] = image
    out = np.empty((h, w), dtype=np.float32)
    separable_blur_into(padded, taps, np.empty((h + 2 * r, w), dtype=np.float32), out)
    return out


@njit(cache=True, nogil=True)
def separable_blur_into(padded, taps, rows, out):
    """:func:`separable_blur` of the image in ``padded`` (h, w + 2R) (zero in its R outer columns on
    each side) into ``out`` (h, w), with scratch ``rows`` (h + 2R, w)."""
    h, w = out.shape
    r = (taps.shape[0] - 1) // 2
    rows[:r] = 0.0
    rows[r + h:] = 0.0
    # Zero-padded buffers keep the inner loops free of bounds tests.
    for i in range(h):
        src = padded[i]
        dst = rows[i + r]
        dst[:] = 0.0
        for t in range(2 * r + 1):
            tap = taps[t]
            for x in range(w):
                dst[x] += tap * src[x + t]
    for i in range(h):
        dst = out[i]
        dst[:] = 0.0
        for t in range(2 * r + 1):
            tap = taps[t]
            src = rows[i + t]
            for x in range(w):
                dst[x] += tap * src[x]


#: Zero texels around each texture (:func:`pad_texture`): a clamped sample position then reads
#: only zeros where the exact one would fall outside the texture.
TEXTURE_PAD = 2


def pad_texture(texture: np.ndarray) -> np.ndarray:
    """Texture planes (C, n, n) float32 inside a border of TEXTURE_PAD zero texels: (C, n + 2P, n + 2P)."""
    p = TEXTURE_PAD
    n = texture.shape[1]
    out = np.zeros((texture.shape[0], n + 2 * p, n + 2 * p), dtype=np.float32)
    out[:, p:p + n, p:p + n] = texture
    return out


@njit(cache=True, nogil=True, inline="always")
def _bilinear(flat, n, u, v):
    """Bilinear sample at (u, v) >= 0 of a row-major (n, n) plane ``flat``; unsigned indices spare
    the negative-index checks."""
    j0 = np.uint32(u)
    i0 = np.uint32(v)
    fu = u - np.float32(j0)
    fv = v - np.float32(i0)
    k = np.uintp(i0) * np.uintp(n) + np.uintp(j0)
    a0 = flat[k]
    a1 = flat[k + np.uintp(1)]
    b0 = flat[k + np.uintp(n)]
    b1 = flat[k + np.uintp(n + 1)]
    a = a0 + fu * (a1 - a0)
    b = b0 + fu * (b1 - b0)
    return a + fv * (b - a)


@njit(cache=True, nogil=True)
def warp_texture(padded, maps, count, ph, pw):
    """Bilinear samples (ph, pw) float32 of one texture plane, averaged over ``count`` maps.

    ``padded`` is the plane (n, n) with its zero border (:func:`pad_texture`); ``maps``
    (K, 3, 3) take patch pixels (x, y, 1) to texture coordinates of the unpadded texture
    (homogeneous; texel (i, j) at (j, i)). Samples outside the texture are 0: the same as
    OpenCV's ``warpPerspective`` with ``WARP_INVERSE_MAP``, bilinear, a zero constant border.
    """
    out = np.empty((ph, pw), dtype=np.float32)
    warp_texture_into(padded, maps, count, out, texture_reach(padded))
    return out


@njit(cache=True, nogil=True)
def texture_reach(padded):
    """Distance (texels) from the centre of a padded plane beyond which every bilinear sample is
    zero: the farthest non-zero texel plus 1.5 (a sample reads texels up to sqrt(2) away)."""
    n = padded.shape[0]
    centre = 0.5 * (n - 1)
    far2 = 0.0
    for i in range(n):
        for j in range(n):
            if padded[i, j] != 0.0:
                far2 = max(far2, (i - centre) ** 2 + (j - centre) ** 2)
    return math.sqrt(far2) + 1.5


@njit(cache=True, nogil=True)
def warp_texture_into(padded, maps, count, out, reach):
    """:func:`warp_texture` into ``out`` (ph, pw); ``reach`` (texels): every texel farther than
    ``reach - 1.5`` from the texture centre is zero, so affine rows are sampled only inside it."""
    ph, pw = out.shape
    p = TEXTURE_PAD
    top = np.float32(padded.shape[0] - p) + np.float32(0.5)  # clamped positions stay on zero texels
    zero = np.float32(0.0)
    n = padded.shape[1]
    flat = padded.ravel()
    centre = 0.5 * (n - 1)
    flat_out = out.ravel()
    for q in range(flat_out.shape[0]):
        flat_out[q] = 0.0
    fus = np.empty(pw, dtype=np.float32)
    fvs = np.empty(pw, dtype=np.float32)
    cells = np.empty(pw, dtype=np.int32)
    for j in range(count):
        h = maps[j]
        # Affine where the third row changes w by less than 1e-9 over the patch (a camera looking
        # straight down; rounding leaves ~1e-17 there): positions then move by < 1e-7 px.
        affine = abs(h[2, 0]) * pw + abs(h[2, 1]) * ph < 1e-9 * abs(h[2, 2])
        for y in range(ph):
            # Along a row the map is affine in homogeneous coordinates: step it.
            sx = h[0, 1] * y + h[0, 2]
            sy = h[1, 1] * y + h[1, 2]
            sw = h[2, 1] * y + h[2, 2]
            row = out[y]
            if affine:
                u0 = np.float32(sx / sw + p)
                v0 = np.float32(sy / sw + p)
                du = np.float32(h[0, 0] / sw)
                dv = np.float32(h[1, 0] / sw)
                # Only where the row crosses the disc of radius `reach` about the texture centre:
                # every sample outside it is zero. (u - c)^2 + (v - c)^2 < reach^2 is a quadratic in x.
                qa = float(du) * du + float(dv) * dv
                qb = 2.0 * (du * (u0 - centre) + dv * (v0 - centre))
                qc = (u0 - centre) ** 2 + (v0 - centre) ** 2 - reach * reach
                disc = qb * qb - 4.0 * qa * qc
                if disc <= 0.0 or qa <= 0.0:
                    continue
                root = math.sqrt(disc)
                xa = max(int(math.floor((-qb - root) / (2.0 * qa))), 0)
                xb = min(int(math.ceil((-qb + root) / (2.0 * qa))) + 1, pw)
                if xb <= xa:
                    continue
                span = row[xa:xb]
                # Two passes, the same arithmetic as _bilinear: the sample positions, their cells and
                # fractions first (a loop that vectorises), then the texel reads and blends.
                # Positions are clamped to >= 0, so int32 truncation is _bilinear's uint32 one.
                m = xb - xa
                for x in range(m):
                    step = np.float32(xa + x)
                    u = min(max(u0 + du * step, zero), top)
                    v = min(max(v0 + dv * step, zero), top)
                    j0 = np.int32(u)
                    i0 = np.int32(v)
                    fus[x] = u - np.float32(j0)
                    fvs[x] = v - np.float32(i0)
                    cells[x] = i0 * np.int32(n) + j0
                for x in range(m):
                    k = cells[x]
                    fu = fus[x]
                    a0 = flat[k]
                    a1 = flat[k + 1]
                    b0 = flat[k + n]
                    b1 = flat[k + n + 1]
                    a = a0 + fu * (a1 - a0)
                    b = b0 + fu * (b1 - b0)
                    span[x] += a + fvs[x] * (b - a)
            else:
                for x in range(pw):
                    w = 1.0 / (sw + h[2, 0] * x)
                    u = min(max(np.float32((sx + h[0, 0] * x) * w + p), zero), top)
                    v = min(max(np.float32((sy + h[1, 0] * x) * w + p), zero), top)
                    row[x] += _bilinear(flat, n, u, v)
    if count > 1:
        out *= np.float32(1.0 / count)


@njit(cache=True, nogil=True)
def composite(work, lo, hi, colour, alpha, side, gain_white):
    """Lay one robot's layer over one plane ``work`` (H, W) int16 in the patch [lo, hi) (u, v).

    Over the floor T lies the body: its outline (coverage m = ``alpha`` (h, w), side colour s)
    under its top (colour c, coverage a inside the outline). The frame becomes
    ``T (1 - m) + G (c - s a + s m)  =  T + m (G s - T) + G (c - s a)``, G the gain
    (``gain_white`` (H, W)), ``side`` = s (float32) and ``colour`` (h, w) = c - s a,
    rounded to the nearest grey level (ties up).
    """
    x0, y0 = lo[0], lo[1]
    ph, pw = hi[1] - y0, hi[0] - x0
    # Rounding as floor(x + 0.5) of a shifted, positive value: branch-free, so the loop vectorises.
    shift = np.float32(32768.5)
    for y in range(ph):
        target = work[y0 + y, x0:x0 + pw]
        gain = gain_white[y0 + y, x0:x0 + pw]
        m = alpha[y]
        col = colour[y]
        for x in range(pw):
            t = np.float32(target[x])
            change = (side * gain[x] - t) * m[x] + col[x] * gain[x]
            target[x] += np.int16(np.int32(change + shift) - 32768)


@njit(cache=True, nogil=True)
def _scratch(robots, counts, lo, hi, subrows, radius, channels):
    """Work buffers for the layers of ``robots``, sized for the largest patch, reused robot by robot."""
    ph, pw, k = 1, 1, 1
    for r in range(robots.shape[0]):
        i = robots[r]
        ph = max(ph, hi[i, 1] - lo[i, 1])
        pw = max(pw, hi[i, 0] - lo[i, 0])
        k = max(k, counts[i])
    lines = k * ph * subrows
    return (np.empty(lines), np.empty(lines), np.empty(pw + 1), np.empty(pw + 1),
            np.empty(ph * (pw + 2 * radius), dtype=np.float32), np.empty((ph + 2 * radius) * pw, dtype=np.float32),
            np.empty(ph * pw, dtype=np.float32), np.empty(channels * ph * pw, dtype=np.float32))


@njit(cache=True, nogil=True)
def _layer(i, textures, reaches, slots, counts, lo, hi, hulls, hull_sizes, maps, taps, subrows, scratch):
    """Robot i's blurred outline coverage (ph, pw) and warped texture planes (C, ph, pw), in ``scratch``."""
    left, right, partial, runs, padded_flat, rows_flat, alpha_flat, colour_flat = scratch
    ph = hi[i, 1] - lo[i, 1]
    pw = hi[i, 0] - lo[i, 0]
    r = (taps.shape[0] - 1) // 2
    padded = padded_flat[:ph * (pw + 2 * r)].reshape(ph, pw + 2 * r)
    for y in range(ph):
        row = padded[y]
        for q in range(r):
            row[q] = 0.0
            row[r + pw + q] = 0.0
    outline_coverage_into(hulls[i], hull_sizes[i], counts[i], ph, pw, subrows, left, right, partial, runs,
                          padded, r)
    alpha = alpha_flat[:ph * pw].reshape(ph, pw)
    if r == 0:
        alpha[:] = padded * taps[0]
    else:
        separable_blur_into(padded, taps, rows_flat[:(ph + 2 * r) * pw].reshape(ph + 2 * r, pw), alpha)
    channels = textures.shape[1]
    colour = colour_flat[:channels * ph * pw].reshape(channels, ph, pw)
    for c in range(channels):
        warp_texture_into(textures[slots[i], c], maps[i], counts[i], colour[c], reaches[slots[i], c])
    return alpha, colour


@njit(cache=True, nogil=True)
def draw_robots(work, side, gain_white, textures, reaches, slots, order, counts, lo, hi, hulls, hull_sizes, maps,
                taps, subrows):
    """Draw robots ``order`` (M,) (painter's order: far first) into the planes ``work`` (C, H, W) int16.

    Per robot i: the coverage of its body outlines (:func:`outline_coverage`, then the lens
    blur ``taps``) and its top's texture ``textures[slots[i]]`` (T, C, n + 2P, n + 2P), padded,
    (non-zero within ``reaches`` (T, C) of its centre, :func:`texture_reach`) warped by its ``maps`` (:func:`warp_texture`), both averaged over its ``counts[i]``
    sub-poses, composited in its patch [lo[i], hi[i]) (:func:`composite`); ``side`` (C,)
    float32 is the body side's colour. Arrays as :func:`~testbed.camera.robot_geometry.robot_patches` returns them.
    """
    scratch = _scratch(order, counts, lo, hi, subrows, (taps.shape[0] - 1) // 2, textures.shape[1])
    for r in range(order.shape[0]):
        i = order[r]
        if hi[i, 1] <= lo[i, 1] or hi[i, 0] <= lo[i, 0]:
            continue
        alpha, colour = _layer(i, textures, reaches, slots, counts, lo, hi, hulls, hull_sizes, maps, taps, subrows, scratch)
        for c in range(work.shape[0]):
            composite(work[c], lo[i], hi[i], colour[c], alpha, side[c], gain_white)


@njit(cache=True, nogil=True)
def finish_patches(out, work, background, rects, unit, offset, variance_read, variance_shot, output_lut):
    """Write the noisy pixels of the regions ``rects`` of ``work`` into ``out``.

    Args:
        out: the frame (H, W * C) uint8 (channels interleaved), already holding a noisy
            background elsewhere.
        work: the noise-free frame as planes (C, H, W) int16 (linear grey levels); reset to
            ``background`` in ``rects`` afterwards.
        background: the noise-free background planes (C, H, W) int16.
        rects: regions (R, 4) [row0, row1, col0, col1); they may overlap.
        unit: unit normal samples (flat int16, 256 per standard deviation); pixel (i, j, c)
            reads ``unit[offset + (i W + j) C + c]``, so its noise depends only on the pixel and
            the frame's offset, and overlapping regions agree.
        variance_read, variance_shot: the noise model's ``read_noise^2`` and
            ``shot_noise^2 / 255`` (grey levels^2); both 0 for no noise.
        output_lut: (256,) uint8 output map (the gamma), or an empty array for none.

    Per pixel, with T the noise-free level: ``out = lut[clip(round(T + n sigma(T)), 0, 255)]``,
    ``sigma(T)^2 = read_noise^2 + shot_noise^2 clip(T, 0, 255) / 255``, n the unit sample
    (the model of :class:`~testbed.camera.effects.Effects`).
    """
    channels, height, width = work.shape
    row_length = width * channels
    # Unit samples are 256 per standard deviation.
    read = np.float32(variance_read / 65536.0)
    shot = np.float32(variance_shot / 65536.0)
    has_lut = output_lut.shape[0] == 256
    for r in range(rects.shape[0]):
        r0, r1, c0, c1 = rects[r, 0], rects[r, 1], rects[r, 2], rects[r, 3]
        for i in range(r0, r1):
            base = offset + i * row_length
            dst = out[i]
            if channels == 1:  # contiguous rows: the loop vectorises
                src = work[0, i, c0:c1]
                noise = unit[base + c0:base + c1]
                row = dst[c0:c1]
                for q in range(c1 - c0):
                    t = np.float32(src[q])
                    level = min(max(t, np.float32(0.0)), np.float32(255.0))
                    v = t + np.float32(noise[q]) * np.sqrt(read + shot * level) + np.float32(256.5)
                    v = min(max(v, np.float32(256.0)), np.float32(511.0))
                    row[q] = np.uint8(np.int32(v) - 256)
            else:
                for c in range(channels):
                    src = work[c, i]
                    for q in range(c0, c1):
                        t = np.float32(src[q])
                        level = min(max(t, np.float32(0.0)), np.float32(255.0))
                        k = q * channels + c
                        # Shifted by 256 so that truncation rounds (half up) and the clip is branch-free.
                        v = t + np.float32(unit[base + k]) * np.sqrt(read + shot * level) + np.float32(256.5)
                        v = min(max(v, np.float32(256.0)), np.float32(511.0))
                        dst[k] = np.uint8(np.int32(v) - 256)
            if has_lut:
                for k in range(c0 * channels, c1 * channels):
                    dst[k] = output_lut[dst[k]]
    for r in range(rects.shape[0]):
        r0, r1, c0, c1 = rects[r, 0], rects[r, 1], rects[r, 2], rects[r, 3]
        for c in range(channels):
            for i in range(r0, r1):
                # Explicit loops: Numba's multi-dimensional slice copies are several times slower.
                dst = work[c, i, c0:c1]
                src = background[c, i, c0:c1]
                for q in range(c1 - c0):
                    dst[q] = src[q]


@njit(cache=True, nogil=True)
def robot_layers(robots, textures, reaches, slots, counts, lo, hi, hulls, hull_sizes, maps, taps, subrows, offsets,
                 alpha_buffer, colour_buffer):
    """The layers of ``robots`` (M,) without laying them: coverage (blurred) and warped texture of
    robot i go to ``alpha_buffer[offsets[i]:offsets[i + 1]]`` and each plane of ``colour_buffer``
    (C, total), row-major over its patch; :func:`composite_layers` lays them. Arguments as
    :func:`draw_robots`. Robots touch disjoint parts of the buffers, so two threads can each
    take some."""
    scratch = _scratch(robots, counts, lo, hi, subrows, (taps.shape[0] - 1) // 2, textures.shape[1])
    for r in range(robots.shape[0]):
        i = robots[r]
        if hi[i, 1] <= lo[i, 1] or hi[i, 0] <= lo[i, 0]:
            continue
        a, b = offsets[i], offsets[i + 1]
        alpha, colour = _layer(i, textures, reaches, slots, counts, lo, hi, hulls, hull_sizes, maps, taps, subrows, scratch)
        alpha_buffer[a:b] = alpha.ravel()
        for c in range(colour_buffer.shape[0]):
            colour_buffer[c, a:b] = colour[c].ravel()


@njit(cache=True, nogil=True)
def composite_layers(work, side, gain_white, order, lo, hi, offsets, alpha_buffer, colour_buffer):
    """Lay the layers of :func:`robot_layers` over the planes ``work`` (C, H, W) in ``order``."""
    for r in range(order.shape[0]):
        i = order[r]
        ph = hi[i, 1] - lo[i, 1]
        pw = hi[i, 0] - lo[i, 0]
        if ph <= 0 or pw <= 0:
            continue
        a, b = offsets[i], offsets[i + 1]
        alpha = alpha_buffer[a:b].reshape(ph, pw)
        for c in range(work.shape[0]):
            composite(work[c], lo[i], hi[i], colour_buffer[c, a:b].reshape(ph, pw), alpha, side[c],
                      gain_white)


@njit(cache=True, nogil=True)
def draw_robots_reusing(work, side, gain_white, textures, reaches, slots, order, counts, lo, hi, hulls,
                        hull_sizes, maps, taps, subrows, reuse, capacity, alpha_store, colour_store):
    """:func:`draw_robots`, keeping each robot's layer: robot i's layer lives in
    ``alpha_store[i * capacity:]`` and ``colour_store[:, i * capacity:]`` (row-major over its
    patch, ``capacity`` >= every patch's size); where ``reuse[i]`` it is the one drawn for the
    same pose in an earlier frame and is laid again as it is, else it is drawn afresh and kept."""
    scratch = _scratch(order, counts, lo, hi, subrows, (taps.shape[0] - 1) // 2, textures.shape[1])
    channels = work.shape[0]
    for r in range(order.shape[0]):
        i = order[r]
        ph = hi[i, 1] - lo[i, 1]
        pw = hi[i, 0] - lo[i, 0]
        if ph <= 0 or pw <= 0:
            continue
        a = i * capacity
        b = a + ph * pw
        if not reuse[i]:
            alpha, colour = _layer(i, textures, reaches, slots, counts, lo, hi, hulls, hull_sizes, maps, taps,
                                   subrows, scratch)
            alpha_store[a:b] = alpha.ravel()
            for c in range(channels):
                colour_store[c, a:b] = colour[c].ravel()
        alpha = alpha_store[a:b].reshape(ph, pw)
        for c in range(channels):
            composite(work[c], lo[i], hi[i], colour_store[c, a:b].reshape(ph, pw), alpha, side[c], gain_white)


@njit(cache=True, nogil=True)
def draw_frame(out, pool_frame, whole, restore, cards, card_rects, card_offsets, work, background, side, gain_white,
               textures, reaches, slots, order, counts, lo, hi, hulls, hull_sizes, maps, taps, subrows, reuse,
               capacity, alpha_store, colour_store, rects, unit, offset, variance_read, variance_shot, output_lut):
    """A whole frame in one call (one release of the GIL): ``out`` (H, W * C) becomes the prepared
    background ``pool_frame``, then the landmark cards (``cards`` flat uint8; card r, rows x
    cols * C, at ``card_offsets[r]``, placed at ``card_rects[r]`` [row0, row1, col0, col1)), then
    the robots (:func:`draw_robots_reusing`, into the noise-free ``work``), then their noise in
    ``rects`` (:func:`finish_patches`). Arguments as there.

    ``whole``: copy all of ``pool_frame``; else ``out`` already holds it everywhere but in the
    landmark cards and in ``restore`` (R, 4) [row0, row1, col0, col1) px (a frame drawn earlier
    over the same pool frame: its robots' patches), and only those rectangles are copied, which
    spares the copy of a whole frame (the largest cost of a frame of a few robots)."""
    channels = work.shape[0]
    if whole:
        flat_out = out.ravel()
        flat_pool = pool_frame.ravel()
        for q in range(flat_out.shape[0]):  # a flat loop: as fast as memcpy (a 2-D slice copy is not)
            flat_out[q] = flat_pool[q]
    else:
        for r in range(restore.shape[0]):
            r0, r1, c0, c1 = restore[r, 0], restore[r, 1], restore[r, 2] * channels, restore[r, 3] * channels
            for i in range(r0, r1):
                dst = out[i, c0:c1]
                src = pool_frame[i, c0:c1]
                for q in range(c1 - c0):
                    dst[q] = src[q]
    for r in range(card_rects.shape[0]):
        r0, r1, c0, c1 = card_rects[r, 0], card_rects[r, 1], card_rects[r, 2] * channels, card_rects[r, 3] * channels
        card = cards[card_offsets[r]:card_offsets[r + 1]]
        width = c1 - c0
        for i in range(r1 - r0):
            dst = out[r0 + i, c0:c1]
            src = card[i * width:(i + 1) * width]
            for q in range(width):
                dst[q] = src[q]
    if order.shape[0]:
        draw_robots_reusing(work, side, gain_white, textures, reaches, slots, order, counts, lo, hi, hulls,
                            hull_sizes, maps, taps, subrows, reuse, capacity, alpha_store, colour_store)
    if rects.shape[0]:
        finish_patches(out, work, background, rects, unit, offset, variance_read, variance_shot, output_lut)


@njit(cache=True, nogil=True)
def largest_patch(lo, hi):
    """Pixels (int) of the largest of the patches [lo, hi) (N, 2)."""
    need = 0
    for i in range(lo.shape[0]):
        need = max(need, max(hi[i, 0] - lo[i, 0], 0) * max(hi[i, 1] - lo[i, 1], 0))
    return need


@njit(cache=True, nogil=True)
def standing_still(ids, start, end, last_ids, last_start, last_end, last_valid):
    """Which robots (N,) bool have the ID and the start and end poses (N, 3) they had in the last
    frame drawn (``last_*``, valid if ``last_valid``): their layers are reused. The ``last_*``
    arrays become this frame's."""
    n = start.shape[0]
    reuse = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        same = last_valid and last_ids[i] == ids[i]
        for k in range(3):
            same = same and last_start[i, k] == start[i, k] and last_end[i, k] == end[i, k]
            last_start[i, k] = start[i, k]
            last_end[i, k] = end[i, k]
        last_ids[i] = ids[i]
        reuse[i] = same
    return reuse


@njit(cache=True, nogil=True)
def render_frame(out, pool_frame, whole, restore, cards, card_rects, card_offsets, work, background, side,
                 gain_white, textures, reaches, slots, list_order, start, end, ids, half_sizes, camera_matrix,
                 distortion, rotation, tvec, circle, marker_height, top_height, texel, margin, width, height,
                 motion_blur, radius_px, blur_step_px, max_subposes, taps, subrows, last_start, last_end, last_ids,
                 last_valid, capacity, alpha_store, colour_store, unit, offset, variance_read, variance_shot, output_lut):
    """A frame of robots in one call (one release of the GIL): the geometry and the markers' truth
    (:func:`~testbed.camera.robot_geometry.frame_geometry_and_markers`), which robots stand where
    they stood in the last frame drawn here (``last_start``, ``last_end`` (N, 3), ``last_ids``
    (N,), valid if ``last_valid``; updated in place), then :func:`draw_frame` in list order.

    Returns ``(drawn, overlap, counts, lo, hi, hulls, hull_sizes, maps, rects, mid, centres, inside)``.
    Nothing is drawn (``drawn`` False, the ``last_*`` arrays untouched) where patches overlap
    (the caller orders them first) or a patch needs more room than ``capacity``: the caller then
    draws with :func:`draw_frame` from the returned geometry.
    """
    (counts, lo, hi, hulls, hull_sizes, maps, rects, overlap, mid, centres,
     inside) = frame_geometry_and_markers(start, end, half_sizes, camera_matrix, distortion, rotation, tvec, circle,
                                          marker_height, top_height, texel, margin, width, height, motion_blur,
                                          radius_px, blur_step_px, max_subposes, np.zeros((0, 4), dtype=np.int64))
    n = start.shape[0]
    if overlap or largest_patch(lo, hi) > capacity or n * capacity > alpha_store.shape[0]:
        return False, overlap, counts, lo, hi, hulls, hull_sizes, maps, rects, mid, centres, inside
    reuse = standing_still(ids, start, end, last_ids, last_start, last_end, last_valid)
    draw_frame(out, pool_frame, whole, restore, cards, card_rects, card_offsets, work, background, side, gain_white,
               textures, reaches, slots, list_order, counts, lo, hi, hulls, hull_sizes, maps, taps, subrows, reuse, capacity,
               alpha_store, colour_store, rects, unit, offset, variance_read, variance_shot, output_lut)
    return True, overlap, counts, lo, hi, hulls, hull_sizes, maps, rects, mid, centres, inside
