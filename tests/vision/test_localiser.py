import numpy as np
import pytest

from testbed.vision import benchset
from testbed.vision.localiser import Localiser
from . import render


def _score(localiser, frames):
    score = benchset.Score()
    for frame, truth in frames:
        score.add(localiser.locate(frame), truth)
    return score.summary()


def test_poses_match_ground_truth_on_generated_frames(bench_calibration, bench_frames):
    s = _score(Localiser(bench_calibration, tracking=False), bench_frames)
    assert s["visible"] > 50
    assert s["detected"] == s["visible"]
    assert s["id_errors"] == 0 and s["false_detections"] == 0
    assert s["position_rms_mm"] < 0.5 and s["position_max_mm"] < 2.0
    assert s["heading_rms_deg"] < 0.5


def test_detections_carry_exposure_time_and_shapes(bench_calibration, bench_frames):
    frame, truth = bench_frames[0]
    d = Localiser(bench_calibration).locate(frame)
    assert d.t_exposure == frame.t_exposure and d.frame_index == frame.index
    n = len(truth.ids)
    assert d.poses.shape == (n, 3) and d.ids.shape == (n,) and d.confidence.shape == (n,)
    assert list(d.ids) == sorted(truth.ids)
    assert np.all((d.confidence > 0.5) & (d.confidence <= 1.0))
    assert sorted(d.landmark_ids) == [0, 1, 2, 3, 4, 5]


def test_bias_correction_is_measurably_better_on_a_tilted_camera(bench_calibration, bench_frames):
    corrected = _score(Localiser(bench_calibration, tracking=False), bench_frames[:6])
    plain = _score(Localiser(bench_calibration, tracking=False, bias_correction=False), bench_frames[:6])
    assert plain["detected"] == corrected["detected"]
    assert plain["position_rms_mm"] > 1.5 * corrected["position_rms_mm"]


def test_parallax_of_the_raised_marker_is_corrected(bench_calibration, bench_frames):
    # Pretending the markers lie on the floor moves them by centimetres away from the camera.
    wrong = _score(Localiser(bench_calibration, tracking=False, marker_height=0.0), bench_frames[:4])
    right = _score(Localiser(bench_calibration, tracking=False), bench_frames[:4])
    assert right["position_rms_mm"] < 0.5
    assert wrong["position_rms_mm"] > 10.0


def test_independent_renderer_agrees():
    cam = render.camera(tilt_deg=25.0)
    k, dist, rvec, tvec, (w, h) = cam
    import cv2

    rot, _ = cv2.Rodrigues(rvec)
    from testbed.vision.calibration import Calibration

    calib = Calibration(w, h, k, dist, np.linalg.inv(k @ np.column_stack([rot[:, 0], rot[:, 1], tvec])))
    robots = [(3, 0.1, 0.2, 0.5), (7, -0.3, -0.35, 2.0), (12, 0.3, 0.25, -1.0), (19, -0.25, 0.3, 3.0)]
    image = render.render(cam, robots, [(0, -0.42, -0.42), (1, 0.42, -0.42)], light=0.3, body=76, noise=3)
    d = Localiser(calib).locate(image)
    assert list(d.ids) == [3, 7, 12, 19]
    truth = np.array([r[1:] for r in robots])
    assert np.abs(d.poses[:, :2] - truth[:, :2]).max() < 0.5e-3
    heading_error = np.angle(np.exp(1j * (d.poses[:, 2] - truth[:, 2])))
    assert np.abs(heading_error).max() < np.radians(0.5)
    assert sorted(d.landmark_ids) == [0, 1]


