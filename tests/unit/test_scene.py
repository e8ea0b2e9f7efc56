"""The Foxglove scene channels: derived from a short in-process run, they decode through mcap's
reader with the SDK's own protobuf schemas, and the trace's reader never sees them."""

import json
from pathlib import Path

import pytest

from distrecon.analysis.scene import (ACTIVE, DONE, TOPIC_LOG, TOPIC_SCENE, TOPIC_TF, WAITING, SceneDeriver,
                                      edge_view)
from distrecon.launch.run import run
from distrecon.protocol.trace import TIME_METADATA, TraceWriter, open_trace, raw_records
from distrecon.world.load import load_world
from runtime_helpers import FoxgloveClient

WORLDS = Path(__file__).resolve().parents[2] / "worlds"

fm = pytest.importorskip("foxglove.messages")
mcap_protobuf = pytest.importorskip("mcap_protobuf.decoder")


@pytest.fixture(scope="module")
def traces(tmp_path_factory):
    """A 3 s run of reconnect2 (one trigger), and its records written again through a writer
    that derives the scene channels, as the recorder does."""
    base = tmp_path_factory.mktemp("scene")
    world = load_world(WORLDS / "reconnect2.toml", overrides={"duration": 3.0})  # it triggers at 2.76 s
    run(world, base / "run", world_text=(WORLDS / "reconnect2.toml").read_text(), overrides={"duration": 3.0})
    plain = base / "run" / "trace.mcap"
    scened = base / "scene.mcap"
    with TraceWriter(scened, world.ids, flush_period=None, derive=SceneDeriver(world)) as tw:
        for topic, payload in raw_records(plain):
            tw.write(topic, json.loads(payload))
    assert tw.derive_errors == 0
    return world, plain, scened


def test_scene_channels_decode_with_the_sdk_schemas(traces):
    from mcap.reader import make_reader

    world, _, scened = traces
    sdk = {TOPIC_TF: fm.FrameTransforms.get_schema(), TOPIC_SCENE: fm.SceneUpdate.get_schema(),
           TOPIC_LOG: fm.Log.get_schema()}
    seen = {t: [] for t in sdk}
    with open(scened, "rb") as f:
        reader = make_reader(f, decoder_factories=[mcap_protobuf.DecoderFactory()])
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        for schema, channel, message, decoded in reader.iter_decoded_messages(
                topics=["/" + t for t in sdk]):
            topic = channel.topic.lstrip("/")
            assert (schema.name, schema.encoding, schema.data) == (sdk[topic].name, "protobuf", sdk[topic].data)
            assert channel.message_encoding == "protobuf"
            seen[topic].append((message.log_time, decoded))
    epoch = float(meta[TIME_METADATA]["log_time_epoch"])
    assert epoch == open_trace(scened).meta["created"]
    ticks = world.ticks
    # a frame transform of every robot every control tick, stamped epoch + run time
    assert len(seen[TOPIC_TF]) == ticks
    ns, tfs = seen[TOPIC_TF][-1]
    assert [t.child_frame_id for t in tfs.transforms] == list(world.ids)
    assert all(t.parent_frame_id == "world" for t in tfs.transforms)
    last_t = (ticks - 1) * world.control.dt
    assert abs(ns / 1e9 - (epoch + last_t)) < 1e-3
    assert abs(tfs.transforms[0].timestamp.seconds + tfs.transforms[0].timestamp.nanos / 1e9 - (epoch + last_t)) < 1e-3
    # scenes at most every SCENE_PERIOD: arena, obstacles, each robot in its own frame, edges
    assert 25 <= len(seen[TOPIC_SCENE]) <= 31
    _, scene = seen[TOPIC_SCENE][-1]
    ids = {e.id: e for e in scene.entities}
    assert {"arena", "obstacles", "edges"} | {f"robot/{r}" for r in world.ids} <= set(ids)
    r1 = ids["robot/r1"]
    assert r1.frame_id == "r1" and len(r1.cylinders) == 3 and len(r1.arrows) == 1
    assert {round(c.size.x / 2, 6) for c in r1.cylinders[:2]} == {world.comm_range, world.safety.radius}
    assert len(ids["edges"].lines) == len(world.union_edges)
    # the trigger and the connection as log messages, with their times
    texts = [log.message for _, log in seen[TOPIC_LOG]]
    assert any(t.startswith("trigger r1-r2") for t in texts), texts
    assert any(t.startswith("window 0 starts") for t in texts), texts
    # an active reconnection shows its h_c while it runs
    assert any(any(tx.text.startswith("h_c ") for tx in dict((e.id, e) for e in s.entities)["edges"].texts)
               for _, s in seen[TOPIC_SCENE])


