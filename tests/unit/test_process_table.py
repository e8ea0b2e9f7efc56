"""The process table's say on batches: the coordinator sends a tick's commands as one batch only
to a world process of the run (a simulator whose session unpacks batches), never to robot
bridges in its place nor in a deployment (whose sessions never batch)."""

from __future__ import annotations

from pathlib import Path

import pytest

from distrecon.protocol import processes
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]


def _coordinator_args(without=frozenset(), deployed=False) -> tuple[str, ...]:
    world = load_world(ROOT / "worlds" / "patrol5.toml")
    (coordinator,) = [p for p in processes.run_processes(world, without, deployed) if p.name == processes.COORDINATOR]
    return coordinator.args


def test_commands_are_batched_for_the_runs_own_world_only():
    assert "--batch-commands" in _coordinator_args()
    assert "--batch-commands" not in _coordinator_args(frozenset({processes.WORLD}))  # robot bridges
    assert "--batch-commands" not in _coordinator_args(deployed=True)


# --- coordinator shards (up --shards M, docs/design.md section 8) ------------------------------

from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


def _world(name="patrol5", **overrides):
    return load_world(ROOT / "worlds" / f"{name}.toml", overrides=overrides or None)


def test_one_shard_is_todays_single_coordinator():
    world = _world()
    assert processes.run_processes(world, shards=1) == processes.run_processes(world)
    assert [p.name for p in processes.run_processes(world)].count(processes.COORDINATOR) == 1
    assert processes.world_waits_for(world, 1) == processes.world_waits_for(world)
    assert processes.coordinator_name(0, 1) == processes.COORDINATOR == processes.coordinator_names(1)[0]


def test_m_shards_are_m_coordinator_processes_restarted_as_the_coordinator():
    world = _world(**{"runtime.aux": "direct"})
    table = processes.run_processes(world, shards=3)
    coordinators = [p for p in table if p.verb == "coordinator"]
    assert [p.name for p in coordinators] == ["coordinator/0", "coordinator/1", "coordinator/2"]
    assert [p.args for p in coordinators] == [("--shard", f"{i}/3", "--batch-commands", "--team") for i in range(3)]
    assert all(p.restartable and p.resumes and p.announce_after == (processes.RECORDER,) for p in coordinators)
    assert processes.COORDINATOR not in [p.name for p in table]
    (world_process,) = [p for p in table if p.name == processes.WORLD]
    assert world_process.args == ("--require", processes.RECORDER, "--shards", "3", "--team")  # it waits for the shards
    assert processes.world_waits_for(world, 3)[:3] == ["coordinator/0", "coordinator/1", "coordinator/2"]
    assert processes.COORDINATOR not in processes.world_waits_for(world, 3)
    deployed = [p for p in processes.run_processes(world, frozenset({processes.WORLD}), shards=2)
                if p.verb == "coordinator"]
    assert [p.args for p in deployed] == [("--shard", "0/2"), ("--shard", "1/2")]  # robot bridges: no batches


def test_a_shard_is_a_process_of_the_run_below_the_robot_count_and_sends_as_the_coordinator():
    ids = ["r1", "r2", "r3", "r4", "r5"]
    assert all(processes.is_process(f"coordinator/{i}", ids) for i in range(5))
    for name in ("coordinator/5", "coordinator/01", "coordinator/-1", "coordinator/x", "coordinator/",
                 "coordinator/1/2", "coordinator/١"):  # an Arabic-Indic one: a digit to str.isdigit
        assert not processes.is_process(name, ids), name
    assert processes.sender_of("coordinator/3") == processes.COORDINATOR
    assert processes.sender_of(processes.COORDINATOR) == processes.COORDINATOR
    assert processes.user_of("coordinator/3") == "coordinator-3"


@given(st.text(max_size=30))
def test_any_name_is_a_shard_or_not_and_a_shard_name_round_trips(name):
    shard = processes.shard_of(name)
    assert shard is None or processes.coordinator_name(shard, shard + 2) == name


def test_without_coordinators_up_starts_none_of_them_and_waits_for_every_one(tmp_path):
    """`up --without coordinators` (deploy --shard-hosts): no coordinator process in the table
    or in up's plan, the world still told M and waiting for the shards, and up waiting for them
    (with a simulated world as the world does; without one, for the coordinators alone)."""
    from distrecon.launch.up import Topology, Up

    world = _world(**{"runtime.aux": "direct"})
    without = frozenset({processes.COORDINATORS})
    table = processes.run_processes(world, without, shards=3)
    assert not [p for p in table if p.verb == "coordinator"]
    assert [p.name for p in table] == [p.name for p in processes.run_processes(world, shards=3)
                                       if p.verb != "coordinator"]
    (world_process,) = [p for p in table if p.name == processes.WORLD]
    assert world_process.args == ("--require", processes.RECORDER, "--shards", "3")
    assert not [p for p in processes.run_processes(world, without) if p.verb == "coordinator"]  # M = 1 too

    def up(without, clock="lockstep", shards=3):
        return Up(world, str(ROOT / "worlds" / "patrol5.toml"), tmp_path / "up", clock, {}, progress=False,
                  report=False, topology=Topology(without=frozenset(without)), shards=shards)

    sim = up({processes.COORDINATORS})
    assert not [c for c in sim.children if c.name.startswith(processes.COORDINATOR)]
    assert sim._elsewhere() == ["coordinator/0", "coordinator/1", "coordinator/2"]
    robots = up({processes.WORLD, processes.COORDINATORS}, clock="realtime")
    assert robots._elsewhere() == ["coordinator/0", "coordinator/1", "coordinator/2"]
    assert up({processes.WORLD}, clock="realtime")._elsewhere() == []  # its own coordinators
    assert up({processes.COORDINATORS}, shards=1)._elsewhere() == [processes.COORDINATOR]
    with pytest.raises(ValueError, match="--without takes world or channel or agents or coordinators, not shards"):
        Topology(without=frozenset({"shards"}))


def test_team_messages_only_when_up_runs_world_coordinator_and_agents_without_a_channel():
    """--team (protocol/team.py) goes to the world, the coordinator(s) and every agent process, all
    or none: with aux = direct and all three started here, undeployed; never with the channel."""
    direct = _world(**{"runtime.aux": "direct"})
    flagged = {p.verb for p in processes.run_processes(direct) if "--team" in p.args}
    assert flagged == {"world", "coordinator", "agent"}
    assert all("--team" in p.args for p in processes.run_processes(direct) if p.verb == "agent")
    for world, without, deployed in ((_world(), frozenset(), False), (direct, frozenset(), True),
                                     (direct, frozenset({processes.WORLD}), False),
                                     (direct, frozenset({processes.COORDINATORS}), False)):
        assert not any("--team" in p.args for p in processes.run_processes(world, without, deployed))
