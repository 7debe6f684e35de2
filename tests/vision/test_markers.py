import itertools

import cv2
import numpy as np
import pytest

from testbed.errors import ConfigurationError
from testbed.vision import markers as m


def _raster(shapes, size_m, px=600):
    """Draw shapes top-down at px pixels over size_m metres; returns (image float, scale)."""
    scale = px / size_m
    image = np.zeros((px, px), np.float32)
    for polygon, reflectance in shapes:
        pts = np.round((polygon * [1, -1]) * scale * 16 + px / 2 * 16).astype(np.int32)
        cv2.fillPoly(image, [pts], float(reflectance), lineType=cv2.LINE_AA, shift=4)
    return image, scale


def _read_bits(image, scale, geometry):
    radius = 0.5 * (geometry.code_inner + geometry.code_outer)
    angles = (np.arange(m.CODE_BITS) + 0.5) * 2 * np.pi / m.CODE_BITS
    c = image.shape[0] / 2
    cols = np.round(c + radius * np.cos(angles) * scale).astype(int)
    rows = np.round(c - radius * np.sin(angles) * scale).astype(int)
    return image[rows, cols] > 0.5


def test_codes_are_far_apart_under_rotation():
    table = np.vstack([m.robot_code_table(), m.landmark_code_table()])
    assert len(m.ROBOT_IDS) >= 16
    for a, b in itertools.combinations(table, 2):
        assert m.rotational_distance(a, b) >= 3
    for code in table:
        own = min(np.count_nonzero(np.roll(code, k) != code) for k in range(1, m.CODE_BITS))
        assert own >= 3  # heading never ambiguous


@pytest.mark.parametrize("marker_id", list(m.ROBOT_IDS))
def test_robot_shapes_draw_their_code(marker_id):
    image, scale = _raster(m.robot_marker_shapes(marker_id), m.ROBOT_MARKER_DIAMETER)
    np.testing.assert_array_equal(_read_bits(image, scale, m.ROBOT_GEOMETRY), m.robot_marker_code(marker_id))
    c = image.shape[0] // 2
    assert image[c, c] > 0.5  # white centre
    assert m.ROBOT_MARKER_DIAMETER <= 0.060


@pytest.mark.parametrize("landmark_id", list(m.LANDMARK_IDS))
def test_landmark_shapes_draw_code_and_dot(landmark_id):
    image, scale = _raster(m.landmark_shapes(landmark_id), m.LANDMARK_DIAMETER)
    np.testing.assert_array_equal(_read_bits(image, scale, m.LANDMARK_GEOMETRY), m.landmark_code(landmark_id))
    c = image.shape[0] // 2
    assert image[c, c] < 0.5  # black dot where a robot marker is white


def test_shapes_follow_contract():
    for polygon, reflectance in m.robot_marker_shapes(3) + m.landmark_shapes(2):
        assert polygon.ndim == 2 and polygon.shape[1] == 2 and polygon.dtype == float
        assert 0.0 <= reflectance <= 1.0
    circle = m.robot_marker_shapes(0)[0][0]
    assert len(circle) >= 96
    assert np.allclose(np.hypot(*circle.T), m.ROBOT_MARKER_DIAMETER / 2)


def test_bad_id_names_the_range():
    with pytest.raises(ConfigurationError, match="from 0 to"):
        m.robot_marker_shapes(len(m.ROBOT_IDS))
    with pytest.raises(ConfigurationError):
        m.landmark_shapes(-1)
