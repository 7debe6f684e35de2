"""Rigid-body contacts in the emulated world: bodies never overlap, pushed robots slide, blocked
robots stall while their step counters count on, and contact-free runs are unchanged."""

import math

import numpy as np
import pytest

from testbed.robots.contact_physics import ContactParameters, near_pairs
from testbed.robots.kinematics import RobotGeometry
from testbed.robots.world import Arena, World

GEOM = RobotGeometry()
DIAMETER = 2 * GEOM.body_radius
#: the overlap allowed at the first touch: what two robots closing at full speed cover in one
#: engine step (2 x 0.064 m/s x 4 ms), plus the engine's slop
TOLERANCE = 0.0006


def _distances(world, times, pairs):
    out = []
    for t in times:
        world.advance_to(t)
        p = world.poses_at(t)
        out.append([math.hypot(p[a, 0] - p[b, 0], p[a, 1] - p[b, 1]) for a, b in pairs])
    return np.array(out)


def test_pushed_robot_never_overlaps_and_slides_while_its_counters_stay_still():
    world = World([[-0.25, 0.0, 0.0], [0.0, 0.0, math.pi / 2]], arena=Arena(1.0, 1.0))
    world.set_wheel_rates(0, 0.0, 500, 500)  # 6.4 cm/s into robot 1, which stands still
    times = np.arange(0.0, 6.0, 0.005)
    d = _distances(world, times, [(0, 1)])[:, 0]
    assert d.min() >= DIAMETER - TOLERANCE
    assert np.any(d < DIAMETER + 1e-4)  # they did touch
    pushed = world.poses_at(6.0)[1]
    assert pushed[0] > 0.03  # robot 1 was pushed along +x: it slides on its wheels' grip
    assert world.wheel_steps(1, 6.0) == (0.0, 0.0)  # its motors never turned
    assert [(c.kind, c.robot, c.other) for c in world.contacts if c.kind == "robot"] == [("robot", 0, 1)]


def test_head_on_and_glancing_contacts_never_overlap():
    # two head-on, one pair meeting at an angle, off-centre: every pair, every 5 ms
    world = World([[-0.3, 0.0, 0.0], [0.3, 0.01, math.pi], [0.0, -0.3, math.pi / 2], [0.05, 0.3, -math.pi / 2]],
                  arena=Arena(1.0, 1.0))
    for robot in range(4):
        world.set_wheel_rates(robot, 0.0, 600, 600)
    world.set_wheel_rates(3, 1.0, 600, 550)
    pairs = [(a, b) for a in range(4) for b in range(a + 1, 4)]
    d = _distances(world, np.arange(0.0, 8.0, 0.005), pairs)
    assert d.min() >= DIAMETER - TOLERANCE
    assert len([c for c in world.contacts if c.kind == "robot"]) >= 2


def test_blocked_robot_stalls_against_a_wall_while_its_step_counters_count():
    # robot 1 sits against the right wall; robot 0 drives into it and pushes it there
    lim = 0.5 - GEOM.body_radius
    world = World([[lim - 0.2, 0.0, 0.0], [lim, 0.0, 0.0]], arena=Arena(1.0, 1.0))
    world.set_wheel_rates(0, 0.0, 700, 700)
    times = np.arange(0.0, 8.0, 0.01)
    d = _distances(world, times, [(0, 1)])[:, 0]
    assert d.min() >= DIAMETER - TOLERANCE
    poses = world.poses_at(8.0)
    assert poses[1, 0] <= lim + 1e-9            # the wall holds robot 1 inside the arena
    assert poses[0, 0] == pytest.approx(lim - DIAMETER, abs=TOLERANCE)  # robot 0 is stalled
    # its motors turned all along, as the firmware's counters report on the real robot
    assert world.wheel_steps(0, 8.0) == pytest.approx((700 * 8.0, 700 * 8.0))
    travelled = poses[0, 0] - (lim - 0.2)
    assert travelled < 0.2 < 700 * 8.0 * GEOM.metres_per_step  # the wheels slipped


def test_robots_part_and_go_back_to_exact_arcs():
    world = World([[-0.2, 0.0, 0.0], [0.0, 0.0, 0.0]], arena=Arena(1.0, 1.0))
    world.set_wheel_rates(0, 0.0, 500, 500)
    for t in np.arange(0.0, 3.0, 0.01):
        world.advance_to(t)
    assert world.in_contact_physics == [0, 1]
    world.set_wheel_rates(0, 3.0, -500, -500)  # back off
    for t in np.arange(3.0, 5.0, 0.01):
        world.advance_to(t)
    assert world.in_contact_physics == []
    # from here robot 0 is on an arc again: its pose at any later time is the closed form
    p4, p5 = world.poses_at(4.99)[0], world.poses_at(5.5)[0]
    assert p5[0] == pytest.approx(p4[0] - 0.51 * 500 * GEOM.metres_per_step, abs=1e-9)


