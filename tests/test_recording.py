"""Raw recordings: lossless frames with their timestamps, replayed through the real-robot path."""

import numpy as np
import pytest

from testbed.camera import sources
from testbed.cli import main


FFV1 = sources.RAW_FOURCC


def _frames(n=4, shape=(48, 64)):
    rng = np.random.default_rng(3)
    return [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(n)]


@pytest.mark.parametrize("fourcc", [FFV1, "XXXX"])  # XXXX: no writer, the PNG folder
def test_a_raw_recording_gives_back_every_pixel_and_time(tmp_path, monkeypatch, fourcc):
    monkeypatch.setattr(sources, "RAW_FOURCC", fourcc)
    frames = _frames()
    with sources.RawRecorder(tmp_path, 64, 48, fps=30) as recorder:
        for k, image in enumerate(frames):
            recorder.write(image, k, k / 30 + 0.004, k / 30 + 0.1, 0.008)
    assert (recorder.path.suffix == ".mkv") == (fourcc == FFV1 and sources.lossless_video_available())
    source = sources.open_recording(tmp_path)  # the run folder names its recording
    assert source.replay and (source.width, source.height) == (64, 48)
    got = [source.read() for _ in frames]
    assert source.read() is None
    source.close()
    for k, (frame, image) in enumerate(zip(got, frames)):
        np.testing.assert_array_equal(frame.image, image)
        assert (frame.index, frame.t_exposure, frame.t_ready, frame.exposure) == (k, k / 30 + 0.004, k / 30 + 0.1, 0.008)


def test_a_missing_recording_gets_file_advice_not_camera_advice(tmp_path, capsys):
    code = main(["run", "paper-static", "--camera", str(tmp_path / "missing.avi"), "--calib", "calib/synthetic.json",
                 "--robot", "1=/dev/null", "--robot", "2=/dev/null", "--robot", "3=/dev/null", "--robot",
                 "4=/dev/null", "--dry-run", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 2 and "no such recording" in err and "missing.avi" in err
    assert "video' group" not in err and "v4l2" not in err


def _detections(folder):
    table = np.genfromtxt(folder / "detections.csv", delimiter=",", names=True)
    names = [n for n in table.dtype.names if n.startswith(("seen_", "x_", "y_", "heading_"))] + ["t_exposure"]
    return {int(row["frame"]): np.array([row[n] for n in names]) for row in table}


@pytest.mark.wall_clock  # 1 s replays: the first commands leave at about 0.6 s
def test_a_recorded_run_replays_through_the_real_robot_path_with_the_same_detections(tmp_path, capsys,
                                                                                   monkeypatch):
    from testbed.loop import rendered

    # periodic full searches within the 1 s run (30 frames), so the replay must follow the emulated
    # loop's search schedule, not only its tracking
    monkeypatch.setattr(rendered, "LOOP_FULL_SEARCH_INTERVAL", 7)
    robots = [a for i in range(1, 5) for a in ("--robot", f"{i}=/dev/null")]
    emulated = tmp_path / "emulated"
    assert main(["emulate", "--duration", "1", "--record", "--no-figures", "--no-progress", "--out", str(emulated)]) == 0
    assert (emulated / "calib.json").is_file() and sources.recording_in(emulated) is not None
    # replayed on the wall clock, dry run (no robot port is opened), recorded again
    first = tmp_path / "replay"
    assert main(["run", "paper-static", "--duration", "1", "--camera", str(emulated), "--calib",
                 str(emulated / "calib.json"), *robots, "--dry-run", "--no-figures", "--no-progress", "--record",
                 "--out", str(first)]) == 0
    second = tmp_path / "replay-of-replay"
    assert main(["run", "paper-static", "--duration", "1", "--camera", str(first), "--calib",
                 str(emulated / "calib.json"), *robots, "--dry-run", "--no-figures", "--no-progress",
                 "--out", str(second)]) == 0
    capsys.readouterr()
    original, replay, again = _detections(emulated), _detections(first), _detections(second)
    # every frame of a replay is localised in order (none skipped as stale), from the first one on
    assert sorted(replay) == sorted(original)[: len(replay)] and len(replay) >= 5
    common = sorted(set(replay) & set(again))
    assert len(common) >= 5
    for k in common:  # the same localiser on the same pixels: the same detections
        np.testing.assert_array_equal(again[k], replay[k])
    for k in sorted(replay):  # and as in emulation, full searches included
        np.testing.assert_allclose(replay[k], original[k], rtol=0, atol=1e-9)
