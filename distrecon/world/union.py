"""`union_graph = "auto"`: a union graph chosen from the robots' tasks at load time.

The paper leaves E_u to the user (its future work: choosing it). Here it is the minimum
spanning tree of the team under the cost of realising an edge, which grows with how far the
pair must leave its tasks to meet: the closest approach of their routes (each route the closed
polyline start -> waypoints -> first waypoint, sampled every SAMPLE m, or a declared region's
polygon) beyond R_c,

    cost_ij = max(0, closest_ij - R_c) + TIE * ||centroid_i - centroid_j||,

so pairs whose routes already bring them into range cost (almost) nothing and, among those,
nearer pairs win. A spanning tree is the fewest edges that keep the union graph connected
(joint connectivity needs no more).

With `replan = "window"` the union graph is a set of candidates and the scheduler requires, in
each window, only a spanning tree of the robots live at its start (`live_tree`): the minimum
spanning tree of the live robots over the candidate edges, under the same cost. For "auto" the
candidates are the team's tree and, for every robot, the tree of the team without it
(`replan_candidates`), so a lost robot (one whose state is stale at a window start) is routed
around instead of cutting its subtree off for the whole window.
"""

from __future__ import annotations

import numpy as np

from distrecon.world.model import Robot

SAMPLE = 0.1  # m between samples of a route
TIE = 1e-3  # weight of the centroid distance: breaks ties
FLOOR = 1e-6  # added to every cost: two robots sharing a region cost > 0 too (scipy reads < 1e-8 as no edge)


def route_samples(robot: Robot) -> np.ndarray:
    """(K, 2) m: points along the robot's task: its region's polygon if declared, else the closed
    route start -> waypoints (-> back to the first waypoint), every SAMPLE m."""
    if robot.region:
        corners = np.asarray(robot.region + robot.region[:1], dtype=float)
    else:
        way = [tuple(p) for p in robot.waypoints]
        corners = np.asarray([robot.start[:2], *way, *way[:1]], dtype=float)
    pts = [corners[:1]]
    for a, b in zip(corners[:-1], corners[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / SAMPLE)))
        pts.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.concatenate(pts)


def _closest(samples: list[np.ndarray], i: int, others: np.ndarray) -> np.ndarray:
    """(len(others),) m: the closest approach of robot i's route samples to each of `others`'
    ((K_j, 2) each), in one array operation over every sample of every other robot."""
    flat = np.concatenate([samples[j] for j in others])
    owner = np.cumsum([0] + [len(samples[j]) for j in others[:-1]])
    d = samples[i][:, None, :] - flat[None, :, :]
    dist = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]).min(axis=0)
    return np.minimum.reduceat(dist, owner)


def _cost(closest: np.ndarray, centroids_i: np.ndarray, centroids_j: np.ndarray, comm_range: float) -> np.ndarray:
    """The cost of the module docstring from the closest approach and the route centroids."""
    return (np.maximum(0.0, closest - comm_range) + TIE * np.linalg.norm(centroids_i - centroids_j, axis=-1)
            + FLOOR)


def pair_costs(robots: tuple[Robot, ...], pairs, comm_range: float) -> np.ndarray:
    """(E,) cost of realising each index pair (i, j) of `pairs` (module docstring); > 0."""
    samples = [route_samples(r) for r in robots]
    centroids = np.array([s.mean(axis=0) for s in samples])
    out = np.empty(len(pairs))
    for k, (i, j) in enumerate(pairs):
        out[k] = _cost(_closest(samples, i, np.array([j])), centroids[i], centroids[j], comm_range)[0]
    return out


def edge_costs(robots: tuple[Robot, ...], comm_range: float) -> np.ndarray:
    """(N, N) cost of realising each pair (module docstring); 0 on the diagonal. One row of
    pairs (i, j > i) at a time: at N = 1,000 a second, where a query per pair took ten."""
    n = len(robots)
    samples = [route_samples(r) for r in robots]
    centroids = np.array([s.mean(axis=0) for s in samples])
    cost = np.zeros((n, n))
    for i in range(n - 1):
        j = np.arange(i + 1, n)
        cost[i, j] = cost[j, i] = _cost(_closest(samples, i, j), centroids[i], centroids[j], comm_range)
    return cost


