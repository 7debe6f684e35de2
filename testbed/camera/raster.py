"""Anti-aliased filling of polygons by supersampling: exact area coverage to 1/ss^2 of a pixel.

``cv2.fillPoly`` fills every sample whose centre lies within the polygon's rounded outline,
edges included, which grows each shape by half a sample on every side. :func:`inset` moves the
outline inward by that half sample first, so the coverage of a pixel is the polygon's area in it
(to the sampling accuracy) and neither the shapes' sizes nor their centres are biased.
"""

from __future__ import annotations

import cv2
import numpy as np

#: Fractional bits of polygon coordinates handed to OpenCV (1/256 of a sample).
SHIFT_BITS = 8


def inset(polygon: np.ndarray, distance: float) -> np.ndarray:
    """Polygon (K,2) with every edge moved ``distance`` inward (mitred corners).

    Works for either vertex order; repeated vertices are dropped first.
    """
    p = np.asarray(polygon, dtype=float)
    nxt = np.roll(p, -1, axis=0)
    keep = np.any(np.abs(nxt - p) > 1e-12, axis=1)
    p = p[keep]
    if len(p) < 3:
        return p
    edges = np.roll(p, -1, axis=0) - p
    area2 = float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
    lengths = np.linalg.norm(edges, axis=1, keepdims=True)
    normals = np.column_stack([-edges[:, 1], edges[:, 0]]) / lengths
    if area2 < 0:
        normals = -normals
    incoming = np.roll(normals, 1, axis=0)
    denom = np.maximum(1.0 + np.sum(incoming * normals, axis=1, keepdims=True), 0.2)
    return p + distance * (incoming + normals) / denom


def rasterise(layers, origin: tuple[float, float], shape: tuple[int, int], channels: int,
              supersample: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Coverage-weighted colour and alpha of filled polygons over a pixel grid.

    Args:
        layers: iterable of ``(polygon (K,2) px, colour)``, later layers on top; ``colour`` is a
            float (grey) or a sequence of ``channels`` floats.
        origin: pixel coordinates (u, v) of the grid's first pixel centre.
        shape: grid size (rows, cols).
        channels: 1 or 3.
        supersample: samples per pixel along each axis.

    Returns:
        ``(colour (rows, cols, channels) float32, alpha (rows, cols) float32)``; colour is
        premultiplied by alpha (zero where nothing was drawn).
    """
    rows, cols = shape
    ss = int(supersample)
    big = np.zeros((rows * ss, cols * ss, channels + 1), dtype=np.float32)
    scale = float(1 << SHIFT_BITS)
    u0, v0 = origin
    for polygon, colour in layers:
        poly = np.asarray(polygon, dtype=float)
        big_xy = np.empty_like(poly)
        big_xy[:, 0] = (poly[:, 0] - u0 + 0.5) * ss - 0.5
        big_xy[:, 1] = (poly[:, 1] - v0 + 0.5) * ss - 0.5
        big_xy = inset(big_xy, 0.5)
        if len(big_xy) < 3:
            continue
        pts = np.round(big_xy * scale).astype(np.int32)
        value = (colour,) if np.ndim(colour) == 0 else tuple(colour)
        cv2.fillPoly(big, [pts], tuple(float(c) for c in value) + (1.0,), lineType=cv2.LINE_8,
                     shift=SHIFT_BITS)
    small = cv2.resize(big, (cols, rows), interpolation=cv2.INTER_AREA)
    if small.ndim == 2:  # pragma: no cover - OpenCV drops a single channel; we always have >= 2
        small = small[:, :, None]
    return small[:, :, :channels], small[:, :, channels]
