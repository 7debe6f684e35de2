"""The loop's compiled kernels against the NumPy code they replace (same numbers to 1e-12)."""

import numpy as np
import pytest

from testbed.loop.drive import DriveMapper
from testbed.loop.estimator import PoseEstimator
from testbed.loop.scenario import LimitsSpec, load_scenario
from testbed.loop.standins import IdealVision


@pytest.mark.parametrize("quantised", [False, True])
def test_drive_kernel_matches_the_numpy_mapping_step_after_step(quantised):
    rng = np.random.default_rng(3)
    compiled = DriveMapper(5, LimitsSpec(), 0.025, quantised=quantised)
    reference = DriveMapper(5, LimitsSpec(), 0.025, quantised=quantised)
    saturated_seen = stopped_seen = 0
    for k in range(400):
        # small commands (rounding near whole steps), large ones (speed limits), jumps (acceleration)
        u = rng.normal(0.0, [0.002, 0.05, 0.5][k % 3], (5, 2))
        headings = rng.uniform(-20.0, 20.0, 5)
        stopped = rng.random(5) < 0.15
        dt = [1 / 30, 2 / 30, 0.0][k % 3 if k % 17 == 0 else 0]
        a = compiled.map(u, headings, dt, stopped)
        b = reference.map_reference(u, headings, dt, stopped)
        np.testing.assert_array_equal(a.steps, b.steps)
        np.testing.assert_array_equal(a.saturated, b.saturated)
        np.testing.assert_allclose(a.vw, b.vw, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.u_applied, b.u_applied, rtol=0, atol=1e-12)
        np.testing.assert_allclose(compiled.previous_vw, reference.previous_vw, rtol=0, atol=1e-12)
        saturated_seen += int(a.saturated.sum())
        stopped_seen += int(stopped.sum())
    assert saturated_seen > 100 and stopped_seen > 100  # every branch was exercised


def test_drive_kernel_treats_nan_commands_as_zero():
    command = DriveMapper(2, LimitsSpec(), 0.025).map(np.array([[np.nan, 0.01], [np.nan, np.nan]]), np.zeros(2), 1.0)
    finite = DriveMapper(2, LimitsSpec(), 0.025).map(np.array([[0.0, 0.01], [0.0, 0.0]]), np.zeros(2), 1.0)
    np.testing.assert_array_equal(command.steps, finite.steps)
    assert command.steps[0, 0] == -command.steps[0, 1] != 0  # a turn on the spot from uy alone
    assert np.all(np.isfinite(command.u_applied))


def test_drive_kernel_takes_an_unknown_heading_as_zero():
    u = np.array([[0.01, 0.02], [0.02, -0.01]])
    unknown = DriveMapper(2, LimitsSpec(), 0.025).map(u, np.array([np.nan, 0.7]), 1.0)
    known = DriveMapper(2, LimitsSpec(), 0.025).map(u, np.array([0.0, 0.7]), 1.0)
    np.testing.assert_array_equal(unknown.steps, known.steps)
    assert np.all(np.isfinite(unknown.vw)) and np.all(unknown.steps[0] != 0)


def test_heading_kernel_matches_the_numpy_prediction():
    rng = np.random.default_rng(4)
    est = PoseEstimator(4)
    t = 0.0
    for k in range(120):
        t += 1 / 30
        seen = rng.random(4) < 0.8
        est.observe(t, rng.normal(size=(4, 3)), seen)
        est.command(t + 0.5 + rng.uniform(0.0, 0.06, 4), rng.normal(0.0, 1.0, (4, 2)))
        targets = t + 0.55 + rng.uniform(-0.1, 0.1, 4)
        np.testing.assert_allclose(est.predict_heading(targets), est.predict_heading_reference(targets),
                                   rtol=0, atol=1e-12)
    # the history is trimmed but keeps what the oldest sighting needs
    assert est._end - est._start < 60


def test_fixed_time_kernel_matches_the_numpy_law():
    from testbed.control.protocols import FixedTimeProtocol

    rng = np.random.default_rng(5)
    zeta = rng.normal(0.0, 0.1, (6, 2)) * rng.choice([0.0, 1e-6, 1.0, 10.0], (6, 2))
    for law in (FixedTimeProtocol(0.5, 0.5, 19, 21), FixedTimeProtocol(1.0, 2.0, 7, 9, gamma=0.3),
                FixedTimeProtocol(1.0, 1.0, 3, 5, gamma=0.2, boundary_layer=0.01),
                FixedTimeProtocol(1.0, 1.0, 3, 5, gamma=0.2, boundary_layer=0.01, boundary_shape="tanh")):
        np.testing.assert_allclose(law.control(zeta), law.control_reference(zeta), rtol=1e-13, atol=1e-15)


