"""Formations and graphs for many robots: every shipped shape and graph generator at N = 100,
with the paper's bound for each, and the 100-robot scenario."""

import numpy as np
import pytest

from testbed.control import formations as fm
from testbed.control import graphs
from testbed.control.bounds import bound_for_signal
from testbed.errors import ConfigurationError

N = 100
BODY = 0.074


def _bound(a):
    signal = "undirected" if graphs.is_symmetric(a) else "mirror"
    return bound_for_signal(a, signal, 0.5, 0.5, 19, 21, 0.5)


@pytest.mark.parametrize("formation", [
    fm.GridFormation(N, 0.15), fm.GridFormation(N, 0.1, columns=7, angle=0.3), fm.LineFormation(N, 0.08, 1.0),
    fm.CircleFormation(N, spacing=0.1), fm.PolygonFormation(N, 2.0),
    fm.StrokeFormation(N, [[[0, 1.2], [0, 0], [0.6, 0], [0.6, 1.2]],                            # U
                           [[1.0, 1.2], [1.0, 0], [1.6, 0]]], scale=2.5),                         # L
    fm.StaticFormation(np.random.default_rng(1).permutation(np.mgrid[0:10, 0:10].reshape(2, -1).T) * 0.2),
])
def test_every_shape_places_100_robots_apart_and_centred(formation):
    p = formation.positions(0.0)
    assert p.shape == (N, 2) and formation.n_robots == N
    assert fm.minimum_spacing(p) >= BODY  # no two places closer than two bodies
    if not isinstance(formation, fm.PolygonFormation):
        np.testing.assert_allclose(p.mean(axis=0), 0.0, atol=1e-12)  # the centre is free (eq. 2)
    np.testing.assert_array_equal(formation.velocities(3.0), np.zeros((N, 2)))


def test_grid_line_and_circle_keep_their_spacing():
    grid = fm.GridFormation(N, 0.15).positions(0.0)
    assert fm.minimum_spacing(grid) == pytest.approx(0.15)
    assert np.ptp(grid[:, 0]) == pytest.approx(9 * 0.15) and np.ptp(grid[:, 1]) == pytest.approx(9 * 0.15)
    line = fm.LineFormation(N, 0.08).positions(0.0)
    assert np.ptp(line[:, 0]) == pytest.approx(99 * 0.08) and np.ptp(line[:, 1]) == pytest.approx(0.0)
    circle = fm.CircleFormation(N, spacing=0.1)
    chord = np.hypot(*(circle.positions(0.0)[1] - circle.positions(0.0)[0]))
    assert chord == pytest.approx(0.1)


def test_strokes_put_robots_on_the_letters_evenly():
    strokes = [[[0, 0], [0, 1.0]], [[0.5, 0], [0.5, 1.0]]]
    p = fm.StrokeFormation(40, strokes).positions(0.0) + [0.25, 0.5]  # undo the centring
    on_first = np.isclose(p[:, 0], 0.0)
    assert on_first.sum() == 20 and np.isclose(p[~on_first, 0], 0.5).all()
    ys = np.sort(p[on_first, 1])
    np.testing.assert_allclose(np.diff(ys), 1.0 / 20)
    assert ys[0] == pytest.approx(1.0 / 40) and ys[-1] == pytest.approx(1.0 - 1.0 / 40)
    with pytest.raises(ConfigurationError, match="one robot per stroke"):
        fm.StrokeFormation(1, strokes)


@pytest.mark.parametrize("make", [
    lambda: graphs.ring(N),
    lambda: graphs.k_nearest(fm.GridFormation(N, 0.15).positions(0.0), 4),
    lambda: graphs.random_connected(N, 0.05, seed=3),
    lambda: graphs.spanning_tree(N, 2),
    lambda: graphs.spanning_tree(N, 3, seed=5),
])
def test_every_graph_for_100_robots_is_connected_with_a_finite_bound(make):
    a = make()
    assert a.shape == (N, N)
    graphs.check_connected(a)  # strongly connected when directed (Assumption 5)
    found = _bound(a)
    assert found["covered"] and found["lambda2"] > 0
    assert np.isfinite(found["bound"]) and found["bound"] > 0.5
    # the bound falls as the graph's connectivity rises (lambda2 in the denominator of eq. 10)
    assert found["bound"] < _bound(graphs.line(N))["bound"] or found["lambda2"] <= graphs.algebraic_connectivity(
        graphs.laplacian(graphs.line(N)))


