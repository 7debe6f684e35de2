import json

import cv2
import numpy as np
import pytest

from testbed.errors import ConfigurationError
from testbed.vision import benchset, calibrate
from testbed.vision.calibration import CalibrationError, load_calibration, save_calibration

from . import render

LAYOUT6 = {lm["id"]: (lm["x"], lm["y"]) for lm in benchset.BENCH_CAMERA["landmarks"]}


@pytest.fixture(scope="module")
def landmark_frame(bench_camera):
    frame, _ = bench_camera.snapshot([], [], t=0.0)
    return frame.image


def _fit(image, layout, model, **kw):
    return calibrate.calibrate_floor(image, layout, model.camera_matrix, model.distortion, **kw)


def test_fit_recovers_camera_and_reports_small_errors(landmark_frame, bench_camera):
    calib = _fit(landmark_frame, LAYOUT6, bench_camera.model)
    assert len(calib.landmarks) == 6
    assert calib.rms_error_mm < 0.2
    assert all(lm.error_mm < 0.5 for lm in calib.landmarks)
    assert np.allclose(calib.camera_centre(), bench_camera.model.centre, atol=3e-3)


def test_fewer_than_four_landmarks_refused(landmark_frame, bench_camera):
    image = landmark_frame.copy()
    model = bench_camera.model
    for lid in (0, 1, 4):  # cover three landmarks with floor-grey paper
        u, v = model.project(np.array([[*LAYOUT6[lid], 0.0]]))[0]
        cv2.circle(image, (int(u), int(v)), 45, 150, -1)
    with pytest.raises(CalibrationError, match="need at least 4"):
        _fit(image, LAYOUT6, model)


def test_collinear_landmarks_refused(bench_camera):
    camera = benchset.bench_camera(settings={"landmarks": [
        {"id": i, "x": -0.42 + 0.28 * i, "y": 0.05 + 0.001 * i} for i in range(4)]})
    frame, _ = camera.snapshot([], [], t=0.0)
    layout = {lm.landmark_id: (lm.x, lm.y) for lm in camera.scene.landmarks}
    with pytest.raises(CalibrationError, match="collinear"):
        _fit(frame.image, layout, camera.model)


def test_duplicate_landmark_refused(bench_camera):
    camera = benchset.bench_camera(settings={"landmarks": [
        {"id": 0, "x": 0.45, "y": 0.45}, {"id": 1, "x": -0.45, "y": 0.45}, {"id": 2, "x": -0.45, "y": -0.45},
        {"id": 3, "x": 0.45, "y": -0.45}]})
    frame, _ = camera.snapshot([], [], t=0.0)
    image = frame.image.copy()
    # paste landmark 0 a second time in the middle of the arena
    u, v = camera.model.project(np.array([[0.45, 0.45, 0.0]]))[0].astype(int)
    patch = image[v - 40:v + 40, u - 40:u + 40].copy()
    c = camera.model.project(np.array([[0.0, 0.0, 0.0]]))[0].astype(int)
    image[c[1] - 40:c[1] + 40, c[0] - 40:c[0] + 40] = patch
    layout = {lm.landmark_id: (lm.x, lm.y) for lm in camera.scene.landmarks}
    with pytest.raises(CalibrationError, match="more than once"):
        _fit(image, layout, camera.model)


def test_unknown_landmark_refused(landmark_frame, bench_camera):
    layout = {k: v for k, v in LAYOUT6.items() if k != 5}
    with pytest.raises(CalibrationError, match=r"\[5\] are in the image but not in the layout"):
        _fit(landmark_frame, layout, bench_camera.model)


def test_error_above_threshold_refused(landmark_frame, bench_camera):
    layout = dict(LAYOUT6)
    layout[4] = (0.012, 0.45)  # measured 12 mm off
    with pytest.raises(CalibrationError, match="mm from where the layout puts it") as refused:
        _fit(landmark_frame, layout, bench_camera.model, max_error_mm=3.0)
    assert "4" in str(refused.value).split("from where")[0]  # the misplaced one is named
    calib = _fit(landmark_frame, layout, bench_camera.model, max_error_mm=30.0)
    assert max(lm.error_mm for lm in calib.landmarks) > 3.0  # accepted, and the error is on record


