import json

from testbed.cli import main


def test_emulate_writes_a_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["emulate", "--vision", "ideal", "--duration", "2", "--out", str(out), "--no-progress"]) == 0
    for name in ("scenario.toml", "truth.csv", "detections.csv", "commands.csv", "events.csv", "log.npz",
                 "report.md", "report.json", "figures/trajectories.png", "figures/states.png"):
        assert (out / name).is_file(), name
    report = json.loads((out / "report.json").read_text())
    assert report["scenario"] == "paper-static" and report["duration_s"] == 2.0
    assert "run folder" in capsys.readouterr().out


def test_bad_override_is_a_clear_error(capsys):
    assert main(["emulate", "--set", "controller.m=21", "--check"]) == 2
    err = capsys.readouterr().err
    assert "controller.m" in err and "less than controller.n" in err
    assert main(["emulate", "--set", "controller=1", "--check"]) == 2


def test_list_and_check(capsys):
    assert main(["emulate", "--list"]) == 0
    assert "paper-rotating" in capsys.readouterr().out
    assert main(["emulate", "paper-rotating", "--check"]) == 0
    assert "period = 50.2655" in capsys.readouterr().out


def test_measure_delay_finds_the_inherent_delay(tmp_path, capsys):
    out = tmp_path / "delay.json"
    assert main(["measure-delay", "--vision", "ideal", "--set", "delays.added=0", "--trials", "1",
                 "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    # camera 0.123 s + processing 0.015 s + links 0.010-0.055 s, seen to within about a frame
    assert 0.13 < result["suggested_h_s"] < 0.24
    means = [r["mean_s"] for r in result["robots"]]
    assert means[-1] > means[0]  # later robots in the send order and on slower links see it later
    assert "suggested controller.h" in capsys.readouterr().out


def test_realtime_pty_drives_robots_in_another_process_through_pseudo_terminals(tmp_path):
    out = tmp_path / "pty"
    assert main(["emulate", "--realtime", "--ports", "pty", "--vision", "ideal", "--duration", "2.5",
                 "--set", "delays.added=0", "--out", str(out), "--no-figures", "--no-progress"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["robots_mode"] == "pty"
    from testbed.loop.runlog import read_log

    truth = read_log(out).table("truth")
    moved = abs(truth[-1, 1:] - truth[0, 1:]).reshape(-1, 3)[:, :2].max()
    assert moved > 0.01  # the poses published by the other process show the commanded motion
    # the other process reports when each firmware took its command: delays are measured
    assert report["loop_delay_s"]["count"] > 100 and 0.12 < report["loop_delay_s"]["mean"] < 0.5


def test_video_of_the_annotated_camera_view(tmp_path):
    import cv2

    out = tmp_path / "video"
    assert main(["emulate", "--vision", "localiser", "--duration", "1", "--out", str(out), "--video",
                 "--no-progress"]) == 0
    capture = cv2.VideoCapture(str(out / "annotated.mp4"))
    frames = 0
    while capture.read()[0]:
        frames += 1
    capture.release()
    assert frames >= 25
    assert (out / "figures" / "snapshots.png").is_file()


def test_progress_bar_shows_the_starting_note_until_the_first_update():
    import io

    from testbed.loop.progress import ProgressBar

    stream = io.StringIO()
    bar = ProgressBar(10.0, "run", stream=stream, width=4, starting="starting " + "q" * 80)
    assert stream.getvalue() == "\rrun starting " + "q" * 80
    bar.update(5.0)
    last = stream.getvalue().split("\r")[-1]
    # the bar line is padded over the longer note, so nothing of the note is left on screen
    assert last.startswith("run [##..]") and "q" not in last and len(last) == len("run starting ") + 80
