"""Camera model: projection against cv2.projectPoints, poses, the in-view check."""

import cv2
import numpy as np
import pytest

from testbed.camera.model import CameraModel, ViewError, focal_from_diagonal_fov, overhead_pose
from testbed.camera.synthetic import camera_from_settings


def _cv2_project(model, pts):
    out, _ = cv2.projectPoints(pts.astype(np.float64), model.rvec, model.tvec, model.camera_matrix,
                               model.distortion)
    return out.reshape(-1, 2)


@pytest.mark.parametrize("tilt, yaw, dist", [
    (0.0, 0.0, (-0.04, 0.02, 0.0005, -0.0003, 0.0)),
    (12.0, 30.0, (0.1, -0.25, 0.002, 0.001, 0.1)),
    (-20.0, -90.0, (0.0, 0.0, 0.0, 0.0, 0.0)),
])
def test_projection_agrees_with_opencv(tilt, yaw, dist):
    model = CameraModel.c525(height=1.6, tilt_deg=tilt, yaw_deg=yaw, distortion=dist)
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-0.5, 0.5, 500), rng.uniform(-0.5, 0.5, 500), rng.uniform(0, 0.1, 500)])
    np.testing.assert_allclose(model.project(pts), _cv2_project(model, pts), atol=1e-9)


def test_overhead_pose_orientation():
    """Straight down: arena +x is image right, arena +y is image up, centre on the principal point."""
    model = CameraModel.c525(height=1.5)
    px = model.project(np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]]))
    assert np.allclose(px[0], [639.5, 359.5])
    assert px[1, 0] > px[0, 0] + 50 and abs(px[1, 1] - px[0, 1]) < 1
    assert px[2, 1] < px[0, 1] - 50 and abs(px[2, 0] - px[0, 0]) < 1
    np.testing.assert_allclose(model.centre, [0.0, 0.0, 1.5], atol=1e-12)


def test_yaw_turns_the_image_counter_clockwise():
    model = CameraModel.c525(height=1.5, yaw_deg=90.0)
    px = model.project(np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]))
    # The arena's +x now points up in the image.
    assert px[1, 1] < px[0, 1] - 50 and abs(px[1, 0] - px[0, 0]) < 0.01


def test_tilted_camera_looks_at_target():
    rvec, tvec = overhead_pose(1.4, tilt_deg=25.0, target=(0.1, -0.05))
    model = CameraModel.c525(height=1.4, tilt_deg=25.0, target=(0.1, -0.05))
    assert np.allclose(model.project(np.array([[0.1, -0.05, 0.0]])), [[639.5, 359.5]], atol=1e-9)
    assert model.centre[2] == pytest.approx(1.4)
    assert model.centre[1] == pytest.approx(-0.05 - 1.4 * np.tan(np.radians(25.0)))


def test_c525_focal_length_from_field_of_view():
    f = focal_from_diagonal_fov(1280, 720, 69.0)
    assert 1060 < f < 1080
    # Half the diagonal at the corner ray makes the field-of-view angle.
    assert np.degrees(2 * np.arctan(np.hypot(640, 360) / f)) == pytest.approx(69.0)


def test_pixel_to_plane_inverts_projection():
    model = CameraModel.c525(height=1.55, tilt_deg=10.0, yaw_deg=5.0)
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-0.5, 0.5, 200), rng.uniform(-0.5, 0.5, 200), np.full(200, 0.053)])
    back = model.pixel_to_plane(model.project(pts), 0.053)
    np.testing.assert_allclose(back, pts, atol=1e-9)


def test_default_camera_sees_arena_and_landmarks():
    camera = camera_from_settings({})
    camera.check_view()  # raises if not
    assert camera.model.width == 1280 and camera.model.height == 720


def test_camera_too_low_is_rejected_with_the_height_that_works():
    with pytest.raises(ViewError) as info:
        camera_from_settings({"height_above_floor": 1.2})
    message = str(info.value)
    assert "arena floor" in message and "outside the 1280x720 image" in message
    needed = float(message.split("at least ")[1].split(" m")[0])
    assert 1.2 < needed < 1.5
    camera_from_settings({"height_above_floor": needed + 0.002})  # the suggestion is enough


def test_landmark_out_of_view_is_named():
    with pytest.raises(ViewError, match="landmark 5"):
        camera_from_settings({"landmarks": [{"id": 5, "x": 0.9, "y": 0.0}]})


def test_strict_check_includes_robot_tops_at_the_walls():
    camera_from_settings({"height_above_floor": 1.5})
    with pytest.raises(ViewError, match="robot tops"):
        camera_from_settings({"height_above_floor": 1.5, "check_view": "strict"})
    camera_from_settings({"height_above_floor": 1.56, "check_view": "strict"})


def test_points_behind_camera_are_rejected():
    model = CameraModel.c525(height=0.3, tilt_deg=70.0)
    with pytest.raises(ViewError, match="behind the camera|outside"):
        model.check_view(np.array([[0.0, -5.0, 0.0]]), "test point")


def test_strong_distortion_fold_back_is_rejected():
    model = CameraModel.c525(height=1.5, distortion=(-0.9, 0.0, 0.0, 0.0, 0.0), focal_px=400.0)
    # At r^2 > 1/2.7 the polynomial turns back and far points would land inside the image.
    with pytest.raises(ViewError, match="distortion"):
        model.check_view(np.array([[1.5, 0.0, 0.0]]), "far point")


def test_unknown_setting_is_named():
    from testbed.errors import ConfigurationError
    with pytest.raises(ConfigurationError, match="heigth"):
        camera_from_settings({"heigth": 1.5})
    with pytest.raises(ConfigurationError, match="distortion"):
        camera_from_settings({"distortion": [0.1, 0.2]})
