"""The recipes of the README and docs/ work as written, and the help texts say true things.

Every ``testbed ...`` line of a code block is parsed by the real command line (an option that
does not exist fails here); the ones a new user runs first, that need no hardware, are run."""

import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from testbed.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def documented_commands() -> list[tuple[str, str]]:
    """(file, command line) for every ``testbed ...`` line in the docs' code blocks, joined over
    backslash continuations, without the trailing comment."""
    found = []
    for path in DOCS:
        lines = path.read_text().split("\n")
        i = 0
        while i < len(lines):
            line = lines[i].strip()
            for part in line.split("&&"):
                part = part.strip()
                part = part[2:] if part.startswith("$ ") else part
                part = re.sub(r"^python3? -m testbed ", "testbed ", part)
                if not part.startswith("testbed ") or part.startswith("testbed/"):
                    continue
                while part.endswith("\\") and i + 1 < len(lines):
                    i += 1
                    part = part[:-1] + " " + lines[i].strip()
                found.append((path.name, part.split("  #")[0].split(" # ")[0].strip()))
            i += 1
    return found


COMMANDS = documented_commands()
#: Lines that elide required options ("--robot 1=/dev/rfcomm0 ... --robot 4=...") are shorthand,
#: not commands; every other line must parse.
WHOLE = [(w, c) for w, c in COMMANDS if " ... " not in f" {c} "]


def test_the_docs_have_recipes():
    names = {line.split()[1] for _, line in COMMANDS}
    assert {"emulate", "run", "snapshot", "calibrate", "locate", "emulator", "simulate"} <= names


@pytest.mark.parametrize("where, line", WHOLE, ids=[f"{w}:{c[:60]}" for w, c in WHOLE])
def test_every_documented_command_line_parses(where, line):
    line = re.sub(r"\[(--[^\]]*)\]", r"\1", line)  # optional parts written [--out DIR] are real options
    argv = [a for a in shlex.split(line)[1:] if a != "..."]  # "..." stands for repeated options
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit_:
        pytest.fail(f"{where}: `{line}` is refused by the command line (exit {exit_.code})")
    assert getattr(args, "func", None) is not None


def test_snapshot_then_calibrate_then_locate_as_docs_camera_md_says(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "calib").mkdir()
    for where, line in COMMANDS:
        if where == "camera.md" and ("paper-static" in line or "frame.json" in line):
            assert main(shlex.split(line)[1:]) == 0, line
    out = capsys.readouterr().out
    # the snapshot's JSON served as the layout, and its camera model as the intrinsics, said so
    assert "intrinsics: given (the camera model in frame.json)" in out
    calib = json.loads((tmp_path / "calib" / "snapshot.json").read_text())
    truth = json.loads((tmp_path / "frame.json").read_text())
    np.testing.assert_allclose(calib["camera_matrix"], truth["camera"]["model"]["camera_matrix"])
    # --focal-px is reported as given, not as estimated
    assert main(["calibrate", "--image", "frame.png", "--landmarks", "frame.json", "--focal-px", "1100",
                 "--out", "calib/f.json"]) == 0
    out = capsys.readouterr().out
    assert "intrinsics: given (--focal-px 1100" in out and "estimated" not in out
    assert json.loads((tmp_path / "calib" / "f.json").read_text())["camera_matrix"][0][0] == 1100
    # locate --json is valid JSON (no NaN), with every robot of the scenario
    assert main(["locate", "frame.png", "--calib", "calib/snapshot.json", "--json"]) == 0
    text = capsys.readouterr().out
    located = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))
    assert sorted(r["id"] for r in located["robots"]) == [1, 2, 3, 4]
    true_x = {r["id"]: r["pose"][0] for r in truth["truth"]["robots"]}
    assert {r["id"]: r["x"] for r in located["robots"]} == pytest.approx(true_x, abs=2e-3)


def test_calibrate_help_says_the_snapshot_json_serves_as_layout(capsys):
    with pytest.raises(SystemExit):
        main(["calibrate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "`testbed snapshot` writes beside its frame serves as a layout" in text


@pytest.mark.parametrize("command", ["run", "measure-delay", "simulate", "emulate", "emulator"])
def test_help_texts_are_true(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    if command != "emulate":  # only emulate has --list; the others point to it
        assert "--list" not in text.replace("testbed emulate --list", "")
    assert "(default: None)" not in text and not re.search(r"\(default: [^)]*\) \(default:", text)
    assert not re.search(r"robot i\b", text)  # robots are numbered 1..N, and said so


def test_the_loop_and_section_iv_zhong_defaults_are_documented():
    from testbed.control.predictor import DEFAULT_SECTIONS
    from testbed.loop.scenario import ControllerSpec

    text = (ROOT / "docs" / "scenarios.md").read_text()
    loop_default = ControllerSpec().sections
    assert f"`sections` = {loop_default}" in text and f"{DEFAULT_SECTIONS} in Section IV" in text
    assert build_parser().parse_args(["simulate"]).sections == DEFAULT_SECTIONS


def test_calibrate_intrinsics_counts_the_images_with_the_grid_and_names_the_others(tmp_path, capsys):
    import cv2

    from testbed.camera.patterns import circle_grid_points

    points = np.asarray(circle_grid_points(), dtype=float)[:, :2]  # mm, the printed sheet's centres
    paths = []
    for k, (angle, scale) in enumerate([(0, 3.5), (8, 3.2), (-10, 3.8), (15, 3.0)]):
        image = np.full((900, 1200), 255, np.uint8)
        c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
        centred = points - points.mean(axis=0)
        pixels = centred @ np.array([[c, s], [-s, c]]) * scale + [600, 450]
        for u, v in pixels:
            cv2.circle(image, (int(round(u)), int(round(v))), int(round(6.5 * scale)), 0, -1, cv2.LINE_AA)
        paths.append(tmp_path / f"grid{k}.png")
        cv2.imwrite(str(paths[-1]), image)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((900, 1200), 255, np.uint8))
    code = main(["calibrate-intrinsics", *map(str, paths), str(blank), "--out", str(tmp_path / "i.json")])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "found in 4 of 5 images" in out and "blank.png" in out and "over the 4 images" in out


def test_calibrate_without_intrinsics_asks_for_them_or_for_the_estimate(tmp_path, monkeypatch, capsys):
    import cv2

    from testbed.vision import benchset
    from testbed.vision.calibrate import layout_from_scene

    monkeypatch.chdir(tmp_path)
    camera = benchset.bench_camera(seed=0, settings={"distortion": [0, 0, 0, 0, 0]})  # tilted, a pinhole
    frame, _ = camera.snapshot([], [], t=0.0)
    cv2.imwrite("frame.png", frame.image)
    layout = [{"id": i, "x": x, "y": y} for i, (x, y) in layout_from_scene(camera.scene).items()]
    (tmp_path / "layout.json").write_text(json.dumps({"landmarks": layout}))  # no camera model
    assert main(["calibrate", "--image", "frame.png", "--landmarks", "layout.json", "--out", "c.json"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "--intrinsics" in err and "--focal-px" in err and "--estimate-focal" in err
    assert not (tmp_path / "c.json").exists()
    assert main(["calibrate", "--image", "frame.png", "--landmarks", "layout.json", "--estimate-focal",
                 "--out", "c.json"]) == 0
    assert "intrinsics: estimated" in capsys.readouterr().out
    calib = json.loads((tmp_path / "c.json").read_text())
    assert calib["intrinsics_source"] == "estimated"
    f_true = camera.model.camera_matrix[0, 0]
    assert abs(calib["camera_matrix"][0][0] - f_true) < 0.01 * f_true
