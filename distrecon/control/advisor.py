"""The parameter advisor behind `distrecon tune`: c, rho, alpha and m for the shortest deadline
the robots' speed and wheel limits can guarantee.

Along the ideal trajectories the reconnection row's demand is proportional to c and its
capacity is not (`control.feasibility`), so for each (rho, alpha, m) one feasibility check at
any c gives the largest c the limits allow, c_max = c * min over E_u and separations of
capacity / demand. Taking c = c_max / margin (margin > 1 leaves room for what the ideal
trajectory ignores: a robot shared by two active edges, obstacles, the tick) fixes the
guaranteed deadline from the task's reach,

    Tp_max = |h_max|^(1-rho) / (c (1-rho) (1+alpha)),

and the unobstructed reconnection from there takes x*(alpha, m) Tp_max, against the physical
floor (d - R_c) / (a_i + a_j). The advisor evaluates a grid of (rho, alpha, m), keeps the
candidates whose window still fits (t_max_trigger = T - Tp_max > 0), and sorts them by the
deadline. It predicts nothing about the control deviation: `studies.tune` measures that by
running the best candidates. Pure: no I/O.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

from distrecon.control.feasibility import check_edge, reconnection_fraction
from distrecon.control.scheduler import tp_max
from distrecon.world.model import World

RHOS = (0.5, 0.6, 0.7, 0.8, 0.9)
ALPHAS = (0.5, 1.0, 2.0, 3.0, 5.0)
MS = (2, 4, 6)
MARGIN = 1.25  # c = c_max / MARGIN


@dataclass(frozen=True)
class Candidate:
    """One parameter set and what it guarantees on the world's union graph."""

    c: float
    rho: float
    alpha: float
    m: int
    c_max: float  # the largest c the speed limits allow with these rho, alpha, m
    tp_max: float  # s, the guaranteed deadline from the task's reach
    reconnect_s: float  # s, x*(alpha, m) tp_max: an unobstructed reconnection from the reach
    floor_s: float  # s, (d - R_c) / (a_i + a_j) at the reach, for the slowest union edge
    window_ok: bool  # T - tp_max > 0: a trigger at t_max_trigger still fits its window

    @property
    def over_floor(self) -> float:
        return self.reconnect_s / self.floor_s if self.floor_s > 0 else math.inf

    def overrides(self) -> dict:
        """The candidate as world overrides (dotted keys)."""
        return {"reconnection.c": self.c, "reconnection.rho": self.rho, "reconnection.alpha": self.alpha,
                "reconnection.m": self.m}


def with_parameters(world: World, c: float, rho: float, alpha: float, m: int) -> World:
    """The world with the law's parameters replaced."""
    rc = dataclasses.replace(world.reconnection, c=c, rho=rho, alpha=alpha, m=m)
    return dataclasses.replace(world, reconnection=rc)


def evaluate(world: World, rho: float, alpha: float, m: int, margin: float = MARGIN) -> Candidate:
    """The candidate (rho, alpha, m) at c = c_max / margin on the world's union graph."""
    probe = with_parameters(world, 1.0, rho, alpha, m)
    checks = [check_edge(probe, i, j, n_sep=80, n_time=200) for i, j in world.union_edges]
    c_max = min(ch.worst_ratio for ch in checks)  # at c = 1 the ratio is c_max itself
    c = c_max / margin
    tuned = with_parameters(world, c, rho, alpha, m)
    tpm = tp_max(tuned)
    floor = max((ch.reach - world.comm_radius_ctrl) / ch.closing_speed for ch in checks)
    return Candidate(c=c, rho=rho, alpha=alpha, m=m, c_max=c_max, tp_max=tpm,
                     reconnect_s=reconnection_fraction(alpha, m) * tpm, floor_s=floor,
                     window_ok=world.reconnection.window.length - tpm > 0)


def advise(world: World, margin: float = MARGIN, rhos=RHOS, alphas=ALPHAS, ms=MS) -> list[Candidate]:
    """Every grid candidate, those whose window fits first, each group by its deadline.
    ValueError for a world without a union graph or with the adaptive law not in use."""
    if not world.union_edges:
        raise ValueError("the world has no union graph: there is nothing to tune")
    if margin < 1.0:
        raise ValueError(f"margin {margin:g}: must be >= 1 (c above the largest the speeds allow)")
    found = [evaluate(world, rho, alpha, m, margin) for rho, alpha, m in itertools.product(rhos, alphas, ms)]
    return sorted(found, key=lambda k: (not k.window_ok, k.tp_max))


def current(world: World) -> Candidate:
    """The world's own parameters, evaluated like a candidate (its c as given)."""
    r = world.reconnection
    probe = evaluate(world, r.rho, r.alpha, r.m, 1.0)
    tpm = tp_max(world)
    return dataclasses.replace(probe, c=r.c, tp_max=tpm, reconnect_s=reconnection_fraction(r.alpha, r.m) * tpm,
                               window_ok=r.window.length - tpm > 0)

