"""The compiled run (testbed.control.delayed_network_run) against the NumPy loop it replaces.

Both engines must give the same run: the same recorded times, the same divergence verdict and
times, and states equal to 1e-9 relative (with an absolute floor of 1e-9 times the largest
magnitude of the reference trajectory, for entries that pass through zero). Inputs are held to
1e-9 relative with a floor of 1e-7 times their largest magnitude: near consensus the law's slope
``|z|^(m/n - 1)`` is unbounded, so u magnifies the states' rounding (the reference itself moves
that much when x0 changes by 1e-15). Only the order of terms inside matrix products differs
between the engines, so the differences are rounding-level.

A law close to ``sgn`` (a small m/n) can make a discrete run chatter; such a run is as sensitive to
rounding as to its start, so there the engines are held to the reference's own spread under a
1e-15 change of x0 instead (test_a_chattering_run_...).
"""

import numpy as np
import pytest

from testbed.control import graphs, paper, plant, protocols, simulation
from testbed.control.formations import CustomFormation, PolygonFormation, RotatingFormation

LAP = graphs.laplacian(graphs.paper_graph_fig2())
LAW = paper.section4_protocol()
PAPER_DELAY = plant.DelayModel(paper.SEC4_H, paper.SEC4_DELAY_AMPLITUDE)
RTOL = 1e-9
INPUT_FLOOR = 1e-7


def both_engines(*args, **kwargs):
    compiled = simulation.simulate(*args, **kwargs)
    reference = simulation.simulate(*args, reference=True, **kwargs)
    assert compiled.info["engine"] == "compiled"
    assert reference.info["engine"] == "numpy"
    return compiled, reference


def assert_same_run(compiled, reference):
    assert compiled.diverged == reference.diverged
    np.testing.assert_array_equal(compiled.t, reference.t)
    np.testing.assert_array_equal(compiled.info["diverged_at"], reference.info["diverged_at"])
    for name, floor_factor in (("x", RTOL), ("u", INPUT_FLOOR)):
        got, want = getattr(compiled, name), getattr(reference, name)
        finite = want[np.isfinite(want)]
        floor = floor_factor * (np.abs(finite).max() if finite.size else 1.0)
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=floor, err_msg=name)
    np.testing.assert_allclose(compiled.error, reference.error, rtol=RTOL,
                               atol=RTOL * np.nanmax(np.abs(np.where(np.isfinite(reference.error),
                                                                      reference.error, 0.0))))
    if reference.offsets is not None:
        np.testing.assert_array_equal(compiled.offsets, reference.offsets)


@pytest.mark.parametrize("integral", ["zhong", "exact", "naive"])
@pytest.mark.parametrize("case", ["case 1", "case 2"])
def test_papers_section4_cases_match_the_numpy_loop(integral, case):
    x0 = paper.SEC4_INITIAL_CONDITIONS[case]
    compiled, reference = both_engines(LAP, LAW, x0, 4.0, 1e-3, PAPER_DELAY, integral=integral)
    assert_same_run(compiled, reference)
    if integral == "naive":
        assert reference.diverged  # the diverging case is among them (paper: naive quadrature fails)
    else:
        assert not reference.diverged


@pytest.mark.parametrize("x0", [paper.SEC4_X0, 10 * paper.SEC4_X0])
def test_baseline_without_predictor_matches_including_its_divergence(x0):
    compiled, reference = both_engines(LAP, LAW, x0, 5.0, 1e-3, plant.DelayModel(0.03), predictor=False)
    assert_same_run(compiled, reference)
    assert compiled.info["integral"] == reference.info["integral"] == "none"


def test_the_section4_run_settles_the_same_in_both_engines():
    compiled, reference = both_engines(LAP, LAW, paper.SEC4_X0, 10.0, 1e-3, PAPER_DELAY, integral="zhong")
    assert_same_run(compiled, reference)
    tolerance = paper.DEFAULT_TOLERANCE
    assert compiled.settling_time(tolerance) == reference.settling_time(tolerance)
    assert compiled.error[-1] < tolerance


