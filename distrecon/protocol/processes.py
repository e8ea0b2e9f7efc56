"""The process table: every process a run can have, its name, and who waits for whom.

A process's *name* is its liveliness token (`alive/<name>`), its NodeStatus key
(`node/<name>/status`) and, with `/` as `-`, its user and config file in a deployment
(`user_of`). `up` starts the processes `run_processes` lists, the world waits for
`world_waits_for`, `launch.deploy` gives each its rights; a new process is one row here.

    recorder      the trace; serves the run's epoch and the resume point; never restarted
    coordinator   scheduler + joint QP; restarted with --resume (from the recorder's status)
    coordinator/<i>  shard i of M > 1 (`up --shards M`, args --shard i/M): its sub-team's QP;
                  shard 0 also schedules and merges coord/status; each restarted as the coordinator
    channel       the auxiliary layer's model (runtime.aux = "channel" only)
    agent/<id>    one robot's agent; `agents/<first>-<last>` hosts several (announcing each)
    world         the simulator; restarted with --resume (from the recorder's states)
    bridge/<id>   a robot bridge in the world's place for one robot
    router        a Zenoh router (`up --router`), no token
    up, runner    senders of the supervisor's and the in-process runner's own records

Under `up`, every process but the world and the recorder announces itself only after it sees
the recorder (`--announce-after recorder`): nothing it publishes can be lost to the trace, and
the world starts only when every token is up.
"""

from __future__ import annotations

from dataclasses import dataclass

RECORDER, COORDINATOR, CHANNEL, WORLD, AGENTS = "recorder", "coordinator", "channel", "world", "agents"
COORDINATORS = "coordinators"  # `up --without coordinators`: the coordinator, or every shard of it
UP, RUNNER, ROUTER = "up", "runner", "router"
# names that appear as a message header's sender and are not robot ids (a robot may not be named so)
ROLES = (COORDINATOR, WORLD, RECORDER, CHANNEL, UP, RUNNER)
# who may end a run (RunEnd): the world, or for a run of robot bridges the recorder; a bridge
# ends only its own participation
RUN_OWNERS = (WORLD, RECORDER)
# processes `up --without` may leave out (bridges take the world's place; real radios the channel's;
# agents running on the robots' computers, beside their bridges: the local safety layer's place;
# the coordinator or its shards running on hosts of their own, `deploy --shard-hosts`)
OPTIONAL = (WORLD, CHANNEL, AGENTS, COORDINATORS)


def coordinator_name(index: int = 0, m: int = 1) -> str:
    """The process name of coordinator shard `index` of `m`: "coordinator" for one (today's
    coordinator), coordinator/<index> for m > 1 (docs/design.md, section 8)."""
    return COORDINATOR if m == 1 else f"{COORDINATOR}/{index}"


def coordinator_names(m: int = 1) -> list[str]:
    """The process names of a run's m coordinator shards, in shard order."""
    return [coordinator_name(i, m) for i in range(m)]


def agent_name(robot: str) -> str:
    """The liveliness name of robot `robot`'s agent."""
    return f"agent/{robot}"


def bridge_name(robot: str) -> str:
    return f"bridge/{robot}"


def agent_process(robots) -> str:
    """The process name of an agent process hosting `robots` (one: agent/<id>; several:
    agents/<first>.<last>). Groups are runs of the world's order, so first and last name a group,
    and robot ids cannot hold a '.': no two groups share a name (robots a, b-c and a-b, c are
    agents/a.b-c and agents/a-b.c)."""
    robots = list(robots)
    return agent_name(robots[0]) if len(robots) == 1 else f"agents/{robots[0]}.{robots[-1]}"


# robots per agent process under `up` unless the world says (runtime.agents_per_process): one
# process per robot costs an interpreter, a Zenoh session and a copy of every beacon each, which
# on a small host is most of a run's CPU (20 robots, 10 s in real time: 15 s of agent CPU in 20
# processes against 2.7 s in one, docs/performance.md); 25 keeps a 100-robot team on 4 processes
SIM_AGENTS_PER_PROCESS = 25


def agents_per_process_for(world, deployed: bool = False) -> int:
    """The world's runtime.agents_per_process, or the default: SIM_AGENTS_PER_PROCESS under
    `up`, one per robot in a deployment (each agent its own user and credentials)."""
    per = world.runtime.agents_per_process
    return per if per is not None else (1 if deployed else SIM_AGENTS_PER_PROCESS)


def agent_groups(ids, per_process: int) -> list[list[str]]:
    """The robots of each agent process, `per_process` at a time in world order."""
    ids = list(ids)
    return [ids[k:k + per_process] for k in range(0, len(ids), per_process)]


def user_of(process: str) -> str:
    """The user (and config file stem) of a process name: agent/r1 -> agent-r1."""
    return process.replace("/", "-")


