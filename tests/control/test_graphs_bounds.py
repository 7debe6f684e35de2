import numpy as np
import pytest

from testbed.control import bounds, graphs
from testbed.errors import ConfigurationError


def test_paper_fig2_laplacian_eigenvalues_and_lambda2():
    lap = graphs.laplacian(graphs.paper_graph_fig2())
    np.testing.assert_allclose(np.diag(lap), [3, 3, 2, 1, 2, 1])
    np.testing.assert_allclose(graphs.laplacian_eigenvalues(lap),
                               [0, 0.4131, 1.1369, 2.3595, 3.6977, 4.3928], atol=5e-5)
    assert graphs.algebraic_connectivity(lap) == pytest.approx(0.4131, abs=5e-5)


def test_fig9_mirror_laplacian_matches_paper():
    lap = graphs.laplacian(graphs.paper_graph_fig9())
    np.testing.assert_allclose(lap, [[1, 0, 0, -1], [-1, 2, 0, -1], [0, -1, 1, 0], [0, -1, -1, 2]])
    np.testing.assert_allclose(graphs.left_null_vector(lap), np.ones(4), atol=1e-12)
    mirror = graphs.mirror_laplacian(lap)
    np.testing.assert_allclose(mirror, [[1, -0.5, 0, -0.5], [-0.5, 2, -0.5, -1], [0, -0.5, 1, -0.5],
                                        [-0.5, -1, -0.5, 2]])
    np.testing.assert_allclose(np.linalg.eigvalsh(mirror), [0, 1, 2, 3], atol=1e-12)
    # the mirror adjacency's Laplacian is the mirror Laplacian (Lemma 7)
    np.testing.assert_allclose(graphs.laplacian(graphs.mirror_adjacency(graphs.paper_graph_fig9())), mirror)


def test_left_null_vector_of_unbalanced_graph():
    # 1 -> 2 -> 3 -> 1 plus 1 -> 3: not balanced, delta is not all ones
    a = np.zeros((3, 3))
    a[1, 0] = a[2, 1] = a[0, 2] = a[2, 0] = 1
    lap = graphs.laplacian(a)
    delta = graphs.left_null_vector(lap)
    assert np.all(delta > 0)
    np.testing.assert_allclose(delta @ lap, 0, atol=1e-12)
    assert not np.allclose(delta, 1)
    mirror = graphs.mirror_laplacian(lap)
    np.testing.assert_allclose(mirror, mirror.T)
    np.testing.assert_allclose(mirror.sum(axis=1), 0, atol=1e-12)


def test_disconnected_undirected_graph_names_unreachable_robots():
    a = graphs.line(5)
    a[2, 3] = a[3, 2] = 0  # cut 3-4
    with pytest.raises(ConfigurationError, match=r"robots \[4, 5\] cannot be reached"):
        graphs.check_connected(a)


def test_directed_graph_not_strongly_connected_is_reported():
    a = np.zeros((3, 3))
    a[1, 0] = a[2, 1] = 1  # 1 -> 2 -> 3, nothing back
    with pytest.raises(ConfigurationError, match="not strongly connected") as info:
        graphs.check_connected(a)
    assert "robot 1 never receives information from robots [2, 3]" in str(info.value)
    graphs.check_connected(graphs.paper_graph_fig9())  # strongly connected: no error


@pytest.mark.parametrize("make", [graphs.ring, graphs.line, graphs.star, graphs.complete])
def test_common_graphs_are_connected(make):
    a = make(7)
    graphs.check_connected(a)
    assert graphs.algebraic_connectivity(graphs.laplacian(a)) > 0


def test_random_connected_is_connected_and_seeded():
    a = graphs.random_connected(30, 0.02, seed=3, directed=True)
    graphs.check_connected(a, directed=True)
    np.testing.assert_array_equal(a, graphs.random_connected(30, 0.02, seed=3, directed=True))
    sparse = graphs.sparse_random_connected(200, 4, seed=1)
    graphs.check_connected(sparse.toarray())
    assert abs(sparse.sum() / 200 - 4) < 1.0


def test_bad_adjacency_errors():
    with pytest.raises(ConfigurationError, match="square"):
        graphs.laplacian(np.ones((2, 3)))
    with pytest.raises(ConfigurationError, match="self-loops at robots \\[2\\]"):
        graphs.laplacian([[0, 1], [1, 1]])


