"""The wire is pinned: every builder's bytes for fixed arguments (numpy ones among them) are the
bytes the hand-written builders sent before the messages were defined once as Structs
(SHA-256 prefixes recorded from them), and each decodes as valid against its Struct."""

import hashlib
import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from distrecon.protocol import schemas as s

IDS = ["r1", "r2", "r3"]
STEP = NS(events=[{"kind": "window_start", "window": 0, "t": 0.0, "t_max_trigger": 11.75, "deadline": 30.0,
                   "required": [(0, 1)], "lost": [2]},
                  {"kind": "trigger", "window": 0, "edge": (0, 2), "t": 0.05, "h": -1.5, "tp": 14.0,
                   "weight": -math.inf, "forced": True, "beyond_reach": False},
                  {"kind": "done", "window": 0, "edge": (0, 2), "t": 2.0, "by": "dwell"}],
          u=np.array([[0.1, 0.2], [0.0, -0.3], [1.0, 2.0]]), status="solved", fallback=False, solve_ms=0.25,
          assemble_ms=0.5, rows={"safety": 3, "speed": 6}, slack_total=0.0, backend="piqp", recovery={"wall": 1},
          recovering=[1], fallback_robots=[], clusters=0, hold_edges=[(0, 1)],
          edges=[NS(edge=(0, 1), state="active", h=np.float64(-0.5), weight=-math.inf, slack=0.0, hold_slack=0.0,
                    tau=0.05, tp=14.0, connected_at=None)])
WINDOW = NS(index=0, start=0.0, t_max_trigger=11.75, deadline=30.0)
PREDICTION = {"horizon_max": 0.3, "margin_max": 0.1, "slowed": ["r2"], "down_ms": [1.0, 2.0, 3.0]}
MESSAGES = {  # name: (message, SHA-256 prefix of its bytes)
    "robot_state": (s.robot_state("r1", 3, 0.15, np.array([1.0, 2.0, 0.5]), [0.1, 0, 0], (np.int64(2), 0.1),
                                  (2, 0.12), True), "c21322719d4690de"),
    "robot_state_plain": (s.robot_state("r1", 3, 0.15, [1, 2, 0.5], [0.1, 0.0, 0.0]), "a956305d4cc23c8b"),
    "nominal": (s.nominal("r1", 1, 0.05, np.array([0.1, 0.2]), (1, 2)), "23a50f35882c153b"),
    "command": (s.command("r2", 1, 0.05, "unicycle", [0.2, 0.1], 1, valid_until=0.55, instance=1.7e9),
                "5e7a2f3879e27010"),
    "command_plain": (s.command("r2", 1, 0.05, "single_integrator", np.array([0.2, 0.1]), 1), "16d35b7993f9ad91"),
    "local_command": (s.local_command("r1", 4, 0.2, "unicycle", [0.0, 0.1], 0.7, "solved" * 20, np.bool_(False)),
                      "e1acfaf5d6dce653"),
    "plan": (s.plan("r1", 2, 0.1, [("r2", 0.05, 14.0, np.array([1.0, 2.0]))]), "3dc085b6f3335099"),
    "run_start": (s.run_start(1, 1.7e9, 200, 0.05), "0e914c51510a3dfc"),
    "node_status": (s.node_status("world", "world", 2, 1.0, {"ticks": 20, "cpu_s": 0.25,
                                                              "rejected.bad_field": np.int64(1)}, True),
                    "a44aa76531cd087d"),
    "run_end": (s.run_end(3, 10.0, 200, "duration", "recorder"), "8c95bb3f2dbed1f9"),
    "beacon": (s.beacon("r1", 1, 0.05, [1, 0, 2]), "14f848bad5fc1ed0"),
    "beacon_local": (s.beacon("r1", 1, 0.05, np.array([1, 0, 2]), [1.0, 2.0, 0.5], [0.1, 0.0, 0.0], False),
                     "af445c7c579315d7"),
    "bundle": (s.bundle("r1", 1, 0.05, "r2", [(0, 1, 0.0), (2, 5, 1.5)], 2048), "b77cb6a3cd23c5d5"),
    "exchange": (s.exchange("r1", 1, 0.05, {"r3": False, "r2": True}), "c7c6144f7bef76eb"),
    "inventory": (s.inventory("r1", 1, 0.05, [1, 0, 2], [0.5, None, 1.0]), "b41edeb9e85b1c5f"),
    "channel_tick": (s.channel_tick(4, 0.2, 4, "up", 5, 1), "bdb5109a2bf93f37"),
    "coord_status": (s.coord_status(7, 0.35, 7, "adaptive_ptcbf", WINDOW, np.zeros((3, 2)), STEP, IDS, stale=[2],
                                    missing_nominal=[], prediction=PREDICTION), "c84b4aa992ea18d9"),
    "coord_status_none": (s.coord_status(0, 0.0, 0, "nominal", None, [[0, 0]] * 3,
                                         NS(**{**STEP.__dict__, "events": [], "edges": [], "hold_edges": []}), IDS),
                          "8e50aec9f9c40890"),
}


@pytest.mark.parametrize("name", sorted(MESSAGES))
def test_every_builder_sends_the_bytes_it_sent_before_and_they_are_valid(name):
    msg, pinned = MESSAGES[name]
    raw = s.encode(msg)
    assert hashlib.sha256(raw).hexdigest()[:16] == pinned
    assert s.Decoder(IDS).decode(raw) == msg


def test_a_builder_refuses_a_field_its_schema_does_not_name():
    with pytest.raises(TypeError, match="no field speed"):
        s.message(s.NOMINAL, s.header("r1", 0, 0.0), u=[0, 0], target=[0, 0], speed=1.0)
    with pytest.raises(ValueError):
        s.nominal("r1", 0, 0.0, [0.0, 0.0, 0.0], [0.0, 0.0])  # u has two numbers
