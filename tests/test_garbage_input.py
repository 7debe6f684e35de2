"""No traceback on any input: every command's parser and every file reader, fed generated
garbage, either accepts it or ends with a one-line TestbedError (argparse: its usage error).

The handlers' heavy work (running a loop, opening ports, writing sheets) is replaced by a
sentinel, so what is tested is everything a command checks before it starts working.
"""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from testbed import cli
from testbed.errors import TestbedError


class Reached(Exception):
    """The command passed its checks and would start working now."""


def _reached(*args, **kwargs):
    raise Reached


@pytest.fixture(scope="module")
def garbage_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("garbage")
    files = {
        "binary.toml": bytes(range(256)),
        "latin1.toml": 'name = "caf\xe9"\n'.encode("latin-1"),
        "list.json": b"[1, 2, 3]",
        "null.json": b"null",
        "binary.json": bytes(range(255, 0, -1)),
        "broken.yaml": b"%YAML:1.0\n---\nformat: [1, 2\n",
        "empty.yaml": b"",
        "tiny.png": bytes.fromhex("89504e470d0a1a0a"),
        "half.toml": b"[robots]\ncount = ",
        "deep.toml": b"extends = \"deep.toml\"\n",
    }
    for name, data in files.items():
        (folder / name).write_bytes(data)
    (folder / "a-folder").mkdir()
    return folder


NUMBERS = st.sampled_from(["0", "-1", "nan", "inf", "-inf", "1e308", "1e7", "65536", "99999999999999999999", "0.0",
                           "3", "x", "", "1,2", "1e-320"])


def _words(folder: Path):
    names = [str(folder / n) for n in ("binary.toml", "latin1.toml", "list.json", "null.json", "binary.json",
                                      "broken.yaml", "empty.yaml", "tiny.png", "half.toml", "deep.toml",
                                      "a-folder", "missing.json")]
    return st.one_of(NUMBERS, st.sampled_from(names), st.text(max_size=12).filter(lambda s: "\x00" not in s))


COMMANDS = {
    "emulate": ["--duration", "--seed", "--set", "--out", "--vision", "--robots", "--ports"],
    "run": ["--camera", "--calib", "--robot", "--duration", "--seed", "--out", "--set"],
    "measure-delay": ["--trials", "--set", "--json", "--calib", "--robot", "--camera"],
    "simulate": ["--duration", "--dt", "--tolerance", "--sections", "--gamma", "--integrals", "--out"],
    "locate": ["--calib"],
    "calibrate": ["--image", "--landmarks", "--out", "--intrinsics", "--focal-px", "--max-error-mm", "--gamma"],
    "snapshot": ["--out", "--set"],
    "patterns": ["--out", "--dpi"],
    "emulator": ["--robots", "--latency", "--jitter", "--seed", "--duration", "--tcp", "--wifi"],
    "drive": ["--speed", "--duration", "--timeout"],
}


@pytest.fixture
def no_heavy_work(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # commands that write to the working folder by default (snapshot) write there
    import testbed.camera.patterns as patterns
    import testbed.control.paper as paper
    import testbed.loop.delay as delay
    import testbed.loop.hardware as hardware
    import testbed.loop.session as session
    import testbed.robots.driver as driver
    import testbed.robots.server as server

    monkeypatch.setattr(session, "emulate", _reached)
    monkeypatch.setattr(hardware, "run_hardware", _reached)
    monkeypatch.setattr(delay, "measure_emulated", _reached)
    monkeypatch.setattr(delay, "measure_hardware", _reached)
    monkeypatch.setattr(paper, "write_section4", _reached)
    monkeypatch.setattr(patterns, "write_patterns", _reached)
    monkeypatch.setattr(server.RealTimeEmulator, "open", _reached)
    monkeypatch.setattr(driver.EPuck, "__init__", _reached)
    import testbed.camera.commands as camera_commands

    for name in ("render_snapshot", "write_snapshot"):
        if hasattr(camera_commands, name):
            monkeypatch.setattr(camera_commands, name, _reached)


def _run(argv: list[str]) -> tuple[object, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            result = cli.main(argv)
        except SystemExit as stop:      # argparse's own usage error (exit 2) or --help (0)
            result = ("exit", stop.code)
        except Reached:
            result = "reached"
    return result, err.getvalue()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                   HealthCheck.too_slow])
