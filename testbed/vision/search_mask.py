"""Compiled passes over the candidate search image: the block-minimum image and pinhole filling.

:func:`block_minimum` is :func:`testbed.vision.detector._min_pool` (the darkest pixel of each
s x s block) in one pass, without OpenCV's erosion of the whole image and the strided copy.

:func:`fill_pinholes` fills the one- and two-pixel holes of the search mask. Noise makes
thousands of them in dark regions of a large frame (1800 of the 3100 contours of a 1080p frame
with 100 robots), and contour tracing pays for each; a hole that small is never a candidate (a
white centre's contour has at least 8 points), and filling it leaves every other contour as it
was (an outer contour does not run around the holes of its blob).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, error_model="numpy")
def block_minimum(gray, s):
    """(H // s, W // s) uint8: the darkest pixel of each s x s block of gray (H, W) uint8."""
    h, w = gray.shape[0] // s, gray.shape[1] // s
    out = np.empty((h, w), np.uint8)
    if s == 2:
        for i in range(h):
            r0 = gray[2 * i]
            r1 = gray[2 * i + 1]
            for j in range(w):
                out[i, j] = min(min(r0[2 * j], r0[2 * j + 1]), min(r1[2 * j], r1[2 * j + 1]))
        return out
    for i in range(h):
        for j in range(w):
            v = gray[s * i, s * j]
            for di in range(s):
                for dj in range(s):
                    v = min(v, gray[s * i + di, s * j + dj])
            out[i, j] = v
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _fill_pinholes_rows(mask, words, width):
    """fill_pinholes of the first ``width`` columns of a mask (H, W) uint8 seen also as words
    (H, W // 8) uint64 (W a multiple of 8): eight pixels are skipped at once where the row above
    is all background (no pixel below it is enclosed) or the row itself is all foreground,
    which is most of the image."""
    h = mask.shape[0]
    w = width
    filled = 0
    full = np.uint64(0xFFFFFFFFFFFFFFFF)
    for i in range(2, h - 2):
        above = mask[i - 1]
        row = mask[i]
        below = mask[i + 1]
        above_words = words[i - 1]
        row_words = words[i]
        for k in range(words.shape[1]):
            if above_words[k] == 0 or row_words[k] == full:
                continue
            for j in range(max(8 * k, 2), min(8 * k + 8, w - 2)):
                if row[j] != 0:
                    continue
                up = above[j] == 0
                left = row[j - 1] == 0
                if up and left:  # (open on two sides: no pinhole)
                    continue
                down = below[j] == 0
                right = row[j + 1] == 0
                open_count = up + left + down + right
                if open_count == 0:
                    row[j] = 255
                    filled += 1
                elif open_count == 1:
                    qi, qj = i, j
                    if up:
                        qi = i - 1
                    elif down:
                        qi = i + 1
                    elif left:
                        qj = j - 1
                    else:
                        qj = j + 1
                    if not (2 <= qi < h - 2 and 2 <= qj < w - 2):
                        continue
                    # the pair is enclosed if the other pixel's other neighbours are foreground
                    others = 0
                    if (qi - 1 != i or qj != j) and mask[qi - 1, qj] == 0:
                        others += 1
                    if (qi + 1 != i or qj != j) and mask[qi + 1, qj] == 0:
                        others += 1
                    if (qi != i or qj - 1 != j) and mask[qi, qj - 1] == 0:
                        others += 1
                    if (qi != i or qj + 1 != j) and mask[qi, qj + 1] == 0:
                        others += 1
                    if others == 0:
                        row[j] = 255
                        mask[qi, qj] = 255
                        filled += 2
    return filled


def fill_pinholes(mask: np.ndarray) -> int:
    """Fill (in place) the background pixels of ``mask`` (H, W) uint8 (0 background, 255
    foreground) that form a 4-connected background component of one or two pixels enclosed by
    foreground. Pixels within two of the image border are left alone (contour tracing treats
    the border as background, so a hole there may be open to it). Returns the number filled.
    """
    width = mask.shape[1]
    if width % 8 or not mask.flags.c_contiguous:
        padded = np.zeros((mask.shape[0], -(-width // 8) * 8), np.uint8)
        padded[:, :width] = mask
        filled = _fill_pinholes_rows(padded, padded.view(np.uint64), width)
        mask[:] = padded[:, :width]
        return filled
    return _fill_pinholes_rows(mask, mask.view(np.uint64), width)
