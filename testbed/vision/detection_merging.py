"""Compiled merging of detections of one physical marker (found as a disc and as a white centre,
or by two tracking windows): of rows whose image centres overlap, the most confident is kept.

The same selection as ``testbed.vision.localiser._merge_overlapping`` (its reference, tested
against it), in one loop instead of a dozen array operations on a handful of rows.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, error_model="numpy")
def most_confident_apart(pixels, shapes, confidence):
    """(M,) bool: rows to keep of markers with image centres pixels (M, 2), outer ellipse shapes
    (M, 3) and confidence (M,). Two rows overlap when their centres are closer than half the
    larger one's size (sqrt(a b)); going from the most confident down (ties: first row first),
    a row is kept unless it overlaps one kept before it.
    """
    m = pixels.shape[0]
    keep = np.zeros(m, np.bool_)
    size = np.empty(m)
    for i in range(m):
        size[i] = math.sqrt(abs(shapes[i, 0] * shapes[i, 2] - shapes[i, 1] * shapes[i, 1]))
    order = np.argsort(-confidence, kind="mergesort")
    taken = np.zeros(m, np.bool_)
    for i in order:
        if taken[i]:
            continue
        keep[i] = True
        for j in range(m):
            dx = pixels[i, 0] - pixels[j, 0]
            dy = pixels[i, 1] - pixels[j, 1]
            if math.sqrt(dx * dx + dy * dy) < 0.5 * max(size[i], size[j]):
                taken[j] = True
    return keep
