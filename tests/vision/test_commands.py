import json
import os

import cv2
import numpy as np
import pytest

from testbed.cli import main
from testbed.vision import benchset


def test_calibrate_synthetic_then_locate_json(tmp_path, capsys):
    out = tmp_path / "syn.json"
    assert main(["calibrate", "--synthetic", "--set", "tilt_deg=12", "--set", "height_above_floor=1.6", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "RMS error" in text and (tmp_path / "syn.yaml").exists()
    camera = benchset.bench_camera(settings={"tilt_deg": 12.0, "yaw_deg": 0.0, "height_above_floor": 1.6,
                                             "landmarks": "corners"})
    frame, truth = camera.snapshot(np.array([[0.1, -0.2, 0.5], [-0.25, 0.2, -2.0]]), [4, 9])
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), frame.image)
    assert main(["locate", str(image), "--calib", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    robots = {r["id"]: r for r in data["robots"]}
    assert sorted(robots) == [4, 9]
    assert abs(robots[4]["x"] - 0.1) < 1e-3 and abs(robots[4]["y"] + 0.2) < 1e-3
    assert main(["locate", str(image), "--calib", str(out)]) == 0
    assert "2 robot(s)" in capsys.readouterr().out


ROWS_OF_THREE = [[0, 0.45, 0.45], [1, -0.45, 0.45], [2, -0.45, -0.45], [3, 0.45, -0.45], [4, 0.0, 0.45],
                 [5, 0.0, -0.45]]


def test_calibrate_prints_the_expected_error_bound_or_says_it_is_unchecked(tmp_path, capsys):
    out = tmp_path / "six.json"
    assert main(["calibrate", "--synthetic", "--set", "tilt_deg=12", "--set", "height_above_floor=1.6",
                 "--set", "landmarks=" + json.dumps(ROWS_OF_THREE),
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    stored = json.loads(out.read_text())
    # six landmarks: an expected error, and its 95 % bound with 4 degrees of freedom
    assert stored["error_bound_95_mm"] == pytest.approx(stored["expected_error_mm"] * np.sqrt(4 / 0.71072), rel=1e-4)
    assert f"at most {stored['error_bound_95_mm']:.3f} mm at 95 % confidence (4 degrees of freedom" in text
    # five: the fit follows the shorter row's two wherever they are, and says so
    five = [lm for lm in ROWS_OF_THREE if lm[0] != 4]
    assert main(["calibrate", "--synthetic", "--set", "tilt_deg=12", "--set", "height_above_floor=1.6",
                 "--set", "landmarks=" + json.dumps(five),
                 "--out", str(tmp_path / "five.json")]) == 0
    text = capsys.readouterr().out
    stored = json.loads((tmp_path / "five.json").read_text())
    assert stored["expected_error_mm"] is None and stored["error_bound_95_mm"] is None
    assert "without one of landmarks [0, 1] no four of the others are in general position" in text
    assert "95 % confidence" not in text


def test_calibrate_refusal_is_an_error_message(tmp_path, capsys):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((720, 1280), 150, np.uint8))
    layout = tmp_path / "layout.json"
    layout.write_text(json.dumps({"landmarks": [{"id": i, "x": x, "y": y} for i, (x, y) in
                                                enumerate([(0.45, 0.45), (-0.45, 0.45), (-0.45, -0.45), (0.45, -0.45)])]}))
    code = main(["calibrate", "--image", str(blank), "--landmarks", str(layout), "--out", str(tmp_path / "c.json")])
    assert code == 2
    err = capsys.readouterr().err
    assert "found no landmark, need at least 4" in err
    assert not (tmp_path / "c.json").exists()


def test_locate_missing_file_is_explained(capsys):
    assert main(["locate", "/nonexistent/frame.png"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_locate_with_the_arenas_robot_ids(tmp_path, capsys):
    # a blurred 640x480 marker (tests/vision/test_dim_blurred_code_markers.py) whose code leads
    # the runner-up of every code too little and enough among its arena's: found with --robot-ids
    from testbed.vision.calibration import save_calibration
    from tests.vision.test_small_blurred_markers import _calibration

    with np.load(os.path.join(os.path.dirname(__file__), "data", "arena_judged_markers.npz")) as data:
        c = {key.rsplit("_", 1)[0]: data[key] for key in data.files if key.rsplit("_", 1)[1] == "3"}
    # the crop in the corner of a 640x480 frame of the whole frame's paper white (its light sets the
    # thresholds; a crop's own white is another), with the crop's camera
    frame = np.full((480, 640), int(c["white"]), np.uint8)
    frame[:120, :120] = c["image"]
    calib = tmp_path / "frame.json"
    save_calibration(_calibration({**c, "image": frame}), str(calib))
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), frame)
    arena = ",".join(str(int(i)) for i in c["ids"])
    robot = int(c["robot_id"])
    assert main(["locate", str(image), "--calib", str(calib), "--json"]) == 0
    assert robot not in [r["id"] for r in json.loads(capsys.readouterr().out)["robots"]]
    assert main(["locate", str(image), "--calib", str(calib), "--json", "--robot-ids", arena]) == 0
    robots = {r["id"]: r for r in json.loads(capsys.readouterr().out)["robots"]}
    assert robot in robots
    assert np.hypot(robots[robot]["x"] - c["pose"][0], robots[robot]["y"] - c["pose"][1]) < 1e-3
    assert main(["locate", str(image), "--calib", str(calib), "--robot-ids", "3-x"]) == 2
    assert "--robot-ids '3-x'" in capsys.readouterr().err


def test_locate_robot_ids_refused_where_they_would_do_nothing(tmp_path, capsys):
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), np.full((48, 64), 200, np.uint8))
    assert main(["locate", str(image), "--robot-ids", "1-4"]) == 2
    assert "--robot-ids needs --calib" in capsys.readouterr().err
    assert main(["locate", str(image), "--calib", "x.json", "--robot-ids", " "]) == 2
    assert "--robot-ids is empty" in capsys.readouterr().err
    assert main(["locate", "--camera", "0", "--calib", "x.json", "--robot-ids", "1-4"]) == 2
    assert "--robot-ids goes with an image" in capsys.readouterr().err


def test_a_localisers_arena_can_change():
    # the compiled measurer holds the arena it was built with: a new robot_ids builds another
    from testbed.vision.localiser import Localiser
    from tests.vision.test_small_blurred_markers import _calibration

    with np.load(os.path.join(os.path.dirname(__file__), "data", "arena_judged_markers.npz")) as data:
        c = {key.rsplit("_", 1)[0]: data[key] for key in data.files if key.rsplit("_", 1)[1] == "3"}
    frame = np.full((480, 640), int(c["white"]), np.uint8)
    frame[:120, :120] = c["image"]
    loc = Localiser(_calibration({**c, "image": frame}), tracking=False)
    robot = int(c["robot_id"])
    assert robot not in loc.locate(frame).ids
    loc.robot_ids = frozenset(int(i) for i in c["ids"])
    assert robot in loc.locate(frame).ids


def test_calibrate_keeps_the_cameras_gamma(tmp_path, capsys):
    # the synthetic camera's own, a frame file's sRGB by default, or --gamma; a gamma no camera
    # has is refused before anything is written
    out = tmp_path / "syn.json"
    assert main(["calibrate", "--synthetic", "--set", "gamma=2.2", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["gamma"] == 2.2 and "camera gamma 2.2 (--gamma to change)" in capsys.readouterr().out
    assert main(["calibrate", "--synthetic", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["gamma"] == 1.0
    camera = benchset.bench_camera(settings={"tilt_deg": 0.0, "yaw_deg": 0.0})
    frame, _ = camera.snapshot(np.zeros((0, 3)), [])
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), frame.image)
    layout = tmp_path / "layout.json"
    layout.write_text(json.dumps({"landmarks": [{"id": lm.landmark_id, "x": lm.x, "y": lm.y}
                                                for lm in camera.scene.landmarks]}))
    k = tmp_path / "k.json"
    assert main(["calibrate", "--synthetic", "--set", "tilt_deg=0", "--set", "yaw_deg=0", "--out", str(k)]) == 0
    for extra, gamma in (([], 2.2), (["--gamma", "1"], 1.0)):
        assert main(["calibrate", "--image", str(image), "--landmarks", str(layout), "--intrinsics", str(k),
                     "--out", str(out)] + extra) == 0
        assert json.loads(out.read_text())["gamma"] == gamma
    assert "(--gamma to change)" not in capsys.readouterr().out.splitlines()[-2]
    # a layout that `testbed snapshot` wrote gives its camera's gamma to its frame, not to a live camera
    snapshot = json.loads(layout.read_text())
    snapshot["camera"] = {"model": camera.model.to_dict(), "effects": {"gamma": 1.7}, "marker_height": 0.053}
    layout.write_text(json.dumps(snapshot))
    assert main(["calibrate", "--image", str(image), "--landmarks", str(layout), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["gamma"] == 1.7
    snapshot["camera"]["effects"]["gamma"] = "bright"
    layout.write_text(json.dumps(snapshot))
    assert main(["calibrate", "--image", str(image), "--landmarks", str(layout), "--out", str(out)]) == 2
    assert "'bright', not a number" in capsys.readouterr().err
    os.remove(out)
    assert main(["calibrate", "--image", str(image), "--landmarks", str(layout), "--intrinsics", str(k),
                 "--out", str(out), "--gamma", "0"]) == 2
    assert "--gamma 0" in capsys.readouterr().err and not out.exists()