def test_misplaced_landmark_off_the_lines_is_named(bench_camera):
    camera = benchset.bench_camera(settings={"landmarks": [
        {"id": 0, "x": 0.45, "y": 0.45}, {"id": 1, "x": -0.45, "y": 0.45}, {"id": 2, "x": -0.45, "y": -0.45},
        {"id": 3, "x": 0.45, "y": -0.45}, {"id": 4, "x": 0.1, "y": 0.2}, {"id": 5, "x": -0.2, "y": -0.1}]})
    frame, _ = camera.snapshot([], [], t=0.0)
    layout = {lm.landmark_id: (lm.x, lm.y) for lm in camera.scene.landmarks}
    layout[5] = (-0.2, -0.11)  # 10 mm off
    with pytest.raises(CalibrationError, match=r"^landmark 5 is 1\d\.\d mm from where the layout puts it"):
        _fit(frame.image, layout, camera.model)


def test_focal_length_estimated_without_intrinsics():
    # several noise draws: the estimate must hold for each, not for a lucky one
    for seed in range(4):
        camera = benchset.bench_camera(seed=seed, settings={"distortion": [0, 0, 0, 0, 0]})
        frame, _ = camera.snapshot([], [], t=0.0)
        calib = calibrate.calibrate_floor(frame.image, LAYOUT6)
        assert calib.intrinsics_source == "estimated"
        f_true = camera.model.camera_matrix[0, 0]
        assert abs(calib.camera_matrix[0, 0] - f_true) < 0.01 * f_true
        assert np.allclose(calib.camera_centre(), camera.model.centre, atol=0.03)


def test_focal_length_refused_for_a_camera_looking_almost_straight_down():
    camera = benchset.bench_camera(settings={"distortion": [0, 0, 0, 0, 0], "tilt_deg": 1.0})
    frame, _ = camera.snapshot([], [], t=0.0)
    with pytest.raises(CalibrationError, match="the focal length cannot be estimated"):
        calibrate.calibrate_floor(frame.image, LAYOUT6)
    # with the focal length given the same view calibrates
    calib = calibrate.calibrate_floor(frame.image, LAYOUT6, focal_px=camera.model.camera_matrix[0, 0])
    assert calib.rms_error_mm < 0.5


@pytest.mark.parametrize("ext", [".json", ".yaml"])
def test_file_round_trip(tmp_path, landmark_frame, bench_camera, ext):
    calib = _fit(landmark_frame, LAYOUT6, bench_camera.model)
    path = str(tmp_path / f"cam{ext}")
    save_calibration(calib, path)
    back = load_calibration(path)
    assert np.allclose(back.camera_matrix, calib.camera_matrix)
    assert np.allclose(back.distortion, calib.distortion)
    assert np.allclose(back.image_to_floor, calib.image_to_floor)
    assert back.marker_height == pytest.approx(calib.marker_height)
    assert [lm.landmark_id for lm in back.landmarks] == [lm.landmark_id for lm in calib.landmarks]
    assert back.rms_error_mm == pytest.approx(calib.rms_error_mm)
    px = np.array([[100.0, 200.0], [900.0, 600.0]])
    assert np.allclose(back.pixels_to_plane(px, 0.05), calib.pixels_to_plane(px, 0.05))


@pytest.mark.parametrize("ext", [".json", ".yaml"])
def test_the_cameras_gamma_is_kept_and_checked(tmp_path, landmark_frame, bench_camera, ext):
    calib = _fit(landmark_frame, LAYOUT6, bench_camera.model, gamma=2.2)
    assert calib.gamma == 2.2
    path = str(tmp_path / f"cam{ext}")
    save_calibration(calib, path)
    assert load_calibration(path).gamma == pytest.approx(2.2)
    # a file written before the camera's gamma was kept reads as linear, as it was measured
    if ext == ".json":
        data = json.loads(open(path).read())
        del data["gamma"]
        open(path, "w").write(json.dumps(data))
        assert load_calibration(path).gamma == 1.0
    else:
        lines = open(path).read().splitlines(keepends=True)
        assert sum(line.startswith("gamma: 2.2") for line in lines) == 1
        open(path, "w").write("".join(line for line in lines if not line.startswith("gamma:")))
        assert load_calibration(path).gamma == 1.0
    calib.gamma = 9.0
    save_calibration(calib, path)
    with pytest.raises(CalibrationError, match="gamma 9 is outside"):
        load_calibration(path)


