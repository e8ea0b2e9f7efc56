"""`union_graph = "auto"`: a union graph chosen from the robots' tasks at load time.

The paper leaves E_u to the user (its future work: choosing it). Here it is the minimum
spanning tree of the team under the cost of realising an edge, which grows with how far the
pair must leave its tasks to meet: the closest approach of their routes (each route the closed
polyline start -> waypoints -> first waypoint, sampled every SAMPLE m, or a declared region's
polygon) beyond R_c,

    cost_ij = max(0, closest_ij - R_c) + TIE * ||centroid_i - centroid_j||,

so pairs whose routes already bring them into range cost (almost) nothing and, among those,
nearer pairs win. A spanning tree is the fewest edges that keep the union graph connected
(joint connectivity needs no more). The choice is made once, from the file; it is not
re-planned per window from the current state (the rest of the system, the scheduler, the
coordinator's rows and the metrics, is built on one E_u per run).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import minimum_spanning_tree
from scipy.spatial import cKDTree

from distrecon.world.model import Robot

SAMPLE = 0.1  # m between samples of a route
TIE = 1e-3  # weight of the centroid distance: breaks ties, keeps every cost > 0 (scipy drops zeros)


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


def edge_costs(robots: tuple[Robot, ...], comm_range: float) -> np.ndarray:
    """(N, N) cost of realising each pair (module docstring); 0 on the diagonal."""
    samples = [route_samples(r) for r in robots]
    trees = [cKDTree(s) for s in samples]
    centroids = np.array([s.mean(axis=0) for s in samples])
    n = len(robots)
    cost = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            closest = float(trees[i].query(samples[j], k=1)[0].min())
            cost[i, j] = cost[j, i] = max(0.0, closest - comm_range) + TIE * np.linalg.norm(centroids[i] - centroids[j])
    return cost


def auto_union_graph(robots: tuple[Robot, ...], comm_range: float) -> tuple[tuple[str, str], ...]:
    """The minimum spanning tree under `edge_costs`, as id pairs (i < j in file order), sorted."""
    if len(robots) < 2:
        return ()
    tree = minimum_spanning_tree(edge_costs(robots, comm_range)).tocoo()
    pairs = sorted((min(a, b), max(a, b)) for a, b in zip(tree.row, tree.col))
    return tuple((robots[a].id, robots[b].id) for a, b in pairs)
