"""Every way out of a run stops every robot and leaves a complete log and a report saying how it
ended; faults reach the log and the report; the driver notices a robot that did not hear.

The signal tests start real ``python -m testbed emulate`` processes and send them real signals.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from testbed.clock import VirtualClock
from testbed.errors import ConfigurationError
from testbed.loop import runlog
from testbed.loop.runfolder import default_run_folder, prepare_run_folder, safe_name
from testbed.loop.runlog import EVENT_CODES, RunLog, read_log
from testbed.loop.scenario import load_scenario
from testbed.loop.session import emulate
from testbed.robots.driver import EPuck
from testbed.robots.emulation import make_emulated_fleet, release_ports
from testbed.robots.fleet import Fleet
from testbed.robots.link import LinkSettings

ROOT = Path(__file__).resolve().parents[2]


def _spawn(args: list[str], folder: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "testbed", *args, "--out", str(folder), "--no-figures"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def _wait_for_start(folder: Path, process: subprocess.Popen, limit: float = 60.0) -> None:
    """Until the run's clock has started (its first event row is on disk)."""
    events = folder / "events.csv"
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        if events.is_file() and "run_started" in events.read_text():
            return
        assert process.poll() is None, process.stderr.read().decode()
        time.sleep(0.05)
    raise AssertionError("the run did not start")


def _exit_statuses(sig: int, code: int) -> tuple[int, ...]:
    """Exit statuses a shell reports as 128 + the signal. After a Ctrl-C that was handled,
    ``python -m`` may still end by re-raising SIGINT on itself (CPython keeps a flag of an
    unhandled KeyboardInterrupt seen during the run), which a shell also reports as 130."""
    return (code, -sig) if sig == signal.SIGINT else (code,)


def _processes_left_in_group(group: int, wait: float = 5.0) -> list[str]:
    """PIDs still in the process group after up to ``wait`` s for them to end."""
    deadline = time.monotonic() + wait
    while True:
        left = subprocess.run(["pgrep", "-g", str(group)], capture_output=True, text=True).stdout.split()
        if not left or time.monotonic() >= deadline:
            return left
        time.sleep(0.1)


def _csv_rows(folder: Path, name: str) -> int:
    return len((folder / f"{name}.csv").read_text().splitlines()) - 1


@pytest.mark.parametrize("sig, code, words", [
    (signal.SIGTERM, 143, "terminated by SIGTERM"),
    (signal.SIGHUP, 129, "terminated by SIGHUP"),
    (signal.SIGINT, 130, "interrupted (Ctrl-C)"),
])
def test_a_signal_stops_every_robot_and_keeps_the_whole_log(tmp_path, sig, code, words):
    folder = tmp_path / "run"
    process = _spawn(["emulate", "paper-static", "--vision", "ideal", "--duration", "3000"], folder)
    _wait_for_start(folder, process)
    time.sleep(0.5)
    process.send_signal(sig)
    _, err = process.communicate(timeout=30)
    assert process.returncode in _exit_statuses(sig, code), err.decode()
    report = json.loads((folder / "report.json").read_text())
    assert report["ended"] == words and report["ending"].startswith(words + " at ")
    assert report["robots_moving_after_stop"] == 0
    assert report["stops_acknowledged"] == 4
    # every row logged is in the CSV files, the same as in log.npz
    with np.load(folder / "log.npz") as npz:
        for name in ("truth", "detections", "commands", "events"):
            assert _csv_rows(folder, name) == len(npz[name]), name
    events = (folder / "events.csv").read_text()
    assert "run_started" in events and "all_stopped" in events
    assert ("run_terminated" if sig != signal.SIGINT else "run_interrupted") in events


