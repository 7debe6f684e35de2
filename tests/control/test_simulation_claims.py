"""The paper's Section IV claims, as measured: where the fixed-time bound holds and where it does not."""

import json

import numpy as np
import pytest

from testbed.cli import main
from testbed.control import bounds, graphs, paper, plant, simulation
from testbed.control.controller import BaselineController, FormationController
from testbed.control.formations import PolygonFormation, RotatingFormation

LAP = graphs.laplacian(graphs.paper_graph_fig2())
LAW = paper.section4_protocol()
T_MAX = bounds.settling_time_bound(4, 4, 7, 9, 6, graphs.algebraic_connectivity(LAP), 0.3)
TOL = paper.DEFAULT_TOLERANCE


def random_initial_conditions(low_scale, high_scale, count, seed):
    """Columns of random states whose spread (max - min) is log-uniformly between ``low_scale`` and
    ``high_scale`` times that of the paper's case 1 (40), around a random centre."""
    return paper.random_initial_conditions(low_scale, high_scale, count, seed)


def test_under_the_bound_for_100_random_starts_with_the_papers_delays():
    x0 = random_initial_conditions(0.1, 10, 100, seed=11)
    result = simulation.simulate(LAP, LAW, x0, 8.0, 1e-3, plant.DelayModel(0.3, 0.05), integral="zhong")
    settle = result.column_settling_times(TOL)
    assert not result.diverged
    assert np.all(settle < T_MAX), f"{np.sum(settle >= T_MAX)} starts settled after Tmax; worst {settle.max():.2f} s"


def test_under_the_bound_from_one_hundredth_to_ten_thousand_times_with_exact_delays():
    x0 = random_initial_conditions(1e-2, 1e4, 100, seed=12)
    result = simulation.simulate(LAP, LAW, x0, 6.0, 1e-3, plant.DelayModel(0.3, 0.0), integral="exact")
    settle = result.column_settling_times(TOL)
    assert np.all(settle < T_MAX), f"worst {settle.max():.2f} s against Tmax {T_MAX:.2f} s"
    assert result.coordinate_errors()[-1].max() < 1e-6  # exact prediction: true consensus, no chatter


def test_fixed_time_guarantee_breaks_at_large_scale_with_uncertain_delays():
    x0 = paper.SEC4_X0[:, None] * np.array([[1.0, 100.0]])
    small = simulation.simulate(LAP, LAW, x0[:, :1], 8.0, 1e-3, plant.DelayModel(0.3, 0.05), integral="zhong")
    large = simulation.simulate(LAP, LAW, x0[:, 1:], 8.0, 1e-3, plant.DelayModel(0.3, 0.05), integral="zhong")
    assert small.column_settling_times(TOL)[0] < T_MAX
    assert large.diverged or large.column_settling_times(TOL)[0] > T_MAX


def test_baseline_limit_cycle_from_case1_and_divergence_from_case2():
    case1 = simulation.simulate(LAP, LAW, paper.SEC4_X0, 12.0, 1e-3, plant.DelayModel(0.03), predictor=False)
    assert not case1.diverged
    tail = case1.error[case1.t > 9.0]
    # a sustained oscillation: bounded, but never settling to consensus
    assert 1e-3 < tail.max() < 0.05
    assert tail.min() > 1e-5
    case2 = simulation.simulate(LAP, LAW, 10 * paper.SEC4_X0, 12.0, 1e-3, plant.DelayModel(0.03), predictor=False)
    assert case2.diverged and case2.t[-1] < 2.0
    # the predictor with the same delay and no uncertainty reaches consensus to rounding
    exact = simulation.simulate(LAP, LAW, 10 * paper.SEC4_X0, 12.0, 1e-3, plant.DelayModel(0.03), integral="exact")
    assert exact.error[-1] < 1e-8


def test_naive_quadrature_destabilises_where_exact_and_zhong_do_not():
    delay = plant.DelayModel(0.3, 0.05)
    runs = {kind: simulation.simulate(LAP, LAW, paper.SEC4_X0, 6.0, 1e-3, delay, integral=kind, nodes=4)
            for kind in ("naive", "exact", "zhong")}
    assert runs["naive"].diverged
    assert not runs["exact"].diverged and runs["exact"].error[-1] < 0.05
    assert not runs["zhong"].diverged and runs["zhong"].error[-1] < TOL


