"""The batched contour measurements of the candidate search agree with OpenCV's per-contour ones."""

import cv2
import numpy as np
import pytest

from testbed.vision import detector


def _contours():
    rng = np.random.default_rng(5)
    mask = np.zeros((240, 320), np.uint8)
    for _ in range(25):
        centre = tuple(int(v) for v in rng.uniform((20, 20), (300, 220)))
        a = rng.uniform(4, 18)
        axes = (int(a), int(a * rng.uniform(0.7, 1.0)))
        cv2.ellipse(mask, centre, axes, float(rng.uniform(0, 180)), 0, 360, 255, -1)
    cv2.rectangle(mask, (10, 200), (120, 204), 255, -1)  # a cable-like bar
    contours, _ = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    return list(contours)


def test_boxes_and_areas_equal_opencv():
    contours = _contours()
    x, y, w, h, areas = detector._contour_boxes_and_areas(contours)
    boxes = np.array([cv2.boundingRect(c) for c in contours], float)
    assert np.array_equal(np.column_stack([x, y, w, h]), boxes)
    assert np.allclose(areas, [cv2.contourArea(c) for c in contours])


def test_batched_contour_ellipses_match_opencv_on_round_blobs():
    contours = [c for c in _contours() if len(c) >= 20]
    cx, cy, ea, eb, _ = detector._fit_contour_ellipses(contours)
    compared = 0
    for k, c in enumerate(contours):
        (rx, ry), (ra, rb), _ = cv2.fitEllipse(c)
        if min(ra, rb) < 0.6 * max(ra, rb):
            continue  # merged or bar-like blobs: both fits reject them by shape anyway
        assert np.hypot(cx[k] - rx, cy[k] - ry) < 0.3
        assert abs(max(ea[k], eb[k]) - max(ra, rb)) < 0.5 and abs(min(ea[k], eb[k]) - min(ra, rb)) < 0.5
        compared += 1
    assert compared >= 10


def test_radius_map_statistics_follow_each_map(monkeypatch):
    # several localisers (one per camera or scene) alternate their maps: each gets its own
    # figures, computed once while it is among the last _STATS_KEPT maps
    from testbed.vision import detector as det

    calls = [0]
    percentile = np.percentile

    def counting(*args, **kwargs):
        calls[0] += 1
        return percentile(*args, **kwargs)

    monkeypatch.setattr(np, "percentile", counting)
    maps = [np.full((4, 6), float(r)) for r in range(5, 5 + det._STATS_KEPT)]
    for _ in range(3):
        for m in maps:
            assert det._map_stats(m) == (float(m[0, 0]), float(m[0, 0]))
    assert calls[0] == len(maps)
    ramp = np.arange(100, dtype=float).reshape(10, 10)
    assert det._map_stats(ramp) == pytest.approx((49.5, 9.9))
    assert calls[0] == len(maps) + 1
    # the oldest map was dropped for it, the others are kept
    assert det._map_stats(maps[1])[0] == 6.0 and calls[0] == len(maps) + 1
    assert det._map_stats(maps[0])[0] == 5.0 and calls[0] == len(maps) + 2