def random_case(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 9))
    directed = bool(seed % 2)
    adjacency = graphs.random_connected(n, edge_probability=0.3, seed=seed, directed=directed)
    lap = graphs.laplacian(adjacency * rng.uniform(0.5, 2.0, (n, n)))
    if directed and seed % 4 == 1:
        lap = graphs.mirror_laplacian(lap)  # eq. 11's signal
    # m/n >= 1/5: lower powers make these short, coarse-step runs chatter (see the chattering test)
    m_exp, n_exp = [(1, 3), (1, 5), (3, 5), (3, 9), (7, 9), (11, 21), (17, 21), (19, 21)][int(rng.integers(8))]
    gamma = float(rng.choice([0.0, 0.3]))
    layer = None if seed % 3 else 0.05
    law = protocols.FixedTimeProtocol(float(rng.uniform(0.5, 4)), float(rng.uniform(0.5, 4)), m_exp, n_exp,
                                      gamma=gamma, boundary_layer=layer,
                                      boundary_shape="tanh" if seed % 5 == 0 else "sat")
    dims = int(rng.integers(1, 4))
    x0 = rng.uniform(-5, 5, (n, dims))
    h = float(rng.choice([0.02, 0.05, 0.1234]))  # h = 0 runs reach consensus to rounding: see the chattering test
    delay = plant.DelayModel(h, amplitude=float(rng.uniform(0, 0.5)) * h,
                             offsets=tuple(rng.uniform(0, 0.2 * h, n)) if seed % 3 == 1 else None)
    return lap, law, x0, delay, rng


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("integral", ["zhong", "exact", "naive", None])
def test_random_networks_match_the_numpy_loop(seed, integral):
    lap, law, x0, delay, rng = random_case(seed)
    extra = {"predictor": False} if integral is None else {"integral": integral, "sections": int(rng.integers(1, 30)),
                                                            "nodes": int(rng.integers(1, 6))}
    h_predictor = None if seed % 4 else delay.h * 1.1  # a controller whose nominal h is off
    compiled, reference = both_engines(lap, law, x0, 1.5, 2e-3, delay, h_predictor=h_predictor,
                                       record_every=int(rng.integers(1, 5)), **extra)
    assert_same_run(compiled, reference)


def chattering_low_power_case():
    rng = np.random.default_rng(5)
    n = int(rng.integers(2, 9))
    adjacency = graphs.random_connected(n, edge_probability=0.3, seed=5, directed=True)
    lap = graphs.mirror_laplacian(graphs.laplacian(adjacency * rng.uniform(0.5, 2.0, (n, n))))
    rng.random(3)
    law = protocols.FixedTimeProtocol(1.02, 2.94, 3, 21)  # |z|^(1/7) near consensus: nearly a sign function
    rng.random(3)
    return lap, law, rng.uniform(-5, 5, (n, 2)), plant.DelayModel(0.05, 0.024), {"integral": "zhong", "sections": 20}


def chattering_undelayed_case():
    rng = np.random.default_rng(8)
    lap = graphs.laplacian(graphs.random_connected(7, edge_probability=0.3, seed=8))
    law = protocols.FixedTimeProtocol(2.3, 2.5, 3, 5)
    return lap, law, rng.uniform(-5, 5, (7, 2)), plant.DelayModel(0.0), {"integral": "exact"}


@pytest.mark.parametrize("case", [chattering_low_power_case, chattering_undelayed_case])
def test_a_chattering_run_differs_between_engines_no_more_than_under_a_rounding_change_of_its_start(case):
    lap, law, x0, delay, extra = case()
    run = dict(t_end=1.5, dt=2e-3, delay=delay, **extra)
    compiled, reference = both_engines(lap, law, x0, **run)
    nudged = simulation.simulate(lap, law, x0 * (1 + 1e-15), reference=True, **run)
    spread = np.abs(nudged.x - reference.x).max(axis=(1, 2))
    engines = np.abs(compiled.x - reference.x).max(axis=(1, 2))
    scale = np.abs(reference.x).max()
    # Engine differences stay within what one rounding of the start causes (up to a factor 100).
    # How far rounding carries depends on the platform's libm and NumPy build: where this run
    # happens not to amplify it, the strict tolerance of the other cases is the bound.
    allowed = np.maximum(100 * np.maximum.accumulate(spread), RTOL * scale)
    assert np.all(engines <= allowed)
    assert_same_run(*both_engines(lap, law, x0, **{**run, "t_end": 0.2}))  # and agree tightly before it chatters


