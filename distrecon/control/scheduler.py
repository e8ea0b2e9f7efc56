"""The spatio-temporal reconnection scheduler (paper section 3.2).

Every required edge (i, j) of the union graph E_u lives through the same cycle in every window:

    waiting --(w_ij > 0, or the t_max_trigger rule)--> active --(h_c >= 0)--> connected
    connected --(dwell elapsed)--> done --(next window)--> waiting

and an edge that is in range while waiting is realised at once (connected without a trigger).
In cyclic mode, from the second cycle on, a contact counts only once the pair has been out of
range during the cycle, or when its trigger finds it in range: a cycle starts right after an
exchange, the pair still in range then has nothing new to swap, and counting it would restart
the cycle forever.
Active edges get a reconnection row, connected edges a hold row (added by the controller).

The weight (eq. 17) is  w_ij(t) = dh_c(x, u_nom_i, u_nom_j) - c mu(0) |h_c|^rho + phi(t).

Windows are `periodic`, [t0 + kT, t0 + (k+1)T), or `cyclic`: the next cycle starts as soon as
every edge of the current one is done. In both, t_max_trigger^k = t_k + (T - Tp_max) unless the
world gives the offset, and an edge that has not triggered by the last tick before
t_max_trigger^k triggers on that tick (phi is +inf from t_max_trigger on).

With `replan = "window"` the union graph holds candidates: each window requires only the
minimum spanning tree of the robots live at its start (`world.union.live_tree`); the other
candidates are done from the start, and the window_start event lists the required edges.
With `order = "tree"` an edge's weight counts only once the edge above it in the window's tree
(rooted at one end of its longest path) has connected; the t_max_trigger rule is unchanged.

The scheduler is pure: it is fed times and barrier values and returns events.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from distrecon.control import reach
from distrecon.control.laws import ReconnectionLaw, adaptive_tp
from distrecon.world.model import Phi, World
from distrecon.world.union import live_tree, pair_costs, path_order

WAITING, ACTIVE, CONNECTED, DONE = "waiting", "active", "connected", "done"


def tp_max(world: World, h_max: float | None = None) -> float:
    """Tp_max = |h_max|^(1-rho) / (c (1-rho) (1+alpha)) (s), |h_max| = d^2 - R_c^2 from the
    largest separation d a union edge can have at its trigger (`control.reach`: from the
    robots' tasks, or the arena diagonal D): no adaptive Tp of a trigger within reach is
    longer. h_max (m^2) overrides the world's (validate compares the diagonal's)."""
    r = world.reconnection
    return float(adaptive_tp(reach.h_max(world) if h_max is None else h_max, r.c, r.rho, r.alpha))


def t_max_trigger_offset(world: World) -> float:
    """Latest trigger time after a window start (s): given, or T - Tp_max."""
    w = world.reconnection.window
    return w.t_max_trigger if w.t_max_trigger is not None else w.length - tp_max(world)


def phi(cfg: Phi, s: float, s_max: float) -> float:
    """The temporal term phi(s), s = t - t_k >= 0 seconds into the window; +inf for s >= s_max."""
    if s >= s_max:
        return math.inf
    if cfg.kind == "paper":
        return cfg.gain * s / (s_max - s) + cfg.offset
    mid = cfg.midpoint if cfg.midpoint is not None else 0.5 * s_max
    # the logistic; an exponent past 700 (e^700 ~ 1e304) leaves the ramp at 0 either way, without the overflow
    ramp = 1.0 / (1.0 + math.exp(min(-cfg.steepness * (s - mid), 700.0)))
    return cfg.gain * ramp / (1.0 - s / s_max) + cfg.offset


@dataclass
class EdgeStatus:
    """One required edge in the current window."""

    edge: tuple[int, int]
    state: str = WAITING
    tau: float | None = None  # trigger time, s
    h_tau: float | None = None  # h_c at the trigger, m^2
    tp: float | None = None  # the law's deadline after tau, s
    connected_at: float | None = None  # s
    weight: float = -math.inf  # w_ij at the last update
    apart: bool = True  # out of range at some tick of this window (cyclic mode needs it)
    required: bool = True  # False: a candidate this window does not need (replan = "window")

    def reset(self, apart: bool, required: bool = True) -> None:
        self.state, self.tau, self.h_tau, self.tp, self.connected_at = WAITING if required else DONE, None, None, None, None
        self.apart, self.required = apart, required


def advance(e: EdgeStatus, t: float, h: float, in_range: bool, trigger: bool, dwell: float,
            law: ReconnectionLaw | None, released: bool = False) -> list[str]:
    """One tick at time t (s) of edge e's life cycle, the scheduler's and the library filter's:
    waiting and in range (apart first) -> connected; waiting and `trigger` -> active (tau = t,
    h_tau = h, h_c in m^2, Tp = law.tp(h_tau)); active and in range -> connected; connected and
    `released` or `dwell` s on -> done. Returns the transitions, in order."""
    out = []
    if e.state == WAITING and in_range and e.apart:
        e.state, e.connected_at = CONNECTED, t
        out.append("connected")
    elif e.state == WAITING and trigger:
        e.state, e.tau, e.h_tau = ACTIVE, t, h
        e.tp = float(law.tp(h))
        out.append("trigger")
    if e.state == ACTIVE and in_range:
        e.state, e.connected_at = CONNECTED, t
        out.append("connected")
    if e.state == CONNECTED and (released or t >= e.connected_at + dwell - 1e-9):
        e.state = DONE
        out.append("done")
    return out


@dataclass
class WindowInfo:
    index: int
    start: float  # t_k, s
    t_max_trigger: float  # absolute, s
    deadline: float  # t_k + T, s


@dataclass
class Scheduler:
    """Per-window edge life cycle. `acts=False` observes only: nothing triggers, so edges are
    realised only when the pair meets on its own (used for `nominal` and `mccst`)."""

    world: World
    law: ReconnectionLaw | None
    acts: bool = True
    edges: list[EdgeStatus] = field(init=False)
    window: WindowInfo | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self.edges = [EdgeStatus(e) for e in self.world.union_edges]
        self._pairs = np.array(self.world.union_edges, dtype=np.int64).reshape(-1, 2)
        self._offset = t_max_trigger_offset(self.world)
        self._h_reach = reach.h_max(self.world)  # a trigger farther apart is beyond the task's bound
        r = self.world.reconnection
        self._c_mu0 = r.c * (1.0 + r.alpha)
        self._before = np.full(len(self.edges), -1, dtype=np.int64)  # order = "tree": the edge to connect first
        self._replan = r.replan == "window" and len(self.edges) > 0
        self._costs = pair_costs(self.world.robots, self.world.union_edges, self.world.comm_range) \
            if self._replan else None
        if self.acts and self.law is None:
            raise ValueError("an acting scheduler needs a reconnection law")

    @property
    def pairs(self) -> np.ndarray:
        """(E, 2) int: the union-graph edges in file order."""
        return self._pairs

    def _open(self, index: int, start: float, events: list[dict], live: np.ndarray | None) -> None:
        T = self.world.reconnection.window.length
        self.window = WindowInfo(index, start, start + self._offset, start + T)
        # a cycle opens right after an exchange: its contacts count once the pair has been
        # apart; the first window (and every periodic one) follows no exchange
        fresh = self.world.reconnection.window.mode == "periodic" or index == 0
        required = np.ones(len(self.edges), bool)
        if self._replan:
            required = live_tree(self.world.n, self._pairs, self._costs,
                                 np.ones(self.world.n, bool) if live is None else np.asarray(live, bool))
        for e, need in zip(self.edges, required):
            e.reset(apart=fresh, required=bool(need))
        if self.world.reconnection.order == "tree":
            self._before = path_order(self.world.n, self._pairs, required)
        event = {"kind": "window_start", "window": index, "t": start,
                 "t_max_trigger": self.window.t_max_trigger, "deadline": self.window.deadline}
        if self._replan:
            event["required"] = [list(e.edge) for e in self.edges if e.required]
            event["lost"] = [] if live is None else [int(i) for i in np.flatnonzero(~np.asarray(live, bool))]
        events.append(event)

    def _roll_window(self, t: float, events: list[dict], live: np.ndarray | None = None) -> None:
        cfg = self.world.reconnection.window
        if t < cfg.start:
            return
        if cfg.mode == "periodic":
            k = int(math.floor((t - cfg.start) / cfg.length + 1e-9))
            if self.window is None or k != self.window.index:
                self._open(k, cfg.start + k * cfg.length, events, live)
        elif self.window is None:
            self._open(0, cfg.start, events, live)
        elif all(e.state == DONE for e in self.edges) and \
                (any(e.required for e in self.edges) or t >= self.window.deadline - 1e-9):
            # a cycle that required nothing (no two live robots a candidate joins) lasts T
            self._open(self.window.index + 1, t, events, live)

    def update(self, t: float, dt: float, h: np.ndarray, h_dot_nom: np.ndarray,
               connected: np.ndarray, usable: np.ndarray | None = None,
               released: np.ndarray | None = None, live: np.ndarray | None = None) -> list[dict]:
        """Advance the life cycle to time t (s).

        h: (E,) h_c of the control points (m^2); h_dot_nom: (E,) dh_c under the nominal
        velocities (m^2/s); connected: (E,) bool, the pair is within R_c (robot centres);
        dt: the tick (s), for the t_max_trigger rule; usable: (E,) bool, False for edges whose
        state is not known (a stale robot): they neither trigger nor connect this tick;
        released: (E,) bool, connected edges whose data exchange is complete (hold.release =
        "exchange"): they are done now, before the dwell (then a maximum) runs out; live: (N,)
        bool, the robots not lost (Controller.step's `lost`; replan = "window" plans a window's
        tree over them).
        Returns the events of this tick.
        """
        connected = np.asarray(connected, bool) if usable is None else connected & usable
        events: list[dict] = []
        self._roll_window(t, events, live)
        if self.window is None:
            return events
        win, dwell = self.window, self.world.reconnection.hold.dwell
        s, s_max = t - win.start, win.t_max_trigger - win.start
        phi_t = phi(self.world.reconnection.phi, s, s_max)
        rho, forced = self.world.reconnection.rho, t + dt > win.t_max_trigger - 1e-9
        hs, h_dots, near = np.asarray(h, float).tolist(), np.asarray(h_dot_nom, float).tolist(), connected.tolist()
        known = [True] * len(hs) if usable is None else np.asarray(usable, bool).tolist()  # lists: cheaper per edge
        freed = [False] * len(hs) if released is None else np.asarray(released, bool).tolist()
        for k, e in enumerate(self.edges):
            e.weight = h_dots[k] - self._c_mu0 * abs(hs[k]) ** rho + phi_t
            e.apart = e.apart or not near[k]
            if e.state == DONE:  # until the next window
                continue
            by_weight = e.state == WAITING and math.isfinite(e.weight) and e.weight > 0 and self._may_trigger(k)
            trigger = self.acts and known[k] and (by_weight or forced)
            for kind in advance(e, t, hs[k], near[k], trigger, dwell, self.law, freed[k]):
                events.append({"kind": kind, "window": win.index, "edge": list(e.edge), "t": t, **(
                    {"h": e.h_tau, "tp": e.tp, "weight": e.weight, "forced": not by_weight,
                     "beyond_reach": -e.h_tau > self._h_reach + 1e-9} if kind == "trigger" else
                    {"triggered": e.tau is not None} if kind == "connected" else
                    {"by": "exchange" if freed[k] else "dwell"})})
        return events

    def _may_trigger(self, k: int) -> bool:
        """order = "tree": edge k's weight counts once the edge above it has connected."""
        first = self._before[k]
        return first < 0 or self.edges[first].state in (CONNECTED, DONE)

    def restore(self, window: dict | None, edges: list[dict], ids) -> None:
        """Take up a schedule where a CoordStatus record left it (a restarted coordinator):
        the window, and every edge's state, trigger, deadline and connection time."""
        if window is None:
            return
        self.window = WindowInfo(window["index"], window["start"], window["t_max_trigger"], window["deadline"])
        by_name = {(ids[a], ids[b]): e for (a, b), e in zip(self.world.union_edges, self.edges)}
        for rec in edges:
            e = by_name.get(tuple(rec["edge"]))
            if e is None or rec["state"] not in (WAITING, ACTIVE, CONNECTED, DONE):
                continue
            e.state, e.tau, e.tp, e.connected_at = rec["state"], rec.get("tau"), rec.get("tp"), rec.get("connected_at")
            e.h_tau = None
            e.apart = True
            if e.state == ACTIVE and (e.tau is None or e.tp is None):
                e.state = WAITING  # an old record without its trigger: let it trigger again
            if e.state == CONNECTED and e.connected_at is None:
                e.state = DONE
