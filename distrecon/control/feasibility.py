"""What a world promises, checked before it runs (`distrecon validate`).

The adaptive PT-CBF guarantee (Theorem 1, Proposition 1) needs the reconnection row to stay
feasible. Under speed bounds the row asks for dh_c >= c mu(t) |h_c|^rho while
|dh_c| <= 2 ||x_i - x_j|| (a_i + a_j), a_i the speed each robot reaches in every direction.

Checking the trigger instant alone is not enough. This module checks the whole ideal trajectory: with the
row active, V = |h_c| follows V^(1-rho) = V0^(1-rho) - c (1-rho) int_0^s mu, which in normalised
time x = s / Tp is independent of c:

    V(x) = V0 (1 - J(x) / (1 + alpha))^(1 / (1 - rho)),   J(x) = alpha x + ((1-x)^(1-m) - 1) / (m - 1)

so the demand c mu(x) V(x)^rho is proportional to c and the capacity 2 sqrt(R_c^2 + V) (a_i + a_j)
is not. For every separation d0 in (R_c, d_ij] (d_ij the farthest the pair can be at its trigger,
`control.reach`) and every x up to reconnection we compare the two;
the smallest capacity/demand ratio says whether the row can be met and, times c, the largest c
that the speed limits allow. The check is per edge and assumes no other row competes for the
robots' speed (a robot in several active edges shares its budget; the QP's slack reports it).

The baselines are checked the same way against their own laws: PT-CBF with a fixed Tp along
V = V0 exp(-c int mu), FT-CBF along V^(1-rho) falling linearly to 0 at T_FT; their deadlines
(Tp, T_FT from the reach) must fit between t_max_trigger and the window's end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from distrecon.control import reach
from distrecon.control.controller import speed_bounds
from distrecon.control.laws import ft_bound
from distrecon.control.scheduler import t_max_trigger_offset, tp_max
from distrecon.world.model import World


@dataclass(frozen=True)
class EdgeCheck:
    edge: tuple[str, str]
    closing_speed: float  # a_i + a_j, reachable in every direction, m/s
    worst_ratio: float  # min capacity / demand along ideal trajectories (>= 1: feasible)
    worst_separation: float  # d0 of the worst case, m
    worst_fraction: float  # s / Tp of the worst case
    reach: float  # d_ij, the farthest the pair can be at its trigger (control.reach), m
    tp_at_reach: float  # the deadline the law guarantees from separation d_ij, s
    fastest_at_reach: float  # physical minimum (d_ij - R_c) / (a_i + a_j), s

    @property
    def feasible(self) -> bool:
        return self.worst_ratio >= 1.0


@dataclass(frozen=True)
class Feasibility:
    tp_max: float  # from the task's reach (control.reach), s
    tp_max_arena: float  # the paper's, from the arena diagonal, s
    reach_from_task: bool  # tp_max is the task's bound, not the diagonal's
    t_max_offset: float
    window_length: float
    window_mode: str
    windows: list[tuple[int, float, float, float]]  # (index, start, t_max_trigger, deadline), periodic
    union_connected: bool
    edges: list[EdgeCheck]
    deadline_ok: bool
    largest_c: float
    problems: list[str]
    window_ok: bool = True  # a trigger at t_max_trigger still has its whole deadline in the window

    @property
    def ok(self) -> bool:
        return not self.problems


def _j(x: np.ndarray, alpha: float, m: int) -> np.ndarray:
    return alpha * x + ((1.0 - x) ** (1 - m) - 1.0) / (m - 1)


@lru_cache(maxsize=256)
def reconnection_fraction(alpha: float, m: int) -> float:
    """x* in (0, 1): the ideal trajectory reconnects at s = x* Tp (docs/design.md, section 7).
    A bisection of ~1 ms, once per (alpha, m): every edge check asks for it."""
    lo, hi = 0.0, 1.0 - 1e-12
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _j(np.array(mid), alpha, m) < 1.0 + alpha else (lo, mid)
    return 0.5 * (lo + hi)


def _ideal_demand(world: World, kind: str, tp_fixed: float | None, V0: np.ndarray, n_time: int):
    """Demand c mu V^rho (or c mu V, c V^rho) and V along the ideal trajectories from V0 (S,).
    Returns (V (S, X), demand (S, X), time fraction (X,) of the law's deadline).

    Every trajectory is V0 times one shape g(x), so V = V0 g and V^rho = V0^rho g^rho: the
    powers are taken on the (S,) and (X,) factors and the grids are their outer products."""
    r = world.reconnection
    if kind == "adaptive_ptcbf":
        x = np.linspace(0.0, reconnection_fraction(r.alpha, r.m), n_time, endpoint=False)
        frac = np.clip(1.0 - _j(x, r.alpha, r.m) / (1.0 + r.alpha), 0.0, 1.0)
        g = frac ** (1.0 / (1.0 - r.rho))
        mu = (1.0 - x) ** (-r.m) + r.alpha
        return np.outer(V0, g), np.outer(V0**r.rho, r.c * mu * g**r.rho), x
    if kind == "ptcbf":
        # V' = -c mu V: V = V0 exp(-c int mu), reaching 0 only as s -> Tp
        x = 1.0 - np.geomspace(1.0, 1e-6, n_time)
        s = x * tp_fixed
        integral = r.alpha * s + tp_fixed / (r.m - 1) * ((1.0 - x) ** (1 - r.m) - 1.0)
        g = np.exp(-r.c * integral)
        mu = (1.0 - x) ** (-r.m) + r.alpha
        return np.outer(V0, g), np.outer(V0, r.c * mu * g), x
    # ftcbf: V^(1-rho) falls linearly to 0 at T_FT; the demand c V^rho falls with it
    x = np.linspace(0.0, 1.0, n_time, endpoint=False)
    g = (1.0 - x) ** (1.0 / (1.0 - r.rho))
    return np.outer(V0, g), np.outer(V0**r.rho, r.c * g**r.rho), x


def check_edge(world: World, i: int, j: int, n_sep: int = 200, n_time: int = 400) -> EdgeCheck:
    """The reconnection row of the world's policy along its ideal trajectories from every
    separation in (R_c, d_ij] (the pair's reach, `control.reach`), against the speed the pair
    (i, j) has."""
    policy = world.reconnection.policy
    _, inscribed = speed_bounds(world)
    A = float(inscribed[i] + inscribed[j])
    R = world.comm_radius_ctrl
    d_max = reach.edge_reach(world, i, j)  # the farthest this pair can be at its trigger
    d0 = np.linspace(R, d_max, n_sep + 1)[1:]
    V, demand, x = _ideal_demand(world, policy.kind, policy.tp, d0**2 - R**2, n_time)
    capacity = 2.0 * np.sqrt(R**2 + V) * A
    ratio = np.where(demand > 0, capacity / np.maximum(demand, 1e-300), np.inf)
    k = np.unravel_index(np.argmin(ratio), ratio.shape)
    return EdgeCheck(edge=(world.ids[i], world.ids[j]), closing_speed=A, worst_ratio=float(ratio[k]),
                     worst_separation=float(d0[k[0]]), worst_fraction=float(x[k[1]]), reach=d_max,
                     tp_at_reach=law_deadline(world, d_max**2 - R**2),
                     fastest_at_reach=(d_max - R) / A if A > 0 else math.inf)


def law_deadline(world: World, h: float) -> float:
    """The deadline the policy's law promises after a trigger at |h_c| = h (m^2), s."""
    r = world.reconnection
    if r.policy.kind == "ptcbf":
        return float(r.policy.tp)
    if r.policy.kind == "ftcbf":
        return float(ft_bound(h, r.c, r.rho))
    return tp_max(world, h)


def law_deadline_max(world: World) -> float:
    """The longest deadline the policy's law promises after a trigger within reach, s."""
    return law_deadline(world, reach.h_max(world))


def analyse(world: World) -> Feasibility:
    rc = world.reconnection
    w = rc.window
    tpm = tp_max(world)
    offset = t_max_trigger_offset(world)
    promises = rc.policy.schedules and bool(world.union_edges)  # no union graph: nothing to promise
    deadline = law_deadline_max(world) if promises else tpm
    problems = []
    if w.t_max_trigger is None:
        deadline_ok = offset > 0 and (not promises or offset + deadline <= w.length + 1e-9)
        if offset <= 0 and world.union_edges:
            problems.append(f"the window (T = {w.length:g} s) is shorter than Tp_max = {tpm:.2f} s: "
                            f"no trigger time leaves room for the guaranteed reconnection")
    else:
        deadline_ok = not promises or offset + deadline <= w.length + 1e-9
    if offset > 0 and not deadline_ok:
        problems.append(f"t_max_trigger {offset:g} s + the {rc.policy} deadline {deadline:.2f} s = "
                        f"{offset + deadline:.2f} s exceeds the window length T = {w.length:g} s: "
                        f"a late trigger may miss the window")
    windows = []
    if w.mode == "periodic":
        k = 0
        while w.start + k * w.length < world.duration - 1e-9:
            s0 = w.start + k * w.length
            windows.append((k, s0, s0 + offset, s0 + w.length))
            k += 1
    e = np.array(world.union_edges, dtype=np.int64).reshape(-1, 2)  # no union graph: nothing to reconnect
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(world.n, world.n))
    union_connected = world.n == 1 or connected_components(graph, directed=False)[0] == 1
    if len(e) and not union_connected:
        problems.append("the union graph is not connected: joint connectivity cannot follow from it")
    checks = [check_edge(world, i, j) for i, j in world.union_edges] if promises else []
    for ch in checks:
        if not ch.feasible:
            problems.append(f"edge {ch.edge[0]}-{ch.edge[1]}: the {rc.policy} row needs "
                            f"{1 / ch.worst_ratio:.2f}x the speed the robots have (worst from "
                            f"{ch.worst_separation:.2f} m at {ch.worst_fraction:.2f} of its deadline)")
    worst = min((ch.worst_ratio for ch in checks), default=math.inf)
    return Feasibility(tp_max=tpm, tp_max_arena=tp_max(world, reach.h_max_arena(world)),
                       reach_from_task=reach.from_task(world), t_max_offset=offset, window_length=w.length,
                       window_mode=w.mode,
                       windows=windows, union_connected=union_connected, edges=checks,
                       deadline_ok=deadline_ok, largest_c=rc.c * worst, problems=problems,
                       window_ok=deadline_ok and (offset > 0 or not world.union_edges))


def _tp_max_line(world: World, f: Feasibility) -> str:
    """Tp_max, where its |h_max| comes from, and the paper's from the diagonal beside it."""
    h_arena = reach.h_max_arena(world)
    if not f.reach_from_task:
        why = ("reconnection.reach = \"arena\"" if world.reconnection.reach == "arena"
               else "no task bound tighter than the diagonal")
        return f"Tp_max = {f.tp_max:.2f} s   (|h_max| = D^2 - R_c^2 = {h_arena:.2f} m^2; {why})"
    d = math.sqrt(reach.h_max(world) + world.comm_radius_ctrl**2)
    return (f"Tp_max = {f.tp_max:.2f} s from the tasks (no union edge farther than {d:.2f} m apart at a trigger, "
            f"each robot within {reach.margin(world):g} m of its route; |h_max| = {reach.h_max(world):.2f} m^2); "
            f"from the arena diagonal it would be {f.tp_max_arena:.2f} s")


def report(world: World, f: Feasibility) -> str:
    rc = world.reconnection
    lines = [
        f"world {world.name} ({world.source}): {world.n} robots, policy {rc.policy}",
        f"arena {world.arena.x[1] - world.arena.x[0]:g} x {world.arena.y[1] - world.arena.y[0]:g} m, "
        f"diagonal D = {world.arena.diagonal:.2f} m; R_c = {world.comm_range:g} m, R_s = {world.safety.radius:g} m"
        + (f" (control points l = {world.projection:g} m ahead: R_c - 2l = {world.comm_radius_ctrl:g} m, "
           f"R_s + 2l = {world.safe_radius_ctrl:g} m)" if world.projection else ""),
        f"c = {rc.c:g}, rho = {rc.rho:g}, alpha = {rc.alpha:g}, m = {rc.m}",
        _tp_max_line(world, f),
        f"windows: {f.window_mode}, T = {f.window_length:g} s, t_max_trigger = {f.t_max_offset:.2f} s after each "
        f"window start ({'given' if rc.window.t_max_trigger is not None else 'T - Tp_max'})",
    ]
    for k, s0, tm, dl in f.windows:
        lines.append(f"    window {k}: [{s0:.2f}, {dl:.2f}) s, t_max_trigger = {tm:.2f} s")
    edges = ", ".join(f"{a}-{b}" for a, b in rc.union_graph)
    how = "auto (the minimum spanning tree of the tasks' meeting costs): " if rc.union_auto else ""
    if rc.replan == "window":
        how = ("auto candidates (the tasks' spanning tree and the trees without each robot; " if rc.union_auto
               else "candidates (") + "each window requires the tree of the robots live at its start): "
    lines.append(f"union graph: {how}{edges}  -> {'connected' if f.union_connected else 'NOT connected'}" if edges
                 else "union graph: none (nothing to reconnect)")
    if not rc.policy.schedules:
        lines.append(f"policy {rc.policy} schedules no reconnection: it makes no prescribed-time promise")
    else:
        lines.append(f"feasibility of the {rc.policy} row (ideal trajectories from every separation in "
                     f"(R_c, d_ij], d_ij the pair's reach):")
    for ch in f.edges:
        lines.append(f"    {ch.edge[0]}-{ch.edge[1]}: closing speed {ch.closing_speed:.2f} m/s, capacity/demand "
                     f">= {ch.worst_ratio:.2f} ({'ok' if ch.feasible else 'INFEASIBLE'}); from its reach "
                     f"{ch.reach:.2f} m the guarantee is {ch.tp_at_reach:.2f} s vs a physical minimum of "
                     f"{ch.fastest_at_reach:.2f} s ({ch.tp_at_reach / ch.fastest_at_reach:.1f}x)")
    if f.edges:
        lines.append(f"largest c these speed limits allow: {f.largest_c:.3g} (world: {rc.c:g})")
    if rc.policy.kind == "adaptive_ptcbf":
        x_star = reconnection_fraction(rc.alpha, rc.m)
        lines.append(f"an unobstructed adaptive reconnection takes {x_star:.3f} Tp (m = {rc.m}, alpha = {rc.alpha:g})")
    if f.ok and not rc.policy.schedules:
        lines.append("prescribed-time guarantee: not applicable")
    elif f.ok:
        lines.append("prescribed-time guarantee: holds")
    else:
        for p in f.problems:
            lines.append(f"PROBLEM: {p}")
        lines.append("prescribed-time guarantee: does NOT hold"
                     + (" (accepted by the world: reconnection.accept_infeasible = true)" if rc.accept_infeasible and f.window_ok
                        else " (the window is too short for the deadline: not accepted)" if rc.accept_infeasible else ""))
    return "\n".join(lines)
