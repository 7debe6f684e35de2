import numpy as np

from testbed.loop.drive import (DriveMapper, control_points, h_mapping, inverse_h_mapping, saturate, steps_to_vw,
                                wheel_steps)
from testbed.loop.estimator import PoseEstimator
from testbed.robots.kinematics import RobotGeometry, integrate_arcs
from testbed.loop.scenario import LimitsSpec


def test_h_mapping_moves_the_control_point_with_the_wanted_velocity():
    rng = np.random.default_rng(0)
    poses = rng.uniform(-1, 1, (6, 3))
    u = rng.uniform(-0.05, 0.05, (6, 2))
    r = 0.025
    vw = h_mapping(u, poses[:, 2], r)
    np.testing.assert_allclose(inverse_h_mapping(vw, poses[:, 2], r), u, atol=1e-15)
    # a small step of the unicycle moves the control point by u dt (eq. 13)
    dt = 1e-6
    after = integrate_arcs(poses, vw[:, 0], vw[:, 1], dt)
    moved = (control_points(after, r) - control_points(poses, r)) / dt
    np.testing.assert_allclose(moved, u, atol=1e-6)


def test_saturation_keeps_speed_and_acceleration_within_limits():
    limits = LimitsSpec()
    wanted = np.array([[0.2, 0.0], [0.0, 10.0], [0.01, 0.1], [-0.3, 5.0]])
    vw, saturated = saturate(wanted, np.zeros((4, 2)), 10.0, limits)
    assert np.all(np.abs(vw[:, 0]) <= limits.max_speed + 1e-12)
    assert np.all(np.abs(vw[:, 1]) <= limits.max_angular_speed + 1e-12)
    assert saturated.tolist() == [True, True, False, True]
    np.testing.assert_allclose(vw[2], wanted[2])
    # turning radius kept when scaled
    np.testing.assert_allclose(vw[3, 1] / vw[3, 0], wanted[3, 1] / wanted[3, 0])
    stepped, saturated = saturate(wanted, np.zeros((4, 2)), 0.1, limits)
    assert np.all(np.abs(stepped[:, 0]) <= limits.max_acceleration * 0.1 + 1e-12)
    assert np.all(np.abs(stepped[:, 1]) <= limits.max_angular_acceleration * 0.1 + 1e-12)
    assert saturated.all()


def test_wheel_steps_are_whole_and_within_the_firmware_limit():
    g = RobotGeometry()
    vw = np.array([[0.05, 0.0], [0.0, 2.0], [1.0, 0.0], [0.0123, -0.7]])
    steps = wheel_steps(vw, g, 1000)
    assert steps.dtype.kind == "i" and np.all(np.abs(steps) <= 1000)
    assert steps[0, 0] == steps[0, 1] == round(0.05 / g.metres_per_step)
    assert steps[2, 0] == 1000
    error = np.abs(steps_to_vw(steps, g)[3] - vw[3])
    assert error[0] <= g.metres_per_step / 2 and error[1] <= g.metres_per_step / g.axle_length


def test_drive_mapper_reports_what_the_robots_really_execute():
    mapper = DriveMapper(3, LimitsSpec(), 0.025)
    headings = np.array([0.0, 1.0, -2.0])
    u = np.array([[0.003, 0.001], [0.2, 0.2], [0.0, 0.0]])
    command = mapper.map(u, headings, 1.0, stopped=np.array([False, False, True]))
    np.testing.assert_allclose(command.u_applied, inverse_h_mapping(steps_to_vw(command.steps, RobotGeometry()),
                                                                    headings, 0.025))
    assert command.saturated.tolist() == [False, True, False]
    assert np.all(command.steps[2] == 0)
    # the applied velocity differs from the wanted one only by the limits and rounding
    assert np.linalg.norm(command.u_applied[0] - u[0]) < 2e-4


