"""Communication graphs: adjacency, Laplacians, connectivity and the mirror graph (paper Section II-B, III-B).

Convention (paper Section II-B): ``adjacency[i, j] = 1`` when robot ``i`` receives from robot ``j``;
the Laplacian is ``L = D - A`` with ``D`` the row sums, so ``(L @ y)[i] = sum_j a_ij (y_i - y_j)``.
Robots are numbered from 0 in arrays and from 1 in messages, as in the paper.
"""

from __future__ import annotations

import numpy as np

from testbed.errors import ConfigurationError


def as_adjacency(adjacency) -> np.ndarray:
    """Validate and return an adjacency matrix as a float (N, N) array with a zero diagonal."""
    a = np.asarray(adjacency, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ConfigurationError(f"adjacency must be a square N x N matrix, got shape {a.shape}")
    if a.shape[0] < 2:
        raise ConfigurationError("a formation needs at least 2 robots; the adjacency is 1 x 1")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ConfigurationError("adjacency entries must be finite and non-negative (a_ij >= 0)")
    if np.any(np.diag(a) != 0):
        robots = [int(i) + 1 for i in np.flatnonzero(np.diag(a))]
        raise ConfigurationError(f"adjacency has self-loops at robots {robots}; set a_ii = 0")
    return a


def laplacian(adjacency) -> np.ndarray:
    """Graph Laplacian ``L = D - A`` (N, N) with ``D = diag(row sums)``."""
    a = as_adjacency(adjacency)
    return np.diag(a.sum(axis=1)) - a


def is_symmetric(matrix, tol: float = 1e-12) -> bool:
    m = np.asarray(matrix, dtype=float)
    return bool(np.allclose(m, m.T, atol=tol, rtol=0.0))


def laplacian_eigenvalues(lap) -> np.ndarray:
    """Eigenvalues of a Laplacian, ascending; real parts for a directed (non-symmetric) one."""
    lap = np.asarray(lap, dtype=float)
    if is_symmetric(lap):
        return np.linalg.eigvalsh(lap)
    return np.sort_complex(np.linalg.eigvals(lap)).real


def algebraic_connectivity(lap) -> float:
    """lambda2: the smallest positive eigenvalue of a symmetric Laplacian (paper Section II-B)."""
    lap = np.asarray(lap, dtype=float)
    if not is_symmetric(lap):
        raise ConfigurationError(
            "lambda2 is defined here for symmetric Laplacians; for a directed graph use "
            "mirror_laplacian(L) first (paper Definition 1, Lemma 7)"
        )
    return float(np.linalg.eigvalsh(lap)[1])


def _reachable(adjacency: np.ndarray, start: int, transpose: bool) -> np.ndarray:
    """Robots reached from ``start`` following information flow (j -> i when a_ij > 0)."""
    edges = adjacency > 0
    if not transpose:
        edges = edges.T  # edges[j, i]: information flows from j to i
    seen = np.zeros(len(adjacency), dtype=bool)
    seen[start] = True
    frontier = [start]
    while frontier:
        nxt = np.flatnonzero(edges[frontier].any(axis=0) & ~seen)
        seen[nxt] = True
        frontier = list(nxt)
    return seen


def check_connected(adjacency, directed: bool | None = None) -> None:
    """Raise :class:`ConfigurationError` unless the graph is connected (undirected) or strongly
    connected (directed; paper Assumption 5). The message names the robots that cannot be reached.

    ``directed=None`` decides from the symmetry of the adjacency.
    """
    a = as_adjacency(adjacency)
    if directed is None:
        directed = not is_symmetric(a)
    from_first = _reachable(a, 0, transpose=False)
    if not directed:
        if not from_first.all():
            missing = [int(i) + 1 for i in np.flatnonzero(~from_first)]
            raise ConfigurationError(
                f"the undirected graph is not connected: robots {missing} cannot be reached from "
                "robot 1; add edges so every robot has a path to every other"
            )
        return
    to_first = _reachable(a, 0, transpose=True)
    problems = []
    if not from_first.all():
        problems.append(f"robots {[int(i) + 1 for i in np.flatnonzero(~from_first)]} never receive "
                        "information from robot 1")
    if not to_first.all():
        problems.append(f"robot 1 never receives information from robots "
                        f"{[int(i) + 1 for i in np.flatnonzero(~to_first)]}")
    if problems:
        raise ConfigurationError(
            "the directed graph is not strongly connected (paper Assumption 5): "
            + "; ".join(problems) + "; add edges so information reaches every robot from every robot"
        )


def left_null_vector(lap) -> np.ndarray:
    """The positive vector ``delta`` (N,) with ``delta^T L = 0`` (paper Lemma 6), scaled to mean 1.

    Mean 1 makes ``delta`` all ones for a balanced graph, so the mirror Laplacian of a balanced
    graph is ``(L + L^T) / 2`` as in the paper's Section V-C.
    """
    lap = np.asarray(lap, dtype=float)
    values, vectors = np.linalg.eig(lap.T)
    k = int(np.argmin(np.abs(values)))
    if np.sum(np.abs(values) < 1e-9 * max(1.0, np.abs(values).max())) > 1:
        raise ConfigurationError("the Laplacian has a repeated zero eigenvalue: the graph is not "
                                 "strongly connected, so no positive left null vector exists")
    delta = np.real(vectors[:, k])
    delta = delta / delta.sum() * len(delta)
    if np.any(delta <= 1e-12 * len(delta)):
        raise ConfigurationError("the left null vector of L is not positive: the graph is not "
                                 "strongly connected (paper Lemma 6)")
    return delta


def mirror_laplacian(lap) -> np.ndarray:
    """Laplacian of the mirror graph, ``L^ = (Delta L + L^T Delta) / 2`` (paper Definition 1, Lemma 7)."""
    lap = np.asarray(lap, dtype=float)
    delta = np.diag(left_null_vector(lap))
    return 0.5 * (delta @ lap + lap.T @ delta)


def mirror_adjacency(adjacency) -> np.ndarray:
    """Mirror adjacency ``a^_ij = (delta_i a_ij + delta_j a_ji) / 2`` (paper Definition 1)."""
    a = as_adjacency(adjacency)
    delta = left_null_vector(laplacian(a))
    return 0.5 * (delta[:, None] * a + (delta[:, None] * a).T)


# --- the paper's graphs --------------------------------------------------------------------

def paper_graph_fig2() -> np.ndarray:
    """Undirected 6-robot graph of the paper's Fig. 2 (Section IV)."""
    return np.array([
        [0, 1, 0, 0, 1, 1],
        [1, 0, 1, 0, 1, 0],
        [0, 1, 0, 1, 0, 0],
        [0, 0, 1, 0, 0, 0],
        [1, 1, 0, 0, 0, 0],
        [1, 0, 0, 0, 0, 0],
    ], dtype=float)


def paper_graph_fig9() -> np.ndarray:
    """Directed 4-robot graph of the paper's Fig. 9 (Section V-C), as the adjacency behind its L."""
    lap = np.array([[1, 0, 0, -1], [-1, 2, 0, -1], [0, -1, 1, 0], [0, -1, -1, 2]], dtype=float)
    return np.diag(np.diag(lap)) - lap


# --- common graphs -------------------------------------------------------------------------

def _check_count(n_robots: int) -> int:
    if int(n_robots) != n_robots or n_robots < 2:
        raise ConfigurationError(f"a graph needs a whole number of robots >= 2, got {n_robots!r}")
    return int(n_robots)


def ring(n_robots: int, directed: bool = False) -> np.ndarray:
    """Cycle 1-2-...-N-1; directed: robot i receives from robot i-1."""
    n = _check_count(n_robots)
    a = np.zeros((n, n))
    idx = np.arange(n)
    a[idx, (idx - 1) % n] = 1
    if not directed:
        a = np.maximum(a, a.T)
    return a


def line(n_robots: int) -> np.ndarray:
    """Undirected path 1-2-...-N."""
    n = _check_count(n_robots)
    a = np.zeros((n, n))
    idx = np.arange(n - 1)
    a[idx, idx + 1] = a[idx + 1, idx] = 1
    return a


def star(n_robots: int) -> np.ndarray:
    """Undirected star with robot 1 at the centre."""
    n = _check_count(n_robots)
    a = np.zeros((n, n))
    a[0, 1:] = a[1:, 0] = 1
    return a


def complete(n_robots: int) -> np.ndarray:
    """Every robot hears every other."""
    n = _check_count(n_robots)
    return np.ones((n, n)) - np.eye(n)


def random_connected(n_robots: int, edge_probability: float = 0.1, seed: int = 0,
                     directed: bool = False) -> np.ndarray:
    """A random graph that is connected (strongly, when directed), seeded.

    A random spanning ring through a shuffled order guarantees connectivity; further edges are
    added with ``edge_probability``. Dense (N, N); use :func:`sparse_random_connected` for large N.
    """
    n = _check_count(n_robots)
    if not 0.0 <= edge_probability <= 1.0:
        raise ConfigurationError(f"edge_probability must be in [0, 1], got {edge_probability}")
    rng = np.random.default_rng(seed)
    a = (rng.random((n, n)) < edge_probability).astype(float)
    np.fill_diagonal(a, 0)
    order = rng.permutation(n)
    a[order, np.roll(order, 1)] = 1
    if not directed:
        a = np.maximum(a, a.T)
    return a


def sparse_random_connected(n_robots: int, mean_degree: float = 4.0, seed: int = 0):
    """Undirected random connected graph as a ``scipy.sparse`` CSR adjacency, for large N.

    A shuffled spanning ring plus about ``n_robots * (mean_degree - 2) / 2`` random extra edges.
    """
    import scipy.sparse as sp

    n = _check_count(n_robots)
    rng = np.random.default_rng(seed)
    order = rng.permutation(n)
    extra = max(0, int(round(n * (mean_degree - 2) / 2)))
    rows = np.concatenate([order, rng.integers(0, n, extra)])
    cols = np.concatenate([np.roll(order, 1), rng.integers(0, n, extra)])
    keep = rows != cols
    a = sp.coo_matrix((np.ones(keep.sum()), (rows[keep], cols[keep])), shape=(n, n)).tocsr()
    a = ((a + a.T) > 0).astype(float)
    return a.tocsr()


def sparse_laplacian(adjacency_csr):
    """Laplacian ``D - A`` of a sparse adjacency (CSR in, CSR out)."""
    import scipy.sparse as sp

    degree = np.asarray(adjacency_csr.sum(axis=1)).ravel()
    return (sp.diags(degree) - adjacency_csr).tocsr()


def components(adjacency) -> np.ndarray:
    """Connected component of each robot (N,) of the undirected version of a graph, numbered
    0.. in order of their lowest robot."""
    a = np.asarray(adjacency) > 0
    a = a | a.T
    label = np.full(len(a), -1)
    k = 0
    for start in range(len(a)):
        if label[start] >= 0:
            continue
        label[start] = k
        frontier = [start]
        while frontier:
            nxt = np.flatnonzero(a[frontier].any(axis=0) & (label < 0))
            label[nxt] = k
            frontier = list(nxt)
        k += 1
    return label


def k_nearest(positions, k: int = 4) -> np.ndarray:
    """Undirected graph joining each robot to its ``k`` nearest (by ``positions`` (N, 2), e.g. the
    places of the formation), made connected if it is not: while it falls apart, the closest
    pair of robots in different parts is joined (so a gap in the shape costs one edge)."""
    p = np.asarray(positions, dtype=float)
    n = _check_count(len(p))
    if p.ndim != 2 or p.shape[1] != 2:
        raise ConfigurationError(f"k_nearest needs (N, 2) positions, got shape {p.shape}")
    if int(k) != k or k < 1:
        raise ConfigurationError(f"k_nearest needs k >= 1 neighbours, got {k!r}")
    k = min(int(k), n - 1)
    d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
    np.fill_diagonal(d, np.inf)
    nearest = np.argsort(d, axis=1, kind="stable")[:, :k]
    a = np.zeros((n, n))
    a[np.repeat(np.arange(n), k), nearest.ravel()] = 1
    a = np.maximum(a, a.T)
    label = components(a)
    while label.max() > 0:
        apart = label[:, None] != label[None, :]
        i, j = np.unravel_index(np.argmin(np.where(apart, d, np.inf)), d.shape)
        a[i, j] = a[j, i] = 1
        label = components(a)
    return a


def spanning_tree(n_robots: int, branching: int = 2, seed: int | None = None, closed: bool = True) -> np.ndarray:
    """Directed spanning tree rooted at robot 1: each robot receives from its parent, robots
    taken in order (or shuffled with ``seed``) and each parent has at most ``branching`` children.

    The bare tree (``closed=False``) has a spanning tree but is not strongly connected, which the
    paper's Theorem 2 requires (Assumption 5): no bound is claimed for it. ``closed=True`` also
    lets the root receive from every leaf, which makes it strongly connected and keeps it sparse.
    """
    n = _check_count(n_robots)
    if int(branching) != branching or branching < 1:
        raise ConfigurationError(f"spanning_tree needs branching >= 1, got {branching!r}")
    order = np.arange(n) if seed is None else np.concatenate(
        [[0], 1 + np.random.default_rng(seed).permutation(n - 1)])
    a = np.zeros((n, n))
    for k in range(1, n):
        child, parent = order[k], order[(k - 1) // int(branching)]
        a[child, parent] = 1
    if closed:
        leaves = np.flatnonzero(a.sum(axis=0) == 0)  # nobody receives from them
        a[0, leaves] = 1
    return a
