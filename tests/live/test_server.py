"""The live view without a browser: what the server refuses, the stop path, and that watching a
run changes nothing in its log."""

from __future__ import annotations

import http.client
import json
import threading
import time

import numpy as np
import pytest

from testbed.live.server import is_loopback
from testbed.live.view import LiveView
from testbed.loop.scenario import load_scenario
from testbed.loop.shutdown import StopRequested, ending_of, request_stop, run_guard
from tests.live.conftest import read_events


@pytest.fixture
def view():
    live = LiveView("127.0.0.1", 0, stream=open("/dev/null", "w"))
    live.start()
    try:
        yield live
    finally:
        live.close(linger=0)
        live.stream.close()


def _request(view, method, path, headers=None, body=None):
    connection = http.client.HTTPConnection("127.0.0.1", view.server.port, timeout=5)
    try:
        connection.request(method, path, body=body, headers=headers or {})
        response = connection.getresponse()
        return response.status, response.read().decode(errors="replace")
    finally:
        connection.close()


def test_only_post_stop_with_its_header_from_this_origin_asks_for_a_stop(view, monkeypatch):
    asked = []
    monkeypatch.setattr(view, "request_stop", lambda: asked.append(1) or True)
    host = f"127.0.0.1:{view.server.port}"
    assert _request(view, "POST", "/stop")[0] == 400                                  # no X-Live-Stop header
    assert _request(view, "POST", "/stop", {"X-Live-Stop": "1", "Host": "attacker.example"})[0] == 403
    assert _request(view, "POST", "/stop", {"X-Live-Stop": "1", "Origin": "http://attacker.example"})[0] == 403
    assert _request(view, "POST", "/anything", {"X-Live-Stop": "1"})[0] == 405
    for method in ("PUT", "DELETE", "PATCH", "OPTIONS"):
        assert _request(view, method, "/stop", {"X-Live-Stop": "1"})[0] == 405
    assert asked == []
    status, body = _request(view, "POST", "/stop", {"X-Live-Stop": "1", "Origin": f"http://{host}"})
    assert status == 202 and json.loads(body)["stopping"] is True
    assert asked == [1]


def test_the_page_and_its_files_come_from_the_package_and_nothing_else_is_served(view):
    status, page = _request(view, "GET", "/")
    assert status == 200 and "/static/live.js" in page and "http" not in page.replace("http-equiv", "")
    for name in ("live.js", "live.css"):
        status, text = _request(view, "GET", f"/static/{name}")
        assert status == 200 and len(text) > 500
        assert "http://" not in text and "https://" not in text  # no asset from the network
    assert _request(view, "GET", "/static/../server.py")[0] == 404
    assert _request(view, "GET", "/static/view.py")[0] == 404
    assert _request(view, "GET", "/frame.jpg")[0] == 404  # no frame yet
    assert _request(view, "GET", "/", {"Host": "rebound.example:80"})[0] == 403


def test_request_stop_takes_ctrl_c_s_path_and_names_who_asked():
    with pytest.raises(StopRequested) as stopped:
        with run_guard():
            threading.Timer(0.05, request_stop, args=("stopped from the live view",)).start()
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                time.sleep(0.01)  # a blocking wait, as the wall-clock loop's, is interrupted
    assert isinstance(stopped.value, KeyboardInterrupt)  # every `except Exception` lets it through
    assert ending_of(stopped.value) == "stopped from the live view"
    assert request_stop("no run") is False  # outside a run there is nothing to stop


def test_loopback_names():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1") and is_loopback("[::1]")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5") and not is_loopback("example.org")


def _watch(view, stop: threading.Event, seen: list) -> None:
    """A page: reads the event stream and fetches every frame it announces."""
    def on_event(event, data):
        seen.append(event)
        if event == "frame" and data["jpeg"]:
            frame = http.client.HTTPConnection("127.0.0.1", view.server.port, timeout=5)
            frame.request("GET", f"/frame.jpg?i={data['index']}")
            body = frame.getresponse().read()
            seen.append("jpeg" if body[:2] == b"\xff\xd8" else "not a jpeg")
            frame.close()

    read_events(view.server.port, on_event, stop)