@dataclass(frozen=True)
class Process:
    """One process of a run as `up` starts it: `distrecon <verb> WORLD <args>`."""

    name: str
    verb: str
    args: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()  # the liveliness names it declares (default: its name)
    restartable: bool = False  # restarted under runtime.restart = "on-failure"
    resumes: bool = False  # restarted with --resume
    announce_after: tuple[str, ...] = ()  # liveliness names it waits for before declaring its own
    # not on the control loop's path (state -> command): in real time `up` runs it at a lower
    # CPU priority (launch.plan.OFF_PATH_NICE), so that on a loaded host the loop goes first. The
    # agents are (a tick plans from their newest nominal); the recorder is not marked: a trace
    # that falls behind on a saturated host loses its last messages when the run ends
    off_path: bool = False

    @property
    def liveliness(self) -> tuple[str, ...]:
        return self.tokens or (self.name,)


def team_messages(world, without=frozenset(), deployed: bool = False) -> bool:
    """Whether a run's world, coordinator(s) and agents send team messages (protocol/team.py):
    only when `up` starts all three here, undeployed (a deployment's access rules name the
    per-robot keys), with runtime.aux = "direct" (the channel models each robot's link)."""
    return (world.runtime.aux == "direct" and not deployed
            and not ({WORLD, COORDINATORS, AGENTS} & set(without)))


def run_processes(world, without=frozenset(), deployed: bool = False, shards: int = 1) -> list[Process]:
    """The processes of a run of `world`, in the order `up` starts them (`without`: names of
    OPTIONAL processes left out, "coordinators" the coordinator or all its shards, which the
    world still waits for, `world_waits_for`, and still gets --shards M; deployed: the agents
    grouped as `distrecon deploy` wrote their configs, agents_per_process_for; shards: M coordinator shards, coordinator/0 ... with
    --shard i/M, for M > 1, checked by the caller (launch.run.check_sharded); M = 1 is the one
    coordinator)."""
    after = (RECORDER,)
    # --batch-commands: the world is this run's simulator, whose session unpacks batches (a
    # deployment's sessions never batch; robot bridges get one command each)
    batch = () if WORLD in without or deployed else ("--batch-commands",)
    # --team: the world, the coordinator(s) and the agents send team messages (protocol/team.py)
    # when every receiver is a process of this run, started here, and no channel splits the link
    team = ("--team",) if team_messages(world, without, deployed) else ()
    # without a world the recorder owns the run: it ends it at its duration (robot bridges never do)
    out = [Process(RECORDER, "recorder", ("--owns-run",) if WORLD in without else ())]
    out += [Process(coordinator_name(i, shards), "coordinator", (("--shard", f"{i}/{shards}") if shards > 1 else ())
                    + batch + team, restartable=True, resumes=True, announce_after=after)
            for i in ([] if COORDINATORS in without else range(shards))]
    if world.runtime.aux == "channel" and CHANNEL not in without:
        out.append(Process(CHANNEL, "channel", restartable=True, announce_after=after))
    for rids in ([] if AGENTS in without else agent_groups(world.ids, agents_per_process_for(world, deployed))):
        out.append(Process(agent_process(rids), "agent", tuple(a for r in rids for a in ("--robot", r)) + team,
                           tokens=tuple(agent_name(r) for r in rids), restartable=True, announce_after=after,
                           off_path=True))
    if WORLD not in without:
        out.append(Process(WORLD, "world", ("--require", RECORDER) + (("--shards", f"{shards}") if shards > 1 else ())
                           + team,
                           restartable=True, resumes=True))
    return out


def world_waits_for(world, shards: int = 1) -> list[str]:
    """The processes a world waits for before its first tick: the coordinator (or its `shards`
    shards), every agent, and the channel when there is one."""
    return (coordinator_names(shards) + [agent_name(r) for r in world.ids]
            + ([CHANNEL] if world.runtime.aux == "channel" else []))


def shard_of(name: str) -> int | None:
    """The shard index of a process name coordinator/<i> (i written as `coordinator_name` writes
    it: no sign, no leading zero), else None."""
    kind, _, rest = name.partition("/")
    if kind != COORDINATOR or not (rest.isdigit() and rest.isascii()) or str(int(rest)) != rest:
        return None
    return int(rest)


def is_process(name: str, robot_ids) -> bool:
    """Is `name` a process a run of robots `robot_ids` can have (its node status key)? A
    coordinator shard coordinator/<i> for any i below the robot count (a team takes at most as
    many shards as robots)."""
    if name in (RECORDER, COORDINATOR, CHANNEL, WORLD, UP, RUNNER):
        return True
    shard = shard_of(name)
    if shard is not None:
        return shard < len(robot_ids)
    kind, _, rest = name.partition("/")
    if kind in ("agent", "bridge"):
        return rest in robot_ids
    if kind == "agents":
        first, _, last = rest.partition(".")
        return first in robot_ids and last in robot_ids
    return False


def sender_of(process: str) -> str:
    """The header `robot` a process's own records carry: the robot id for agent/<id>, the role
    for a coordinator shard (coordinator/<i> sends as "coordinator": a header names a robot or
    a role, ROLES; the key names the shard), else its name."""
    if shard_of(process) is not None:
        return COORDINATOR
    return process.split("/")[-1] if process.startswith("agent/") else process
