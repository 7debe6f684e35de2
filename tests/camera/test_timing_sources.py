"""Timing model statistics, and the camera sources (synthetic, recorded video, real camera errors)."""

import numpy as np
import pytest

from testbed.camera.sources import (CameraOpenError, CameraSource, RecordedVideoSource, SyntheticSource,
                                    VideoCaptureSource, VideoRecorder, timestamps_path)
from testbed.camera.synthetic import camera_from_settings
from testbed.camera.timing import FrameSchedule, TimingModel
from testbed.clock import VirtualClock
from testbed.errors import ConfigurationError


def _schedule(n, **kw):
    s = FrameSchedule(TimingModel(**kw), seed=kw.pop("seed", 4) if "seed" in kw else 4)
    return [s.next() for _ in range(n)]


def test_exposures_follow_the_frame_rate():
    frames = _schedule(100, fps=25.0, exposure=0.01, latency=0.05, latency_jitter=0.0)
    starts = np.array([f.t_start for f in frames])
    np.testing.assert_allclose(np.diff(starts), 0.04, atol=1e-12)
    assert all(f.t_end - f.t_start == pytest.approx(0.01) for f in frames)
    assert all(f.t_exposure == pytest.approx(f.t_start + 0.005) for f in frames)
    np.testing.assert_allclose([f.t_ready - f.t_end for f in frames], 0.05)


def test_latency_mean_and_jitter():
    frames = _schedule(20000, fps=30.0, exposure=0.008, latency=0.1, latency_jitter=0.01)
    latency = np.array([f.t_ready - f.t_end for f in frames])
    assert latency.mean() == pytest.approx(0.1, abs=0.0005)
    # A normal truncated at 3 sigma keeps 98.7 % of its variance.
    assert latency.std() == pytest.approx(0.01 * np.sqrt(0.9733), rel=0.03)
    assert latency.min() >= 0.1 - 3 * 0.01 - 1e-12 and latency.max() <= 0.1 + 3 * 0.01 + 1e-12


def test_frames_arrive_in_order_even_with_large_jitter():
    frames = [f for f in _schedule(5000, fps=60.0, exposure=0.005, latency=0.02, latency_jitter=0.02)
              if not f.dropped]
    ready = np.array([f.t_ready for f in frames])
    assert np.all(np.diff(ready) >= 0)
    assert np.all(ready >= np.array([f.t_end for f in frames]))


def test_drop_rate():
    n = 20000
    frames = _schedule(n, drop_rate=0.1)
    dropped = sum(f.dropped for f in frames)
    assert abs(dropped - 0.1 * n) < 4 * np.sqrt(n * 0.1 * 0.9)
    assert [f.index for f in frames] == list(range(n))


def test_timing_is_deterministic_per_seed():
    a = FrameSchedule(TimingModel(latency_jitter=0.01, drop_rate=0.2), seed=9)
    b = FrameSchedule(TimingModel(latency_jitter=0.01, drop_rate=0.2), seed=9)
    c = FrameSchedule(TimingModel(latency_jitter=0.01, drop_rate=0.2), seed=10)
    sa = [a.next() for _ in range(50)]
    assert sa == [b.next() for _ in range(50)]
    assert sa != [c.next() for _ in range(50)]


def test_bad_timing_is_named():
    with pytest.raises(ConfigurationError, match="exposure"):
        TimingModel(fps=30.0, exposure=0.05)
    with pytest.raises(ConfigurationError, match="drop_rate"):
        TimingModel(drop_rate=1.0)


def test_synthetic_source_waits_for_each_frame_on_the_clock():
    camera = camera_from_settings({"seed": 2, "drop_rate": 0.3, "latency": 0.08, "latency_jitter": 0.0})
    clock = VirtualClock()
    calls = []

    def scene_state(t):
        calls.append(t)
        return np.array([[0.05 * t, 0.0, 0.0]]), np.array([4])

    source = SyntheticSource(camera, scene_state, clock)
    assert isinstance(source, CameraSource)
    frames = [source.read() for _ in range(10)]
    assert all(f.t_ready == clock.now() or f.t_ready <= clock.now() for f in frames)
    assert clock.now() == pytest.approx(frames[-1].t_ready)
    indices = [f.index for f in frames]
    assert indices == sorted(indices) and indices[-1] > 9  # some frames were dropped
    assert source.last_truth.index == frames[-1].index
    # The scene was sampled at the start and end of each delivered exposure.
    assert calls[-2] == pytest.approx(indices[-1] / 30.0)
    assert calls[-1] == pytest.approx(indices[-1] / 30.0 + 0.008)
    assert source.last_truth.poses[0, 0] == pytest.approx(0.05 * (indices[-1] / 30.0 + 0.004))


def test_record_and_replay_keep_timestamps(tmp_path):
    camera = camera_from_settings({"seed": 3, "latency_jitter": 0.004})
    poses = np.array([[0.1, -0.1, 0.5], [-0.2, 0.2, 2.5]])
    frames = []
    path = tmp_path / "run.avi"
    with VideoRecorder(path, camera.width, camera.height, fps=30.0) as recorder:
        for _ in range(5):
            frame, _ = camera.capture(camera.next_exposure(), poses, poses, [0, 1])
            recorder.write(frame)
            frames.append(frame)
    assert timestamps_path(path).exists()
    clock = VirtualClock()
    with RecordedVideoSource(path, clock=clock) as replay:
        assert (replay.width, replay.height) == (1280, 720)
        replayed = []
        while (f := replay.read()) is not None:
            replayed.append(f)
    assert [f.index for f in replayed] == [f.index for f in frames]
    assert [f.t_exposure for f in replayed] == [f.t_exposure for f in frames]
    assert [f.t_ready for f in replayed] == [f.t_ready for f in frames]
    assert clock.now() == frames[-1].t_ready
    # MJPG at the default quality: close to the original.
    assert np.abs(replayed[2].image.astype(int) - frames[2].image.astype(int)).mean() < 2.0


def test_replay_errors_are_clear(tmp_path):
    with pytest.raises(CameraOpenError, match="does not exist"):
        RecordedVideoSource(tmp_path / "missing.avi")
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"not a video")
    with pytest.raises(CameraOpenError, match="cannot read video"):
        RecordedVideoSource(bad)


def test_missing_camera_gives_a_clear_error():
    with pytest.raises(CameraOpenError, match="could not open camera"):
        VideoCaptureSource("/dev/video-does-not-exist", VirtualClock())
