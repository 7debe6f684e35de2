"""`testbed snapshot` and `testbed patterns` from the command line."""

import json

import cv2
import numpy as np
import pytest

from testbed.cli import main


def test_snapshot_of_a_shipped_scenario(tmp_path, capsys):
    out = tmp_path / "frame.png"
    assert main(["snapshot", "paper-static", "--out", str(out)]) == 0
    image = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert image.shape == (720, 1280)
    record = json.loads(out.with_suffix(".json").read_text())
    robots = record["truth"]["robots"]
    assert len(robots) == 4 and all(r["in_view"] for r in robots)
    assert [lm["id"] for lm in record["truth"]["landmarks"]] == [0, 1, 2, 3]
    # The ground truth centre is where the marker's white centre is drawn.
    for r in robots:
        u, v = np.round(r["marker_centre_px"]).astype(int)
        assert image[v, u] > 150
    assert record["camera"]["model"]["width"] == 1280
    # The top-level landmark list is a layout `testbed calibrate --landmarks` reads.
    from testbed.vision.calibrate import load_layout
    layout = load_layout(str(out.with_suffix(".json")))
    assert layout == {lm["id"]: tuple(lm["pose"][:2]) for lm in record["truth"]["landmarks"]}


def test_snapshot_of_a_camera_file_with_overrides(tmp_path):
    setup = tmp_path / "two.toml"
    setup.write_text('seed = 4\n[camera]\nheight_above_floor = 1.6\n'
                     '[[robots]]\nid = 3\npose = [0.1, 0.2, 0.5]\n[[robots]]\nid = 9\npose = [-0.2, -0.1, 3.0]\n')
    out = tmp_path / "two.png"
    assert main(["snapshot", str(setup), "--out", str(out), "--set", "colour=true", "--ideal"]) == 0
    image = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert image.shape == (720, 1280, 3)
    record = json.loads(out.with_suffix(".json").read_text())
    assert [r["id"] for r in record["truth"]["robots"]] == [3, 9]
    assert record["camera"]["model"]["centre_m"][2] == 1.6


def test_snapshot_errors_are_clear(tmp_path, capsys):
    assert main(["snapshot", "paper-static", "--out", str(tmp_path / "f.png"), "--set", "hieght=2"]) == 2
    assert "unknown camera setting(s) ['hieght']" in capsys.readouterr().err
    assert main(["snapshot", "paper-static", "--out", str(tmp_path / "missing" / "f.png")]) == 2
    assert "does not exist" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[[robots]]\nid = 1\n")
    assert main(["snapshot", str(bad), "--out", str(tmp_path / "f.png")]) == 2
    assert "pose" in capsys.readouterr().err
    # A wrong image name is refused before the scenario is even read.
    assert main(["snapshot", "no-such-scenario", "--out", str(tmp_path / "f.txt")]) == 2
    assert "ending in .png" in capsys.readouterr().err
    assert not (tmp_path / "f.txt").exists()


def test_patterns_command_writes_the_sheets(tmp_path, capsys):
    assert main(["patterns", "--out", str(tmp_path), "--png", "--dpi", "100"]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert {"robot-markers.pdf", "landmarks.pdf", "circle-grid.pdf", "circle-grid.svg", "circle-grid.png"} <= names


def test_every_shipped_scenario_gives_a_camera():
    from testbed.camera.commands import scenario_camera_settings
    from testbed.camera.synthetic import camera_from_settings
    from testbed.loop.scenario import load_scenario, shipped_scenarios

    # cameras built once per distinct settings (9 scenarios share paper-static's): the same settings
    # build the same camera, and each scenario's own camera spec is still checked against it
    built = {}
    for name in shipped_scenarios():
        scenario = load_scenario(name)
        for k, spec in enumerate(scenario.cameras, start=1):
            settings = scenario_camera_settings(scenario, k)
            key = repr(sorted(settings.items()))
            if key not in built:
                built[key] = camera_from_settings(settings)
            camera = built[key]
            assert camera.timing.fps == spec.fps
            # (a camera turned about its axis, yaw_deg, has its centre through a rotation: rounding)
            assert camera.model.centre[2] == pytest.approx(spec.height_above_floor, abs=1e-12)
            assert camera.model.centre[:2] == pytest.approx([spec.x, spec.y], abs=1e-12)