def test_tracking_keeps_ids_over_a_moving_sequence(bench_camera, bench_calibration):
    rng = np.random.default_rng(3)
    start = benchset.random_poses(rng, 6, np.array([[lm.x, lm.y] for lm in bench_camera.scene.landmarks]))
    ids = np.array([2, 4, 6, 9, 11, 15])
    velocity = np.column_stack([0.1 * np.cos(start[:, 2]), 0.1 * np.sin(start[:, 2]), np.full(6, 0.8)])
    loc = Localiser(bench_calibration, full_search_interval=10)
    previous = None
    tracked_frames = 0
    for k in range(25):
        t = k / 30
        poses = start + velocity * (t - 0.25) * np.array([0.3, 0.3, 1.0])  # small moves, stay in arena
        frame, truth = bench_camera.snapshot(poses, ids, t=t, index=k)
        d = loc.locate(frame)
        assert list(d.ids) == sorted(ids)
        order = np.argsort(truth.ids)
        assert np.abs(d.poses[:, :2] - truth.poses[order, :2]).max() < 1e-3
        if previous is not None:
            assert np.abs(d.poses[:, :2] - previous[:, :2]).max() < 0.01  # no swaps
        previous = d.poses
        tracked_frames += not d.full_search
    assert tracked_frames >= 18  # windows were used, with a full search every 10th frame


def test_lost_marker_triggers_full_search_and_new_marker_is_found(bench_camera, bench_calibration):
    loc = Localiser(bench_calibration, full_search_interval=100)
    a = np.array([[0.1, 0.1, 0.0], [-0.2, 0.1, 1.0]])
    f1, _ = bench_camera.snapshot(a, [1, 2], t=0.0, index=0)
    f2, _ = bench_camera.snapshot(a, [1, 2], t=0.03, index=1)
    jumped = a.copy()
    jumped[0, :2] = [0.3, -0.2]  # far beyond any tracking window
    f3, _ = bench_camera.snapshot(jumped, [1, 2], t=0.06, index=2)
    assert loc.locate(f1).full_search
    assert not loc.locate(f2).full_search
    d3 = loc.locate(f3)
    assert d3.full_search and list(d3.ids) == [1, 2]
    assert np.allclose(d3.pose_of(1)[:2], [0.3, -0.2], atol=1e-3)


def test_no_calibration_gives_pixels(bench_frames):
    frame, truth = bench_frames[1]
    d = Localiser(None).locate(frame)
    assert not d.in_arena_frame
    order = np.argsort(truth.ids)
    assert list(d.ids) == sorted(truth.ids)
    assert np.abs(d.poses[:, :2] - truth.marker_centres_px[order]).max() < 1.0


def test_image_size_mismatch_is_explained(bench_calibration):
    from testbed.vision.calibration import CalibrationError

    with pytest.raises(CalibrationError, match="calibrate this camera mode"):
        Localiser(bench_calibration).locate(np.zeros((480, 640), np.uint8))


def test_known_robot_ids_skip_the_threshold_search_only_when_all_are_found(bench_calibration, bench_frames,
                                                                          monkeypatch):
    from testbed.vision import detector

    calls = {"centres": 0, "threshold": 0}
    real_centres, real_threshold = detector.find_bright_centres, detector.find_candidates

    def centres(*a, **k):
        calls["centres"] += 1
        return real_centres(*a, **k)

    def threshold(*a, **k):
        calls["threshold"] += 1
        return real_threshold(*a, **k)

    monkeypatch.setattr(detector, "find_bright_centres", centres)
    monkeypatch.setattr(detector, "find_candidates", threshold)
    frame, truth = bench_frames[0]
    plain = Localiser(bench_calibration, tracking=False).locate(frame)
    assert calls == {"centres": 1, "threshold": 1} and sorted(plain.ids) == sorted(truth.ids)
    known = Localiser(bench_calibration, tracking=False, robot_ids=truth.ids)
    first = known.locate(frame)  # (the landmarks are read: both searches)
    assert calls == {"centres": 2, "threshold": 2}
    again = known.locate(frame)
    assert calls == {"centres": 3, "threshold": 2}  # every robot found from its white centre
    for found in (first, again):
        assert list(found.ids) == list(plain.ids) and np.array_equal(found.poses, plain.poses)
    absent = max(truth.ids) + 1
    more = Localiser(bench_calibration, tracking=False, robot_ids=list(truth.ids) + [absent])
    more.locate(frame)
    calls.update(centres=0, threshold=0)
    found = more.locate(frame)
    # (a robot still missing: the threshold's candidates by the open set's test, then everything
    # again judged by the arena's codes)
    assert calls == {"centres": 2, "threshold": 1} and list(found.ids) == list(plain.ids)