def test_ideal_detections_kernel_matches_the_numpy_stand_in():
    scenario = load_scenario("paper-static")
    vision = IdealVision(scenario, np.random.default_rng(7))
    rng = np.random.default_rng(7)
    start = np.random.default_rng(1).normal(size=(4, 3))
    end = start + np.random.default_rng(2).normal(0.0, 2.0, (4, 3))  # turns beyond pi too
    obs = vision.observe(0, 0.0, start, end)
    mid = start.copy()
    mid[:, :2] = (start[:, :2] + end[:, :2]) / 2
    mid[:, 2] = start[:, 2] + np.angle(np.exp(1j * (end[:, 2] - start[:, 2]))) / 2
    mid[:, :2] += rng.normal(0.0, scenario.vision.position_noise, (4, 2))
    mid[:, 2] += rng.normal(0.0, scenario.vision.heading_noise, 4)
    np.testing.assert_allclose(obs.poses, mid, rtol=0, atol=1e-12)
    assert obs.seen.all()


def test_command_rows_kernel_lays_out_the_log_columns():
    from testbed.loop.log_rows import fill_command_rows
    from testbed.loop.runlog import COMMAND_COLUMNS

    rng = np.random.default_rng(8)
    u, ua, vw = rng.normal(size=(3, 3, 2))
    steps = rng.integers(-1000, 1000, (3, 2))
    saturated, stopped = np.array([True, False, True]), np.array([False, False, True])
    sent = np.array([1.0, 1.1, 1.2])
    rows = np.full((3, len(COMMAND_COLUMNS)), -1.0)
    fill_command_rows(rows, 12.0, 0.4, u, ua, vw, steps, saturated, stopped, sent)
    col = {name: k for k, name in enumerate(COMMAND_COLUMNS)}
    assert rows[:, col["robot"]].tolist() == [1, 2, 3] and np.all(rows[:, col["frame"]] == 12)
    np.testing.assert_array_equal(rows[:, [col["u_x"], col["u_y"]]], u)
    np.testing.assert_array_equal(rows[:, [col["u_applied_x"], col["u_applied_y"]]], ua)
    np.testing.assert_array_equal(rows[:, [col["v"], col["w"]]], vw)
    np.testing.assert_array_equal(rows[:, [col["left"], col["right"]]], steps)
    assert rows[:, col["saturated"]].tolist() == [1, 0, 1] and rows[:, col["stopped"]].tolist() == [0, 0, 1]
    np.testing.assert_array_equal(rows[:, col["t_send"]], sent)


def test_pose_prediction_kernel_matches_the_numpy_arcs():
    rng = np.random.default_rng(9)
    est = PoseEstimator(4)
    t = 0.0
    for k in range(90):
        t += 1 / 30
        seen = rng.random(4) < [1.0, 0.5, 0.05, 0.0]  # robot 4 is never seen: its row stays NaN
        est.observe(t, rng.normal(size=(4, 3)), seen)
        est.command(t + 0.5 + rng.uniform(0.0, 0.06, 4), rng.normal(0.0, [0.05, 2.0], (4, 2)))
        for when in (t, t + 0.3, t + 2.0):
            for robots in (None, ~seen):
                np.testing.assert_allclose(est.predict(when, robots), est.predict_reference(when, robots),
                                           rtol=0, atol=1e-12)
    assert np.isnan(est.predict(t)[3]).all()


def test_detection_row_kernel_lays_out_the_log_columns():
    from testbed.loop.log_rows import fill_detection_row
    from testbed.loop.runlog import detection_columns

    poses = np.array([[0.1, 0.2, 0.3], [np.nan, np.nan, np.nan], [0.4, 0.5, 0.6]])
    seen = np.array([True, False, True])
    row = np.zeros(len(detection_columns(3)))
    fill_detection_row(row, 7.0, 0.25, 0.37, 0.39, seen, poses)
    named = dict(zip(detection_columns(3), row))
    assert (named["frame"], named["t_exposure"], named["t_ready"], named["t_control"]) == (7, 0.25, 0.37, 0.39)
    assert [named[f"seen_{i}"] for i in (1, 2, 3)] == [1, 0, 1]
    assert [named["x_3"], named["y_3"], named["heading_3"]] == [0.4, 0.5, 0.6]
    assert np.isnan(named["x_2"]) and named["heading_1"] == 0.3
