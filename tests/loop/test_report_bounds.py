import numpy as np

from testbed.control.graphs import paper_graph_fig9
from testbed.loop.report import bounds_for
from testbed.loop.scenario import load_scenario


def test_report_bound_for_the_papers_static_square():
    found = bounds_for(load_scenario("paper-static"), paper_graph_fig9())
    assert abs(found["bound"] - 34.594) < 1e-3
    assert abs(found["lambda2"] - 1.0) < 1e-9


def test_report_claims_no_bound_for_the_in_neighbour_signal_on_a_directed_graph():
    scenario = load_scenario("paper-static").with_overrides({"controller.signal": "in-neighbour"})
    found = bounds_for(scenario, paper_graph_fig9())
    assert "bound" not in found
    assert "not covered by Theorem 2" in found["bound_note"]
    undirected = np.maximum(paper_graph_fig9(), paper_graph_fig9().T)
    assert "bound" in bounds_for(scenario, undirected)  # symmetric graph: Theorem 1 covers it
