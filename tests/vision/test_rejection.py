"""What is not a whole marker must not be reported."""

import cv2
import numpy as np

from testbed.vision.calibration import Calibration
from testbed.vision.localiser import Localiser

from . import render


def _setup():
    cam = render.camera(tilt_deg=15.0)
    k, dist, rvec, tvec, (w, h) = cam
    rot, _ = cv2.Rodrigues(rvec)
    calib = Calibration(w, h, k, dist, np.linalg.inv(k @ np.column_stack([rot[:, 0], rot[:, 1], tvec])))
    return cam, calib


def test_clutter_gives_no_detections():
    cam, calib = _setup()
    image = render.render(cam, [], [], noise=3, light=0.3)
    rng = np.random.default_rng(5)
    # robot bodies without markers, cables, specular spots, printed texture, rings of tape
    for _ in range(8):
        u, v = rng.integers(100, 1180), rng.integers(60, 660)
        cv2.circle(image, (int(u), int(v)), int(rng.integers(15, 30)), int(rng.integers(20, 70)), -1)
    for _ in range(6):
        pts = rng.integers(0, [1280, 720], (5, 2)).astype(np.int32)
        cv2.polylines(image, [pts], False, 25, thickness=int(rng.integers(2, 6)))
    for _ in range(10):
        u, v = rng.integers(0, 1280), rng.integers(0, 720)
        cv2.circle(image, (int(u), int(v)), int(rng.integers(2, 8)), 255, -1)
    patch = (rng.random((120, 160)) > 0.5).astype(np.uint8) * 200 + 20
    image[500:620, 900:1060] = cv2.resize(cv2.resize(patch, (40, 30), interpolation=cv2.INTER_NEAREST),
                                          (160, 120), interpolation=cv2.INTER_NEAREST)
    cv2.circle(image, (300, 300), 25, 20, -1)
    cv2.circle(image, (300, 300), 10, 230, -1)  # a plain black ring with a white centre (WhyCon-like)
    d = Localiser(calib).locate(image)
    assert len(d.ids) == 0 and len(d.landmark_ids) == 0


def test_markers_cut_by_the_border_or_covered_are_rejected_and_whole_ones_kept():
    cam, calib = _setup()
    robots = [(1, 0.0, 0.0, 0.3), (2, 0.2, 0.1, 1.0), (3, -0.2, -0.15, 2.0)]
    image = render.render(cam, robots, [], noise=2, body=70)
    # robot 2's marker half hidden by a cable bundle, robot 3 partly outside the image
    u2, v2 = render.project(cam, [[0.2, 0.1, 0.053]])[0]
    cv2.rectangle(image, (int(u2) - 30, int(v2) - 2), (int(u2) + 30, int(v2) + 30), 30, -1)
    u3, v3 = render.project(cam, [[-0.2, -0.15, 0.053]])[0]
    shifted = np.full_like(image, 140)
    dx = int(u3) - 5  # move the image so robot 3's centre sits 5 px from the left border
    shifted[:, : image.shape[1] - dx] = image[:, dx:]
    shifted[:, :] = np.where(np.arange(image.shape[1])[None, :] < image.shape[1] - dx, shifted, 140)
    d = Localiser(calib).locate(image)
    assert list(d.ids) == [1, 3]
    d_shift = Localiser(calib).locate(shifted)
    assert 3 not in d_shift.ids
