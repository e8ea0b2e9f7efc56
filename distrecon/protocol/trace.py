"""Traces: every message of a run, in order, in one file; metrics are computed from it.

`trace.mcap` is an MCAP file (https://mcap.dev) that standard robotics tools open (Foxglove,
the mcap CLI): one channel per key (`/robot/r1/state`, `/coord/status`, ...), messages in JSON
(`message_encoding = "json"`), each channel declaring the JSON schema of its messages
(`schemas.JSON_SCHEMAS`), log and publish times the messages' stamps in nanoseconds. The first
message (`/meta`) is a TraceMeta holding the world file's text, the faults file's and the run's
overrides, so a trace is self-contained; the same is in the file's `distrecon` metadata record.
Messages that failed validation when recorded are kept on `/rejected`, with their payload in
base64 and the reason. Chunks are zstd-compressed; a writer killed outright loses at most its
last chunk (a reader stops at the last complete record).

Traces of earlier versions (`trace.msgpack`: a msgpack stream of [topic, payload]) are still read.
"""

from __future__ import annotations

import base64
import json
import logging
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import msgpack
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from distrecon.protocol import processes, schemas
from distrecon.world.load import merge_faults, parse_world
from distrecon.world.model import World
from distrecon.world.overrides import FLAGS
from distrecon.world.overrides import apply as apply_overrides
from distrecon.world.policy import Policy

log = logging.getLogger(__name__)

TRACE_NAME = "trace.mcap"
LEGACY_NAME = "trace.msgpack"
META_TOPIC = "meta"
REJECTED_TOPIC = "rejected"
MCAP_MAGIC = b"\x89MCAP0\r\n"
CHUNK_SIZE = 256 * 1024  # bytes


def meta_message(world: World, world_text: str, faults_text: str | None = None, overrides: dict | None = None,
                 **extra) -> dict:
    """The TraceMeta record for a run of `world`, loaded from `world_text` with the faults file
    `faults_text` and `overrides` (dotted keys, `world.overrides`) laid over it: enough to
    rebuild `world` from the trace alone."""
    meta = {"schema": schemas.TRACE_META, "header": schemas.header(processes.RUNNER, 0, 0.0),
            "world_text": world_text, "world_source": world.source, "overrides": dict(overrides or {}),
            "created": time.time(), **extra}
    if faults_text is not None:
        meta["faults_text"] = faults_text
    return meta


def _json(msg: dict) -> bytes:
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()


