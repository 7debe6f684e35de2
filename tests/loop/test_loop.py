"""Acceptance on short runs: formation reached before the bound, rotating formation tracked,
baseline worse, robots stopped and log readable after an interruption, lost markers handled."""

import numpy as np
import pytest

from testbed.clock import VirtualClock
from testbed.loop import session
from testbed.loop.build import adjacency_of, formation_of, initial_poses
from testbed.loop.controllers import make_controller
from testbed.loop.feeds import EmulatedFeed
from testbed.loop.runlog import EVENT_CODES, RunLog, read_log
from testbed.loop.runner import ClosedLoop
from testbed.loop.scenario import load_scenario
from testbed.loop.session import emulate
from testbed.loop.standins import CameraTiming, IdealVision, KinematicRobots


def test_static_formation_reached_before_the_bound_from_20_random_placements():
    base = load_scenario("paper-static")
    settle = []
    for seed in range(1, 21):
        report = emulate(base.replace(seed=seed), None, vision="ideal", robots="emulated").report
        assert report["robots_mode"] == "emulated"
        assert report["reached"] and report["settling_time_s"] <= report["bound"], (seed, report["settling_time_s"])
        assert report["final_worst_pair_error_mm"] < 10.0
        settle.append(report["settling_time_s"])
    assert 34.5 < report["bound"] < 34.7  # the paper's 34.5951 s
    assert sum(t <= 20.0 for t in settle) >= 10  # the paper: before 20 s
    # the loop delay emerges from camera, processing, the 0.5 s hold and each robot's link
    delays = [r["inherent_delay_s"]["mean"] for r in report["robots"]]
    assert 0.14 < min(delays) and max(delays) < 0.21 and delays == sorted(delays)


def test_rotating_formation_tracked_and_baseline_measurably_worse():
    s = load_scenario("paper-rotating").with_overrides({"duration": 40.0})
    ours = emulate(s, None, vision="ideal", robots="emulated").report
    base = emulate(s.with_overrides({"controller.law": "baseline"}), None, vision="ideal", robots="emulated").report
    assert ours["rms_deviation_after_mm"] < 10.0
    assert base["rms_deviation_after_mm"] > 5 * ours["rms_deviation_after_mm"]


def test_same_seed_same_run_and_another_seed_differs():
    s = load_scenario("paper-static").with_overrides({"duration": 3.0})
    a = emulate(s, None, vision="ideal", robots="emulated").log.table("truth")
    b = emulate(s, None, vision="ideal", robots="emulated").log.table("truth")
    c = emulate(s.replace(seed=9), None, vision="ideal", robots="emulated").log.table("truth")
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[-1], c[-1])


def test_interrupted_run_stops_every_robot_and_leaves_a_readable_log(tmp_path, monkeypatch):
    made = []
    real_make_robots = session.make_robots

    def capture(*args, **kwargs):
        robots, mode = real_make_robots(*args, **kwargs)
        made.append(robots)
        return robots, mode

    monkeypatch.setattr(session, "make_robots", capture)
    s = load_scenario("paper-static").with_overrides({"delays.added": 0.0})

    def drive_then_interrupt(t, poses):
        if t > 4.0:
            raise KeyboardInterrupt
        return np.tile([0.03, 0.0], (len(poses), 1))

    with pytest.raises(KeyboardInterrupt):
        emulate(s, tmp_path / "run", vision="ideal", robots="emulated", controller=drive_then_interrupt)
    robots = made[0]
    assert np.all(robots.world.wheel_rates(robots.world.time) == 0)
    log = read_log(tmp_path / "run")
    truth = log.table("truth")
    assert 3.9 < truth[-1, 0] <= 4.3
    moved = np.hypot(*(truth[-1, 1:].reshape(-1, 3)[:, :2] - truth[0, 1:].reshape(-1, 3)[:, :2]).T)
    assert np.all(moved > 0.02)  # they were driving when interrupted
    assert EVENT_CODES["all_stopped"] in log.table("events")[:, 2]
    assert "interrupted" in (tmp_path / "run" / "report.md").read_text()


class HideRobot:
    """Ideal vision that stops seeing one robot from a given time on."""

    def __init__(self, inner, robot, after):
        self.inner, self.robot, self.after = inner, robot, after

    def observe(self, k, t, start, end, timer):
        obs = self.inner.observe(k, t, start, end, timer)
        if t >= self.after:
            obs.seen[self.robot] = False
            obs.poses[self.robot] = np.nan
        return obs


def test_lost_marker_is_predicted_then_the_robot_is_stopped_after_the_timeout():
    s = load_scenario("paper-static").with_overrides({"duration": 6.0, "delays.lost_timeout": 1.0,
                                                      "delays.added": 0.0, "controller.h": 0.17})
    rng = np.random.default_rng(0)
    clock = VirtualClock()
    robots = KinematicRobots(s, clock, initial_poses(s), rng)
    vision = HideRobot(IdealVision(s, rng), robot=1, after=2.0)
    feed = EmulatedFeed(s, clock, robots, vision, CameraTiming.for_scenario(s, 0))
    log = RunLog(None, 4)
    loop = ClosedLoop(s, clock, robots, feed, make_controller(s, adjacency_of(s), formation_of(s)), log)
    summary = loop.run()
    commands = log.commands.array()
    cols = log.commands.columns
    robot2 = commands[commands[:, cols.index("robot")] == 2]
    t = robot2[:, cols.index("t_exposure")]
    stopped = robot2[:, cols.index("stopped")] == 1
    assert not stopped[t < 2.9].any() and stopped[t > 3.1].all()
    steps = robot2[:, [cols.index("left"), cols.index("right")]]
    assert np.all(steps[t > 3.1] == 0) and np.any(steps[(t > 2.0) & (t < 2.9)] != 0)
    assert summary.markers_lost == 1 and summary.robot_stops == 1
    others = commands[(commands[:, cols.index("robot")] != 2) & (commands[:, cols.index("t_exposure")] > 3.1)]
    assert np.any(others[:, cols.index("left")] != 0)  # the other robots keep going


def test_user_controller_from_a_file_named_in_the_scenario(tmp_path):
    (tmp_path / "mine.py").write_text(
        "import numpy as np\n"
        "class Drift:\n"
        "    def __init__(self, context, speed=0.0):\n"
        "        self.n, self.speed, self.seen = context.n_robots, speed, []\n"
        "    def __call__(self, t, poses):\n"
        "        self.seen.append(poses.shape)\n"
        "        return np.tile([self.speed, 0.0], (self.n, 1))\n")
    (tmp_path / "s.toml").write_text('extends = "paper-static"\nduration = 4.0\n'
                                     '[controller]\nlaw = "mine.py:Drift"\noptions = { speed = 0.02 }\n'
                                     '[delays]\nadded = 0.0\n')
    s = load_scenario(tmp_path / "s.toml")
    result = emulate(s, None, vision="ideal", robots="kinematic")
    truth = result.log.table("truth")
    dx = truth[-1, 1::3] - truth[0, 1::3]
    assert np.all(np.abs(dx) > 0.01)  # every robot was driven by the user's law
