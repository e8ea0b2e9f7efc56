"""union_graph = "auto" (world.union): a spanning tree of the tasks' meeting costs; replan =
"window": each window's tree of the live robots over the candidates."""

import dataclasses

import numpy as np
import pytest
from helpers import two_robot_dict, world_from
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from distrecon.world.reader import WorldError
from distrecon.control.scheduler import DONE, WAITING, Scheduler
from distrecon.world.union import auto_union_graph, edge_costs, live_tree, pair_costs, route_samples


def line_of_robots(xs, comm_range=2.5, replan="none"):
    """Robots holding still on the x axis at xs (single integrators), union graph auto."""
    d = two_robot_dict(mode="periodic", length=30.0, t_max_trigger=None, arena=40.0)
    d["reconnection"]["replan"] = replan
    d["communication"]["range"] = comm_range
    base = d["robots"][0]
    d["robots"] = [dict(base, id=f"r{k + 1}", start=[x, 0.0, 0.0]) for k, x in enumerate(xs)]
    d["reconnection"]["union_graph"] = "auto"
    return world_from(d)


def test_robots_on_a_line_are_chained_to_their_neighbours():
    world = line_of_robots([0.0, 10.0, 4.0, 13.0])  # in file order; along x: r1 r3 r2 r4
    assert world.reconnection.union_auto
    assert world.reconnection.union_graph == (("r1", "r3"), ("r2", "r3"), ("r2", "r4"))


def test_the_cost_is_the_closest_approach_beyond_range_plus_a_tie_break():
    world = line_of_robots([0.0, 10.0])
    cost = edge_costs(world.robots, world.comm_range)
    assert cost[0, 1] == pytest.approx(10.0 - 2.5 + 1e-3 * 10.0 + 1e-6)
    near = line_of_robots([0.0, 2.0])  # already in range: only the tie break (and the floor) is left
    assert edge_costs(near.robots, near.comm_range)[0, 1] == pytest.approx(1e-3 * 2.0 + 1e-6)


def test_routes_are_sampled_closed_and_regions_as_polygons():
    world = line_of_robots([0.0, 10.0])
    robot = world.robots[0]
    square = dataclasses.replace(robot, waypoints=((1.0, 0.0), (1.0, 1.0)))
    pts = route_samples(square)
    assert np.allclose(pts[0], [0.0, 0.0]) and np.allclose(pts[-1], [1.0, 0.0])  # back to the first waypoint
    assert np.max(np.linalg.norm(np.diff(pts, axis=0), axis=1)) <= 0.1 + 1e-12
    region = dataclasses.replace(robot, region=((5.0, 5.0), (6.0, 5.0), (6.0, 6.0)))
    assert np.all(route_samples(region) >= 5.0 - 1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_the_auto_graph_is_a_spanning_tree(seed):
    xs = np.random.default_rng(seed).uniform(-15, 15, 7)
    world = line_of_robots(list(xs))
    edges = world.union_edges
    assert len(edges) == world.n - 1
    e = np.array(edges)
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(world.n, world.n))
    assert connected_components(graph, directed=False)[0] == 1
    assert auto_union_graph(world.robots, world.comm_range) == world.reconnection.union_graph


def test_a_union_graph_that_is_neither_pairs_nor_auto_is_refused():
    d = two_robot_dict()
    d["reconnection"]["union_graph"] = "star"
    with pytest.raises(WorldError, match='"auto"'):
        world_from(d)


def _connected(n, pairs) -> bool:
    e = np.array(pairs).reshape(-1, 2)
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[0] == 1


def test_replan_candidates_route_around_every_single_lost_robot():
    world = line_of_robots([0.0, 10.0, 4.0, 13.0, 7.0], replan="window")
    pairs = np.array(world.union_edges)
    assert len(pairs) > world.n - 1  # more than the tree: the trees without each robot
    costs = pair_costs(world.robots, world.union_edges, world.comm_range)
    full = live_tree(world.n, pairs, costs, np.ones(world.n, bool))
    tree = line_of_robots([0.0, 10.0, 4.0, 13.0, 7.0])  # replan none: the team's tree
    assert [tuple(p) for p in pairs[full]] == list(tree.union_edges)
    for lost in range(world.n):
        live = np.ones(world.n, bool)
        live[lost] = False
        chosen = pairs[live_tree(world.n, pairs, costs, live)]
        assert len(chosen) == world.n - 2 and lost not in chosen
        rest = [k for k in range(world.n) if k != lost]
        relabel = {k: q for q, k in enumerate(rest)}
        assert _connected(len(rest), [(relabel[a], relabel[b]) for a, b in chosen])


