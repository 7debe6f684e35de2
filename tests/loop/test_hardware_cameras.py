"""`testbed run` with several cameras, on recordings of an emulated run with two cameras of their
own timing: the replay finds what the run found, and a camera that ends or fails is reported per
camera while the robots are stopped as with one camera."""

import shutil

import numpy as np
import pytest

from testbed.camera import sources
from testbed.cli import main
from testbed.loop.runlog import EVENT_CODES, read_log

#: Two 720p cameras over a 2 m x 1 m floor (the views overlap for |x| < 0.39 m), one at 30 fps and
#: one at 25 fps, 7 ms out of phase; robot 1 in the left view only, robot 2 in the overlap,
#: robot 3 in the right view only.
SCENARIO = """
extends = "paper-static"
[arena]
width = 2.0
height = 1.0
landmarks = [[0, 0.95, 0.45], [1, -0.95, 0.45], [2, -0.95, -0.45], [3, 0.95, -0.45], [4, 0.0, 0.45], [5, 0.0, -0.45]]
[robots]
count = 3
placement = "given"
poses = [[-0.6, 0.1, 0.3], [0.0, -0.2, 2.0], [0.6, 0.25, -1.0]]
[link]
latency_per_robot = []
[formation]
radius = 0.2
[graph]
topology = "ring"
[[camera]]
x = -0.5
height_above_floor = 1.55
[[camera]]
x = 0.5
height_above_floor = 1.55
fps = 25.0
phase = 0.007
latency = 0.09
drop_rate = 0.05
"""

ROBOTS = [a for i in range(1, 4) for a in ("--robot", f"{i}=/dev/null")]
QUIET = ["--dry-run", "--no-figures", "--no-progress"]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """An emulated 3 s run of SCENARIO recorded with --record (frame folders, so a test can cut
    one camera's recording short): (scenario file, run folder)."""
    root = tmp_path_factory.mktemp("two-cameras")
    scenario = root / "two.toml"
    scenario.write_text(SCENARIO)
    folder = root / "emulated"
    fourcc, sources.RAW_FOURCC = sources.RAW_FOURCC, "XXXX"  # no such writer: PNG folders
    try:
        assert main(["emulate", str(scenario), "--duration", "3", "--record", "--no-figures", "--no-progress",
                     "--out", str(folder)]) == 0
    finally:
        sources.RAW_FOURCC = fourcc
    return scenario, folder


def _cameras(folder, count=2):
    """--camera and --calib of cameras 1..count of a recording's folder."""
    return [a for k in range(1, count + 1) for a in ("--camera", str(folder / f"camera-{k}"),
                                                     "--calib", str(folder / f"camera-{k}" / "calib.json"))]


def _detections(folder):
    table = np.genfromtxt(folder / "detections.csv", delimiter=",", names=True)
    names = [n for n in table.dtype.names if n.startswith(("seen_", "x_", "y_", "heading_"))] + ["t_exposure"]
    return {int(row["frame"]): np.array([row[n] for n in names]) for row in table}


def _events(folder):
    events = read_log(folder).table("events")
    return [(t, int(robot), int(code)) for t, robot, code in events]


@pytest.mark.wall_clock
def test_a_two_camera_recording_replays_through_testbed_run_with_the_same_detections(recording, tmp_path, capsys):
    scenario, emulated = recording
    for k in (1, 2):
        assert (emulated / f"camera-{k}" / "calib.json").is_file()
        assert sources.recording_in(emulated / f"camera-{k}") is not None
    replay = tmp_path / "replay"
    assert main(["run", str(scenario), "--duration", "3", *_cameras(emulated), *ROBOTS, *QUIET,
                 "--out", str(replay)]) == 0
    capsys.readouterr()
    original, again = _detections(emulated), _detections(replay)
    # one step per frame of the first camera, from the first one on, every frame localised in order
    assert sorted(again) == sorted(original)[: len(again)] and len(again) >= 40
    seen = np.array([again[k][:12:4] for k in sorted(again)])
    assert (seen.mean(axis=0) > 0.8).all()  # robot 1 from the first camera's frames, 3 from the second's
    for k in sorted(again):
        np.testing.assert_allclose(again[k], original[k], rtol=0, atol=1e-9)


@pytest.mark.wall_clock
def test_a_camera_that_stops_delivering_is_reported_and_its_robots_then_all_are_stopped(recording, tmp_path,
                                                                                       capsys):
    """The second camera's recording ends at 0.8 s, the first's at 2.3 s: robot 3 (seen by the
    second camera only) is lost and stopped, robot 1 goes on until the first camera ends, then
    localisation goes stale and every robot is stopped."""
    scenario, emulated = recording
    cut = tmp_path / "cut"
    shutil.copytree(emulated, cut)
    for k, end in ((1, 2.3), (2, 0.8)):
        stamps = cut / f"camera-{k}" / "camera" / "timestamps.csv"
        lines = stamps.read_text().splitlines()
        stamps.write_text("\n".join([lines[0]] + [l for l in lines[1:] if float(l.split(",")[2]) < end]) + "\n")
    out = tmp_path / "run"
    assert main(["run", str(scenario), "--duration", "3.3", *_cameras(cut), *ROBOTS, *QUIET, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    events = _events(out)
    ended = {robot: t for t, robot, code in events if code == EVENT_CODES["camera_ended"]}
    assert set(ended) == {1, 2} and 0.7 < ended[2] < 1.0 and 2.2 < ended[1] < 2.5
    stopped = [(t, robot) for t, robot, code in events if code == EVENT_CODES["robot_stopped"] and t > 0.1]
    assert any(robot == 3 and 1.0 < t < 2.3 for t, robot in stopped)
    assert not any(robot == 1 and t < 2.3 for t, robot in stopped)
    stale = [t for t, _, code in events if code == EVENT_CODES["localisation_stale"]]
    assert stale and 2.3 < stale[0] < 3.3
    assert "camera 2 (" in printed and "delivered no more frames" in printed


def test_a_camera_that_fails_ends_the_run_naming_it(recording, tmp_path, capsys, monkeypatch):
    from testbed.loop import hardware

    scenario, emulated = recording
    opened = hardware.open_camera

    class Unplugged:
        def __init__(self, source):
            self.source, self.frames = source, 0

        def __getattr__(self, name):
            return getattr(self.source, name)

        def read(self):
            self.frames += 1
            if self.frames > 10:
                raise OSError("the device was unplugged")
            return self.source.read()

    def open_camera(source, clock, scenario, index=0):
        camera = opened(source, clock, scenario, index)
        return Unplugged(camera) if index == 1 else camera

    monkeypatch.setattr(hardware, "open_camera", open_camera)
    out = tmp_path / "run"
    assert main(["run", str(scenario), "--duration", "3", *_cameras(emulated), *ROBOTS, *QUIET,
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "camera 2 (" in err and "the device was unplugged" in err and len(err.strip().splitlines()) == 1
    codes = [code for _, _, code in _events(out)]
    assert EVENT_CODES["run_failed"] in codes and codes[-1] == EVENT_CODES["all_stopped"]
    assert (out / "report.md").is_file()


def test_cameras_and_calibrations_are_paired(tmp_path, capsys):
    assert main(["run", "paper-static", "--camera", "0", "--calib", "a.json", "--camera", "2", *ROBOTS,
                 "--robot", "4=/dev/null"]) == 2
    assert "2 --camera and 1 --calib given" in capsys.readouterr().err
