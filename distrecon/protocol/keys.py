"""Key expressions: the only module that spells them.

Every key lives under `distrecon/<run>/`, so concurrent runs (and parallel tests) never see
each other. Relative keys (`robot/<id>/state`) are also the topics of a trace.

    robot/<id>/state      RobotState     world (or a robot bridge)
    robot/<id>/cmd        Command        coordinator
    robot/<id>/nominal    Nominal        agent <id>
    robot/<id>/local      LocalCommand   agent <id>, to its own robot: its local safety layer
    robot/<id>/plan       Plan           coordinator, to agent <id>: its active reconnections (local layer)
    coord/status          CoordStatus    coordinator (sharded: the scheduling shard's merge of the shards')
    coord/schedule        Schedule       the scheduling shard (sharded runs): a tick's decisions
    coord/shard/<i>/status  CoordStatus  shard i (sharded runs): its own robots' part of a tick
    run/end               RunEnd         world (or every robot bridge), once its run is over
    run/start             RunStart       world (realtime): the run's epoch, before its first states
    recorder/last         queryable: the newest states and status, to resume from
    recorder/epoch        queryable: the wall-clock time of the run's t = 0 (for bridges)
    node/<name>/status    NodeStatus     every process, about once a second
    alive/<name>          liveliness token of each process (name: world, coordinator,
                          recorder, agent/<id>, channel, ...)
    robot/<id>/exchange   Exchange       agent <id>: in sync with which peers (auxiliary layer)
    robot/<id>/inventory  Inventory      agent <id>: what it holds (ground truth for metrics)
    mesh/<id>/beacon      Beacon         agent <id>, to whoever is in short range
    mesh/<id>/to/<peer>   Bundle         agent <id>: data items for one peer
    aux/<dest>/...        what the channel delivered, addressed to one receiver, so that each
                          receives everything from the channel on one subscription, in order:
                          aux/base/robot/<id>/state|nominal|exchange   to the coordinator
                          aux/world/robot/<id>/cmd                     to the world
                          aux/agent/<id>/mesh/<from>                   beacons and bundles
                          aux/agent/<id>/plan                          its plan
                          aux/<dest>/tick   ChannelTick: a lockstep half tick is complete
    team/state            TeamState      world (a simulator under `up`, aux = "direct"): every
                          robot's state of a tick in one message (protocol/team.py)
    team/cmd[/<i>]        TeamCommand    coordinator (shard i): its robots' commands of a tick
    team/nominal/<first>  TeamNominal    an agent process (named by its first robot): its nominals
    aux/batch/<group>     Batch          under `up`: what one process published at one instant,
                          one batch per `batch_group` or per receiving process
                          (to/<process>: `receiver_group`; docs/design.md, "Batches")

With `runtime.aux = "direct"` there is no channel and receivers use the plain keys: the real
radios decide what arrives.
"""

from __future__ import annotations

import re
from functools import lru_cache

from distrecon.protocol import processes

ROOT = "distrecon"
KEY_CACHE = 16384  # keys whose kind is remembered: a run has ~10 N^2 at most; made-up keys evict old ones
AUX = "aux"


def state(robot: str) -> str:
    return f"robot/{robot}/state"


def cmd(robot: str) -> str:
    return f"robot/{robot}/cmd"


def plan(robot: str) -> str:
    """The coordinator's plan for one robot (its active reconnections), for its agent's local layer."""
    return f"robot/{robot}/plan"


def local_cmd(robot: str) -> str:
    """An agent's local command to its own robot (never through the channel: the robot's own link)."""
    return f"robot/{robot}/local"


def nominal(robot: str) -> str:
    return f"robot/{robot}/nominal"


def status() -> str:
    return "coord/status"


def schedule() -> str:
    """The scheduling shard's decisions (sharded runs), which every shard and the world follow."""
    return "coord/schedule"


def shard_status(shard: int | str) -> str:
    """Shard `shard`'s status of a tick (sharded runs), merged into coord/status ("*": every shard's)."""
    return f"coord/shard/{shard if shard == '*' else int(shard)}/status"


def recorder_last() -> str:
    """The recorder's queryable: the newest states and coordinator status, to resume from."""
    return "recorder/last"


def run_epoch() -> str:
    """The recorder's queryable: the wall-clock time (UNIX s) of the run's t = 0, for the
    processes that keep the run's time on their own clocks (robot bridges)."""
    return "recorder/epoch"


