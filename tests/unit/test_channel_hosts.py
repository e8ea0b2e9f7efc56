"""Batches per receiving process, the nodes' side (docs/design.md, "Batches"): the channel learns
from an agent process's status which robots it hosts and regroups their deliveries for it; an
agent process tells a channel that appears; the agents' own messages go to the channel's group."""

from pathlib import Path

from distrecon.nodes.agent import AgentNode
from distrecon.nodes.base import Clock
from distrecon.nodes.channel import ChannelNode
from distrecon.protocol import keys, processes, schemas
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

WORLDS = Path(__file__).resolve().parents[2] / "worlds"


def _world():
    return load_world(WORLDS / "patrol5.toml", overrides={"engine": "kinematic"})


def _status(process: str) -> tuple[str, bytes]:
    first = process.split("/")[1].split(".")[0]  # an agent process's records name its first robot
    msg = schemas.node_status(first if first in ("r1", "r2", "r3", "r4", "r5") else "r1", process, 1, 0.0, {}, False)
    return keys.node_status(process), schemas.encode(msg)


def test_the_channel_regroups_an_agent_process_robots_once_it_said_so():
    world = _world()
    node = ChannelNode(world, MemoryBus(MemoryHub()), Clock())
    assert node.regroup == {}  # until then: one batch per agent, which the process takes too
    node._lockstep_message(*_status("agents/r2.r4"))
    assert node.regroup == {f"to/agent/{r}": "to/agents/r2.r4" for r in ("r2", "r3", "r4")}
    node._lockstep_message(*_status("agent/r3"))  # r3 hosted alone now (restarted elsewhere): its own group
    assert node.regroup["to/agent/r3"] == "to/agent/r3"
    for bad in ("agents/r4.r2", "agents/r1.r9", "agents/x.r1", "agent/r1.r2"):  # not a run of the world's robots
        node._lockstep_message(*_status(bad))
    assert node.counters["rejected.unknown_host"] == 4
    node._lockstep_message(keys.node_status("agents/r1.r5"), b"\xc1garbage")
    assert node.counters["rejected.malformed"] == 1 and "to/agent/r1" not in node.regroup


def test_an_agent_process_tells_a_channel_that_appears_which_robots_it_hosts():
    world = _world()
    hub = MemoryHub()
    node = AgentNode(world, MemoryBus(hub), list(world.ids), Clock())
    assert node.regroup == {g: "to/channel" for g in ("beacon", "bundle", "exchange", "nominal", "inventory")}
    statuses = []
    MemoryBus(hub).subscribe(keys.node_status(node.name), lambda k, p: statuses.append(k))
    channel = MemoryBus(hub)
    node.publish_status(0.0)  # its first, before any channel is there
    channel.token(keys.alive(processes.CHANNEL))
    MemoryBus(hub).publish(keys.run_end(), schemas.encode(schemas.run_end(1, 0.0, 0)))
    assert node.run() == 0
    # the first, the one the channel's arrival asked for, and the final one
    assert len(statuses) == 3, statuses
