"""The real-robot path (`testbed run`) against robots served behind pseudo-terminals and a
recorded camera video: robots are driven through the OS serial path and stopped on every way out."""

import numpy as np
import pytest

from testbed.cli import main
from testbed.loop.build import initial_poses
from testbed.loop.runlog import EVENT_CODES, read_log
from testbed.loop.scenario import load_scenario


@pytest.fixture
def recorded_setup(recorded_arena, pty_robots):
    """A 1.5 s video of four robots standing still, its calibration, and robots behind ptys."""
    s = load_scenario("paper-static")
    poses = initial_poses(s)
    video, calib = recorded_arena(s, poses, 45)
    ports, emulator = pty_robots(4, poses)
    return video, calib, ports, emulator


def test_run_drives_real_ports_and_stops_every_robot_when_localisation_goes_stale(recorded_setup, tmp_path):
    video, calib, ports, emulator = recorded_setup
    out = tmp_path / "run"
    args = ["run", "paper-static", "--camera", str(video), "--calib", str(calib), "--out", str(out),
            "--duration", "3.0", "--set", "delays.added=0", "--no-progress", "--video",
            "--set", "report.snapshot_times=[0.0, 1.0]"]
    for i, port in enumerate(ports, start=1):
        args += ["--robot", f"{i}={port}"]
    assert main(args) == 0
    log = read_log(out)
    detections = log.table("detections")
    assert len(detections) > 20 and np.all(detections[:, 4::4] == 1)  # all four seen in the video
    commands = log.table("commands")
    assert np.any(commands[:, 9:11] != 0)  # they were commanded to move
    events = log.table("events")[:, 2]
    # the video ends after 1.5 s: localisation goes stale (0.5 s later) and every robot is stopped,
    # then again at the end (3 s: a second after the stop)
    assert EVENT_CODES["localisation_stale"] in events and EVENT_CODES["all_stopped"] in events
    t_stale = log.table("events")[events == EVENT_CODES["localisation_stale"], 0][0]
    sent_after = commands[commands[:, log.columns["commands"].index("t_send")] > t_stale]
    assert np.all(sent_after[:, 9:11] == 0)  # nothing computed before the stop restarts a robot
    rates = emulator.world.wheel_rates(emulator.clock.now() + 0.5)
    assert np.all(rates == 0)
    assert (out / "annotated.mp4").stat().st_size > 0 and (out / "figures" / "snapshots.png").is_file()


def test_dry_run_moves_nothing(recorded_setup, tmp_path, capsys):
    video, calib, ports, emulator = recorded_setup
    args = ["run", "paper-static", "--camera", str(video), "--calib", str(calib), "--out", str(tmp_path / "dry"),
            "--duration", "2.0", "--dry-run", "--no-figures"]
    for i, port in enumerate(ports, start=1):
        args += ["--robot", f"{i}={port}"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "wheels" in printed and "1:(" in printed
    assert emulator.world.links[0].bytes_to_robot == 0  # no byte went to any robot
    assert np.all(emulator.world.wheel_rates() == 0)


def test_run_needs_a_port_per_robot(tmp_path, capsys):
    assert main(["run", "paper-static", "--camera", "0", "--calib", "x.json", "--robot", "1=/dev/null"]) == 2
    assert "give a port for robot(s) 2, 3, 4" in capsys.readouterr().err