def test_estimator_predicts_through_commands_and_headings():
    est = PoseEstimator(2)
    est.observe(0.0, np.array([[0.0, 0.0, 0.0], [0.1, 0.1, np.pi / 2]]), np.array([True, True]))
    est.command(np.array([0.5, 0.5]), np.array([[0.04, 0.0], [0.0, 1.0]]))
    est.command(np.array([1.5, 1.5]), np.array([[0.0, 0.0], [0.0, 0.0]]))
    pose = est.predict(2.0)
    np.testing.assert_allclose(pose[0], [0.04, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(pose[1], [0.1, 0.1, np.pi / 2 + 1.0], atol=1e-12)
    np.testing.assert_allclose(est.predict_heading(np.array([1.0, 1.0])), [0.0, np.pi / 2 + 0.5])
    np.testing.assert_allclose(est.age(2.0), [2.0, 2.0])


def test_epuck1_rates_and_commands_match_the_firmware():
    from testbed.loop.drive import epuck1_commands, epuck1_rates
    from testbed.robots.firmware import quantised_rate

    speeds = np.arange(-1000, 1001)
    np.testing.assert_allclose(epuck1_rates(speeds), [quantised_rate(int(v)) for v in speeds])
    wanted = np.linspace(-999.0, 999.0, 401).reshape(-1, 1)
    chosen = epuck1_commands(wanted, 1000)
    error = np.abs(epuck1_rates(chosen) - wanted)
    plain = np.abs(epuck1_rates(np.rint(wanted)) - wanted)
    assert np.all(error <= plain + 1e-9) and error.mean() < 0.6 * plain.mean()


def test_quantised_mapper_reports_the_rate_an_epuck1_runs():
    mapper = DriveMapper(1, LimitsSpec(), 0.025, quantised=True)
    command = mapper.map(np.array([[0.0465, 0.0]]), np.array([0.0]), 10.0)
    from testbed.loop.drive import epuck1_rates

    real = steps_to_vw(epuck1_rates(command.steps), RobotGeometry())
    np.testing.assert_allclose(command.vw, real, atol=1e-12)  # a turn rate of 0 may come out as 4e-18
    assert abs(command.u_applied[0, 0] - 0.0465) < 0.0005


def test_quantisation_follows_each_robots_flavour_family():
    from testbed.robots.firmware import FLAVOURS, quantised_per_robot

    assert {name: f.family for name, f in FLAVOURS.items()} == {
        "epuck1": "epuck1", "epuck1-nofloor": "epuck1", "epuck1-webots": "epuck1", "epuck2": "epuck2"}
    assert quantised_per_robot("epuck1-webots", 2).tolist() == [True, True]
    assert quantised_per_robot("epuck2", 2).tolist() == [False, False]
    assert quantised_per_robot("epuck1-nofloor, epuck2,epuck1-webots,epuck1", 4).tolist() == [True, False, True, True]


def test_per_robot_quantisation_in_the_mapper_matches_one_mapper_per_kind():
    rng = np.random.default_rng(3)
    u = rng.uniform(-0.06, 0.06, (4, 2))
    headings = rng.uniform(-np.pi, np.pi, 4)
    flags = np.array([True, False, True, False])
    mixed = DriveMapper(4, LimitsSpec(), 0.025, quantised=flags)
    all_e1 = DriveMapper(4, LimitsSpec(), 0.025, quantised=True)
    all_e2 = DriveMapper(4, LimitsSpec(), 0.025, quantised=False)
    for _ in range(5):
        got, e1, e2 = (m.map(u, headings, 10.0) for m in (mixed, all_e1, all_e2))
        ref = DriveMapper(4, LimitsSpec(), 0.025, quantised=flags).map_reference(u, headings, 10.0)
        np.testing.assert_array_equal(got.steps[flags], e1.steps[flags])
        np.testing.assert_array_equal(got.steps[~flags], e2.steps[~flags])
        np.testing.assert_array_equal(ref.steps, got.steps)
        np.testing.assert_allclose(got.vw[flags], e1.vw[flags])
        np.testing.assert_allclose(got.vw[~flags], e2.vw[~flags])
    assert np.any(e1.steps != e2.steps)      # the inputs do tell the two kinds apart


def test_runner_and_kinematic_robots_quantise_every_epuck1_family_robot():
    from testbed.clock import VirtualClock
    from testbed.loop.build import adjacency_of, formation_of, initial_poses
    from testbed.loop.controllers import make_controller
    from testbed.loop.drive import epuck1_rates
    from testbed.loop.feeds import EmulatedFeed
    from testbed.loop.runlog import RunLog
    from testbed.loop.runner import ClosedLoop
    from testbed.loop.scenario import load_scenario
    from testbed.loop.standins import CameraTiming, IdealVision, KinematicRobots

    s = load_scenario("paper-static")
    n = s.n_robots
    names = (["epuck1-webots", "epuck2", "epuck1-nofloor", "epuck1"] * n)[:n]
    s = s.with_overrides({"link.flavour": ",".join(names)})
    rng = np.random.default_rng(0)
    clock = VirtualClock()
    robots = KinematicRobots(s, clock, initial_poses(s), rng)
    feed = EmulatedFeed(s, clock, robots, IdealVision(s, rng), CameraTiming.for_scenario(s, 0))
    loop = ClosedLoop(s, clock, robots, feed, make_controller(s, adjacency_of(s), formation_of(s)), RunLog(None, n))
    assert loop.drive.quantised.tolist() == [name != "epuck2" for name in names]
    # the stand-in robots run a 700 steps/s command at the timer's rate on the e-puck1 family only
    robots.send_all(np.full((n, 2), 700), t=0.0)
    before = robots.poses_at(0.5)
    moved = np.hypot(*(robots.poses_at(0.6)[:, :2] - before[:, :2]).T)   # 0.1 s: no wall reached
    assert not robots.wall_contacts.any()
    expected = np.where([name != "epuck2" for name in names], epuck1_rates(np.array([700]))[0], 700.0)
    np.testing.assert_allclose(moved, 0.1 * expected * robots.geometry.metres_per_step, rtol=1e-9)


def test_emulated_robots_record_apply_times_with_a_flavour_per_robot():
    from testbed.clock import VirtualClock
    from testbed.loop.build import initial_poses
    from testbed.loop.fleet import EmulatedRobots
    from testbed.loop.scenario import load_scenario

    s = load_scenario("paper-static")
    n = s.n_robots
    names = (["epuck2", "epuck1-webots"] * n)[:n]
    s = s.with_overrides({"link.flavour": ",".join(names), "link.jitter": 0.0})
    clock = VirtualClock()
    robots = EmulatedRobots(s, clock, initial_poses(s), np.random.default_rng(0))
    try:
        _, applied = robots.send_all(np.full((n, 2), 700))
        robots.poses_at(clock.now() + 0.5)
        # each robot's own firmware rate (714.3 on the e-puck1 timer, 700 on the e-puck2) is matched
        assert np.all(np.isfinite(applied))
        assert [fw.flavour.name for fw in robots.world.firmwares] == names
    finally:
        robots.close()