def test_a_diverging_random_run_stops_at_the_same_step():
    lap = graphs.laplacian(graphs.random_connected(5, 0.5, seed=3, directed=True))
    law = protocols.FixedTimeProtocol(20.0, 20.0, 1, 3)
    compiled, reference = both_engines(lap, law, np.arange(5.0), 5.0, 1e-3, plant.DelayModel(0.2),
                                       predictor=False, divergence_limit=1e6)
    assert reference.diverged and reference.t[-1] < 5.0
    assert_same_run(compiled, reference)


def test_independent_columns_diverge_one_by_one_in_both_engines():
    x0 = paper.SEC4_X0[:, None] * np.array([[1.0, 10.0, 30.0, 0.1]])
    compiled, reference = both_engines(LAP, LAW, x0, 4.0, 1e-3, plant.DelayModel(0.03), predictor=False,
                                       independent_columns=True)
    diverged_at = reference.info["diverged_at"]
    assert np.isnan(diverged_at[[0, 3]]).all() and np.isfinite(diverged_at[[1, 2]]).all()
    assert_same_run(compiled, reference)


@pytest.mark.parametrize("formation", [PolygonFormation(6, 0.3), RotatingFormation(6, 0.3, 16 * np.pi),
                                       CustomFormation(lambda t: np.outer(np.arange(6.0), [np.cos(t), 1.0]))])
@pytest.mark.parametrize("integral", ["zhong", "exact"])
def test_formations_match_the_numpy_loop(formation, integral):
    x0 = np.random.default_rng(1).uniform(-1, 1, (6, 2))
    compiled, reference = both_engines(LAP, LAW, x0, 2.0, 1e-3, PAPER_DELAY, integral=integral,
                                       formation=formation, record_every=3)
    assert_same_run(compiled, reference)


def test_sparse_laplacians_and_other_protocols_take_the_numpy_loop():
    from scipy import sparse

    sparse_run = simulation.simulate(sparse.csr_matrix(LAP), LAW, paper.SEC4_X0, 0.5, 1e-3, PAPER_DELAY)
    dense_run = simulation.simulate(LAP, LAW, paper.SEC4_X0, 0.5, 1e-3, PAPER_DELAY)
    assert sparse_run.info["engine"] == "numpy" and dense_run.info["engine"] == "compiled"
    assert_same_run(dense_run, sparse_run)
    linear = simulation.simulate(LAP, protocols.LinearConsensusProtocol(1.0), paper.SEC4_X0, 0.5, 1e-3, PAPER_DELAY)
    assert linear.info["engine"] == "numpy"


def test_a_run_whose_length_is_not_a_multiple_of_the_recording_interval_keeps_every_row():
    compiled, reference = both_engines(LAP, LAW, paper.SEC4_X0, 1.5, 2e-3, PAPER_DELAY, record_every=4)
    np.testing.assert_allclose(compiled.t[-3:], [1.488, 1.496, 1.5])  # rows at k = 0, 4, .., 748 and the end
    assert_same_run(compiled, reference)


def test_cases_where_blas_is_faster_take_the_numpy_loop():
    batch = simulation.simulate(LAP, LAW, np.tile(paper.SEC4_X0[:, None], (1, 100)), 0.05, 1e-3, PAPER_DELAY,
                                independent_columns=True)
    few = simulation.simulate(LAP, LAW, np.tile(paper.SEC4_X0[:, None], (1, 16)), 0.05, 1e-3, PAPER_DELAY,
                              independent_columns=True)
    assert batch.info["engine"] == "numpy" and few.info["engine"] == "compiled"
    np.testing.assert_allclose(few.x[:, :, 0], batch.x[:, :, 0], rtol=RTOL)
    big = graphs.laplacian(graphs.ring(200))
    assert simulation.simulate(big, LAW, np.arange(200.0), 0.01, 1e-3, PAPER_DELAY).info["engine"] == "numpy"


@pytest.mark.parametrize("integral", ["zhong", "exact", "naive"])
def test_an_undelayed_predictor_matches_with_each_integral(integral):
    compiled, reference = both_engines(LAP, LAW, paper.SEC4_X0, 1.0, 1e-3, plant.DelayModel(0.0), integral=integral)
    assert_same_run(compiled, reference)


def test_a_zero_length_run_records_the_start_only():
    compiled, reference = both_engines(LAP, LAW, paper.SEC4_X0, 0.0, 1e-3, PAPER_DELAY)
    assert len(compiled.t) == 1
    assert_same_run(compiled, reference)