def test_the_reader_skips_the_scene_channels(traces):
    """Metrics read the JSON channels only: the same records with and without the scene."""
    _, plain, scened = traces
    a = [(t, m) for t, m in open_trace(plain).records()]
    b = [(t, m) for t, m in open_trace(scened).records()]
    assert a == b and len(a) > 100
    assert not any(t.startswith("foxglove/") for t, _ in raw_records(scened))


def test_edge_view_states_and_missed_deadlines():
    world = load_world(WORLDS / "reconnect2.toml")
    assert [e.state for e in edge_view(world, None, 0.0)] == [WAITING]
    status = {"window": {"index": 0, "start": 0.0, "t_max_trigger": 5.0, "deadline": 13.0},
              "edges": [{"edge": ["r1", "r2"], "state": ACTIVE, "h": -3.0, "tau": 2.0, "tp": 4.0}]}
    (e,) = edge_view(world, status, 3.0)
    assert e.state == ACTIVE and not e.missed and e.time_left == pytest.approx(3.0) and e.h == -3.0
    (e,) = edge_view(world, status, 6.5)  # past tau + Tp, still not in range
    assert e.missed and e.colour == (0.85, 0.1, 0.1, 1.0)
    status["edges"][0]["state"] = DONE
    (e,) = edge_view(world, status, 13.5)
    assert not e.missed and e.time_left is None


# --- the live view: a Foxglove WebSocket client on loopback ------------------------------------------
def test_live_view_serves_scene_updates_to_a_loopback_client(traces):
    """A client on 127.0.0.1 subscribes to /foxglove/scene and receives scene updates while the
    run's messages go over the bus (a MemoryBus here, replaying a short run's trace)."""
    import time

    from distrecon.launch.live import LiveView
    from distrecon.protocol import schemas
    from distrecon.transport.bus import MemoryBus, MemoryHub

    world, plain, _ = traces
    hub = MemoryHub()
    bus, publisher = MemoryBus(hub), MemoryBus(hub)
    deadline = time.monotonic() + 20
    with LiveView(world, bus, port=0) as live:
        assert live.port > 0
        client = FoxgloveClient(live.port, deadline)
        scene = client.channel("/foxglove/scene")  # serverInfo, then the advertised channels
        assert scene["schemaName"] == "foxglove.SceneUpdate" and scene["encoding"] == "protobuf"
        client.subscribe(scene, 7)
        records = [(t, json.loads(p)) for t, p in raw_records(plain)][1:]
        for topic, msg in records:  # the run's messages, while the client listens
            publisher.publish(topic, schemas.encode(msg))
        got = client.messages(7, 3)
        client.close()
        assert all(len(payload) > 100 for _, payload in got)
        assert live.counters["shown"] > 0 and not any(k.startswith("rejected") for k in live.counters)


def test_a_scene_that_fails_never_costs_the_trace_a_message(tmp_path):
    class Broken:
        def on(self, topic, msg):
            raise KeyError("pose")

    world = load_world(WORLDS / "reconnect2.toml")
    from distrecon.protocol import schemas
    from distrecon.protocol.trace import meta_message

    with TraceWriter(tmp_path / "trace.mcap", world.ids, flush_period=None, derive=Broken()) as tw:
        tw.write("meta", meta_message(world, (WORLDS / "reconnect2.toml").read_text()))
        tw.write("robot/r1/state", schemas.robot_state("r1", 0, 0.0, [0, 0, 0], [0, 0, 0]))
    assert tw.derive_errors == 2 and tw.records == 2
    assert [t for t, _ in open_trace(tmp_path).records()] == ["robot/r1/state"]
