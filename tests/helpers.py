"""Worlds built in code for tests: small, explicit, and easy to vary."""

from __future__ import annotations

import copy
import math

from distrecon.world.load import parse_world
from distrecon.world.model import World


def two_robot_dict(separation: float = 5.0, *, c: float = 0.5, rho: float = 0.9, alpha: float = 3.0,
                   m: int = 2, speed: float = 3.0, policy: str = "adaptive_ptcbf", rate: float = 50.0,
                   trigger_now: bool = False, mode: str = "cyclic", length: float = 13.0,
                   t_max_trigger: float | None = 5.0, dwell: float = 2.0, arena: float = 20.0) -> dict:
    """Two single integrators on the x axis, `separation` apart, nominally holding still.
    trigger_now: phi's offset is huge, so the edge triggers on the first tick."""
    window = {"mode": mode, "length": length}
    if t_max_trigger is not None:
        window["t_max_trigger"] = t_max_trigger
    phi = {"kind": "paper", "gain": 0.4, "offset": 1e9 if trigger_now else 1.0}
    return {
        "name": "two", "duration": 15.0, "seed": 1,
        "arena": {"x": [-arena / 2, arena / 2], "y": [-arena / 4, arena / 4]},
        "communication": {"range": 2.5},
        "safety": {"radius": 0.3, "gamma": 5.0},
        "control": {"rate": rate, "polygon_sides": 16},
        "reconnection": {"policy": policy, "c": c, "rho": rho, "alpha": alpha, "m": m,
                         "union_graph": [["r1", "r2"]], "window": window, "phi": phi,
                         "hold": {"dwell": dwell, "margin": 0.05}, "accept_infeasible": True},
        "robots": [
            {"id": "r1", "start": [-separation / 2, 0.0, 0.0], "dynamics": "single_integrator",
             "speed_limit": speed, "patrol_speed": min(1.0, speed)},
            {"id": "r2", "start": [separation / 2, 0.0, math.pi], "dynamics": "single_integrator",
             "speed_limit": speed, "patrol_speed": min(1.0, speed)},
        ],
    }


def world_from(d: dict, **changes) -> World:
    d = copy.deepcopy(d)
    for path, value in changes.items():
        node = d
        keys = path.split("__")
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    return parse_world(d, source="<test>")
