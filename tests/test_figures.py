"""Run figures: one colour per robot, the final state, events and contacts found where they are."""

import numpy as np

from testbed.loop import figures
from testbed.loop.runlog import EVENT_CODES, LogData


def test_the_camera_pictures_and_the_plots_give_robot_i_the_same_colour():
    for i in range(12):
        r, g, b = (round(255 * c) for c in figures.robot_colour(i))
        assert figures.ROBOT_COLOURS_BGR[i % len(figures.ROBOT_COLOURS_BGR)] == (b, g, r)
    assert len(set(figures.ROBOT_COLOURS_RGB)) == len(figures.ROBOT_COLOURS_RGB)


def test_contacts_are_the_periods_when_two_bodies_overlap():
    t = np.arange(0.0, 3.0, 0.1)
    far = np.column_stack([np.full_like(t, 0.3), np.zeros_like(t), np.zeros_like(t)])
    a = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)])
    b = a.copy()
    b[:, 0] = np.where((t >= 1.0 - 1e-9) & (t < 2.0 - 1e-9), 0.05, 0.2)  # 5 cm apart: touching (r = 3.7 cm)
    truth = np.column_stack([t, a, far, b])
    (start, end, i, j), = figures.contact_intervals(truth, 0.037)
    assert (i, j) == (1, 3) and start == np.float64(t[10]) and end == np.float64(t[20])


def test_events_are_named_and_kept_with_their_robots():
    columns = {"events": ("t", "robot", "code"), "truth": ("t", "x_1", "y_1", "heading_1")}
    table = np.array([[1.0, 2, EVENT_CODES["marker_lost"]], [1.5, 2, EVENT_CODES["marker_found"]],
                      [2.0, 0, EVENT_CODES["frame_dropped"]], [2.5, 1, 99]])
    log = LogData({"events": table, "truth": np.zeros((1, 4))}, columns)
    events = {name: (list(t), list(r)) for name, t, r in figures.run_events(log)}
    assert events["marker lost"] == ([1.0], [2]) and events["frame dropped"] == ([2.0], [0])
    assert "event 99" in events  # a code this version does not know is still shown


def test_unreachable_periods_run_from_each_loss_to_the_robots_next_answer():
    columns = {"events": ("t", "robot", "code"), "truth": ("t", "x_1", "y_1", "heading_1")}
    lost, back = EVENT_CODES["robot_unreachable"], EVENT_CODES["robot_back"]
    table = np.array([[2.0, 2, lost], [3.0, 2, lost], [5.0, 2, back], [7.0, 1, back], [8.0, 3, lost],
                      [9.0, 2, lost]])
    log = LogData({"events": table, "truth": np.zeros((1, 4))}, columns)
    periods = figures.unreachable_intervals(figures.run_events(log), 12.0)
    assert periods == [(2.0, 5.0, 2), (9.0, 12.0, 2), (8.0, 12.0, 3)]  # robot 3 never came back
    names = [name for name, _, _ in figures.run_events(log)]
    assert len({figures._EVENT_STYLE.get(n) for n in names}) == len(names)  # kinds told apart


def test_a_run_leaves_every_figure_and_the_snapshots_end_with_the_final_state(tmp_path):
    from testbed.loop.scenario import load_scenario
    from testbed.loop.session import emulate

    scenario = load_scenario("paper-static").with_overrides(
        {"duration": 2.0, "report.snapshot_times": [0.0, 1.0, 2.0]})
    result = emulate(scenario, tmp_path / "run", vision="ideal", figures=True)
    made = result.report["figures"]
    assert set(made) == {"snapshots", "trajectories", "states", "error", "commands", "delays"}
    for path in made.values():
        assert (tmp_path / "run" / path).stat().st_size > 10_000
    # 2.0 s is the run's end, after its last frame: the last panel shows that frame
    from testbed.loop.session import FrameRecorder

    recorder = FrameRecorder(scenario, None)
    recorder.times = [0.0, 2.0]
    recorder.snapshots = [(0.0, np.zeros((2, 2, 3), np.uint8))]

    class Obs:
        t_exposure = 1.97
        seen = np.zeros(4, bool)
        poses = np.zeros((4, 3))
        image = None

    recorder._last = Obs()
    recorder.close()
    assert [t for t, _ in recorder.snapshots] == [0.0, 1.97]