def run_end() -> str:
    return "run/end"


def run_start() -> str:
    return "run/start"


def node_status(name: str) -> str:
    return f"node/{name}/status"


def alive(name: str) -> str:
    return f"alive/{name}"


def exchange(robot: str) -> str:
    return f"robot/{robot}/exchange"


def inventory(robot: str) -> str:
    return f"robot/{robot}/inventory"


def beacon(robot: str) -> str:
    return f"mesh/{robot}/beacon"


def bundle(sender: str, peer: str) -> str:
    return f"mesh/{sender}/to/{peer}"


def team_state() -> str:
    """Every robot's state of one tick as one TeamState (a simulator under `up`, protocol/team.py)."""
    return "team/state"


def team_cmd(shard: int | str | None = None) -> str:
    """A coordinator's commands of one tick as one TeamCommand: team/cmd, or shard i's team/cmd/<i>
    ("*": a shard's, any)."""
    return "team/cmd" if shard is None else f"team/cmd/{shard if shard == '*' else int(shard)}"


def team_nominal(first: str) -> str:
    """The nominals of one agent process's robots as one TeamNominal, named by its first robot ("*": any)."""
    return f"team/nominal/{first}"


BASE, WORLD = "base", "world"


def agent_dest(robot: str) -> str:
    return f"agent/{robot}"


def delivered(relative_key: str) -> str:
    """The key on which the channel delivers what was published on relative_key: commands to
    the world, plans to the robot's agent, everything else robots send to the base."""
    if relative_key.endswith("/plan"):
        return f"{AUX}/{agent_dest(relative_key.split('/')[1])}/plan"
    dest = WORLD if relative_key.endswith("/cmd") else BASE
    return f"{AUX}/{dest}/{relative_key}"


def mesh_inbox(receiver: str, sender: str) -> str:
    """Where the channel delivers the mesh messages of `sender` to `receiver`."""
    return f"{AUX}/{agent_dest(receiver)}/mesh/{sender}"


def aux_tick(dest: str) -> str:
    """The channel's ChannelTick markers for one receiver (base, world, agent/<id>)."""
    return f"{AUX}/{dest}/tick"


def aux_batch(group: str | None = None) -> str:
    """The key of a batch (schemas.BATCH) whose items are of one `batch_group`: aux/batch/<group>.
    aux/batch itself (no group) reaches every session that unpacks batches. The transport
    unpacks a batch for every subscription that matches an item's key."""
    return f"{AUX}/batch" if group is None else f"{AUX}/batch/{group}"


def is_batch(relative_key: str) -> bool:
    return relative_key == f"{AUX}/batch" or relative_key.startswith(f"{AUX}/batch/")


@lru_cache(maxsize=KEY_CACHE)
def batch_group(relative_key: str) -> str | None:
    """The group whose batch carries a message on this key, None for a key never batched.
    Groups follow the receivers: what the channel delivers to one receiver (to/base,
    to/world, to/agent/<id>), and the plain keys by kind (state, cmd, nominal, ..., beacon,
    bundle), so that a session receives only the batches its subscriptions can use
    (`batch_patterns`): a process decodes no batch that has nothing for it. The coordinator's
    status travels with its commands (group cmd): whoever waits for a tick's commands (the
    channel, the world) takes the status that closes them, and one message a tick is saved.
    A sender that knows which process receives a group sends it in that process's group
    instead (`receiver_group`, `ZenohBus.batch(regroup=...)`)."""
    parts = relative_key.split("/")
    if any(_wild(p) for p in parts) or is_batch(relative_key):
        return None
    if parts[0] == AUX and len(parts) >= 3:
        if parts[1] in (BASE, WORLD):
            return f"to/{parts[1]}"
        if parts[1] == "agent" and len(parts) >= 4:
            return f"to/agent/{parts[2]}"
        return None
    if parts[0] == "robot" and len(parts) == 3:
        return parts[2]
    if parts[0] == "mesh" and kind(relative_key)[0] in ("beacon", "bundle"):
        return kind(relative_key)[0]
    if relative_key == status() or (parts[0] == "team" and kind(relative_key)[0] == "team_cmd"):
        return "cmd"  # a team's commands and the status after them: one message a tick
    if parts[0] == "team" and kind(relative_key)[0] in ("team_state", "team_nominal"):
        return kind(relative_key)[0][5:]  # with the robots' own of its kind (the coordinator takes both)
    return None