def test_bare_spanning_tree_is_refused_for_the_bound():
    tree = graphs.spanning_tree(N, 2, closed=False)
    assert tree.sum() == N - 1 and not graphs.is_symmetric(tree)
    with pytest.raises(ConfigurationError, match="strongly connected"):
        graphs.check_connected(tree)
    with pytest.raises(ConfigurationError, match="strongly connected"):
        _bound(tree)


def test_k_nearest_joins_parts_that_fall_apart():
    # two grids 5 m apart: their 3-nearest graphs are separate until one bridge joins them
    left = fm.GridFormation(50, 0.15).positions(0.0)
    a = graphs.k_nearest(np.vstack([left, left + [5.0, 0.0]]), 3)
    assert graphs.components(a).max() == 0
    bridges = a[:50, 50:]
    assert bridges.sum() == 1 and graphs.is_symmetric(a)


def test_nearest_assignment_travels_less_than_the_given_order():
    rng = np.random.default_rng(0)
    start = rng.uniform(-1.4, 1.4, (N, 2))
    places = fm.GridFormation(N, 0.15).positions(0.0)
    order = fm.nearest_assignment(start, places)
    assert sorted(order.tolist()) == list(range(N))
    centred = start - start.mean(axis=0)
    assigned = fm.AssignedFormation(fm.GridFormation(N, 0.15), order).positions(0.0)
    cost = ((centred - assigned) ** 2).sum()
    assert cost < 0.5 * ((centred - places) ** 2).sum()


def test_the_100_robot_scenario_loads_and_declares_what_it_needs():
    from testbed.loop.build import adjacency_of, formation_of, initial_poses
    from testbed.loop.report import bounds_for
    from testbed.loop.scenario import load_scenario
    from testbed.loop.session import check_marker_ids
    from testbed.vision import markers

    s = load_scenario("random-static-100")
    assert s.n_robots == N and s.vision.mode == "ideal"
    a = adjacency_of(s)
    graphs.check_connected(a)
    assert np.isfinite(bounds_for(s, a)["bound"])
    start = initial_poses(s)
    d = np.hypot(*(start[:, None, :2] - start[None, :, :2]).transpose(2, 0, 1)) + np.eye(N)
    assert d.min() >= s.robots.min_separation
    places = formation_of(s, start).positions(0.0)
    assert fm.minimum_spacing(places) == pytest.approx(0.15)
    if len(markers.ROBOT_IDS) < N + 1:  # rendered vision needs IDs 1..100: it must say so
        with pytest.raises(ConfigurationError, match="--vision ideal"):
            check_marker_ids(s)
    else:
        check_marker_ids(s)


def test_the_100_robot_scenario_reaches_its_formation_before_its_bound():
    from testbed.loop.scenario import load_scenario
    from testbed.loop.session import emulate

    report = emulate(load_scenario("random-static-100"), None, vision="ideal", robots="kinematic").report
    assert report["reached"], report["final_worst_pair_error_mm"]
    assert report["settling_time_s"] <= report["bound"]
    assert report["final_worst_pair_error_mm"] < 10.0


def test_second_eigenvalue_of_large_sparse_graphs_matches_the_dense_solver():
    from testbed.control.bounds import second_eigenvalue

    for a in (graphs.random_connected(400, 0.01, seed=2), graphs.ring(300),
              graphs.k_nearest(fm.GridFormation(400, 0.15).positions(0.0), 4)):
        lap = graphs.laplacian(a)
        assert second_eigenvalue(lap) == pytest.approx(np.linalg.eigvalsh(lap)[1], rel=1e-9)


@pytest.mark.parametrize("n", [3, 300, 2500])
def test_minimum_spacing_is_the_nearest_pair_on_both_paths(n):
    from scipy.spatial import cKDTree

    p = np.random.default_rng(n).random((n, 2)) * 3.0
    d, _ = cKDTree(p).query(p, k=2)  # (the all-pairs path below 2000 places, the tree above)
    assert fm.minimum_spacing(p) == pytest.approx(float(d[:, 1].min()), rel=1e-12)