def test_papers_two_cases_settle_before_tmax():
    study = paper.run_section4(integrals=("zhong",), duration=8.0)
    for case in ("case 1", "case 2"):
        summary = study["protocol"]["zhong"][case]
        assert summary.settling_time < T_MAX
        assert summary.residual < TOL
        assert summary.estimate_eq10 < T_MAX
    assert study["baseline"]["case 2"].diverged
    assert not study["baseline"]["case 1"].diverged


def test_formation_controller_reaches_a_static_and_tracks_a_rotating_formation():
    adjacency = graphs.paper_graph_fig9()
    dt = 0.01
    for formation, t_end in ((PolygonFormation(4, 0.3, np.pi / 4), 20.0),
                             (RotatingFormation(4, 0.3, 16 * np.pi), 30.0)):
        ctrl = FormationController(adjacency, formation, 0.5, 0.5, 19, 21, h=0.5, dt=dt, integral="exact")
        delay = plant.DelayModel(0.5)
        x = np.array([[0.3, -0.2], [-0.25, 0.1], [0.05, 0.35], [0.2, 0.2]])
        p = plant.DelayedIntegratorPlant(x, dt, delay, t_end)
        for k in range(int(t_end / dt)):
            u = ctrl.compute(k * dt, p.x)
            ctrl.record_applied(u)
            p.step(u)
        e = p.x - formation.positions(t_end)
        assert np.abs(e - e.mean(axis=0)).max() < 5e-3
        assert ctrl.settling_time_bound == pytest.approx(34.594, abs=1e-3)


def test_baseline_controller_uses_current_formation():
    formation = PolygonFormation(4, 0.3)
    ctrl = BaselineController(graphs.paper_graph_fig9(), formation, 0.5, 0.5, 19, 21)
    u = ctrl.compute(0.0, formation.positions(0.0) + 0.1)  # already in formation, shifted
    np.testing.assert_allclose(u, 0.0, atol=1e-12)


def test_simulate_command_writes_report_with_paper_and_ours(tmp_path, capsys):
    code = main(["simulate", "paper-sec4", "--out", str(tmp_path), "--duration", "6",
                 "--integrals", "zhong,naive", "--no-figures"])
    assert code == 0
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["paper"]["section4"]["t_max"] == 5.0231
    assert data["ours"]["section4"]["bounds"]["t_max"] == pytest.approx(5.0256, abs=1e-3)
    assert data["ours"]["section4"]["protocol"]["naive"]["case 1"]["diverged"] is True
    assert data["ours"]["section5"]["t_max_rotating"] == pytest.approx(17.547, abs=1e-3)
    markdown = (tmp_path / "report.md").read_text()
    assert "| Tmax, proof's form" in markdown and "inconsistent" in markdown
    assert "Wrote" in capsys.readouterr().out


def test_simulate_command_rejects_unknown_integral(capsys):
    assert main(["simulate", "--integrals", "simpson"]) == 2
    assert "unknown ['simpson']" in capsys.readouterr().err


def test_directed_graph_mirror_and_in_neighbour_signals_both_reach_consensus():
    from testbed.control.controller import signal_laplacian

    adjacency = graphs.paper_graph_fig9()
    mirror = signal_laplacian(adjacency, "mirror")
    in_neighbour = signal_laplacian(adjacency, "in-neighbour")
    assert not np.allclose(mirror, in_neighbour)
    law = paper.section4_protocol()
    x0 = np.array([3.0, -2.0, 1.0, 0.5])
    for lap in (mirror, in_neighbour):
        result = simulation.simulate(lap, law, x0, 8.0, 1e-3, plant.DelayModel(0.3), integral="exact")
        assert result.error[-1] < 1e-6
    with pytest.raises(Exception, match="symmetric adjacency"):
        signal_laplacian(adjacency, "undirected")


def test_independent_columns_keep_going_when_one_diverges():
    x0 = np.column_stack([paper.SEC4_X0, 10 * paper.SEC4_X0])
    result = simulation.simulate(LAP, LAW, x0, 4.0, 1e-3, plant.DelayModel(0.03), predictor=False,
                                 independent_columns=True)
    diverged_at = result.info["diverged_at"]
    assert np.isnan(diverged_at[0]) and diverged_at[1] < 2.0
    assert result.t[-1] == pytest.approx(4.0)
    assert np.isfinite(result.x[-1, :, 0]).all() and np.isnan(result.x[-1, :, 1]).all()
    assert result.coordinate_errors()[-1, 0] < 0.05