def test_tmax_both_forms_match_the_paper():
    # Section IV: proof's form 5.026 (paper 5.0231), printed theorem 3.337
    assert bounds.settling_time_bound(4, 4, 7, 9, 6, 0.4131, 0.3) == pytest.approx(5.0256, abs=1e-3)
    assert bounds.printed_theorem_bound(4, 4, 7, 9, 6, 0.4131, 0.3) == pytest.approx(3.337, abs=1e-3)
    # Section V: 34.594 for alpha = beta = 0.5 (paper 34.5951), 17.55 for alpha = beta = 1
    assert bounds.settling_time_bound(0.5, 0.5, 19, 21, 4, 1.0, 0.5) == pytest.approx(34.594, abs=1e-3)
    assert bounds.settling_time_bound(1, 1, 19, 21, 4, 1.0, 0.5) == pytest.approx(17.547, abs=1e-3)


def test_lemma2_settling_time_is_exact_and_bounded():
    from scipy.integrate import solve_ivp

    alpha, beta, m, n, x0 = 2.0, 0.5, 3, 5, 7.0
    t_exact = float(bounds.lemma2_settling_time(alpha, beta, m, n, x0))
    rhs = lambda t, x: -alpha * np.sign(x) * np.abs(x) ** (2 - m / n) - beta * np.sign(x) * np.abs(x) ** (m / n)
    sol = solve_ivp(rhs, (0, t_exact * 1.5), [x0], max_step=1e-3, rtol=1e-10, atol=1e-12, dense_output=True)
    assert abs(sol.sol(t_exact * 0.95)[0]) > 1e-4     # not yet settled just before
    assert abs(sol.sol(t_exact * 1.01)[0]) < 1e-9     # settled just after
    assert t_exact < bounds.lemma2_bound(alpha, beta, m, n)
    assert float(bounds.lemma2_settling_time(alpha, beta, m, n, 1e12)) == pytest.approx(
        bounds.lemma2_bound(alpha, beta, m, n), rel=1e-3)


def test_design_gains_inverts_the_bound():
    gain = bounds.design_gains(20.0, 19, 21, 4, 1.0, 0.5)
    assert bounds.settling_time_bound(gain, gain, 19, 21, 4, 1.0, 0.5) == pytest.approx(20.0)
    with pytest.raises(ConfigurationError, match="must exceed the delay"):
        bounds.design_gains(0.4, 19, 21, 4, 1.0, 0.5)


def test_initial_condition_estimate_grows_with_scale_and_stays_under_bound():
    lap = graphs.laplacian(graphs.paper_graph_fig2())
    x0 = np.array([10, -20, -3, 9, 4, -30.0])
    estimates = [bounds.initial_condition_estimate(4, 4, 7, 9, lap, s * x0, 0.3) for s in (0.01, 1, 100, 1e6)]
    assert all(a < b for a, b in zip(estimates, estimates[1:]))
    assert estimates[-1] < bounds.settling_time_bound(4, 4, 7, 9, 6, 0.4131, 0.3)
    assert bounds.initial_condition_estimate(4, 4, 7, 9, lap, np.full(6, 3.0)) == 0.0  # already in consensus


def test_no_bound_is_claimed_for_the_in_neighbour_signal_on_a_directed_graph():
    a = np.zeros((4, 4))
    a[1, 0] = a[2, 1] = a[3, 2] = a[0, 3] = a[0, 2] = 1  # strongly connected, not balanced
    covered = bounds.bound_for_signal(a, "mirror", 0.5, 0.5, 19, 21, 0.5)
    assert covered["covered"] and covered["bound"] > 0.5
    lap_sym = 0.5 * (graphs.laplacian(a) + graphs.laplacian(a).T)
    assert np.linalg.eigvalsh(lap_sym)[0] < -1e-6  # why the symmetric part cannot stand in for L^
    uncovered = bounds.bound_for_signal(a, "in-neighbour", 0.5, 0.5, 19, 21, 0.5)
    assert uncovered["bound"] is None and not uncovered["covered"]
    assert uncovered["mirror_bound"] == pytest.approx(covered["bound"])
    with pytest.raises(ConfigurationError, match="mirror Laplacian"):
        bounds.initial_condition_estimate(0.5, 0.5, 19, 21, graphs.laplacian(a), np.arange(4.0))