# receiving processes that take batches meant for them as a whole (`receiver_group`): the channel
# (everything an agent process publishes for it at one instant) and an agent process hosting
# several robots (agents/<first>.<last>, processes.agent_process: what the channel delivers to
# all of them at one instant)
CHANNEL, HOSTS = processes.CHANNEL, processes.AGENTS


def receiver_group(process: str) -> str:
    """The batch group of everything one receiving process needs from one sender at one
    instant: to/<process>, for `CHANNEL` or an agent process (`HOSTS`/<first>.<last>; a
    one-robot process agent/<id> is its agent's own group, to/agent/<id>). The process takes
    it on the subscription `aux_inbox(process)` (`batch_patterns`), which nothing is published
    on plainly; its items keep their own keys and reach the subscriptions that match them.
    Raises ValueError for a name that is not one such process."""
    parts = process.split("/")
    if not (process == CHANNEL or (len(parts) == 2 and parts[0] in (HOSTS, "agent") and parts[1]
                                   and not _wild(parts[1]))):
        raise ValueError(f"{process!r} is not a receiving process (channel, agents/<first>.<last>, agent/<id>)")
    return f"to/{process}"


def _wild(chunk: str) -> bool:
    return "*" in chunk or "$" in chunk


def matches(pattern: str, key: str) -> bool:
    """Key-expression match for relative keys with `*` (one chunk) and `**` (any number)."""
    p, k = pattern.split("/"), key.split("/")

    def go(i: int, j: int) -> bool:
        if i == len(p):
            return j == len(k)
        if p[i] == "**":
            return any(go(i + 1, jj) for jj in range(j, len(k) + 1))
        if j == len(k):
            return False
        return (p[i] == "*" or p[i] == k[j]) and go(i + 1, j + 1)

    return go(0, 0)


@lru_cache(maxsize=KEY_CACHE)
def batch_patterns(pattern: str) -> tuple[str, ...]:
    """The batch keys (expressions) that can carry a message matching subscription `pattern`
    (`batch_group`, `receiver_group`), as few as the pattern allows: () for a pattern no
    batched key matches, aux/batch/** for one that could match anything."""
    parts = pattern.split("/")
    head = parts[0]
    if _wild(head):
        return (f"{AUX}/batch/**",)
    if head == AUX:
        if len(parts) >= 3 and parts[1] in (BASE, WORLD, CHANNEL):
            return (aux_batch(f"to/{parts[1]}"),)
        if len(parts) >= 4 and parts[1] in ("agent", HOSTS) and not _wild(parts[2]):
            return (aux_batch(f"to/{parts[1]}/{parts[2]}"),)
        if len(parts) >= 2 and not _wild(parts[1]) and parts[1] not in ("agent", HOSTS):
            return ()  # aux/batch/... (envelopes are never items), or a receiver nobody delivers to
        return (aux_batch("to/**"),)
    if head == "robot":
        if len(parts) == 3 and not _wild(parts[2]):
            return (aux_batch(parts[2]),)
        return (aux_batch("*"),)
    if head == "mesh":
        if len(parts) == 3 and parts[2] == "beacon":
            return (aux_batch("beacon"),)
        if len(parts) == 4 and parts[2] == "to":
            return (aux_batch("bundle"),)
        return (aux_batch("beacon"), aux_batch("bundle"))
    if head == "team":
        if len(parts) >= 2 and not _wild(parts[1]):
            return (aux_batch(parts[1]),) if parts[1] in ("state", "cmd", "nominal") else ()
        return (aux_batch("state"), aux_batch("cmd"), aux_batch("nominal"))
    if head == "coord":  # the status travels with the commands; the rest of coord/ is never batched
        return (aux_batch("cmd"),) if matches(pattern, status()) else ()
    return ()  # run/, node/, alive/, recorder/...: never batched


def aux_inbox(dest: str) -> str:
    """The one subscription that receives everything the channel delivers to `dest`, in order."""
    return f"{AUX}/{dest}/**"


_RUN_ID = re.compile(r"[A-Za-z0-9_.-]+")


def run_id(run: str) -> str:
    """A run id, checked: one plain key chunk (no '/', no wildcards, on which the routers'
    access rules `distrecon/<run>/...` rely). Raises ValueError."""
    if not _RUN_ID.fullmatch(run) or run in (".", ".."):
        raise ValueError(f"run id {run!r}: letters, digits, '_', '-' and '.' only")
    return run