def test_a_window_requires_the_tree_of_the_robots_live_at_its_start():
    world = line_of_robots([0.0, 10.0, 4.0, 13.0, 7.0], replan="window")
    sched = Scheduler(world, law=None, acts=False)
    e = len(sched.edges)
    far = np.full(e, -100.0)
    live = np.ones(world.n, bool)
    live[2] = False  # r3 lost at the first window's start
    events = sched.update(0.0, 0.05, far, np.zeros(e), np.zeros(e, bool), live=live)
    start = [ev for ev in events if ev["kind"] == "window_start"][0]
    required = {tuple(p) for p in start["required"]}
    assert all(2 not in p for p in required) and len(required) == world.n - 2
    assert all((s.state == WAITING) == (tuple(s.edge) in required) for s in sched.edges)
    assert all(s.state == DONE for s in sched.edges if not s.required)
    # the next window, everyone live again: the team's tree
    events = sched.update(30.0, 0.05, far, np.zeros(e), np.zeros(e, bool), live=np.ones(world.n, bool))
    start = [ev for ev in events if ev["kind"] == "window_start"][0]
    assert [tuple(p) for p in start["required"]] == list(line_of_robots([0.0, 10.0, 4.0, 13.0, 7.0]).union_edges)


def test_without_replan_the_window_start_says_nothing_new():
    world = line_of_robots([0.0, 10.0, 4.0])
    sched = Scheduler(world, law=None, acts=False)
    e = len(sched.edges)
    events = sched.update(0.0, 0.05, np.full(e, -100.0), np.zeros(e), np.zeros(e, bool))
    assert "required" not in events[0] and all(s.state == WAITING for s in sched.edges)


def test_replan_must_be_none_or_window():
    with pytest.raises(WorldError, match="replan"):
        line_of_robots([0.0, 10.0], replan="always")


def test_the_tree_order_runs_outward_from_one_end_of_the_longest_path():
    from distrecon.world.union import path_order

    chain = np.array([[0, 1], [0, 2], [1, 3], [2, 4]])  # the path 3 - 1 - 0 - 2 - 4
    before = path_order(5, chain, np.ones(4, bool))
    assert list(before) == [2, 0, -1, 1]  # rooted at 3: (1,3) first, then (0,1), (0,2), (2,4)
    star = np.array([[0, 1], [0, 2], [0, 3], [0, 4]])
    assert list(path_order(5, star, np.ones(4, bool))) == [-1, 0, 0, 0]  # rooted at the leaf 1
    # two components and a left-out edge: each component rooted on its own, the left-out one free
    forest = np.array([[0, 1], [1, 2], [3, 4], [2, 3]])
    # (0-1-2 rooted at 2, the end farthest from 0)
    assert list(path_order(5, forest, np.array([True, True, True, False]))) == [1, -1, -1, -1]


def test_with_the_tree_order_an_edge_waits_for_the_edge_above_it_but_not_past_t_max_trigger():
    world = line_of_robots([0.0, 10.0, 20.0])  # auto: r1-r2, r2-r3; a path
    d = dataclasses.replace(world.reconnection, order="tree")
    world = dataclasses.replace(world, reconnection=d)
    from distrecon.control.laws import ReconnectionLaw

    law = ReconnectionLaw("adaptive_ptcbf", c=0.5, rho=0.9, alpha=0.5, m=2, mu_cap=1e4)
    sched = Scheduler(world, law=law)
    h = np.full(2, -50.0)
    assert list(sched._before) == [-1, -1]  # not planned before the first window opens
    positive = np.array([100.0, 100.0])  # both weights positive from the first tick
    events = sched.update(0.0, 0.05, h, positive, np.zeros(2, bool))
    triggered = [tuple(ev["edge"]) for ev in events if ev["kind"] == "trigger"]
    assert len(triggered) == 1  # only the root edge; the other waits for its contact
    first = triggered[0]
    contact = np.array([e == first for e in map(tuple, sched.pairs)])
    events = sched.update(1.0, 0.05, h, positive, contact) + sched.update(1.05, 0.05, h, positive, contact)
    later = [tuple(ev["edge"]) for ev in events if ev["kind"] == "trigger"]
    assert len(later) == 1 and later[0] != first  # its predecessor connected: it may go
    # an edge whose predecessor never connects still triggers by the t_max_trigger rule
    sched = Scheduler(world, law=law)
    sched.update(0.0, 0.05, h, positive, np.zeros(2, bool))
    late = sched.window.t_max_trigger - 0.01
    events = sched.update(late, 0.05, h, positive, np.zeros(2, bool))
    assert [ev["forced"] for ev in events if ev["kind"] == "trigger"] == [True]


def test_two_robots_sharing_a_region_still_get_their_edge():
    world = line_of_robots([0.0, 10.0])
    square = ((1.0, 1.0), (2.0, 1.0), (2.0, 2.0), (1.0, 2.0))
    robots = tuple(dataclasses.replace(r, region=square) for r in world.robots)
    assert auto_union_graph(robots, world.comm_range) == (("r1", "r2"),)  # same centroid: cost > 0 still


