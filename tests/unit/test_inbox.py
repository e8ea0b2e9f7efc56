"""The node inbox: bounded, ordered, and in realtime keeping only the newest waiting message of
a latest-value key (a newer state of a robot makes the waiting one worthless)."""

from distrecon.nodes.base import LATEST_VALUE
from distrecon.transport.bus import Inbox


def drain(inbox):
    out = []
    while (ev := inbox.get(0.0)) is not None:
        out.append(ev)
    return out


def test_a_newer_state_replaces_the_waiting_one_and_order_is_kept_for_the_rest():
    inbox = Inbox(latest=LATEST_VALUE)
    inbox.on_message("robot/r1/state", b"s1")
    inbox.on_message("mesh/r1/to/r2", b"b1")  # a bundle carries data: never replaced
    inbox.on_message("robot/r2/state", b"t1")
    inbox.on_message("robot/r1/state", b"s2")
    inbox.on_message("mesh/r1/to/r2", b"b2")
    inbox.on_liveliness("alive/agent/r1", False)
    inbox.on_message("run/end", b"e")
    assert drain(inbox) == [("msg", "mesh/r1/to/r2", b"b1"), ("msg", "robot/r2/state", b"t1"),
                            ("msg", "robot/r1/state", b"s2"), ("msg", "mesh/r1/to/r2", b"b2"),
                            ("alive", "alive/agent/r1", False), ("msg", "run/end", b"e")]
    assert inbox.superseded_counts() == {"state": 1} and inbox.dropped_counts() == {}


def test_a_read_message_is_not_superseded_and_lockstep_inboxes_keep_everything():
    inbox = Inbox(latest=LATEST_VALUE)
    inbox.on_message("aux/base/robot/r1/nominal", b"n1")  # deliveries through the channel too
    assert inbox.get(0.0) == ("msg", "aux/base/robot/r1/nominal", b"n1")
    inbox.on_message("aux/base/robot/r1/nominal", b"n2")
    assert drain(inbox) == [("msg", "aux/base/robot/r1/nominal", b"n2")]
    assert inbox.superseded_counts() == {}
    for inbox in (Inbox(), Inbox(latest=LATEST_VALUE)):  # lockstep keeps everything; commands are never superseded
        for i in range(3):
            inbox.on_message("robot/r1/cmd", bytes([i]))
        assert [ev[2] for ev in drain(inbox)] == [b"\x00", b"\x01", b"\x02"]


def test_the_per_key_bound_still_drops_the_oldest_of_other_kinds():
    inbox = Inbox(per_key=2, latest=LATEST_VALUE)
    for i in range(5):
        inbox.on_message("mesh/r1/to/r2", bytes([i]))
    assert [ev[2] for ev in drain(inbox)] == [b"\x03", b"\x04"]
    assert inbox.dropped_counts() == {"bundle": 3}
