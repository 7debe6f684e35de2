"""Marker centres from blurred edges: a synthetic robot marker (its own drawing, supersampled
and area-averaged, then a Gaussian lens blur of 1.5 px at 16 px disc radius, as 720p under the
independent benchmark's blur) located in pixels and compared with where it was drawn."""

import cv2
import numpy as np

from testbed.vision import detector, geometry, markers
from testbed.vision import marker_measurement as mm
from testbed.vision.detector import DetectorSettings


def _marker_image(marker_id, heading, centre, radius_px, blur, surround=60.0, ss=8, size=64):
    """Grey uint8 (size, size): robot marker ``marker_id`` turned by ``heading`` (rad), its
    black disc ``radius_px`` px, centred at ``centre`` (px, pixel centres at integers)."""
    img = np.full((size * ss, size * ss), surround)
    scale = radius_px / markers.ROBOT_GEOMETRY.black_outer * ss
    c, s = np.cos(heading), np.sin(heading)
    for poly, reflectance in markers.robot_marker_shapes(marker_id):
        pts = (poly @ np.array([[c, s], [-s, c]])) * scale + (np.asarray(centre) + 0.5) * ss - 0.5
        cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], 20 + 200 * reflectance, lineType=cv2.LINE_AA, shift=4)
    small = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    return np.clip(cv2.GaussianBlur(small, (0, 0), blur), 0, 255).astype(np.uint8)


def _kasa_centre(pts, w):
    """The plain linear concentric fit (no neighbour term): the fit used before."""
    m = w > 0
    ref = pts[m].mean(axis=0)
    p = pts - ref
    n = len(pts) // 2
    design = np.column_stack([p, np.r_[np.ones(n), np.zeros(n)], np.r_[np.zeros(n), np.ones(n)]])[m]
    sol = np.linalg.lstsq(design, -(p * p).sum(axis=1)[m], rcond=None)[0]
    return ref - 0.5 * sol[:2]


def test_blurred_marker_centre_is_free_of_its_codes_pull():
    rng = np.random.default_rng(0)
    settings = DetectorSettings()
    new, old, compiled = [], [], []
    for _ in range(30):
        marker_id, heading = int(rng.integers(0, 20)), rng.uniform(-np.pi, np.pi)
        centre = np.array([32.0, 32.0]) + rng.uniform(-0.5, 0.5, 2)
        gray = _marker_image(marker_id, heading, centre, 16.0, 1.5)
        start_c, start_s = centre[None] + 0.3, np.array([[16.0, 0.0, 16.0]])  # a start 0.4 px off
        e = detector.refine_edges(gray, start_c, start_s, settings, final_fit=False)
        assert e.valid[0]
        pts = np.concatenate([e.outer, e.inner], axis=1)
        w = np.concatenate([e.outer_w, e.inner_w], axis=1)
        g = np.concatenate([e.outer_g, e.inner_g], axis=1)
        fitted, _, _ = geometry.fit_concentric_circles_joined(pts, w, e.outer.shape[1], g)
        new.append(np.hypot(*(fitted[0] - centre)))
        old.append(np.hypot(*(_kasa_centre(pts[0], w[0]) - centre)))
        # the compiled edges and fit
        outer, outer_w, inner, inner_w, _, _, valid, _, outer_g, inner_g = mm.refine_edges(
            gray, start_c, start_s, np.zeros(1, bool), False, settings.rays, 0.5 * settings.min_contrast)
        q = np.concatenate([outer[0], inner[0]])
        cx, cy, _, _, _ = mm.fit_concentric(q[:, 0].copy(), q[:, 1].copy(), np.concatenate([outer_w[0], inner_w[0]]),
                                            outer.shape[1], np.concatenate([outer_g[0], inner_g[0]]))
        compiled.append(np.hypot(cx - centre[0], cy - centre[1]))
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))
    # the code's pull is there: the plain fit is 0.16 px RMS off (0.24 px at worst)
    assert rms(old) > 0.12
    # and taken out (0.3 px at 720p is about 0.5 mm on the marker plane)
    assert rms(new) < 0.07 and max(new) < 0.12
    assert rms(compiled) < 0.07 and max(compiled) < 0.12
