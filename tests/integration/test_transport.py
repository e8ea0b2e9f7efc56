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


def _pair(batch_reader: bool = True):
    port, run = free_port(), f"batch-{time.monotonic_ns()}"
    reader = ZenohBus(SessionOptions(listen=(f"tcp/127.0.0.1:{port}",), batch=batch_reader), run)
    writer = ZenohBus(SessionOptions(listen=("tcp/127.0.0.1:0",), connect=(f"tcp/127.0.0.1:{port}",), batch=True), run)
    return reader, writer


def _connect(writer, arrived) -> None:
    """Ping until arrived() says the pings reach every reader (subscriptions travel
    asynchronously), for at most 10 s."""
    deadline = time.monotonic() + 10
    while not arrived():
        assert time.monotonic() < deadline, "the sessions did not connect"
        writer.publish("ping", b"")
        time.sleep(0.05)


def test_a_batch_reaches_each_subscription_item_by_item_in_order():
    """What the channel publishes inside `batch()` travels as one message per receiver
    (keys.batch_group); the receiving transport hands each item to every subscription whose
    pattern matches its key, in the order published, and never the envelope itself, not even
    to `**`. The groups go out in the order of their last items."""
    from distrecon.protocol import keys

    reader, writer = _pair()
    with reader, writer:
        everything, base, done = [], [], threading.Event()
        reader.subscribe("**", lambda k, p: everything.append((k, p)))
        reader.subscribe(keys.aux_inbox(keys.BASE), lambda k, p: base.append((k, p)))
        reader.subscribe("end", lambda k, p: done.set())
        _connect(writer, lambda: ("ping", b"") in everything)
        everything.clear()
        sent = [(keys.delivered(keys.state(f"r{i}")), bytes([i])) for i in range(50)]
        sent.insert(25, (keys.aux_tick(keys.WORLD), b"w"))
        with writer.batch():
            for key, payload in sent:
                writer.publish(key, payload)
            assert not base  # held back until the block ends
        writer.publish("end", b"")
        assert done.wait(10)
        to_base = [item for item in sent if item[0].startswith("aux/base/")]
        # the world's marker alone (published as it is), then base's batch, whose last item came last
        assert everything == [(keys.aux_tick(keys.WORLD), b"w"), *to_base, ("end", b"")]
        assert base == to_base
        assert not reader.rejected


def test_a_regrouped_batch_reaches_its_receiving_process_as_one_message():
    """What a sender regroups for one receiving process (the channel's deliveries to the agents
    of one process: keys.receiver_group) travels as one message, which that process takes on
    keys.aux_inbox(process) and hands item by item, in order, to its agents' subscriptions; a
    session that does not unpack batches sees that one envelope and nothing else."""
    from distrecon.protocol import keys

    reader, writer = _pair()
    with reader, writer:
        plain = ZenohBus(SessionOptions(listen=("tcp/127.0.0.1:0",), connect=reader.options.listen), writer.run)
        with plain:
            got, envelopes, pinged = [], [], set()
            reader_done, plain_done = threading.Event(), threading.Event()
            for rid in ("r1", "r2"):
                reader.subscribe(keys.aux_inbox(keys.agent_dest(rid)), lambda k, p: got.append((k, p)))
            reader.subscribe(keys.aux_inbox("agents/r1.r2"), lambda k, p: got.append(("plain", k)))
            reader.subscribe("end", lambda k, p: reader_done.set())
            reader.subscribe("ping", lambda k, p: pinged.add("reader"))
            plain.subscribe(keys.aux_batch() + "/**", lambda k, p: envelopes.append(k))
            plain.subscribe("aux/agent/**", lambda k, p: envelopes.append(k))
            plain.subscribe("end", lambda k, p: plain_done.set())
            plain.subscribe("ping", lambda k, p: pinged.add("plain"))
            _connect(writer, lambda: pinged == {"reader", "plain"})  # every subscription above is in
            sent = [(keys.mesh_inbox(rid, sender), sender.encode()) for rid, sender in (("r1", "r2"), ("r2", "r1"), ("r1", "r3"))]
            sent += [(keys.aux_tick(keys.agent_dest(rid)), b"m") for rid in ("r1", "r2")]
            hosts = {f"to/agent/{rid}": keys.receiver_group("agents/r1.r2") for rid in ("r1", "r2")}
            with writer.batch(regroup=hosts):
                for key, payload in sent:
                    writer.publish(key, payload)
            writer.publish("end", b"")
            assert reader_done.wait(10) and plain_done.wait(10)
            assert got == sent
            assert envelopes == [keys.aux_batch("to/agents/r1.r2")]