def test_contact_free_world_is_identical_to_the_world_without_physics():
    rng = np.random.default_rng(3)
    poses = np.array([[-0.3, -0.3, 0.0], [0.3, -0.3, 1.0], [0.3, 0.3, 2.0], [-0.3, 0.3, 3.0]])
    with_physics, without = World(poses), World(poses, contact=None)
    t = 0.0
    for _ in range(200):
        t += rng.uniform(0.001, 0.05)
        robot = int(rng.integers(4))
        rates = rng.integers(-300, 300, 2)
        for w in (with_physics, without):
            w.set_wheel_rates(robot, t, float(rates[0]), float(rates[1]))
            w.advance_to(t + 0.01)
        np.testing.assert_array_equal(with_physics.poses_at(t + 0.01), without.poses_at(t + 0.01))
    assert with_physics.in_contact_physics == [] and not [c for c in with_physics.contacts if c.kind == "robot"]


def test_contact_free_run_gives_the_same_log_as_the_pass_through_world():
    from testbed.loop.scenario import load_scenario
    from testbed.loop.session import emulate

    # seed 4: the four robots never come within a centimetre of each other
    s = load_scenario("paper-static").replace(seed=4).with_overrides({"duration": 12.0})
    rigid = emulate(s, None, vision="ideal", robots="emulated").log
    none = emulate(s.with_overrides({"robots.contacts": "none"}), None, vision="ideal", robots="emulated").log
    for table in ("truth", "commands", "detections", "events"):
        np.testing.assert_array_equal(rigid.table(table), none.table(table))


def test_near_pairs_dense_and_tree_agree():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1, 1, (300, 2))
    i, j, d = near_pairs(xy, 0.1)
    small_i, small_j, _ = near_pairs(xy[:90], 0.1)
    dense = {(a, b) for a in range(300) for b in range(a + 1, 300) if np.hypot(*(xy[a] - xy[b])) < 0.1}
    assert set(zip(i.tolist(), j.tolist())) == dense
    assert set(zip(small_i.tolist(), small_j.tolist())) == {(a, b) for a, b in dense if b < 90}
    np.testing.assert_allclose(d, np.hypot(*(xy[i] - xy[j]).T))


def test_bad_contact_parameters_are_refused():
    from testbed.errors import ConfigurationError

    with pytest.raises(ConfigurationError, match="mass"):
        ContactParameters(mass=0.0)
    with pytest.raises(ConfigurationError, match="floor_friction"):
        ContactParameters(floor_friction=-1.0)


def _kinematic(poses, **overrides):
    from testbed.clock import VirtualClock
    from testbed.loop.build import initial_poses
    from testbed.loop.scenario import load_scenario
    from testbed.loop.standins import KinematicRobots

    s = load_scenario("paper-static").with_overrides({
        "robots.count": len(poses), "graph.topology": "ring", "link.latency_per_robot": [], "link.jitter": 0.0,
        "robots.placement": "given", "robots.poses": poses, **overrides})
    return KinematicRobots(s, VirtualClock(), initial_poses(s), np.random.default_rng(0))


def test_kinematic_stand_in_pushes_without_overlap_and_logs_the_contact():
    robots = _kinematic([[-0.25, 0.0, 0.0], [0.0, 0.0, math.pi / 2]])
    robots.send_all(np.array([[500, 500], [0, 0]]), t=0.0)
    d = []
    for t in np.arange(0.0, 6.0, 0.005):
        p = robots.poses_at(t)
        d.append(math.hypot(*(p[0, :2] - p[1, :2])))
    assert min(d) >= DIAMETER - TOLERANCE
    assert robots.poses_at(6.0)[1, 0] > 0.03  # pushed along
    contacts = robots.new_contacts()
    assert [(a, b) for _, a, b in contacts] == [(1, 2)] and robots.collisions == 1
    assert 2.6 < contacts[0][0] < 2.9  # (0.25 - 0.074) m at 6.45 cm/s, after the 1 ms link


def test_kinematic_stand_in_without_contacts_is_the_same_with_and_without_the_engine():
    poses = [[-0.3, -0.3, 0.0], [0.3, 0.3, 2.0], [0.3, -0.3, 1.0]]
    rigid, none = _kinematic(poses), _kinematic(poses, **{"robots.contacts": "none"})
    rng = np.random.default_rng(2)
    for k in range(60):
        steps = rng.integers(-200, 200, (3, 2))
        for robots in (rigid, none):
            robots.send_all(steps, t=0.05 * k)
        for t in (0.05 * k + 0.01, 0.05 * k + 0.03):
            np.testing.assert_array_equal(rigid.poses_at(t), none.poses_at(t))
    assert rigid._physics is None  # never needed
