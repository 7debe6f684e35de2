import math

import numpy as np
import pytest

from testbed.errors import ConfigurationError
from testbed.robots.kinematics import RobotGeometry, arc_bounding_box, integrate_arc, integrate_arcs
from testbed.robots.world import Arena, WheelNoise, World

GEOM = RobotGeometry()


def test_arc_composes_exactly():
    one = integrate_arc(0.1, -0.2, 0.3, 0.05, 1.7, 2.0)
    x, y, th = 0.1, -0.2, 0.3
    for _ in range(1000):
        x, y, th = integrate_arc(x, y, th, 0.05, 1.7, 0.002)
    assert np.allclose(one, (x, y, th), atol=1e-12)


def test_full_circle_returns_and_radius_is_v_over_w():
    v, w = 0.04, 2.0
    period = 2 * math.pi / w
    end = integrate_arc(0.0, 0.0, 0.0, v, w, period)
    assert np.allclose(end[:2], (0.0, 0.0), atol=1e-12)
    half = integrate_arc(0.0, 0.0, 0.0, v, w, period / 2)
    assert half[1] == pytest.approx(2 * v / w)  # diameter, to the left of +x


def test_straight_and_spin_limits():
    assert np.allclose(integrate_arc(0, 0, math.pi / 2, 0.1, 0.0, 2.0), (0, 0.2, math.pi / 2), atol=1e-15)
    assert np.allclose(integrate_arc(0.1, 0.1, 0, 0.0, 3.0, 1.0), (0.1, 0.1, 3.0))
    # tiny turn rate: continuous with the straight line
    assert np.allclose(integrate_arc(0, 0, 0, 0.1, 1e-9, 1.0), (0.1, 0.5e-10, 1e-9), rtol=1e-9, atol=1e-20)


def test_vectorised_matches_scalar():
    rng = np.random.default_rng(0)
    poses = rng.normal(size=(20, 3))
    v, w = rng.normal(size=20) * 0.1, rng.normal(size=20) * 3
    out = integrate_arcs(poses, v, w, 0.7)
    for i in range(20):
        assert np.allclose(out[i], integrate_arc(*poses[i], v[i], w[i], 0.7), atol=1e-12)


def test_bounding_box_contains_sampled_arc():
    x, y, th, v, w, dt = 0.0, 0.0, 0.4, 0.1, 2.5, 2.0
    x0, x1, y0, y1 = arc_bounding_box(x, y, th, v, w, dt)
    pts = np.array([integrate_arc(x, y, th, v, w, s)[:2] for s in np.linspace(0, dt, 2001)])
    assert pts[:, 0].min() >= x0 - 1e-12 and pts[:, 0].max() <= x1 + 1e-12
    assert pts[:, 1].min() >= y0 - 1e-12 and pts[:, 1].max() <= y1 + 1e-12
    assert pts[:, 0].max() == pytest.approx(x1, abs=1e-5) and pts[:, 1].min() == pytest.approx(y0, abs=1e-5)


def test_geometry_conversions_and_validation():
    assert GEOM.metres_per_step == pytest.approx(math.pi * 0.041 / 1000)
    v, w = GEOM.body_velocity(*GEOM.wheel_speeds(0.05, 1.2))
    assert (v, w) == pytest.approx((0.05, 1.2))
    with pytest.raises(ConfigurationError, match="wheel_diameter"):
        RobotGeometry(wheel_diameter=-1)


def test_world_pose_independent_of_query_pattern():
    start = [[0.0, 0.0, 0.0], [0.1, 0.1, 1.0]]
    a, b = World(start), World(start)
    for world in (a, b):
        world.set_wheel_rates(0, 0.5, 300, 500)
        world.set_wheel_rates(1, 0.2, -200, 200)
        world.set_wheel_rates(0, 1.3, 100, 100)
    for t in np.linspace(0, 2.0, 400):
        a.advance_to(t)
        a.poses()
    b.advance_to(2.0)
    assert np.allclose(a.poses(), b.poses(), atol=1e-12)
    # pose from the closed form, by hand
    mps = GEOM.metres_per_step
    p = integrate_arc(0, 0, 0, 400 * mps, 200 * mps / GEOM.axle_length, 0.8)
    p = integrate_arc(*p, 100 * mps, 0.0, 0.7)
    assert np.allclose(b.poses()[0], p, atol=1e-12)
    # past poses stay available
    assert np.allclose(b.poses_at(0.5), [[0, 0, 0], b.poses_at(0.5)[1]])


def test_wheel_steps_follow_rates_even_with_noise_and_slip():
    world = World([[0, 0, 0]], noise=WheelNoise(relative_std=0.05, slip=0.1), seed=3)
    world.set_wheel_rates(0, 0.0, 1000, 600)
    assert world.wheel_steps(0, 2.0) == pytest.approx((2000, 1200))
    exact = World([[0, 0, 0]])
    exact.set_wheel_rates(0, 0.0, 1000, 600)
    # the ground motion is off, the counters are not
    assert not np.allclose(world.poses_at(2.0), exact.poses_at(2.0), atol=1e-4)