def test_yaml_is_readable_by_opencv(tmp_path, landmark_frame, bench_camera):
    calib = _fit(landmark_frame, LAYOUT6, bench_camera.model)
    path = str(tmp_path / "cam.yaml")
    save_calibration(calib, path)
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode("camera_matrix").mat(), calib.camera_matrix)
    assert np.allclose(fs.getNode("image_to_floor").mat(), calib.image_to_floor)
    fs.release()


def test_damaged_files_are_explained(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        load_calibration(str(bad))
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"hello": 1}))
    with pytest.raises(CalibrationError, match="not a testbed calibration"):
        load_calibration(str(other))
    with pytest.raises(CalibrationError, match="does not exist"):
        load_calibration(str(tmp_path / "missing.json"))


def test_layout_files(tmp_path):
    good = tmp_path / "layout.toml"
    good.write_text("[[landmarks]]\nid = 0\nx = 0.45\ny = 0.45\n[[landmarks]]\nid = 1\nx = -0.45\ny = 0.45\n")
    assert calibrate.load_layout(str(good)) == {0: (0.45, 0.45), 1: (-0.45, 0.45)}
    with pytest.raises(ConfigurationError, match="listed twice"):
        calibrate.parse_layout({"landmarks": [{"id": 0, "x": 0, "y": 0}, {"id": 0, "x": 1, "y": 0}]})
    with pytest.raises(ConfigurationError, match="does not exist"):
        calibrate.parse_layout({"landmarks": [{"id": 99, "x": 0, "y": 0}]})


def test_plane_homography_is_exact_at_marker_height(bench_camera):
    from .conftest import true_calibration

    calib = true_calibration(bench_camera.model)
    pts = np.array([[0.3, -0.2], [-0.4, 0.4], [0.0, 0.0]])
    for z in (0.0, 0.053, 0.2):
        px = bench_camera.model.project(np.column_stack([pts, np.full(3, z)]))
        assert np.allclose(calib.pixels_to_plane(px, z), pts, atol=1e-9)


def test_intrinsics_from_circle_grid_images():
    k = np.array([[900.0, 0, 639.5], [0, 900.0, 359.5], [0, 0, 1]])
    dist = np.array([-0.05, 0.03, 0.0, 0.0, 0.0])
    cols, rows, spacing = 4, 11, 0.02
    images = []
    rng = np.random.default_rng(0)
    for view in range(8):
        rvec = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3)]) + [np.pi, 0, 0]
        tvec = np.array([rng.uniform(-0.08, 0.02), rng.uniform(0.07, 0.13), rng.uniform(0.45, 0.6)])
        images.append(render.circle_grid(k, dist, rvec, tvec, (1280, 720), cols, rows, spacing))
    calib, rms = calibrate.calibrate_intrinsics(images, (cols, rows), spacing)
    assert rms < 0.3
    assert abs(calib.camera_matrix[0, 0] - 900) < 9
    assert abs(calib.distortion[0] - dist[0]) < 0.02
    assert calib.image_to_floor is None


def test_too_few_grid_images_refused():
    blank = np.full((720, 1280), 200, np.uint8)
    with pytest.raises(CalibrationError, match="found in 0 image"):
        calibrate.calibrate_intrinsics([blank] * 3, (4, 11), 0.02)


def test_three_landmarks_on_one_line_and_a_fourth_refused_with_where_to_add_one():
    # three along the far wall and one corner: not collinear as a set, but no four in general
    # position, so the homography is degenerate
    camera = benchset.bench_camera(settings={"landmarks": [
        {"id": 0, "x": 0.45, "y": 0.45}, {"id": 4, "x": 0.0, "y": 0.45}, {"id": 1, "x": -0.45, "y": 0.45},
        {"id": 3, "x": 0.45, "y": -0.45}]})
    frame, _ = camera.snapshot([], [], t=0.0)
    layout = {lm.landmark_id: (lm.x, lm.y) for lm in camera.scene.landmarks}
    with pytest.raises(CalibrationError, match=r"landmarks \[0, 1, 4\] lie nearly on one line") as refused:
        _fit(frame.image, layout, camera.model)
    assert "add a landmark away from that line" in str(refused.value)
    # with the missing corner in the layout but out of view, the message asks for it
    layout[2] = (-0.45, -0.45)
    with pytest.raises(CalibrationError, match=r"bring layout landmark\(s\) \[2\] into view"):
        _fit(frame.image, layout, camera.model)


