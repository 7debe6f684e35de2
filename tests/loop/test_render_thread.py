"""Rendering on a worker thread: the same run folder as rendering in line, and held inputs
pushed to the predictor as one duration."""

import json
import sys
import threading

import numpy as np
import pytest

from testbed.loop.controllers import ControlStep
from testbed.loop.scenario import load_scenario
from testbed.loop.session import emulate

#: Report entries that measure the machine, not the run.
TIMING_KEYS = {"wall_time_s", "speed_vs_realtime", "stage_ms_per_frame", "overlapped_stages"}


def _folder_contents(folder):
    files = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path.suffix in (".csv", ".toml"):
            files[path.name] = path.read_bytes()
    with np.load(folder / "log.npz") as npz:
        arrays = {name: npz[name] for name in npz.files}
    report = {k: v for k, v in json.loads((folder / "report.json").read_text()).items() if k not in TIMING_KEYS}
    return files, arrays, report


@pytest.mark.parametrize("seed, server", [(1, True), (4, True), (4, False)])
def test_the_render_worker_leaves_the_same_run_folder(tmp_path, monkeypatch, seed, server):
    # 1.5 s: the first control steps, a dropped frame or two and the first commands applied
    if not server:
        _without_render_server(monkeypatch)
    s = load_scenario("paper-static").with_overrides({"duration": 1.5, "seed": seed, "camera.drop_rate": 0.05})
    inline = emulate(s, tmp_path / "inline", vision="localiser", robots="emulated", figures=False,
                     render_thread=False)
    worker = emulate(s, tmp_path / "worker", vision="localiser", robots="emulated", figures=False,
                     render_thread=True)
    # (the render server also measures the tracked frames' markers, on its thread)
    assert inline.report["overlapped_stages"] == []
    assert worker.report["overlapped_stages"] == (["render", "measure"] if server else ["render"])
    assert worker.report["frames_dropped"] > 0 and worker.report["control_steps"] > 30
    files_a, arrays_a, report_a = _folder_contents(tmp_path / "inline")
    files_b, arrays_b, report_b = _folder_contents(tmp_path / "worker")
    assert files_a.keys() == files_b.keys() and files_a == files_b
    for name in arrays_a:
        np.testing.assert_array_equal(arrays_a[name], arrays_b[name])
    assert report_a == report_b
    assert np.isfinite(arrays_b["detections"][:, 5]).any()  # the localiser did find robots


def _without_render_server(monkeypatch):
    """Feeds render on a Python worker thread (as for frames the render server cannot draw)."""
    from testbed.camera import render_server

    monkeypatch.setattr(render_server.RenderServer, "for_vision", classmethod(lambda cls, vision: None))


def test_a_render_error_on_the_worker_stops_the_run_and_the_robots(monkeypatch):
    from testbed.loop import rendered

    def broken(self, exposure, poses_start, poses_end):
        raise RuntimeError("renderer broke")

    _without_render_server(monkeypatch)
    monkeypatch.setattr(rendered.RenderedVision, "render", broken)
    s = load_scenario("paper-static").with_overrides({"duration": 1.0})
    before = sys.getswitchinterval()
    with pytest.raises(RuntimeError, match="renderer broke"):
        emulate(s, None, vision="localiser", robots="emulated", figures=False, render_thread=True)
    assert sys.getswitchinterval() == before
    assert not [t for t in threading.enumerate() if t.name.startswith("render")]


def test_a_render_server_error_stops_the_run_and_leaves_no_thread(monkeypatch):
    from testbed.camera import render_server

    def broken(*args):
        raise RuntimeError("server broke")

    monkeypatch.setattr(render_server, "serve", broken)
    s = load_scenario("paper-static").with_overrides({"duration": 1.0})
    with pytest.raises(render_server.ServerError, match="server broke"):
        emulate(s, None, vision="localiser", robots="emulated", figures=False, render_thread=True)
    assert not [t for t in threading.enumerate() if t.name.startswith("render")]


def test_the_worker_and_switch_interval_go_back_when_finishing_the_log_fails(monkeypatch):
    from testbed.loop.runner import ClosedLoop

    def broken(self, force):
        raise OSError("disk full")

    monkeypatch.setattr(ClosedLoop, "_log_commands", broken)
    s = load_scenario("paper-static").with_overrides({"duration": 0.5})
    before = sys.getswitchinterval()
    with pytest.raises(OSError, match="disk full"):
        emulate(s, None, vision="localiser", robots="emulated", figures=False, render_thread=True)
    assert sys.getswitchinterval() == before
    assert not [t for t in threading.enumerate() if t.name.startswith("render")]