def _catches(pid: int, sig: int) -> bool:
    """Whether process ``pid`` has a handler for ``sig`` (Linux: the SigCgt mask in /proc)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = int(next(line.split()[1] for line in status.splitlines() if line.startswith("SigCgt:")), 16)
    return bool(mask >> (sig - 1) & 1)


@pytest.mark.wall_clock  # the signal must land while the command imports
@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129), (signal.SIGINT, 130)])
def test_a_signal_while_the_command_starts_ends_it_with_one_line(tmp_path, sig, code):
    folder = tmp_path / "run"
    process = _spawn(["emulate", "paper-static", "--vision", "ideal"], folder)
    deadline = time.monotonic() + 30.0
    # the signal right after testbed's main has begun (its SIGTERM handler is the sign; SIGINT's
    # is Python's own, there before any code runs): while the command modules import
    while not _catches(process.pid, signal.SIGTERM) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    process.send_signal(sig)
    out, err = process.communicate(timeout=60)
    err = err.decode()
    assert process.returncode in _exit_statuses(sig, code), err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "while starting, before any run began" in err, err
    assert not folder.exists()                       # no run folder half-made


def test_ctrl_c_to_the_process_group_stops_the_pty_robots_and_leaves_no_process(tmp_path):
    folder = tmp_path / "run"
    process = _spawn(["emulate", "paper-static", "--vision", "ideal", "--realtime", "--ports", "pty",
                      "--duration", "60"], folder)
    _wait_for_start(folder, process)
    time.sleep(0.3)
    os.killpg(process.pid, signal.SIGINT)  # what a terminal sends: the robot process gets it too
    _, err = process.communicate(timeout=30)
    assert process.returncode in _exit_statuses(signal.SIGINT, 130), err.decode()
    assert b"Traceback" not in err
    report = json.loads((folder / "report.json").read_text())
    assert report["stops_acknowledged"] == 4, report["robot_events"]
    assert report["robots_moving_after_stop"] == 0
    assert _processes_left_in_group(process.pid) == []


def test_the_pty_robot_process_exits_when_its_parent_is_killed(tmp_path):
    folder = tmp_path / "run"
    process = _spawn(["emulate", "paper-static", "--vision", "ideal", "--realtime", "--ports", "pty",
                      "--duration", "60"], folder)
    _wait_for_start(folder, process)
    started = time.monotonic()
    time.sleep(2.0)
    killed, killed_wall = time.monotonic(), time.time()
    process.kill()  # kill -9 at 2 s: nothing can be caught
    process.communicate(timeout=10)
    # rows are flushed by wall time (not only every 256 rows, 8.5 s of frames), by the loop and by
    # the log's thread while the loop makes none: at most 1 s of run time lost. Run time the loop had
    # not reached yet (behind the wall clock on a loaded machine; no row written for longer than
    # the thread's 1.5 FLUSH_WALL) is not a lost row.
    newest = read_log(folder).table("truth")[-1, 0]
    idle = max(0.0, killed_wall - (folder / "truth.csv").stat().st_mtime - 1.5 * runlog.FLUSH_WALL)
    assert (killed - started) - newest - idle <= 1.0
    assert _processes_left_in_group(process.pid) == []
    assert len(read_log(folder).table("truth")) > 0


def test_rows_reach_the_disk_by_wall_time_and_by_count(tmp_path, monkeypatch):
    log = RunLog(tmp_path, 1)
    log._stop.set()                                    # the rules of the loop's own writes, without
    log._flusher.join()                                # the thread that writes during stalls
    clock = [time.monotonic()]
    monkeypatch.setattr(runlog.time, "monotonic", lambda: clock[0])
    log.truth.add([0.0, 0.0, 0.0, 0.0])
    log.truth.add([5.0, 0.0, 0.0, 0.0])
    assert _csv_rows(tmp_path, "truth") == 0          # young rows wait for a bigger write, however
    clock[0] += 0.5 * runlog.FLUSH_WALL                # far apart in run time (an emulation's clock) ...
    log.truth.add([10.0, 0.0, 0.0, 0.0])
    assert _csv_rows(tmp_path, "truth") == 0
    clock[0] += 0.5 * runlog.FLUSH_WALL
    log.truth.add([10.1, 0.0, 0.0, 0.0])               # ... until the oldest is FLUSH_WALL s old (wall)
    assert _csv_rows(tmp_path, "truth") == 4
    for k in range(log.truth.flush_rows - 1):
        log.truth.add([11.0 + k, 0.0, 0.0, 0.0])
    assert _csv_rows(tmp_path, "truth") == 4
    log.truth.add([0.0, 0.0, 0.0, 0.0])               # or once flush_rows have gathered
    assert _csv_rows(tmp_path, "truth") == 4 + log.truth.flush_rows
    log.event(0.7, 1, "robot_unreachable")            # events at once, named
    assert (tmp_path / "events.csv").read_text().splitlines()[-1] == "0.7,1,12,robot_unreachable"
    log.close()
    assert read_log(tmp_path).table("events").tolist() == [[0.7, 1.0, 12.0]]


def test_rows_reach_the_disk_while_the_loop_adds_none(tmp_path):
    log = RunLog(tmp_path, 1)
    try:
        log.truth.add([0.0, 0.0, 0.0, 0.0])          # the run's first row, then the loop stalls
        deadline = time.monotonic() + 10.0
        while _csv_rows(tmp_path, "truth") == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert _csv_rows(tmp_path, "truth") == 1
        log.truth.add([0.1, 0.0, 0.0, 0.0])          # and the loop's own writes go on after it
    finally:
        log.close()
    assert read_log(tmp_path).table("truth")[:, 0].tolist() == [0.0, 0.1]
    assert (tmp_path / "truth.csv").read_text().splitlines()[1:] == ["0,0,0,0", "0.1,0,0,0"]


def test_run_folders_are_never_mixed_nor_outside_runs(tmp_path):
    folder = tmp_path / "old"
    folder.mkdir()
    (folder / "scenario.toml").write_text("")
    (folder / "video.mp4").write_text("")
    with pytest.raises(ConfigurationError, match="not empty.*--overwrite"):
        prepare_run_folder(folder)
    prepare_run_folder(folder, overwrite=True)
    assert list(folder.iterdir()) == []
    other = tmp_path / "not-a-run"
    other.mkdir()
    (other / "thesis.tex").write_text("")
    with pytest.raises(ConfigurationError, match="does not look like a run folder"):
        prepare_run_folder(other, overwrite=True)
    assert (other / "thesis.tex").exists()
    with pytest.raises(ConfigurationError, match="is a file"):
        prepare_run_folder(other / "thesis.tex")
    with pytest.raises(ConfigurationError, match="cannot create"):
        prepare_run_folder(other / "thesis.tex" / "sub")
    assert safe_name("../../etc/x") == "etc-x"
    made = default_run_folder("../../../escape", tmp_path / "runs")
    assert made.resolve().parent == (tmp_path / "runs").resolve()


class _DyingPort:
    """A port that fails on everything, as a pty whose other end went away."""

    is_open = True
    in_waiting = 0

    def write(self, data):
        raise serial.SerialException("write failed: [Errno 5] Input/output error")

    def read(self, n):
        raise serial.SerialException("device reports readiness to read but returned no data")

    @property
    def timeout(self):
        return 0.1

    @timeout.setter
    def timeout(self, value):
        raise serial.SerialException("Could not configure port: (5, 'Input/output error')")

    def flush(self):
        raise serial.SerialException("flush failed")

    def close(self):
        raise serial.SerialException("close failed")


def test_fleet_stop_survives_ports_that_fail_and_stops_the_others():
    clock = VirtualClock()
    poses = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.4, 0.0, 0.0]])
    world, urls = make_emulated_fleet(3, poses, clock, LinkSettings(latency=0.01, jitter=0.0))
    try:
        fleet = Fleet.connect(urls, clock)
        fleet.set_speeds(np.full((3, 2), 500.0))
        fleet.robots[1]._port = _DyingPort()
        fleet.robots[1].url = "emu://nothing-here"   # and it cannot be reopened either
        acknowledged = fleet.stop()                  # must not raise
        assert acknowledged == [0, 2]
        assert [e.what for e in fleet.events if e.robot == 1] == ["stop_unacknowledged"]
        world.advance_to(clock.now())
        rates = world.wheel_rates(clock.now())
        assert rates[0].tolist() == [0, 0] and rates[2].tolist() == [0, 0]
        fleet.close()                                # nor this
    finally:
        release_ports(urls)


@pytest.mark.parametrize("corrupt", [False, True])
def test_a_robot_deaf_after_a_lost_byte_obeys_again_within_a_second(corrupt):
    clock = VirtualClock()
    world, urls = make_emulated_fleet(1, np.zeros((1, 3)), clock, LinkSettings(latency=0.01, jitter=0.0))
    try:
        robot = EPuck(urls[0], clock=clock, timeout=0.1)
        robot.set_speeds(100, 100)
        # the set-speed code byte lost (or corrupted): the rest starts an ASCII line the firmware
        # never sees the end of, so it ignores every later binary command
        robot._port.write(b"\x3c\x05\x00\x05\x00\x00" if corrupt else b"\x05\x00\x05\x00\x00")
        t_fault = clock.now()
        obeyed_at = None
        for k in range(60):                          # 2 s of commands at 30 Hz
            target = 300 + k
            robot.set_speeds(target, -target)
            clock.sleep(1 / 30)
            world.advance_to(clock.now())
            if world.wheel_rates(clock.now())[0].tolist() == [10000 / (10000 // target), -10000 / (10000 // target)]:
                obeyed_at = clock.now()
                break
        assert obeyed_at is not None and obeyed_at - t_fault < 1.0
        assert robot.resyncs >= 1
        assert [e[1] for e in robot.events] == ["resync"] * robot.resyncs
    finally:
        release_ports(urls)


def test_a_latency_spike_is_not_taken_for_a_deaf_robot_and_a_lost_byte_still_is():
    # +0.3 s each way for 3 s: a round of about 0.63 s against the emulation's read-back time-out
    # of 0.24 s (three of them in a row, 0.72 s, would give the robot up)
    clock = VirtualClock()
    spike = LinkSettings(latency=0.01, jitter=0.0, faults=(("latency", 1.0, 4.0, 0.3),))
    world, urls = make_emulated_fleet(1, np.zeros((1, 3)), clock, spike)
    try:
        robot = EPuck(urls[0], clock=clock, timeout=0.24)
        world.links[0].set_fault_origin(clock.now())
        for k in range(int(10 * 30)):                # 10 s at 30 Hz; raises if taken for unreachable
            robot.set_speeds(300 + k % 7, 300)
            clock.sleep(1 / 30)
            world.advance_to(clock.now())
        # the first read-backs of the spike time out (nothing was known of it yet), then the
        # late answers lengthen the wait: no run of resyncs, and the robot never given up on
        assert 1 <= robot.resyncs <= 3
        assert robot._unconfirmed == 0
        assert robot.readback_wait() < 0.25          # the wait has come back down after the spike
        # the wait is bounded: a lost byte right after the spike is still caught within 1 s
        robot._port.write(b"\x05\x00\x05\x00\x00")
        before, t_fault, obeyed_at = robot.resyncs, clock.now(), None
        for k in range(60):
            target = 400 + k
            robot.set_speeds(target, -target)
            clock.sleep(1 / 30)
            world.advance_to(clock.now())
            if world.wheel_rates(clock.now())[0].tolist() == [10000 / (10000 // target), -10000 / (10000 // target)]:
                obeyed_at = clock.now()
                break
        assert obeyed_at is not None and obeyed_at - t_fault < 1.0 and robot.resyncs == before + 1
    finally:
        release_ports(urls)


def test_the_read_back_wait_follows_the_round_times_within_bounds():
    robot = EPuck("emu://unused", timeout=0.2, connect=False)
    assert robot.readback_wait() == 0.2              # nothing measured yet: the time-out
    robot._rounds.extend([0.02] * 15)
    assert robot.readback_wait() == 0.2              # a quick link: never below the time-out
    robot._rounds.append(0.3)                        # the latest answer took long
    assert robot.readback_wait() == pytest.approx(0.45)
    robot._rounds.extend([5.0] * 16)                 # never above the limit
    assert robot.readback_wait() == 1.0


def test_a_muted_robot_is_reported_unreachable_and_back_in_the_report(tmp_path):
    s = load_scenario("paper-static").with_overrides({
        "duration": 6.0, "vision.mode": "ideal",
        "link.faults": [{"kind": "mute", "robot": 2, "start": 1.0, "end": 3.5}]})
    result = emulate(s, tmp_path / "run", robots="emulated", figures=False)
    r = result.report
    faults = {f["robot"]: f for f in r["robot_faults"]}
    assert faults[2]["resyncs"] >= 1 and faults[2]["commands_lost"] > 0
    (start, end), = faults[2]["unreachable"]
    assert 1.0 <= start < 2.0 and 3.5 <= end < 5.0
    assert faults[1]["commands_lost"] == 0 and faults[1]["unreachable"] == []
    assert "robot 2 unreachable" in r["verdict"] and "of its commands lost" in r["verdict"]
    names = [line.split(",")[-1] for line in (tmp_path / "run" / "events.csv").read_text().splitlines()[1:]]
    assert "robot_unreachable" in names and "robot_back" in names and "command_lost" in names
    assert not r["failed"]


def test_fault_windows_reach_the_robot_process_behind_pty_ports(tmp_path):
    s = load_scenario("paper-static").with_overrides({
        "name": "pty-mute", "link.faults": [{"kind": "mute", "robot": 2, "start": 1.0, "end": 3.5}]})
    path = tmp_path / "pty-mute.toml"
    path.write_text(s.to_toml())
    folder = tmp_path / "run"
    process = _spawn(["emulate", str(path), "--vision", "ideal", "--realtime", "--ports", "pty",
                      "--duration", "5"], folder)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 0, err.decode()
    r = json.loads((folder / "report.json").read_text())
    faults = {f["robot"]: f for f in r["robot_faults"]}
    (start, end), = faults[2]["unreachable"]          # muted in the robot process, as in-process
    assert 1.0 <= start < 3.5 and end >= 3.5
    assert "robot 2 unreachable" in r["verdict"]
    assert faults[1]["unreachable"] == [] and faults[3]["unreachable"] == []
    assert r["robots_moving_after_stop"] == 0


def test_a_run_whose_camera_never_sees_the_robots_fails(tmp_path):
    s = load_scenario("paper-static").with_overrides({"duration": 2.0, "vision.mode": "ideal",
                                                      "vision.miss_rate": 1.0})
    r = emulate(s, None, robots="emulated").report
    assert r["failed"] and not r["reached"]
    assert "robot 1 was never seen by the camera" in r["verdict"]


@pytest.mark.parametrize("name", ["paper-static", "random-static-8"])
def test_send_and_read_keeps_the_delay_bounded(name):
    s = load_scenario(name).with_overrides({"duration": 12.0, "vision.mode": "ideal",
                                            "link.exchange": "send-and-read"})
    result = emulate(s, None, robots="emulated")
    delays = result.log.column("commands", "delay")
    delays = delays[np.isfinite(delays)]
    t = result.log.column("commands", "t_exposure")[np.isfinite(result.log.column("commands", "delay"))]
    # one round over the robots (N round trips) on top of the hold, never growing with time
    round_time = 2 * sum(s.link.latency_per_robot or [s.link.latency] * s.n_robots) + 0.1
    assert delays.max() < s.delays.added + 0.2 + 2 * round_time
    assert delays[t > 8].mean() < delays[t < 4].mean() + 0.1
    assert result.summary.commands_superseded > 0


def test_the_shipped_fault_scenario_names_every_fault_and_still_settles():
    s = load_scenario("paper-static-faults").with_overrides({"vision.mode": "ideal"})
    r = emulate(s, None, robots="emulated").report
    assert not r["failed"] and r["reached"]
    assert len(r["injected_faults"]) == 6
    faults = {f["robot"]: f for f in r["robot_faults"]}
    assert faults[1]["resyncs"] >= 1                           # corrupted commands noticed
    assert faults[2]["unreachable"] and faults[3]["unreachable"]  # mute and disconnect windows
    assert "robot 2 unreachable" in r["verdict"] and "robot 3 unreachable" in r["verdict"]


def test_scenario_faults_are_checked():
    base = load_scenario("paper-static")
    with pytest.raises(ConfigurationError, match="kind.*not allowed"):
        base.with_overrides({"link.faults": [{"kind": "fire", "robot": 1, "start": 0.0, "end": 1.0}]})
    with pytest.raises(ConfigurationError, match="robot 9 does not exist"):
        base.with_overrides({"link.faults": [{"kind": "mute", "robot": 9, "start": 0.0, "end": 1.0}]})
    with pytest.raises(ConfigurationError, match="start < end"):
        base.with_overrides({"link.faults": [{"kind": "mute", "robot": 1, "start": 2.0, "end": 1.0}]})
    with pytest.raises(ConfigurationError, match="needs a value"):
        base.with_overrides({"link.faults": [{"kind": "loss", "robot": 1, "start": 0.0, "end": 1.0}]})
    ok = base.with_overrides({"link.faults": [{"kind": "latency", "robot": 0, "start": 1.0, "end": 2.0,
                                               "value": 0.1}]})
    assert load_scenario("paper-static").to_toml() != ok.to_toml()
    from testbed.loop.scenario import scenario_from_dict, tomllib

    again = scenario_from_dict(tomllib.loads(ok.to_toml()), "round trip")
    assert again.link.faults == ok.link.faults