@given(data=st.data())
def test_every_command_meets_garbage_with_one_line(data, garbage_files, no_heavy_work, tmp_path_factory):
    command = data.draw(st.sampled_from(sorted(COMMANDS)))
    words = _words(garbage_files)
    argv = [command]
    if command in ("emulate", "measure-delay", "run", "snapshot"):
        argv.append(data.draw(st.sampled_from(["paper-static", str(garbage_files / "binary.toml"),
                                               str(garbage_files / "latin1.toml"), str(garbage_files / "half.toml"),
                                               str(garbage_files / "deep.toml"), "no-such-scenario"])))
    if command in ("locate",):
        argv.append(data.draw(words))
    if command == "drive":
        argv.append(data.draw(st.sampled_from(["socket://127.0.0.1:1", "/dev/null", "nonsense://x", "emu://none"])))
    if command == "emulator":
        argv.append(data.draw(st.sampled_from(["--pty", "--tcp", "--wifi"])))
        if argv[-1] != "--pty":
            argv.append(data.draw(st.sampled_from(["127.0.0.1:70000", "127.0.0.1:65535", "10.0.0.1:5000",
                                                   "nohost", "127.0.0.1:0", "127.0.0.1:5000"])))
    for option in data.draw(st.lists(st.sampled_from(COMMANDS[command]), max_size=4)):
        argv += [option, data.draw(words)]
    if command == "emulate":
        argv.append("--check")  # validate and print, never run
    result, err = _run(argv)
    if isinstance(result, tuple):
        assert result[1] in (0, 2), (argv, err)
    elif result != "reached":
        assert isinstance(result, int), (argv, result)
        if result != 0:
            lines = [line for line in err.split("\n") if line.strip()]
            assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in err, (argv, err)


@settings(max_examples=150, deadline=None)
@given(text=st.one_of(st.binary(max_size=300), st.text(max_size=300).map(lambda s: s.encode("utf-8", "replace"))),
       kind=st.sampled_from(["scenario", "json-calibration", "yaml-calibration", "layout"]))
def test_file_readers_meet_garbage_with_a_testbed_error(tmp_path_factory, text, kind):
    from testbed.loop.scenario import load_scenario
    from testbed.vision.calibrate import load_layout
    from testbed.vision.calibration import load_calibration

    folder = tmp_path_factory.mktemp("f")
    suffix = {"scenario": ".toml", "json-calibration": ".json", "yaml-calibration": ".yaml", "layout": ".json"}[kind]
    path = folder / f"garbage{suffix}"
    path.write_bytes(text)
    reader = {"scenario": load_scenario, "json-calibration": load_calibration, "yaml-calibration": load_calibration,
              "layout": load_layout}[kind]
    try:
        reader(str(path))
    except TestbedError as error:
        assert "\n" not in str(error).strip()


CALIBRATION_FIELDS = st.fixed_dictionaries({}, optional={
    "image_size": st.one_of(st.lists(st.integers(-5, 5000), max_size=3), st.integers(), st.none()),
    "camera_matrix": st.one_of(st.lists(st.lists(st.floats(), max_size=4), max_size=4), st.text(max_size=3)),
    "distortion": st.one_of(st.lists(st.floats(), max_size=15), st.none(), st.integers()),
    "image_to_floor": st.one_of(st.lists(st.lists(st.floats(), min_size=3, max_size=3), min_size=3, max_size=3),
                                st.none(), st.just([[0, 0, 0]] * 3)),
    "marker_height_m": st.one_of(st.floats(), st.text(max_size=3)),
    "landmarks": st.one_of(st.lists(st.dictionaries(st.sampled_from(["id", "x_m", "y_m", "u_px", "v_px",
                                                                      "error_mm"]), st.floats()), max_size=3),
                           st.integers()),
})


@settings(max_examples=150, deadline=None)
@given(fields=CALIBRATION_FIELDS)
def test_a_damaged_calibration_is_refused_or_usable(tmp_path_factory, fields):
    """Whatever a calibration file holds, loading it either fails with a CalibrationError or gives
    a calibration whose numbers are finite and invertible (the localiser can use it)."""
    import numpy as np

    from testbed.vision.calibration import load_calibration

    base = json.loads((Path(__file__).resolve().parents[1] / "calib" / "synthetic.json").read_text())
    base.update(fields)
    path = tmp_path_factory.mktemp("c") / "cal.json"
    path.write_text(json.dumps(base, allow_nan=True))
    try:
        c = load_calibration(str(path))
    except TestbedError:
        return
    assert c.image_width >= 1 and c.image_height >= 1
    assert np.all(np.isfinite(c.camera_matrix)) and np.all(np.isfinite(c.distortion))
    if c.image_to_floor is not None:
        assert np.all(np.isfinite(c.image_to_floor)) and abs(np.linalg.det(c.image_to_floor)) > 0
    assert math.isfinite(np.linalg.cond(c.camera_matrix))


def test_a_value_with_a_newline_is_named_on_the_error_line(tmp_path):
    result, err = _run(["snapshot", "paper-static", "--out", str(tmp_path / "frame\n")])
    lines = err.splitlines()
    assert result == 2 and len(lines) == 1, err
    assert "frame\\n" in lines[0] and ".png" in lines[0]