class _Recorder:
    """A controller whose integral logs every push (with and without a held duration)."""

    def __init__(self, with_duration):
        self.pushes = []
        if with_duration:
            self.record_applied = lambda u, duration=None: self.pushes.append((u.copy(), duration))
        else:
            self.record_applied = lambda u: self.pushes.append((u.copy(), None))

    def compute(self, t, positions):
        return np.zeros((len(positions), 2))


def test_held_inputs_are_pushed_once_with_their_duration_or_once_per_period():
    u = np.ones((4, 2))
    with_duration = _Recorder(True)
    ControlStep(with_duration).applied(u, 3 / 30, 1 / 30)
    assert len(with_duration.pushes) == 1 and with_duration.pushes[0][1] == pytest.approx(0.1)
    without = _Recorder(False)
    ControlStep(without).applied(u, 3 / 30, 1 / 30)
    assert len(without.pushes) == 3


def test_dropped_frames_reach_the_predictor_as_held_durations():
    s = load_scenario("paper-static").with_overrides({"duration": 4.0, "camera.drop_rate": 0.2})
    recorder = _Recorder(True)
    result = emulate(s, None, vision="ideal", robots="emulated", figures=False, controller=recorder)
    held = [d for _, d in recorder.pushes if d is not None]
    assert result.report["frames_dropped"] > 5 and held
    # every held push covers whole missed periods; with the nominal pushes they span the run
    periods = np.array(held) * 30
    np.testing.assert_allclose(periods, np.round(periods), atol=1e-6)
    nominal = sum(d is None for _, d in recorder.pushes)
    assert nominal == result.report["control_steps"]
    assert (nominal + periods.sum()) / 30 == pytest.approx(4.0, abs=0.2)


def test_a_missing_marker_makes_the_loop_search_the_next_frame_in_full():
    from types import SimpleNamespace

    from testbed.loop.rendered import LOOP_MISSING_RETRY_FRAMES, RenderedVision

    s = load_scenario("paper-static")
    vision = RenderedVision(s, np.random.default_rng(0))
    assert vision.localiser.full_search_interval > LOOP_MISSING_RETRY_FRAMES

    class Stub:
        def __init__(self):
            self.requests, self.calls, self.full_next = 0, 0, True

        def locate(self, frame):
            self.calls += 1
            full, self.full_next = self.full_next, False
            ids = [1, 2, 3] if self.calls < 40 else [1, 2, 3, 4]   # robot 4 missing at first
            return SimpleNamespace(ids=np.array(ids), poses=np.zeros((len(ids), 3)), confidence=np.ones(len(ids)),
                                   t_exposure=0.0, full_search=full)

        def request_full_search(self):
            self.requests += 1
            self.full_next = True

    stub = vision.localiser = Stub()
    frame = SimpleNamespace(image=None)
    seen = [vision.locate(frame).seen.all() for _ in range(60)]
    # a full search every LOOP_MISSING_RETRY_FRAMES frames while robot 4 is missing, none after
    assert stub.requests == 39 // (LOOP_MISSING_RETRY_FRAMES + 1)
    assert not any(seen[:39]) and all(seen[39:])


@pytest.mark.parametrize("server", [True, False])
def test_the_switch_interval_is_lowered_only_for_a_python_render_worker(monkeypatch, server):
    # (a render server never takes the GIL: the interpreter's interval stays)
    from testbed.loop import feeds

    if not server:
        _without_render_server(monkeypatch)
    seen = []
    workers = []
    original = feeds.EmulatedFeed._processed

    def spy(self, *args):
        seen.append(sys.getswitchinterval())
        workers.append(type(self._worker).__name__)
        return original(self, *args)

    before = sys.getswitchinterval()
    s = load_scenario("paper-static").with_overrides({"duration": 0.5})
    monkeypatch.setattr(feeds.EmulatedFeed, "_processed", spy)
    emulate(s, None, vision="localiser", robots="emulated", figures=False, render_thread=True)
    assert set(workers) == {"RenderServer" if server else "RenderWorker"}
    if server:
        assert seen and min(seen) == max(seen) == before
    else:
        assert seen and max(seen) <= feeds.RENDER_SWITCH_INTERVAL
    assert sys.getswitchinterval() == before
    seen.clear()
    emulate(s, None, vision="localiser", robots="emulated", figures=False, render_thread=False)
    assert seen and min(seen) == before