class TraceWriter:
    """Writes a trace.mcap. `write` takes a message dict, `write_raw` wire bytes (validated
    here: the invalid go to /rejected). Use as a context manager."""

    def __init__(self, path: str | Path, robot_ids=()):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self._mcap = Writer(self._f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._mcap.start(profile="", library="distrecon")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._decoder = schemas.Decoder(robot_ids)
        self._n = 0
        self._last_ns = 0
        self._closed = False

    def _channel(self, topic: str, schema_name: str) -> int:
        key = f"{topic}\0{schema_name}"
        if key not in self._channels:
            if schema_name not in self._schemas:
                data = json.dumps(schemas.JSON_SCHEMAS.get(schema_name, {"type": "object"})).encode()
                self._schemas[schema_name] = self._mcap.register_schema(schema_name, "jsonschema", data)
            self._channels[key] = self._mcap.register_channel("/" + topic, "json", self._schemas[schema_name])
        return self._channels[key]

    def write(self, topic: str, msg: dict) -> None:
        if topic == META_TOPIC:
            self._mcap.add_metadata("distrecon", {k: (v if isinstance(v, str) else json.dumps(v))
                                                  for k, v in msg.items() if k != "header"})
        hdr = msg.get("header") or {}
        stamp = hdr.get("stamp")
        ns = int(round(stamp * 1e9)) if isinstance(stamp, (int, float)) and stamp >= 0 else self._last_ns
        self._last_ns = max(self._last_ns, ns)
        seq = hdr.get("seq", 0)
        self._mcap.add_message(self._channel(topic, msg.get("schema", "")), log_time=ns, publish_time=ns,
                               data=_json(msg), sequence=seq if isinstance(seq, int) and 0 <= seq < 2**32 else 0)
        self._n += 1

    def write_raw(self, topic: str, payload: bytes) -> None:
        try:
            msg = self._decoder.decode(payload)
        except schemas.Rejected as exc:
            self.write(REJECTED_TOPIC, {"schema": schemas.REJECTED, "topic": topic, "reason": exc.reason,
                                        "payload_base64": base64.b64encode(payload).decode()})
            return
        self.write(topic, msg)

    @property
    def records(self) -> int:
        return self._n

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._mcap.finish()
            self._f.close()

    def __enter__(self) -> "TraceWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class Trace:
    """A trace opened for reading: its meta record, the world it ran, the policy."""

    path: Path
    meta: dict
    world: World
    policy: Policy

    def records(self) -> Iterator[tuple[str, dict]]:
        """(topic, message) for every valid record after the meta record; what was rejected at
        recording or fails validation now is counted in `self.rejected` and skipped."""
        decoder = schemas.Decoder(self.world.ids)
        self.rejected = decoder.counts
        mcap = _is_mcap(self.path)
        for topic, payload in raw_records(self.path):
            if topic == META_TOPIC:
                continue
            try:
                if not mcap:
                    msg = decoder.decode(payload)
                elif topic == REJECTED_TOPIC:
                    msg = json.loads(payload)
                    decoder.counts[msg.get("reason", "malformed")] += 1
                    continue
                else:
                    msg = decoder.check(json.loads(payload))
                yield topic, msg
            except schemas.Rejected as exc:
                decoder.reject(exc, f"{self.path}:{topic}")
            except ValueError:
                decoder.counts["malformed"] += 1


def _is_mcap(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC


def raw_records(path: str | Path) -> Iterator[tuple[str, bytes]]:
    """(topic, data) in file order: JSON for MCAP traces, msgpack payloads for legacy ones.
    A damaged tail ends the iteration with a warning."""
    path = Path(path)
    if _is_mcap(path):
        with open(path, "rb") as f:
            try:
                for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
                    yield channel.topic.lstrip("/"), message.data
            except Exception as exc:  # a truncated file: mcap raises several types
                log.warning("%s: trace ends in a damaged record (%s); reading stopped there", path, exc)
        return
    with open(path, "rb") as f:
        unpacker = msgpack.Unpacker(f, raw=False, max_buffer_size=64 * 1024 * 1024)
        try:
            for rec in unpacker:
                if isinstance(rec, list) and len(rec) == 2 and isinstance(rec[0], str) and isinstance(rec[1], bytes):
                    yield rec[0], rec[1]
                else:
                    log.warning("%s: skipping a malformed record", path)
        except (msgpack.exceptions.ExtraData, ValueError) as exc:
            log.warning("%s: trace ends in a damaged record (%s); reading stopped there", path, exc)


class TraceError(ValueError):
    pass


def find_trace(path: str | Path) -> Path:
    """The trace of a run directory (trace.mcap, or an older trace.msgpack), or the file itself."""
    path = Path(path)
    if path.is_dir():
        for name in (TRACE_NAME, LEGACY_NAME):
            if (path / name).exists():
                return path / name
        raise TraceError(f"{path}: no trace ({TRACE_NAME}) in this directory")
    if not path.exists():
        raise TraceError(f"{path}: no such trace")
    return path


def open_trace(path: str | Path) -> Trace:
    """Open a trace file (or a run directory holding one)."""
    path = find_trace(path)
    first = next(raw_records(path), None)
    if first is None or first[0] != META_TOPIC:
        raise TraceError(f"{path}: not a distrecon trace (no meta record first)")
    try:
        raw = json.loads(first[1]) if _is_mcap(path) else msgpack.unpackb(first[1], raw=False)
        meta = schemas.Decoder(()).check(raw, expect=schemas.TRACE_META)
    except (schemas.Rejected, ValueError) as exc:
        raise TraceError(f"{path}: bad meta record ({exc})") from None
    try:  # the world and policy it ran, as recorded
        data = tomllib.loads(meta["world_text"])
        if isinstance(meta.get("faults_text"), str):
            data = merge_faults(data, tomllib.loads(meta["faults_text"]), f"{path} (faults)")
        # traces before overrides were dotted keys recorded {policy, duration, seed, engine}
        ov = {FLAGS.get(k, k): v for k, v in meta["overrides"].items()}
        world = parse_world(apply_overrides(data, ov, meta["world_source"]), source=meta["world_source"],
                            check_assets=False)  # the model file need not be here to read a trace
    except (ValueError, KeyError, TypeError, AttributeError) as exc:  # TOML, world and policy errors
        raise TraceError(f"{path}: the meta record's world or policy is unusable ({exc})") from None
    return Trace(path=path, meta=meta, world=world, policy=world.reconnection.policy)
