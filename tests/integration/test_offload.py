"""A publisher on the loop's path never waits for a receiver off it (issue 33).

Overloaded in real time, the agent processes (niced off the loop's path by `up`) fell behind,
their Zenoh queues filled, and the channel's blocking puts to them stalled the whole loop for
0.4-2.2 s (the world's watchdog stopped every robot; instrumented runs: every put over 200 ms
was to aux/batch/to/agent/*). `ZenohBus.offload` puts those groups from a thread of their own,
bounded, drops counted. Real Zenoh sessions on loopback, a receiver held on purpose."""

import threading
import time

from distrecon.protocol import keys
from distrecon.transport.zenoh_bus import OFFLOAD_MAX, SessionOptions, ZenohBus, free_port

SIZE = 4096  # bytes a delivery
N = 3 * OFFLOAD_MAX  # far more than the sockets and Zenoh's queue hold while the receiver reads nothing


def test_an_offloaded_group_never_waits_for_a_receiver_that_reads_nothing():
    port, run = free_port(), f"offload-{time.monotonic_ns()}"
    # lockstep's patience: the held receiver keeps its link (10 s lease), a full queue blocks 60 s
    hub = SessionOptions(listen=(f"tcp/127.0.0.1:{port}",)).for_lockstep()
    peer = SessionOptions(listen=("tcp/127.0.0.1:0",), connect=(f"tcp/127.0.0.1:{port}",)).for_lockstep()
    key = "aux/agent/r1/robot/r1/state"
    assert keys.batch_group(key) == "to/agent/r1"
    connected, release, published, last = threading.Event(), threading.Event(), threading.Event(), threading.Event()
    got: list[int] = []

    def on_message(_key: str, payload: bytes) -> None:
        if payload[:1] == b"-":
            connected.set()
            return
        release.wait(30)  # the receive thread reads nothing until released: a starved process
        got.append(int(payload[:8]))
        if got[-1] == N - 1:
            last.set()

    with ZenohBus(hub, run) as reader, ZenohBus(peer, run) as writer:
        reader.subscribe("aux/agent/**", on_message)
        while not connected.is_set():  # until the subscription has reached the writer
            writer.publish(key, b"-")
            connected.wait(0.05)
        writer.offload(("to/agent/",))

        def publish_all():
            for i in range(N):
                writer.publish(key, b"%08d" % i + b"\0" * SIZE)
            published.set()

        threading.Thread(target=publish_all, daemon=True).start()
        try:
            # the caller's puts all return while the receiver is still held (without offload:
            # the put waits on the full queue until the receiver reads again)
            assert published.wait(30), "a put waited for a receiver that reads nothing"
            assert not got
        finally:
            release.set()
        assert writer.offload_dropped["to/agent/"] > 0  # the bound held, and said so
        assert last.wait(30), f"received {len(got)} of {N}"  # the newest is never the one dropped
    assert len(got) + writer.offload_dropped["to/agent/"] == N  # what was not dropped arrived
    assert got == sorted(got) and got[-1] == N - 1  # in order, the newest kept