def test_a_bad_batch_is_counted_and_recorded_as_it_came():
    """Garbage on the batch key, and a batch inside a batch: the transport counts them
    (`rejected`, folded into each node's status), hands the garbage as it is to a `**`
    subscription (the recorder's, which records the refusal) and drops the nested batch while
    delivering its other items; a session without batches sees the envelope as any key."""
    from distrecon.protocol import keys, schemas

    reader, writer = _pair()
    run = writer.run
    with reader, writer:
        plain = ZenohBus(SessionOptions(listen=("tcp/127.0.0.1:0",), connect=reader.options.listen), run)
        with plain:
            got, seen_plain, done = [], [], threading.Event()
            reader.subscribe("**", lambda k, p: (got.append((k, p)), k == "end" and done.set()))
            plain.subscribe("**", lambda k, p: seen_plain.append(k))
            _connect(writer, lambda: "ping" in seen_plain and ("ping", b"") in got)
            got.clear()
            writer.publish(keys.aux_batch(), b"\xc1garbage")
            inner = schemas.encode_batch([("a", b"1")])
            writer.publish(keys.aux_batch(), schemas.encode_batch([("b", b"2"), (keys.aux_batch(), inner), ("c", b"3")]))
            writer.publish("end", b"")
            assert done.wait(10)
            assert got == [(keys.aux_batch(), b"\xc1garbage"), ("b", b"2"), ("c", b"3"), ("end", b"")]
            assert reader.rejected == {"batch_malformed": 1, "batch_nested": 1}
            deadline = time.monotonic() + 10
            while "end" not in seen_plain and time.monotonic() < deadline:  # the plain session's copy
                time.sleep(0.02)
            assert seen_plain.count(keys.aux_batch()) == 2  # no unpacking without `batch`


def test_batches_and_a_zenoh_config_file_do_not_go_together(tmp_path):
    """A deployment's config carries its access control per key; a batch's items would pass it."""
    from distrecon.transport.zenoh_bus import SessionConfigError

    conf = tmp_path / "z.json5"
    conf.write_text('{mode: "peer", listen: {endpoints: ["tcp/127.0.0.1:0"]}, scouting: {multicast: {enabled: false}}}')
    with pytest.raises(SessionConfigError, match="access control"):
        SessionOptions(config_file=str(conf), batch=True).config()


def test_a_simulated_world_sends_its_team_states_as_one_batch_under_up():
    """A world process whose session batches (`up` gives --batch) publishes each tick's states
    as one message; a batching receiver still gets one robot/<id>/state per robot, in robot
    order, tick by tick; a session without batches sees only the envelopes. Without --batch
    (a world for robot bridges' tests, or any other session) it publishes one message each."""
    import subprocess
    import sys

    from distrecon.protocol import keys, schemas

    port, run = free_port(), f"teamstates-{time.monotonic_ns()}"
    reader = ZenohBus(SessionOptions(listen=(f"tcp/127.0.0.1:{port}",), batch=True), run)
    plain = ZenohBus(SessionOptions(listen=("tcp/127.0.0.1:0",), connect=(f"tcp/127.0.0.1:{port}",)), run)
    ids = ["r1", "r2", "r3", "r4", "r5"]
    decoder = schemas.Decoder(ids)
    with reader, plain:
        states, envelopes, plain_states = [], [], []
        reader.subscribe("robot/*/state", lambda k, p: states.append((k, decoder.decode(p)["header"]["seq"])))
        plain.subscribe(keys.aux_batch() + "/**", lambda k, p: envelopes.append((k, schemas.decode_batch(p))))
        plain.subscribe("robot/*/state", lambda k, p: plain_states.append(k))
        world = subprocess.Popen([sys.executable, "-m", "distrecon", "world", "patrol5", "--clock", "realtime",
                                  "--no-wait", "--set", "engine=kinematic", "--set", "duration=3", "--run", run,
                                  "--connect", f"tcp/127.0.0.1:{port}", "--batch"],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            deadline = time.monotonic() + 60
            while len(envelopes) < 10:  # ticks of states, each one envelope
                assert time.monotonic() < deadline, "no batches of states from the world"
                assert world.poll() is None, "the world exited"
                time.sleep(0.05)  # polling what arrived, with a deadline
        finally:
            world.terminate()
            world.wait(30)
        assert not plain_states  # only envelopes on the wire
        assert {k for k, _ in envelopes} == {keys.aux_batch("state")}  # the states' group
        ticks = [[key for key, _ in items] for _, items in envelopes[1:9]]
        assert all(t == [keys.state(r) for r in ids] for t in ticks)
        by_tick: dict = {}
        for key, seq in states:
            by_tick.setdefault(seq, []).append(key)
        whole = [seq for seq, got in by_tick.items() if len(got) == len(ids)]
        assert len(whole) >= 8 and all(by_tick[s] == [keys.state(r) for r in ids] for s in whole)