def test_reported_error_covers_every_landmark(landmark_frame, bench_camera):
    layout = dict(LAYOUT6)
    layout[4] = (0.0025, 0.45)  # 2.5 mm off: under the threshold, so accepted
    calib = _fit(landmark_frame, layout, bench_camera.model, max_error_mm=3.0)
    errors = np.array([lm.error_mm for lm in calib.landmarks])
    assert all(lm.inlier for lm in calib.landmarks)  # a least-squares fit over all of them
    assert calib.rms_error_mm == pytest.approx(np.sqrt(np.mean(errors ** 2)))
    assert calib.rms_error_mm > 0.3  # the misplaced landmark shows in the reported error
    assert "predicted from the others" in calib.note


def test_distorting_lens_without_intrinsics_refused_plainly(landmark_frame):
    # the benchmark camera has the C525's barrel distortion: without intrinsics positions inside
    # the arena would be millimetres off, which the landmarks predicted from each other reveal
    with pytest.raises(CalibrationError, match=r"lens distorts.*--intrinsics"):
        calibrate.calibrate_floor(landmark_frame, LAYOUT6)


def _pinhole_view(f: float, tilt_deg: float, layout: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ideal pixels (L, 2), floor points (L, 2) and the pixels -> floor homography of a pinhole
    camera 1.5 m over the arena, tilted about x, looking at the landmarks of ``layout``."""
    import cv2

    floor = np.array(list(layout.values()), float)
    a = np.radians(tilt_deg)
    rotation = np.array([[1, 0, 0], [0, -np.cos(a), -np.sin(a)], [0, np.sin(a), -np.cos(a)]])
    centre = np.array([0.0, -1.5 * np.sin(a), 1.5 * np.cos(a)])
    k = np.array([[f, 0, 639.5], [0, f, 359.5], [0, 0, 1.0]])
    points = np.column_stack([floor, np.zeros(len(floor))])
    cam = (points - centre) @ rotation.T
    pixels = (cam[:, :2] / cam[:, 2:]) * f + k[:2, 2]
    homography, _ = cv2.findHomography(pixels, floor, 0)
    return pixels, floor, homography


def test_the_marker_plane_spread_of_an_estimated_focal_length_grows_with_a_misplaced_landmark():
    pixels, floor, homography = _pinhole_view(1000.0, 15.0, LAYOUT6)
    exact = calibrate.marker_plane_spread_mm(pixels, floor, homography, (639.5, 359.5), 0.053)
    assert exact < 0.01
    pixels[2] += (1.5, -1.0)  # one landmark's centre 1.8 px off
    import cv2

    bent, _ = cv2.findHomography(pixels, floor, 0)
    moved = calibrate.marker_plane_spread_mm(pixels, floor, bent, (639.5, 359.5), 0.053)
    assert moved > 20 * max(exact, 1e-4) and moved > 0.05


def _without_centre_dots(image, model, landmark_ids):
    """The frame with the centre dots of ``landmark_ids`` painted over in their white centre's
    grey: the dot test fails for them as under blur, while their codes still read."""
    from testbed.vision import markers

    image = image.copy()
    for lid in landmark_ids:
        x, y = LAYOUT6[lid]
        u, v = model.project(np.array([[x, y, 0.0]]))[0]
        edge = model.project(np.array([[x + markers.LANDMARK_GEOMETRY.dot, y, 0.0]]))[0]
        r = int(np.ceil(np.hypot(*(edge - (u, v))))) + 1
        white = int(np.percentile(image[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4], 95))
        cv2.circle(image, (int(round(u)), int(round(v))), r, white, -1)
    return image


def test_a_wall_of_three_and_one_more_give_the_pose_that_finds_the_rest(landmark_frame, bench_camera, monkeypatch):
    # only 2, 3, 5 (one wall) and 4 pass the dot test: no homography, but with the intrinsics a
    # camera pose (two mirror-image tilts, from P3P of the widest three) that says where 0 and 1
    # are, and the reading without the dot test there finds them
    model = bench_camera.model
    image = _without_centre_dots(landmark_frame, model, (0, 1))
    monkeypatch.setattr(calibrate, "_posed_landmarks", lambda gray, settings, raw, *a, **k: raw)
    with pytest.raises(CalibrationError, match=r"landmarks \[2, 3, 5\] lie nearly on one line"):
        _fit(image, LAYOUT6, model)
    monkeypatch.undo()
    calib = _fit(image, LAYOUT6, model)
    assert sorted(lm.landmark_id for lm in calib.landmarks) == [0, 1, 2, 3, 4, 5]
    assert calib.rms_error_mm < 0.2
    assert np.allclose(calib.camera_centre(), model.centre, atol=3e-3)


def test_the_poses_of_a_wall_of_three_and_one_more_hold_the_true_one(landmark_frame, bench_camera):
    from testbed.vision import detector
    from testbed.vision.localiser import detect_markers

    model = bench_camera.model
    gray = detector.to_gray(_without_centre_dots(landmark_frame, model, (0, 1)))
    raw = detect_markers(gray, detector.for_light(detector.DetectorSettings(), detector.white_level(gray)))
    found = np.flatnonzero(raw.kind == detector.LANDMARK)
    assert sorted(raw.ids[found].tolist()) == [2, 3, 4, 5]
    poses = calibrate._poses_of(raw, found, LAYOUT6, model.camera_matrix, model.distortion)
    centres = [(-cv2.Rodrigues(r)[0].T @ np.asarray(t).reshape(3)) for r, t in poses]
    # every pose puts the four back where they were found; one of them is the camera's
    assert min(np.linalg.norm(c - model.centre) for c in centres) < 5e-3
    assert len(poses) >= 2


def test_leave_one_out_skips_a_landmark_the_others_cannot_predict():
    # five of the two rows of three: without 0 or 1 (the short row) the rest are a row of three
    # and one more, which fix no homography; before, their "predictions" were 1e5 mm and more
    five = {i: LAYOUT6[i] for i in (0, 1, 2, 3, 5)}
    pixels, floor, _ = _pinhole_view(1000.0, 15.0, five)
    loo = calibrate.leave_one_out_errors_mm(pixels, floor)
    assert np.isnan(loo[:2]).all()
    assert np.isfinite(loo[2:]).all() and loo[2:].max() < 1e-3
    six = calibrate.leave_one_out_errors_mm(*_pinhole_view(1000.0, 15.0, LAYOUT6)[:2])
    assert np.isfinite(six).all() and six.max() < 1e-3


def test_a_five_landmark_note_names_the_landmarks_it_cannot_predict(landmark_frame, bench_camera):
    image = landmark_frame.copy()
    u, v = bench_camera.model.project(np.array([[*LAYOUT6[4], 0.0]]))[0]
    cv2.circle(image, (int(u), int(v)), 45, 150, -1)
    calib = _fit(image, LAYOUT6, bench_camera.model)
    assert sorted(lm.landmark_id for lm in calib.landmarks) == [0, 1, 2, 3, 5]
    assert "not [0, 1]: without one of them" in calib.note
    rms = float(calib.note.split("from the others: RMS ")[1].split(" mm")[0])
    assert rms < 0.5
    # the fit follows 0 and 1 wherever they are: no expected error, and no bound, is claimed
    assert sorted(calib.unchecked_landmarks) == [0, 1]
    assert np.isnan(calib.expected_error_mm) and np.isnan(calib.error_bound_mm)
    full = _fit(landmark_frame, LAYOUT6, bench_camera.model)
    assert full.unchecked_landmarks == [] and np.isfinite(full.expected_error_mm)


def test_the_error_bound_is_the_chi_square_bound_of_the_expected_error(landmark_frame, bench_camera):
    from testbed.vision.calibration import chi_square_quantile

    # dof 2: 1 - exp(-x / 2) = p in closed form; dof 4 and 8: the tables' 5 % points
    assert chi_square_quantile(0.05, 2) == pytest.approx(-2.0 * np.log(0.95), rel=1e-9)
    assert chi_square_quantile(0.05, 4) == pytest.approx(0.7107, abs=1e-4)
    assert chi_square_quantile(0.95, 8) == pytest.approx(15.507, abs=1e-3)
    with pytest.raises(ValueError):
        chi_square_quantile(0.05, 3)
    calib = _fit(landmark_frame, LAYOUT6, bench_camera.model)
    assert calib.error_bound_mm == pytest.approx(calib.expected_error_mm * np.sqrt(4 / 0.71072), rel=1e-4)
    assert calib.to_dict()["error_bound_95_mm"] == pytest.approx(calib.error_bound_mm)
