"""Team messages: one message for a tick's per-robot messages of one kind, as columns.

A simulator, a coordinator and an agent process hosting many robots each send, every tick, one
message per robot of the same kind from the same instant: N RobotStates, N Commands, 25
Nominals. Each costs every process that takes it a Zenoh sample (or a batch item), a Python
callback, an inbox hand-over, a decode and a dict, which at 100 robots was most of the team's
CPU (docs/performance.md). Under `up` with `runtime.aux = "direct"` (every receiver is a process
of the run, no channel splitting the link per robot) they send one team message instead:

    team/state            TeamState    the world: every robot's RobotState of tick k (header
                                       world, k, t), its fields as columns in world order
    team/cmd[/<i>]        TeamCommand  the coordinator (shard i): the Commands of tick k to the
                                       robots it commands (`robots`: indices in world order)
    team/nominal/<first>  TeamNominal  an agent process: its robots' newest Nominals, each with its
                                       own seq and stamp

The schemas are protocol/schemas.py's (validated in C like any message, columns of one length:
`team_shape`). A team message *stands for* its per-robot messages exactly: `rows` gives them,
field for field what a per-robot sender sends (the builders of schemas.py), and the trace reader
gives readers those, so metrics, reports and plots are the same whichever form crossed the wire.
Robot bridges, deployments and runs with the channel keep the per-robot messages of the world
contract (docs/world-contract.md), and the coordinator takes both.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from distrecon.protocol import keys, schemas


def team_state(seq: int, stamp: float, poses, twists, applied, heard, local=None) -> dict:
    """Every robot's state of tick `seq` at run time `stamp` (s): poses (N, 3) m, m, rad; twists
    (N, 3) m/s, m/s, rad/s (world frame); applied, heard: N [tick or -1, run time s] pairs as
    RobotState's, or their two columns (`_since`); local (N,) bool or None (sent only when one is
    true)."""
    local = None if local is None or not np.any(local) else [bool(x) for x in local]
    return schemas.message(schemas.TEAM_STATE, schemas.header("world", seq, stamp), pose=poses, twist=twists,
                           applied=_since(applied), heard=_since(heard), local=local)


def _since(pairs) -> list:
    """[[tick, run time], ...] (ints and floats as the wire wants them) from N [tick, time] pairs,
    or from two columns (ticks (N,), times (N,)) given as a tuple of two numpy arrays."""
    if isinstance(pairs, tuple) and len(pairs) == 2 and all(isinstance(c, np.ndarray) for c in pairs):
        ticks, times = pairs
    else:
        table = np.asarray(pairs, float).reshape(-1, 2)
        ticks, times = table[:, 0], table[:, 1]
    return [[k, t] for k, t in zip(np.asarray(ticks, dtype=np.int64).tolist(), np.asarray(times, float).tolist())]


def team_command(sender: str, tick: int, stamp: float, robots: Sequence[int], modes: Sequence[str], v,
                 valid_until, instance: float | None = None, shard: int | None = None) -> dict:
    """The Commands of tick `tick` (run time `stamp`, s) to `robots` (indices, world order):
    modes, v (K, 2), valid_until (K,) s, as Command's; sender: the coordinator's name."""
    return schemas.message(schemas.TEAM_COMMAND, schemas.header(sender, tick, stamp), robots=list(robots),
                           mode=list(modes), v=v, tick=tick, valid_until=valid_until, instance=instance, shard=shard)


def team_nominal(robots: Sequence[int], ids: Sequence[str], seqs: Sequence[int], stamps: Sequence[float], u,
                 targets) -> dict:
    """The newest Nominals of an agent process's robots (indices, world order; ids: the world's),
    each with its own seq and stamp (s); u (K, 2) m/s, targets (K, 2) m. Header: the first
    robot's id, the newest seq and stamp."""
    return schemas.message(schemas.TEAM_NOMINAL, schemas.header(ids[robots[0]], max(seqs), max(stamps)),
                           robots=list(robots), seq=list(seqs), stamp=list(stamps), u=u, target=targets)


def state_of(msg: dict, i: int, robot: str) -> dict:
    """Robot i's RobotState (its id `robot`) from a decoded TeamState: row i of `rows`."""
    local = msg.get("local")
    return schemas.robot_state(robot, msg["header"]["seq"], msg["header"]["stamp"], msg["pose"][i], msg["twist"][i],
                               msg["applied"][i], msg["heard"][i], bool(local[i]) if local else False)


def rows(kind: str, msg: dict, ids: Sequence[str]) -> list[tuple[str, dict]]:
    """The per-robot (topic, message) pairs a team message of key kind `kind` (keys.kind) stands
    for, in its order, as their senders would have built them; [] for any other kind. ids: the
    world's robots; schemas.Rejected("team_shape") for a robot index beyond them."""
    if kind == "team_state":
        if len(msg["pose"]) != len(ids):
            raise schemas.Rejected("team_shape", f"a TeamState of {len(msg['pose'])} robots, the world has {len(ids)}")
        return [(keys.state(r), state_of(msg, i, r)) for i, r in enumerate(ids)]
    if kind == "team_cmd":
        _indices(msg["robots"], ids)
        seq, stamp = msg["header"]["seq"], msg["header"]["stamp"]
        return [(keys.cmd(ids[i]), schemas.command(ids[i], seq, stamp, mode, v, msg["tick"], valid_until=until,
                                                   instance=msg.get("instance"), shard=msg.get("shard")))
                for i, mode, v, until in zip(msg["robots"], msg["mode"], msg["v"], msg["valid_until"])]
    if kind == "team_nominal":
        _indices(msg["robots"], ids)
        return [(keys.nominal(ids[i]), schemas.nominal(ids[i], seq, stamp, u, target))
                for i, seq, stamp, u, target in zip(msg["robots"], msg["seq"], msg["stamp"], msg["u"], msg["target"])]
    return []


def _indices(robots: Sequence[int], ids: Sequence[str]) -> None:
    if robots and max(robots) >= len(ids):
        raise schemas.Rejected("team_shape", f"robot index {max(robots)} in a world of {len(ids)} robots")


TEAM_KINDS = ("team_state", "team_cmd", "team_nominal")
# a team kind's rows (`rows`): their key kind (keys.kind) and the key of a robot's row
ROWS = {"team_state": ("state", keys.state), "team_cmd": ("cmd", keys.cmd), "team_nominal": ("nominal", keys.nominal)}
