"""Node.next_burst: a process off the loop's path, woken by the first message of a quiet inbox,
waits its gulp for the rest of the tick's burst; one with messages waiting (behind) never waits,
and a stop cuts a gulp short (a process stopped mid-gulp still writes what it had)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from distrecon.nodes.base import Node
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]
KEY = "robot/r1/state"


def _node(gulp: float) -> Node:
    node = Node(load_world(ROOT / "worlds" / "patrol5.toml"), MemoryBus(MemoryHub()), "recorder")
    node.gulp = gulp
    return node


def _arriving(node: Node, n: int, after: float = 0.01) -> threading.Timer:
    """n messages put into the node's inbox from another thread `after` s from now."""
    timer = threading.Timer(after, lambda: [node.inbox.on_message(KEY, bytes([i])) for i in range(n)])
    timer.start()
    return timer


def test_the_first_message_of_a_quiet_inbox_waits_for_the_burst():
    node = _node(0.2)
    timer = _arriving(node, 3)
    try:
        start = time.monotonic()
        ev = node.next_burst(30.0)
        assert time.monotonic() - start >= 0.2
        assert ev == ("msg", KEY, b"\x00")
        assert [node.next_event(0.0)[2] for _ in range(2)] == [b"\x01", b"\x02"]  # the rest, in order
    finally:
        timer.cancel()


def test_a_process_with_messages_waiting_does_not_wait():
    node = _node(60.0)
    for i in range(3):
        node.inbox.on_message(KEY, bytes([i]))
    start = time.monotonic()
    assert node.next_burst(0.0) == ("msg", KEY, b"\x00")
    assert time.monotonic() - start < 30.0  # not the minute: behind, it catches up


def test_without_a_gulp_next_burst_is_next_event():
    node = _node(0.0)
    node.inbox.on_message(KEY, b"x")
    assert node.next_burst(0.0) == ("msg", KEY, b"x")
    assert node.next_burst(0.0) is None


def test_only_the_kinds_that_open_a_burst_wait():
    node = _node(60.0)
    timer = threading.Timer(0.01, node.inbox.on_message, ("aux/agent/r1/mesh/r2", b"beacon"))
    timer.start()
    try:
        start = time.monotonic()
        assert node.next_burst(30.0, opens=frozenset({"state"})) == ("msg", "aux/agent/r1/mesh/r2", b"beacon")
        assert time.monotonic() - start < 30.0  # a mesh message is answered as it comes
    finally:
        timer.cancel()


def test_a_stop_cuts_the_gulp_short():
    node = _node(60.0)
    timer = _arriving(node, 1)
    stopper = threading.Timer(0.1, node.stop.set)
    stopper.start()
    try:
        start = time.monotonic()
        assert node.next_burst(30.0) == ("msg", KEY, b"\x00")
        assert time.monotonic() - start < 30.0
        assert node.stop.is_set()
    finally:
        timer.cancel()
        stopper.cancel()


def test_a_process_leaving_is_a_warning_during_the_run_and_news_no_more_after_its_end(caplog):
    """Every process leaves when a run ends: after a run/end went by that is logged at INFO
    (each clean run once ended with a WARNING per process in every log); before it, a
    process lost mid-run stays a warning."""
    import logging

    node = _node(0.0)
    node.inbox.on_liveliness("alive/agent/r1", True)
    node.inbox.on_liveliness("alive/agent/r1", False)
    node.inbox.on_message("run/end", b"end")
    node.inbox.on_liveliness("alive/world", False)
    with caplog.at_level(logging.INFO, logger="distrecon.nodes.base"):
        while node.next_event(0.0) is not None:
            pass
    gone = [(r.levelno, r.getMessage()) for r in caplog.records if "is gone" in r.getMessage()]
    assert gone == [(logging.WARNING, "recorder: process agent/r1 is gone (liveliness lost)"),
                    (logging.INFO, "recorder: process world is gone (liveliness lost)")]
