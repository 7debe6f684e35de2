"""A small independent renderer for the vision tests: markers through cv2.projectPoints.

It is deliberately separate from the camera package so the localiser is checked against an
independent drawing of the same geometry (supersampled filled polygons, area-averaged).
"""

from __future__ import annotations

import cv2
import numpy as np

from testbed.vision import markers


def camera(tilt_deg=20.0, height=1.5, distortion=(-0.04, 0.02, 0.0005, -0.0003, 0.0), size=(1280, 720), f=1069.0):
    """(K, dist, rvec, tvec, size): camera ``height`` m above the arena, tilted back by ``tilt_deg``."""
    w, h = size
    k = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    t = np.deg2rad(tilt_deg)
    centre = np.array([0.0, -height * np.tan(t), height])
    z = -centre / np.linalg.norm(centre)
    x = np.array([1.0, 0, 0]) - z[0] * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.vstack([x, y, z])
    rvec, _ = cv2.Rodrigues(r)
    return k, np.array(distortion, float), rvec.reshape(3), -r @ centre, size


def project(cam, points_world):
    k, dist, rvec, tvec, _ = cam
    px, _ = cv2.projectPoints(np.asarray(points_world, float).reshape(-1, 1, 3), rvec, tvec, k, dist)
    return px.reshape(-1, 2)


def render(cam, robots=(), landmarks=(), ss=4, blur=0.6, noise=2.0, light=0.0, seed=0,
           background=140, marker_height=markers.ROBOT_MARKER_HEIGHT, body=None):
    """Grey uint8 image of robots [(id, x, y, heading)] and landmarks [(id, x, y)] (m, rad).

    ``light`` is the relative amplitude of a smooth illumination gradient; ``body`` a grey level
    for a 70 mm robot disc under each marker (None: no body).
    """
    k, dist, rvec, tvec, (w, h) = cam
    canvas = np.full((h * ss, w * ss), float(background), np.float32)

    def draw(shapes, x, y, heading, z):
        c, s = np.cos(heading), np.sin(heading)
        for polygon, reflectance in shapes:
            world = np.column_stack([x + c * polygon[:, 0] - s * polygon[:, 1],
                                     y + s * polygon[:, 0] + c * polygon[:, 1], np.full(len(polygon), z)])
            px = project(cam, world)
            pts = np.round((px * ss + (ss - 1) / 2.0) * 16).astype(np.int32)
            cv2.fillPoly(canvas, [pts], float(reflectance * 255), shift=4)

    for lid, x, y in landmarks:
        draw(markers.landmark_shapes(lid), x, y, 0.0, 0.0)
    for rid, x, y, heading in robots:
        if body is not None:
            ang = np.linspace(0, 2 * np.pi, 96, endpoint=False)
            disc = np.column_stack([0.035 * np.cos(ang), 0.035 * np.sin(ang)])
            draw([(disc, body / 255.0)], x, y, 0.0, marker_height - 0.002)
        draw(markers.robot_marker_shapes(rid), x, y, heading, marker_height)
    image = cv2.resize(canvas, (w, h), interpolation=cv2.INTER_AREA)
    if light:
        yy, xx = np.mgrid[0:h, 0:w]
        image *= (1.0 + light * (xx / w - 0.5) + 0.5 * light * (yy / h - 0.5)).astype(np.float32)
    if blur:
        image = cv2.GaussianBlur(image, (0, 0), blur)
    rng = np.random.default_rng(seed)
    image = image + rng.normal(0, noise, image.shape).astype(np.float32)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def circle_grid(k, dist, rvec, tvec, size, cols, rows, spacing, radius_fraction=0.3, ss=4):
    """Grey image of an asymmetric circle grid (black circles on white) seen by a camera."""
    w, h = size
    canvas = np.full((h * ss, w * ss), 40.0, np.float32)
    extent = np.array([[-1.5, -1.5], [2 * cols + 0.5, -1.5], [2 * cols + 0.5, rows + 0.5], [-1.5, rows + 0.5]]) * spacing
    sheet, _ = cv2.projectPoints(np.column_stack([extent, np.zeros(4)]), rvec, tvec, k, dist)
    cv2.fillPoly(canvas, [np.round((sheet.reshape(-1, 2) * ss + (ss - 1) / 2) * 16).astype(np.int32)], 230.0, shift=4)
    ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    for i in range(rows):
        for j in range(cols):
            c = np.array([(2 * j + i % 2) * spacing, i * spacing])
            pts = np.column_stack([c[0] + radius_fraction * spacing * np.cos(ang),
                                   c[1] + radius_fraction * spacing * np.sin(ang), np.zeros(64)])
            px, _ = cv2.projectPoints(pts, rvec, tvec, k, dist)
            cv2.fillPoly(canvas, [np.round((px.reshape(-1, 2) * ss + (ss - 1) / 2) * 16).astype(np.int32)], 20.0, shift=4)
    image = cv2.resize(canvas, (w, h), interpolation=cv2.INTER_AREA)
    return np.clip(image + np.random.default_rng(1).normal(0, 1.5, image.shape), 0, 255).astype(np.uint8)