def test_a_cycle_that_requires_nothing_lasts_its_window():
    """replan with every robot but one lost: nothing to require. A cyclic window must not roll
    over on every tick (every edge is done at once); it lasts T."""
    world = line_of_robots([0.0, 10.0, 4.0], replan="window")
    cyc = dataclasses.replace(world.reconnection.window, mode="cyclic")
    world = dataclasses.replace(world, reconnection=dataclasses.replace(world.reconnection, window=cyc))
    sched = Scheduler(world, law=None, acts=False)
    e = len(sched.edges)
    alone = np.array([True, False, False])
    starts = []
    for k in range(100):
        ev = sched.update(0.05 * k, 0.05, np.full(e, -100.0), np.zeros(e), np.zeros(e, bool), live=alone)
        starts += [x for x in ev if x["kind"] == "window_start"]
    assert len(starts) == 1 and starts[0]["required"] == [] and starts[0]["lost"] == [1, 2]
    ev = sched.update(30.0, 0.05, np.full(e, -100.0), np.zeros(e), np.zeros(e, bool), live=np.ones(3, bool))
    assert [x["window"] for x in ev if x["kind"] == "window_start"] == [1]


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@st.composite
def candidate_graphs(draw):
    """n robots, a random candidate edge set with positive costs, a random live mask."""
    n = draw(st.integers(2, 9))
    all_pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    chosen = draw(st.lists(st.sampled_from(all_pairs), min_size=1, max_size=len(all_pairs), unique=True))
    costs = draw(st.lists(st.floats(1e-6, 100.0), min_size=len(chosen), max_size=len(chosen)))
    live = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    return n, np.array(sorted(chosen)), np.array(costs), np.array(live)


@settings(max_examples=200, deadline=None)
@given(candidate_graphs())
def test_live_tree_is_a_minimum_spanning_forest_of_the_live_robots(case):
    """Over any candidates and any live set: only edges between live robots, no cycle, the same
    components as the live candidates' graph, and no cheaper forest (cut property: for every
    unchosen live edge, the chosen path between its ends has no edge costlier than it)."""
    from scipy.sparse.csgraph import connected_components as components

    n, pairs, costs, live = case
    chosen = live_tree(n, pairs, costs, live)
    both = live[pairs[:, 0]] & live[pairs[:, 1]]
    assert not (chosen & ~both).any()

    def comps(mask):
        e = pairs[mask]
        g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)) if len(e) else coo_matrix((n, n))
        return components(g, directed=False)

    count, labels = comps(chosen)
    assert chosen.sum() == n - count  # a forest
    assert comps(both)[0] == count  # chosen within both: equal counts, the same components
    forest = {(int(a), int(b)): c for (a, b), c in zip(pairs[chosen], costs[chosen])}
    for (a, b), c in zip(pairs[both & ~chosen], costs[both & ~chosen]):
        path = _tree_path(forest, int(a), int(b))
        assert path is not None and max(forest[e] for e in path) <= c + 1e-12


def _tree_path(forest, a, b):
    """The edges of the forest's path from a to b, None if they are not connected."""
    adj = {}
    for (i, j) in forest:
        adj.setdefault(i, []).append(j)
        adj.setdefault(j, []).append(i)
    prev, stack = {a: None}, [a]
    while stack:
        u = stack.pop()
        for v in adj.get(u, []):
            if v not in prev:
                prev[v] = u
                stack.append(v)
    if b not in prev:
        return None
    out, v = [], b
    while prev[v] is not None:
        out.append((min(v, prev[v]), max(v, prev[v])))
        v = prev[v]
    return out


@settings(max_examples=200, deadline=None)
@given(candidate_graphs())
def test_the_tree_order_gives_every_tree_edge_one_edge_above_it_and_one_root(case):
    """path_order on any live tree: left-out edges wait for nothing; every chosen edge waits for
    an adjacent chosen edge or nothing; each component has exactly one edge that waits for
    nothing at a root vertex, and following the waits always ends there (no cycle)."""
    from distrecon.world.union import path_order

    n, pairs, costs, live = case
    chosen = live_tree(n, pairs, costs, live)
    before = path_order(n, pairs, chosen)
    assert (before[~chosen] == -1).all()
    from scipy.sparse.csgraph import connected_components as components

    e = pairs[chosen]
    if len(e):
        _, labels = components(coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)), directed=False)
        trees = {labels[a] for a, _ in e}
        roots = [k for k in np.flatnonzero(chosen) if before[k] < 0]
        assert sorted(labels[pairs[k, 0]] for k in roots) == sorted(trees)  # one root edge per tree
    for k in np.flatnonzero(chosen):
        seen, q = set(), k
        while before[q] >= 0:
            assert chosen[before[q]] and set(pairs[before[q]]) & set(pairs[q])  # adjacent, chosen
            assert q not in seen
            seen.add(q)
            q = before[q]
