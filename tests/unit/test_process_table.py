"""The process table's say on batches: the coordinator sends a tick's commands as one batch only
to a world process of the run (a simulator whose session unpacks batches), never to robot
bridges in its place nor in a deployment (whose sessions never batch)."""

from __future__ import annotations

from pathlib import Path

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