def test_a_watched_run_logs_exactly_what_an_unwatched_one_does(view):
    from testbed.loop.session import emulate

    scenario = load_scenario("paper-static").with_overrides({"duration": 2.0})
    plain = emulate(scenario, None, vision="localiser", figures=False)
    stop, seen = threading.Event(), []
    page = threading.Thread(target=_watch, args=(view, stop, seen), daemon=True)
    page.start()
    deadline = time.monotonic() + 5
    while not view.clients and time.monotonic() < deadline:
        time.sleep(0.01)
    view.image_period = 0.0  # every frame encoded that the worker reaches: the most a page costs
    watched = emulate(scenario, None, vision="localiser", figures=False, live=view)
    view._wake.set()
    time.sleep(0.5)
    stop.set()
    for name in ("truth", "detections", "commands", "events"):
        a, b = plain.log.table(name), watched.log.table(name)
        assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True), name
    assert "setup" in seen and "state" in seen and "jpeg" in seen and "not a jpeg" not in seen
    assert view.encoded > 0


def test_a_stop_is_raised_at_the_loop_s_next_frame(view):
    from testbed.loop.observations import Observation

    assert view.request_stop() is True
    obs = Observation(0.0, np.zeros((4, 3)), np.ones(4, dtype=bool))
    with pytest.raises(StopRequested, match="stopped from the live view"):
        view.frame(0.0, obs)
    view.frame(0.1, obs)  # raised once; a second press is ignored like a second Ctrl-C
    assert view.request_stop() is False
    view.frame(0.2, obs)


def test_a_stop_with_no_frame_coming_signals_the_main_thread():
    live = LiveView("127.0.0.1", 0, stream=open("/dev/null", "w"))
    with pytest.raises(StopRequested, match="stopped from the live view"):
        with run_guard():
            live.request_stop()
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                time.sleep(0.01)  # a wait with no frame, as while the run starts
    live.stream.close()


def test_a_marker_not_seen_is_drawn_at_its_last_position_and_flagged_lost_once_the_robot_is_stopped():
    from types import SimpleNamespace

    from testbed.loop.build import formation_of
    from testbed.loop.observations import Observation
    from testbed.loop.rendered import RenderedVision

    scenario = load_scenario("paper-static")
    vision = RenderedVision(scenario, np.random.default_rng(0))
    live = LiveView("127.0.0.1", 0)  # not started: its messages are read directly
    live.setup(scenario, formation_of(scenario), calibration=vision.calibration, landmarks=[(0, -0.45, 0.45)])
    loop = SimpleNamespace(lost=np.zeros(4, dtype=bool))
    live.attach(loop)
    poses = np.array([[0.1, 0.2, 0.0], [-0.2, 0.1, 1.0], [0.0, -0.3, 2.0], [0.3, 0.0, -1.0]])
    live.frame(0.0, Observation(0.0, poses, np.ones(4, dtype=bool)))
    live._tick()
    gone = poses.copy()
    gone[1] = np.nan
    loop.lost = np.array([False, True, False, False])
    live.frame(0.5, Observation(0.5, gone, np.array([True, False, True, True])))
    live._tick()
    markers = live._markers(live._last_sample)
    assert [m["seen"] for m in markers] == [True, False, True, True]
    assert markers[1]["lost"] and markers[1]["known"] and markers[1]["xy"] == [-0.2, 0.1]  # last seen there
    centre = vision.to_pixels(np.array([[-0.2, 0.1]]))[0]
    assert np.allclose(np.mean(markers[1]["outline"][:16], axis=0), centre, atol=1.0)  # the calibration's pixels
    state = live._last_state
    assert state["robots"][1]["lost"] and not state["robots"][1]["seen"]
    assert state["robots"][0]["link"] == "no link"  # a loop without robots
    # the landmark is where the camera model puts it, on the floor
    lm = live._setup["landmarks"][0]
    assert np.allclose(lm["px"], vision.model.project(np.array([[-0.45, 0.45, 0.0]]))[0], atol=0.5)
