"""``--live`` on the real-robot path (``testbed run``, dry run on a recording), on the camera
preview (``testbed locate --camera``) and on ``measure-delay``; the stop request ends each as
Ctrl-C would, and says so."""

from __future__ import annotations

import argparse
import io
import json
import threading

import pytest

from testbed.cli import main
from testbed.errors import ConfigurationError
from testbed.live.options import live_view_from_args
from testbed.live.view import LiveView
from testbed.loop.scenario import load_scenario
from testbed.loop.shutdown import StopRequested
from tests.live.conftest import post_stop, read_events


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from testbed.loop.session import emulate

    folder = tmp_path_factory.mktemp("recorded") / "run"
    emulate(load_scenario("paper-static").with_overrides({"duration": 2.0}), folder, vision="localiser",
            figures=False, record=True)
    return folder


@pytest.fixture
def view():
    live = LiveView("127.0.0.1", 0, stream=io.StringIO())
    live.start()
    yield live
    live.close(linger=0)


def _stop_after_frames(view, frames: int, seen: list):
    """A page that presses stop once ``frames`` frame messages came; -> (thread, stop event)."""
    done = threading.Event()

    def on_event(event, data):
        seen.append((event, data))
        if event == "frame" and sum(e == "frame" for e, _ in seen) == frames:
            post_stop(view.server.port)

    page = threading.Thread(target=read_events, args=(view.server.port, on_event, done), daemon=True)
    page.start()
    return page, done


def _wait_for_client(view):
    import time

    deadline = time.monotonic() + 5
    while not view.clients and time.monotonic() < deadline:
        time.sleep(0.01)
    assert view.clients


@pytest.mark.wall_clock
def test_the_stop_button_ends_a_run_on_the_real_robot_path_and_its_report_says_so(recording, view, tmp_path):
    from testbed.loop.hardware import run_hardware

    seen = []
    page, done = _stop_after_frames(view, 3, seen)
    _wait_for_client(view)
    with pytest.raises(StopRequested):
        run_hardware(load_scenario("paper-static"), str(recording), str(recording / "calib.json"), ["-"] * 4,
                     tmp_path / "run", dry_run=True, figures=False, live=view)
    done.set()
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["ending"].startswith("stopped from the live view at ")
    setup = next(data for event, data in seen if event == "setup")
    assert setup["image"] == {"width": 1280, "height": 720, "camera": True} and len(setup["grid"]) > 10
    frames = [data for event, data in seen if event == "frame"]
    assert frames and all(len(f["markers"]) == 4 for f in frames)
    assert any(m["seen"] for m in frames[-1]["markers"])
    states = [data for event, data in seen if event == "state"]
    assert states and states[-1]["robots"][0]["link"] == "dry run"


def test_the_camera_preview_shows_the_markers_and_stops_on_request(recording, view):
    from testbed.live.preview import preview

    seen = []
    page, done = _stop_after_frames(view, 2, seen)
    _wait_for_client(view)
    with pytest.raises(StopRequested):
        preview(load_scenario("paper-static"), str(recording), str(recording / "calib.json"), live=view)
    done.set()
    frame = [data for event, data in seen if event == "frame"][-1]
    assert sorted(m["marker"] for m in frame["markers"] if m["seen"]) == [1, 2, 3, 4]
    for marker in frame["markers"]:  # outline and heading arrow inside the 1280 x 720 image
        assert all(0 <= u < 1280 and 0 <= v < 720 for u, v in marker["outline"] + marker["arrow"])


def test_the_preview_without_live_prints_what_it_finds(recording, capsys):
    assert main(["locate", "--camera", str(recording), "--calib", str(recording / "calib.json"),
                 "--duration", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "1:(" in out and "4:(" in out and "frame(s) localised" in out


def test_measure_delay_serves_the_live_view(capsys):
    assert main(["measure-delay", "--trials", "1", "--vision", "ideal", "--live", "--live-port", "0"]) == 0
    captured = capsys.readouterr()
    assert "live view: http://127.0.0.1:" in captured.err and "suggested controller.h" in captured.out


def test_live_options_are_checked_and_a_public_address_is_warned_about():
    def args(**given):
        return argparse.Namespace(**{"live": False, "live_port": 8765, "live_host": "127.0.0.1", **given})

    with pytest.raises(ConfigurationError, match="add --live"):
        live_view_from_args(args(live_port=9000))
    with pytest.raises(ConfigurationError, match="--live-port 70000"):
        live_view_from_args(args(live=True, live_port=70000))
    with live_view_from_args(args()) as nothing:
        assert nothing is None
    warned = io.StringIO()
    view = live_view_from_args(args(live=True, live_host="192.0.2.7"), stream=warned)  # not started: not bound
    assert "warning" in warned.getvalue() and "stop every robot" in warned.getvalue()
    assert view.server is None
    assert main(["locate", "--camera", "0"]) == 2  # --camera needs --calib: one line, exit 2


@pytest.mark.wall_clock
def test_run_on_the_real_robot_path_serves_the_live_view_from_the_command_line(recording, tmp_path, capsys):
    robots = [a for i in range(1, 5) for a in ("--robot", f"{i}=/dev/null")]
    assert main(["run", "paper-static", "--duration", "1", "--camera", str(recording), "--calib",
                 str(recording / "calib.json"), *robots, "--dry-run", "--no-figures", "--no-progress",
                 "--live", "--live-port", "0", "--out", str(tmp_path / "run")]) == 0
    assert "live view: http://127.0.0.1:" in capsys.readouterr().err
    assert json.loads((tmp_path / "run" / "report.json").read_text())["ending"] == "completed"


def test_a_port_in_use_is_one_line_naming_the_fix(view, capsys):
    assert main(["measure-delay", "--trials", "1", "--vision", "ideal", "--live", "--live-port",
                 str(view.server.port)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--live-port {view.server.port}" in err[0] and "--live-port 0" in err[0]