def test_wall_stops_robot_and_contact_reported():
    world = World([[0.3, 0.0, 0.0]], arena=Arena(1.0, 1.0))
    world.set_wheel_rates(0, 0.0, 1000, 1000)   # 12.9 cm/s towards +x
    world.advance_to(3.0)
    x, y, _ = world.poses()[0]
    assert x == pytest.approx(0.5 - GEOM.body_radius)
    assert abs(y) < 1e-9
    assert [(c.kind, c.robot) for c in world.contacts] == [("wall", 0)]
    # turning away releases it
    world.set_wheel_rates(0, 3.0, -1000, -1000)
    world.advance_to(4.0)
    assert world.poses()[0][0] < 0.5 - GEOM.body_radius - 0.1
    assert world.active_contacts() == set()


def test_robot_robot_contact_reported_without_physics():
    # contact=None: the pass-through world (robots.contacts = "none"); the engine's own tests are
    # in test_contact_physics.py
    world = World([[-0.2, 0.0, 0.0], [0.2, 0.0, math.pi]], contact=None)
    world.set_wheel_rates(0, 0.0, 500, 500)
    world.set_wheel_rates(1, 0.0, 500, 500)
    for t in np.arange(0.0, 4.0, 0.05):
        world.advance_to(t)
    robot_contacts = [c for c in world.contacts if c.kind == "robot"]
    assert len(robot_contacts) == 1 and (robot_contacts[0].robot, robot_contacts[0].other) == (0, 1)
    # about when the gap (0.4 - 2 * 0.037) is closed at 2 x 6.4 cm/s
    assert robot_contacts[0].time == pytest.approx((0.4 - 2 * GEOM.body_radius) / (2 * 500 * GEOM.metres_per_step), abs=0.06)


def test_bad_initial_poses_are_refused_with_reason():
    with pytest.raises(ConfigurationError, match="outside the arena"):
        World([[0.49, 0.0, 0.0]])
    with pytest.raises(ConfigurationError, match=r"\(N, 3\)"):
        World([[0.0, 0.0]])


def test_wall_sliding_is_the_same_whatever_the_query_pattern():
    start = [[0.40, 0.0, 0.3]]
    a, b = World(start), World(start)
    for world in (a, b):
        world.set_wheel_rates(0, 0.0, 900, 1000)     # curving into the +x wall, sliding up it
        world.set_wheel_rates(0, 2.0, -800, -600)    # then backing away
    for t in np.linspace(0.0, 4.0, 333):
        a.advance_to(t)
    b.advance_to(4.0)
    assert np.allclose(a.poses(), b.poses(), atol=1e-9)
    lim = 0.5 - GEOM.body_radius
    path = np.array([b.poses_at(t)[0] for t in np.linspace(0, 4.0, 200)])
    assert path[:, 0].max() <= lim + 1e-12 and path[:, 1].max() > 0.05   # held at the wall, slid along
    assert path[-1, 0] < lim - 0.05                                        # and left it again


def test_wheel_listeners_see_each_change_with_its_time():
    world = World([[0, 0, 0]])
    seen = []
    world.wheel_listeners.append(lambda robot, t, left, right: seen.append((robot, t, left, right)))
    world.set_wheel_rates(0, 0.5, 100, 200)
    world.set_wheel_rates(0, 0.2, 300, 300)   # earlier than the last change: moved to it
    assert seen == [(0, 0.5, 100, 200), (0, 0.5, 300, 300)]


def test_package_exports_the_main_names():
    import testbed.robots as robots

    assert robots.World is World and robots.RobotGeometry is RobotGeometry
    from testbed.robots.driver import EPuck
    assert robots.EPuck is EPuck
    with pytest.raises(AttributeError):
        robots.NoSuchThing


def test_many_robots_contact_check_over_arrays_finds_the_loops_pairs(monkeypatch):
    import testbed.robots.world as world_module

    # 24 robots in a row, converging pairwise at different speeds: touches, holds within the
    # release gap, and releases, checked at every step with the loop and with the arrays
    d = 2 * GEOM.body_radius
    start = [[-1.2 + k * (d + 0.002 + 0.0005 * (k % 3)), 0.0, 0.0] for k in range(24)]

    def contacts(threshold):
        monkeypatch.setattr(world_module, "VECTOR_PAIRS", threshold)
        world = World(start, arena=Arena(3.0, 3.0), contact=None)
        for k in range(24):
            world.set_wheel_rates(k, 0.0, 30 * (k % 4), 30 * (k % 4))
        seen = []
        for t in np.arange(0.0, 3.0, 0.02):
            if abs(t - 1.5) < 1e-9:
                for k in range(0, 24, 3):
                    world.set_wheel_rates(k, t, -60, -60)
            world.advance_to(t)
            seen.append(sorted(world.active_contacts()))
        return seen, [(c.time, c.kind, c.robot, c.other) for c in world.contacts]

    by_loop, by_arrays = contacts(10 ** 9), contacts(2)
    assert by_loop == by_arrays
    assert sum(1 for c in by_loop[1] if c[1] == "robot") >= 3  # the case covers touching pairs
