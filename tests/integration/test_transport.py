"""The Zenoh bus under a reader that stops reading: what lockstep's session options promise."""

import threading
import time

import pytest

from distrecon.transport.zenoh_bus import LOCKSTEP_LEASE_MS, SessionOptions, ZenohBus, free_port

pytestmark = pytest.mark.slow

STALL_S = 3.0  # longer than the realtime lease (2 s), shorter than lockstep's (10 s)
N, SIZE = 1500, 20_000  # 30 MB: more than loopback's socket buffers, so the publisher blocks


def test_lockstep_sessions_lose_nothing_to_a_reader_that_stalls():
    """A subscriber whose receive thread stops for STALL_S (a process starved of CPU) gets every
    message once it reads again; the publisher just waits (with the realtime options Zenoh
    closes the transport and what was queued is lost: the flake behind `states_unrecorded`)."""
    port, run = free_port(), f"transport-{time.monotonic_ns()}"
    hub = SessionOptions(listen=(f"tcp/127.0.0.1:{port}",)).for_lockstep()
    peer = SessionOptions(listen=("tcp/127.0.0.1:0",), connect=(f"tcp/127.0.0.1:{port}",)).for_lockstep()
    assert hub.lease_ms == LOCKSTEP_LEASE_MS > STALL_S * 1000
    got: list[int] = []
    connected, done = threading.Event(), threading.Event()

    def on_message(key: str, payload: bytes) -> None:
        i = int(payload[:8])
        if i < 0:
            connected.set()
            return
        got.append(i)
        if i == 50:
            time.sleep(STALL_S)  # the receive thread stops reading
        if i == N - 1:
            done.set()

    with ZenohBus(hub, run) as reader, ZenohBus(peer, run) as writer:
        reader.subscribe("x", on_message)
        while not connected.is_set():  # until the subscription has reached the writer
            writer.publish("x", b"%08d" % -1)
            connected.wait(0.05)
        for i in range(N):
            writer.publish("x", b"%08d" % i + b"\0" * SIZE)
        assert done.wait(60), f"received {len(got)} of {N}"
    assert got == list(range(N))


def test_the_session_options_of_each_clock():
    """What the processes' --clock gives their sessions (cli.args.session): realtime judges a
    frozen peer after 2 s; lockstep waits 10 s for it and 60 s on a full queue."""
    import json

    from distrecon.cli import build_parser
    from distrecon.cli.args import session

    def tx(clock: str) -> tuple[int, int]:
        conf = session(build_parser().parse_args(["recorder", "w.toml", "--out", "o", "--clock", clock])).config()
        return (json.loads(conf.get_json("transport/link/tx/lease")),
                json.loads(conf.get_json("transport/link/tx/queue/congestion_control/block/wait_before_close")))

    assert tx("realtime") == (2000, 5_000_000)
    assert tx("lockstep") == (10_000, 60_000_000)
