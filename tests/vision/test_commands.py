import json

import cv2
import numpy as np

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
