"""Node.gather: a process off the loop's path waits its gulp for the rest of a tick's burst, and
a stop cuts the wait short (a process stopped mid-gulp still writes what it had)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from distrecon.nodes.base import Node
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]


def _node(gulp: float) -> Node:
    node = Node(load_world(ROOT / "worlds" / "patrol5.toml"), MemoryBus(MemoryHub()), "recorder")
    node.gulp = gulp
    return node


def test_without_a_gulp_gather_does_not_wait():
    node = _node(0.0)
    node.stop.clear()
    start = time.monotonic()
    node.gather()
    assert time.monotonic() - start < 0.5


def test_gather_waits_its_gulp():
    node = _node(0.05)
    start = time.monotonic()
    node.gather()
    assert time.monotonic() - start >= 0.05


def test_a_stop_cuts_the_gulp_short():
    node = _node(60.0)
    timer = threading.Timer(0.05, node.stop.set)
    timer.start()
    try:
        start = time.monotonic()
        node.gather()
        assert time.monotonic() - start < 30.0  # not the minute
        assert node.stop.is_set()
    finally:
        timer.cancel()