def _tree_pairs(cost: np.ndarray) -> list[tuple[int, int]]:
    """The minimum spanning tree (a forest where the graph is not connected) of a symmetric
    (N, N) cost matrix, zeros meaning no edge, as sorted index pairs i < j."""
    from scipy.sparse.csgraph import minimum_spanning_tree

    tree = minimum_spanning_tree(cost).tocoo()
    return sorted((int(min(a, b)), int(max(a, b))) for a, b in zip(tree.row, tree.col))


def _ids(robots, pairs) -> tuple[tuple[str, str], ...]:
    return tuple((robots[a].id, robots[b].id) for a, b in pairs)


def auto_union_graph(robots: tuple[Robot, ...], comm_range: float) -> tuple[tuple[str, str], ...]:
    """The minimum spanning tree under `edge_costs`, as id pairs (i < j in file order), sorted."""
    if len(robots) < 2:
        return ()
    return _ids(robots, _tree_pairs(edge_costs(robots, comm_range)))


def replan_candidates(robots: tuple[Robot, ...], comm_range: float) -> tuple[tuple[str, str], ...]:
    """The team's tree and, for every robot v, the tree of the team without v: every edge a
    window re-planned around one lost robot needs. Sorted id pairs (i < j in file order)."""
    if len(robots) < 2:
        return ()
    cost = edge_costs(robots, comm_range)
    pairs = set(_tree_pairs(cost))
    for v in range(len(robots)):
        without = cost.copy()
        without[v, :] = without[:, v] = 0.0
        pairs.update(_tree_pairs(without))
    return _ids(robots, sorted(pairs))


def live_tree(n: int, pairs: np.ndarray, costs: np.ndarray, live: np.ndarray) -> np.ndarray:
    """(E,) bool: the candidate edges (pairs: (E, 2) index pairs, costs: (E,) > 0) of the minimum
    spanning tree of the live robots (live: (N,) bool) over the candidates between live robots;
    a spanning forest where those candidates do not connect them."""
    cost = np.zeros((n, n))
    both = live[pairs[:, 0]] & live[pairs[:, 1]]
    for (i, j), c in zip(pairs[both], costs[both]):
        cost[i, j] = cost[j, i] = c
    chosen = set(_tree_pairs(cost))
    return np.array([(int(min(i, j)), int(max(i, j))) in chosen for i, j in pairs], dtype=bool)


def path_order(n: int, pairs: np.ndarray, required: np.ndarray) -> np.ndarray:
    """(E,) int: for each required edge, the required edge that must have connected before it
    may trigger on its weight (-1: none; `order = "tree"`). Each tree of the required forest is
    rooted at one end of its longest path and every edge waits for the edge above it, so the
    contacts run outward from the root: along the longest path, data flows end to end inside a
    window, which is as much as one contact per edge allows (docs/design.md 1.9)."""
    from collections import deque

    adj: dict[int, list[tuple[int, int]]] = {v: [] for v in range(n)}
    for k in np.flatnonzero(required):
        i, j = int(pairs[k, 0]), int(pairs[k, 1])
        adj[i].append((j, k))
        adj[j].append((i, k))

    def bfs(root: int) -> tuple[dict[int, tuple[int, int]], int]:
        """parent map v -> (parent, edge) and the farthest vertex (ties: lowest index)."""
        parent, depth, far = {root: (-1, -1)}, {root: 0}, root
        queue = deque([root])
        while queue:
            u = queue.popleft()
            for v, k in sorted(adj[u]):
                if v not in parent:
                    parent[v], depth[v] = (u, k), depth[u] + 1
                    far = v if (depth[v], -v) > (depth[far], -far) else far
                    queue.append(v)
        return parent, far

    before = np.full(len(pairs), -1, dtype=np.int64)
    seen: set[int] = set()
    for v in range(n):
        if v in seen or not adj[v]:
            continue
        _, end = bfs(v)  # one end of the component's longest path
        parent, _ = bfs(end)
        seen.update(parent)
        for u, (up, k) in parent.items():
            if up >= 0:
                before[k] = parent[up][1]  # the edge above: -1 at the root
    return before
