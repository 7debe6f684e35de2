"""Objects a scenario describes: graph, formation, initial poses and the formation controller.

The control core (``testbed.control``) provides graphs, formations and the paper's
controllers; this module only reads the scenario's choices into calls of it.
"""

from __future__ import annotations

import numpy as np

from testbed.loop.scenario import Scenario, ScenarioError


def adjacency_of(scenario: Scenario) -> np.ndarray:
    """Adjacency (N, N) of the scenario's graph (a_ij = 1 when robot i receives from j)."""
    from testbed.control import graphs

    g, n = scenario.graph, scenario.n_robots
    if n < 2:
        return np.zeros((n, n))
    seed = scenario.seed if g.seed < 0 else g.seed
    makers = {
        "paper-fig9": graphs.paper_graph_fig9, "paper-fig2": graphs.paper_graph_fig2,
        "ring": lambda: graphs.ring(n), "line": lambda: graphs.line(n), "star": lambda: graphs.star(n),
        "complete": lambda: graphs.complete(n), "custom": lambda: np.array(g.adjacency, dtype=float),
        # neighbours in the formation each robot is to take (after any assignment)
        "k-nearest": lambda: graphs.k_nearest(formation_of(scenario).positions(0.0), g.k),
        "random": lambda: graphs.random_connected(n, g.edge_probability, seed=seed),
        "spanning-tree": lambda: graphs.spanning_tree(n, g.branching, seed=None if g.seed < 0 else g.seed,
                                                      closed=g.closed),
    }
    a = np.asarray(makers[g.topology](), dtype=float)
    if g.undirected:
        a = np.maximum(a, a.T)
    return a


def base_formation_of(scenario: Scenario):
    """The scenario's formation shape, place i for robot i: ``positions(t)`` (N, 2) and
    ``velocities(t)`` (N, 2)."""
    from testbed.control import formations as fm

    f, n = scenario.formation, scenario.n_robots
    if f.shape == "rotating":
        return fm.RotatingFormation(n, f.radius, f.period, f.phase)
    if f.shape == "circle":
        return fm.CircleFormation(n, spacing=f.spacing, phase=f.phase)
    if f.shape == "grid":
        return fm.GridFormation(n, f.spacing, f.columns, f.phase)
    if f.shape == "line":
        return fm.LineFormation(n, f.spacing, f.phase)
    if f.shape == "points":
        return fm.StaticFormation(np.asarray(f.points, dtype=float) * f.scale)
    if f.shape == "strokes":
        return fm.StrokeFormation(n, f.strokes, f.scale)
    return fm.PolygonFormation(n, f.radius, f.phase)


def formation_of(scenario: Scenario, start: np.ndarray | None = None):
    """The scenario's formation with its places handed to the robots (``formation.assignment``):
    ``positions(t)`` (N, 2) and ``velocities(t)`` (N, 2). ``start`` (N, 3): the initial poses
    a 'nearest' assignment is made from (default: :func:`initial_poses`)."""
    base = base_formation_of(scenario)
    if scenario.formation.assignment != "nearest" or scenario.n_robots < 2:
        return base
    from testbed.control.formations import AssignedFormation, nearest_assignment

    start = initial_poses(scenario) if start is None else np.asarray(start, dtype=float)
    return AssignedFormation(base, nearest_assignment(start[:, :2], base.positions(0.0)))


def consensus_weights(adjacency: np.ndarray) -> np.ndarray:
    """Weights (N,) of the quantity the protocol keeps: delta of delta^T L = 0, summing to 1."""
    n = len(adjacency)
    if n < 2:
        return np.ones(n)
    from testbed.control.graphs import laplacian, left_null_vector

    delta = np.asarray(left_null_vector(laplacian(adjacency)), dtype=float)
    return delta / delta.sum()


def initial_poses(scenario: Scenario) -> np.ndarray:
    """Initial robot poses (N, 3): given ones, or seeded random non-overlapping placements.

    A random placement also keeps the formation it will settle into inside the arena, 6 cm from
    the walls: the formation's centre settles near the delta-weighted mean of x_i - F_i (the
    protocol keeps it while no robot saturates).
    """
    r = scenario.robots
    if r.placement == "given":
        return np.array(r.poses, dtype=float)
    seed = scenario.seed if r.placement_seed < 0 else r.placement_seed
    rng = np.random.default_rng(seed)
    n = r.count
    half_w = scenario.arena.width / 2 - r.wall_margin
    half_h = scenario.arena.height / 2 - r.wall_margin
    if half_w <= 0 or half_h <= 0:
        raise ScenarioError(scenario.source, "robots.wall_margin", "leaves no room in the arena for robots")
    base = base_formation_of(scenario)
    formation = base.positions(0.0)
    if scenario.formation.assignment == "nearest" or scenario.graph.topology == "k-nearest":
        # the graph or the places follow from these poses; the centre the protocol keeps is
        # the plain mean for the undirected graphs used with them (a permutation leaves it)
        weights = np.full(n, 1.0 / n)
    else:
        weights = consensus_weights(adjacency_of(scenario))
    # the centre drifts while robots saturate, so keep a margin from the walls
    if scenario.formation.shape in ("polygon", "rotating"):
        extent = np.array([scenario.formation.radius, scenario.formation.radius])
    else:
        extent = np.abs(formation).max(axis=0)
    room_x = scenario.arena.width / 2 - extent[0] - r.body_radius - 0.06
    room_y = scenario.arena.height / 2 - extent[1] - r.body_radius - 0.06
    for _ in range(2000):
        poses = np.empty((n, 3))
        placed = 0
        for _ in range(200 * n):
            xy = rng.uniform((-half_w, -half_h), (half_w, half_h))
            if placed and np.min(np.hypot(*(poses[:placed, :2] - xy).T)) < r.min_separation:
                continue
            poses[placed] = (xy[0], xy[1], rng.uniform(-np.pi, np.pi))
            placed += 1
            if placed == n:
                break
        if placed < n:
            continue
        centre = weights @ (poses[:, :2] - formation)
        if abs(centre[0]) <= room_x and abs(centre[1]) <= room_y:
            return poses
    raise ScenarioError(scenario.source, "robots.min_separation",
                        f"cannot place {n} robots {r.min_separation} m apart and {r.wall_margin} m from the walls "
                        "with their formation inside the arena: lower robots.min_separation or robots.wall_margin")


def describe_graph(adjacency: np.ndarray) -> dict:
    """Facts about a graph for reports: directed, lambda2 of the (mirror) Laplacian."""
    from testbed.control.graphs import algebraic_connectivity, is_symmetric, laplacian, mirror_laplacian

    lap = laplacian(adjacency)
    directed = not is_symmetric(lap)
    lam2 = algebraic_connectivity(mirror_laplacian(lap) if directed else lap)
    return {"directed": directed, "lambda2": float(lam2), "edges": int(np.count_nonzero(adjacency))}