def absolute(run: str, relative: str) -> str:
    """The full key of a relative key in run `run`."""
    return f"{ROOT}/{run}/{relative}"


def relative(run: str, key: str) -> str:
    """The relative key (trace topic) of a full key of run `run`."""
    prefix = f"{ROOT}/{run}/"
    if not key.startswith(prefix):
        raise ValueError(f"{key!r} is not under {prefix!r}")
    return key[len(prefix):]


@lru_cache(maxsize=KEY_CACHE)
@lru_cache(maxsize=KEY_CACHE)
def kind(relative_key: str) -> tuple[str, str | None]:
    """('state', 'r1') for 'robot/r1/state' (and for its delivery 'aux/robot/r1/state'),
    ('status', None) for 'coord/status', ('beacon', 'r1') / ('bundle', 'r1') for mesh keys
    (the sender), ('tick', None) for aux/tick."""
    if relative_key.startswith(AUX + "/"):
        parts = relative_key.split("/")
        if parts[-1] == "tick" and len(parts) in (3, 4):
            return "tick", None
        if len(parts) == 5 and parts[1] == "agent" and parts[3] == "mesh":
            return "mesh", parts[4]
        if len(parts) == 4 and parts[1] == "agent" and parts[3] == "plan":
            return "plan", parts[2]
        if len(parts) >= 3 and parts[1] in (BASE, WORLD):
            relative_key = "/".join(parts[2:])
    parts = relative_key.split("/")
    if len(parts) == 3 and parts[0] == "mesh" and parts[2] == "beacon":
        return "beacon", parts[1]
    if len(parts) == 4 and parts[0] == "mesh" and parts[2] == "to":
        return "bundle", parts[1]
    if len(parts) == 3 and parts[0] == "robot":
        return parts[2], parts[1]
    if relative_key == status():
        return "status", None
    if relative_key == schedule():
        return "schedule", None
    if len(parts) == 4 and parts[0] == "coord" and parts[1] == "shard" and parts[3] == "status" and parts[2].isdigit():
        return "shard_status", parts[2]
    if relative_key == run_end():
        return "end", None
    if relative_key == run_start():
        return "start", None
    if parts[0] == "team":
        if relative_key == team_state():
            return "team_state", None
        if parts[1:2] == ["cmd"] and (len(parts) == 2 or (len(parts) == 3 and parts[2].isdigit())):
            return "team_cmd", parts[2] if len(parts) == 3 else None
        if len(parts) == 3 and parts[1] == "nominal" and parts[2]:
            return "team_nominal", parts[2]
    if len(parts) >= 3 and parts[0] == "node" and parts[-1] == "status":
        return "node_status", "/".join(parts[1:-1])
    return relative_key, None


KINDS = ("state", "cmd", "local", "plan", "nominal", "exchange", "inventory", "beacon", "bundle", "mesh", "status", "end", "start",
         "node_status", "tick", "schedule", "shard_status", "team_state", "team_cmd", "team_nominal")
# kinds whose key names the robot that must have sent the message (the sender, for mesh keys;
# a TeamNominal's first robot)
ROBOT_KINDS = ("state", "nominal", "cmd", "local", "plan", "exchange", "inventory", "beacon", "bundle", "mesh",
               "team_nominal")


@lru_cache(maxsize=KEY_CACHE)
def robots_in(relative_key: str) -> tuple[str, ...]:
    """Every robot id a key names: the sender (see `kind`), and for mesh keys the peer or the
    receiver too. A key whose robots are not all the world's is refused by the nodes and the
    trace (a peer cannot make up keys by the thousand)."""
    kind_, sender = kind(relative_key)
    parts = relative_key.split("/")
    out = [sender] if sender is not None and kind_ in ROBOT_KINDS else []
    if kind_ == "bundle":
        out.append(parts[-1])  # mesh/<from>/to/<peer>
    elif kind_ == "mesh":
        out.append(parts[2])  # aux/agent/<to>/mesh/<from>
    return tuple(out)


@lru_cache(maxsize=KEY_CACHE)
def kind_label(key: str) -> str:
    """The kind of a key for counting (`kind`), "other" for anything else: counters keyed by it
    stay bounded whatever keys peers make up."""
    k = kind(key)[0]
    return k if k in KINDS else "other"
