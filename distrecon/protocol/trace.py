"""Traces: every message of a run, in order, in one file; metrics are computed from it.

`trace.mcap` is an MCAP file (https://mcap.dev) that standard robotics tools open (Foxglove,
the mcap CLI): one channel per key (`/robot/r1/state`, `/coord/status`, ...), messages in JSON
(`message_encoding = "json"`), each channel declaring the JSON schema of its messages
(`schemas.JSON_SCHEMAS`, generated from the message Structs: every field described, no other
allowed), log and publish times the run's wall-clock start (the meta record's
`created`, stated in the `distrecon.time` metadata record) plus the messages' stamps, in
nanoseconds, so timelines read as dates. A writer given a `derive` (the recorder's and the
in-process runner's: analysis.scene.SceneDeriver) also writes the Foxglove scene channels
(`/foxglove/...`, protobuf with the SDK's well-known schemas) derived from what it records; the
reader reads only the JSON channels, so metrics never see them. The first
message (`/meta`) is a TraceMeta holding the world file's text, the faults file's and the run's
overrides, so a trace is self-contained; the same is in the file's `distrecon` metadata record.
Messages that failed validation when recorded are kept on `/rejected` with the reason, their
length, a SHA-256 of their bytes and at most REJECTED_PREFIX bytes of them in base64 (a peer
cannot fill the disk through the rejection log). Chunks are zstd-compressed.

Crash consistency: the writer closes its chunk every FLUSH_PERIOD seconds (and CHUNK_SIZE
bytes), so a writer killed outright (SIGKILL, power loss) loses at most that much; the reader
streams the file record by record, needs no footer, and stops at the last complete chunk, marking
the trace `truncated`. A write that fails (a full disk) raises `TraceWriteError` after closing
what can be closed: at the writer's next flush (the Foxglove SDK's Rust writer, which writes the
file, reports failures only there), naming the cause (a probe write beside the trace).

Traces of earlier versions (`trace.msgpack`: a msgpack stream of [topic, payload]) are still read.
"""

from __future__ import annotations

import base64
import errno
import hashlib
import json
import logging
import os
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import foxglove
import msgpack
import msgspec
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from mcap.records import Channel, Footer, Message
from mcap.stream_reader import StreamReader

from distrecon.errors import DistreconError
from distrecon.protocol import keys, processes, provenance, schemas, team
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
# zstd's level for the chunks: 1 took 12-15 % less of the writer's CPU than the SDK's default (3)
# and made a scale100 trace 4 % smaller (8.55 against 8.91 MB for 30 MB of JSON)
ZSTD_LEVEL = 1
FLUSH_PERIOD = 0.2  # s of wall time between forced chunk ends: what a killed recorder can lose
REJECTED_PREFIX = 256  # bytes of a rejected payload kept in the trace
TIME_METADATA = "distrecon.time"  # metadata record: what the MCAP log times mean


class _FirstSinkError(logging.Filter):
    """The Foxglove SDK's MCAP writer does not raise from a failed write (a full disk): it logs
    a warning per message on `foxglove.log_sink_set` until its next flush raises, which the
    writer turns into TraceWriteError. This lets the first of those warnings through and drops
    the rest, so a full disk is one line in the log, not one per message."""

    def __init__(self):
        super().__init__()
        self.seen = False

    def filter(self, record: logging.LogRecord) -> bool:
        if "error logging message" not in record.getMessage():
            return True
        if self.seen:
            return False
        self.seen = True
        return True


logging.getLogger("foxglove.log_sink_set").addFilter(_FirstSinkError())
# a trace has one channel per key and schema: mesh deliveries carry beacons and bundles on one key,
# two channels of one topic (MCAP allows it, Foxglove shows both), which the SDK warns of each time
logging.getLogger("foxglove.context").addFilter(
    lambda record: "already exists in this context" not in record.getMessage())


def key_rule(topic: str, robot_ids) -> tuple[str | None, str | None]:
    """What a key asks of the messages on it: (the refusal its key alone earns, the robot their
    header must name). A message is rejected unless every robot the key names is the world's
    (unknown_robot) and its sender is the one the key names (wrong_robot), and a node status
    comes from a process of the run (unknown_process): the trace's channels (one per topic) stay
    as many as the run's keys, whatever peers make up."""
    kind, sender = keys.kind(topic)
    if any(r not in robot_ids for r in keys.robots_in(topic)):
        return "unknown_robot", None
    if kind == "node_status" and not processes.is_process(sender, robot_ids):
        return "unknown_process", None
    return None, sender if sender is not None and kind in keys.ROBOT_KINDS else None


class TraceWriteError(DistreconError, OSError):
    """The trace could not be written (a full disk, an I/O error); what was flushed is readable."""


def meta_message(world: World, world_text: str, faults_text: str | None = None, overrides: dict | None = None,
                 **extra) -> dict:
    """The TraceMeta record for a run of `world`, loaded from `world_text` with the faults file
    `faults_text` and `overrides` (dotted keys, `world.overrides`) laid over it: enough to
    rebuild `world` from the trace alone."""
    meta = {"schema": schemas.TRACE_META, "header": schemas.header(processes.RUNNER, 0, 0.0),
            "world_text": world_text, "world_source": world.source, "overrides": dict(overrides or {}),
            "created": time.time(), "versions": provenance.versions(), **extra}
    if faults_text is not None:
        meta["faults_text"] = faults_text
    return meta


_JSON = msgspec.json.Encoder()  # in C; a non-finite float (only in fields no schema names) becomes null


def _from_json(payload: bytes):
    """A recorded message; ValueError if it is not JSON (msgspec.DecodeError is one)."""
    try:
        return msgspec.json.decode(payload)
    except RecursionError:
        raise ValueError("nested too deeply") from None


ROUTES_MAX = keys.KEY_CACHE  # topics whose checks and channels a writer remembers (made-up keys evict them)


@dataclass(frozen=True)
class _Route:
    """What a topic's messages need, as a writer finds them once per topic: its kind
    (keys.kind), the schemas a valid message on it may have (schemas.SCHEMA_OF_KIND), the
    refusal its key alone earns (`key_rule`: unknown_robot, unknown_process; None), the robot
    whose header it must carry (None: any), whether the scene deriver wants its messages, and
    its channels' log methods by schema (the SDK's, in Rust)."""

    kind: str
    schemas: tuple[str, ...]
    unknown: str | None
    sender: str | None
    derive: bool
    logs: dict[str, Callable]


class TraceWriter:
    """Writes a trace.mcap. `write` takes a message dict, `write_raw` wire bytes (validated
    here: the invalid go to /rejected). Use as a context manager."""

    def __init__(self, path: str | Path, robot_ids=(), flush_period: float | None = FLUSH_PERIOD,
                 limits: schemas.Limits | None = None, derive=None, keep_bytes: int = 0):
        """flush_period: seconds of wall time between forced chunk ends (None: only by size,
        for in-process runs that close the file themselves). keep_bytes: also keep the JSON
        records in memory up to this many bytes (`kept`, None once they did not fit), so that
        the writer's own process reads its trace back without parsing the file (`Trace.memory`:
        the in-process runner; parsing MCAP in Python costs ~10x decoding the JSON). derive: an object whose
        `on(topic, msg)` returns extra records [(topic, schema, data, log_time_ns)] derived from
        each message written (schema: name, encoding, data; analysis.scene.SceneDeriver, the
        Foxglove scene channels); written on their own channels, which the reader skips."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._flush_period = flush_period
        self._last_flush = time.monotonic()
        self._failed: OSError | None = None
        # the Foxglove SDK's writer (Rust: 3-4x less CPU per message than the mcap package's
        # pure-Python one), on a context of its own so that no other sink sees our channels;
        # zstd in the writing thread (threads of its own would take the cores the loop needs;
        # an in-process run was measured no faster with one: the per-message logging dominates),
        # at ZSTD_LEVEL
        self._context = foxglove.Context()
        try:
            self._mcap = foxglove.open_mcap(self.path, allow_overwrite=True, context=self._context,
                                            writer_options=MCAPWriteOptions(
                                                compression=MCAPCompression.Zstd, compression_level=ZSTD_LEVEL,
                                                chunk_size=CHUNK_SIZE, profile="", compression_threads=0))
        except RuntimeError as exc:  # FoxgloveError: the file cannot be created
            raise TraceWriteError(errno.EIO, f"{self.path}: {exc}") from None
        self._schemas: dict[str, foxglove.Schema] = {}
        self._channels: dict[str, foxglove.Channel] = {}
        self._routes: dict[str, _Route] = {}  # topic -> what its messages need (`_route`)
        self._decoder = schemas.Decoder(robot_ids, limits=limits)
        self._n = 0
        self._last_ns = 0
        self._closed = False
        self._derive = derive
        self._derived_channels: dict[str, foxglove.Channel] = {}
        self.derive_errors = 0
        self._anchor_ns = 0  # log times: the run's wall-clock start (meta `created`) + the stamp
        self.kept: list[tuple[str, bytes]] | None = [] if keep_bytes > 0 else None
        self._keep_left = keep_bytes

    def _channel(self, topic: str, schema_name: str) -> foxglove.Channel:
        key = f"{topic}\0{schema_name}"
        if key not in self._channels:
            if schema_name not in self._schemas:
                data = json.dumps(schemas.JSON_SCHEMAS.get(schema_name, {"type": "object"})).encode()
                self._schemas[schema_name] = foxglove.Schema(name=schema_name, encoding="jsonschema", data=data)
            self._channels[key] = foxglove.Channel("/" + topic, schema=self._schemas[schema_name],
                                                   message_encoding="json", context=self._context)
        return self._channels[key]

    def _flush(self) -> None:
        """End the chunk and write it out; a write that failed since the last flush raises here."""
        try:
            self._mcap.flush()
        except RuntimeError as exc:  # FoxgloveError: the SDK says what failed, not why
            code = self._probe_errno()
            raise OSError(code, f"{os.strerror(code)} ({exc})") from None

    def _probe_errno(self) -> int:
        """Why writing beside the trace fails now (ENOSPC for a full disk, EDQUOT, EIO...): one
        block written to a scratch file in its directory and removed; EIO if that works."""
        probe = self.path.with_name(f".{self.path.name}.probe")
        try:
            with open(probe, "wb") as f:
                f.write(b"\0" * 4096)
                f.flush()
                os.fsync(f.fileno())
        except OSError as exc:
            return exc.errno or errno.EIO
        finally:
            try:
                probe.unlink()
            except OSError:
                pass
        return errno.EIO

    def _route(self, topic: str) -> _Route:
        """What a topic's messages need, worked out once per topic (`_Route`): a trace has a few
        keys per robot, and made-up keys (refused) evict the cache at ROUTES_MAX."""
        kind = keys.kind(topic)[0]
        unknown, sender = key_rule(topic, self._decoder.robot_ids)
        wants = getattr(self._derive, "wants", None)  # a deriver without one is given every message
        derive = self._derive is not None and (wants is None or wants(topic))
        route = _Route(kind, schemas.SCHEMA_OF_KIND.get(kind, ()), unknown, sender, derive, {})
        if len(self._routes) >= ROUTES_MAX:
            self._routes.clear()
        self._routes[topic] = route
        return route

    def write(self, topic: str, msg: dict) -> None:
        if topic == META_TOPIC:
            self._mcap.write_metadata("distrecon", {k: (v if isinstance(v, str) else json.dumps(v))
                                                    for k, v in msg.items() if k != "header"})
            created = msg.get("created")
            if isinstance(created, (int, float)) and 0 < created < 1e11:
                self._anchor_ns = int(round(created * 1e9))
                self._mcap.write_metadata(TIME_METADATA, {
                    "log_time_epoch": repr(float(created)),
                    "log_time": "UNIX ns: log_time_epoch (the meta record's `created`, the run's wall-clock "
                                "start) + the message's header stamp (run time, s)"})
        self._log(topic, msg, self._routes.get(topic) or self._route(topic))

    def _log(self, topic: str, msg: dict, route: _Route) -> None:
        """One JSON record of msg on topic's channel for its schema, and the scene records derived
        from it; the chunk is closed if FLUSH_PERIOD passed since the last."""
        hdr = msg.get("header") or {}
        stamp = hdr.get("stamp")
        ns = int(round(stamp * 1e9)) if isinstance(stamp, (int, float)) and stamp >= 0 else self._last_ns
        if ns > self._last_ns:
            self._last_ns = ns
        ns += self._anchor_ns
        if self._failed is not None:
            raise TraceWriteError(self._failed.errno, f"{self.path}: {self._failed.strerror}")
        try:
            data = _JSON.encode(msg)
            schema = msg.get("schema", "")
            log_to = route.logs.get(schema)
            if log_to is None:
                log_to = route.logs[schema] = self._channel(topic, schema).base.log
            log_to(data, ns)
            if self.kept is not None and topic != META_TOPIC:
                self._keep_left -= len(data) + len(topic)
                self.kept = self.kept if self._keep_left >= 0 else None  # too big: read the file back
                if self.kept is not None:
                    self.kept.append((topic, data))
            self._n += 1
            if route.derive:
                self._write_derived(topic, msg)
            if self._flush_period is not None:
                now = time.monotonic()
                if now - self._last_flush >= self._flush_period:
                    self._last_flush = now
                    self._flush()
        except OSError as exc:  # ENOSPC, EIO: stop writing; what was flushed stays readable
            self._failed = exc
            raise TraceWriteError(exc.errno or errno.EIO, f"{self.path}: {exc.strerror or exc}") from None

    def _write_derived(self, topic: str, msg: dict) -> None:
        try:
            records = self._derive.on(topic, msg)
        except Exception:  # noqa: BLE001 - a scene that cannot be drawn never costs the trace a message
            self.derive_errors += 1
            if self.derive_errors == 1:
                log.exception("%s: the scene channels could not be derived from a %s message (logged once)",
                              self.path, topic[:80])
            return
        for dtopic, schema, data, log_ns in records:
            channel = self._derived_channels.get(dtopic)
            if channel is None:
                channel = self._derived_channels[dtopic] = foxglove.Channel(
                    "/" + dtopic, schema=foxglove.Schema(name=schema.name, encoding=schema.encoding, data=schema.data),
                    message_encoding=schema.encoding, context=self._context)
            channel.log(data, log_time=log_ns)

    def write_raw(self, topic: str, payload: bytes) -> dict | None:
        """Wire bytes received on `topic`: written if valid and of the schema its key carries
        (returns the message), else recorded on /rejected (returns None). The checks of the key
        (`key_rule`, and the schemas its kind carries, as `schemas.check_kind`) are the topic's
        `_Route`, made once per topic; the message's are the decoder's."""
        route = self._routes.get(topic) or self._route(topic)
        try:
            msg = self._decoder.decode_of(payload, route.schemas)
            if msg["schema"] not in route.schemas:
                raise schemas.Rejected("wrong_schema", f"{msg['schema']} on a {route.kind[:32]} key")
            if route.unknown is not None:
                raise schemas.Rejected(route.unknown, topic[:120])
            if route.sender is not None and msg["header"]["robot"] != route.sender:
                raise schemas.Rejected("wrong_robot", topic[:120])
        except schemas.Rejected as exc:
            self.write(REJECTED_TOPIC, {"schema": schemas.REJECTED, "topic": topic[:200], "reason": exc.reason,
                                        "length": len(payload), "sha256": hashlib.sha256(payload).hexdigest(),
                                        "payload_base64": base64.b64encode(payload[:REJECTED_PREFIX]).decode()})
            return None
        self._log(topic, msg, route)
        return msg

    @property
    def records(self) -> int:
        return self._n

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self._failed is None:
                self._flush()
        except OSError as exc:
            self._failed = exc
        finally:
            try:
                self._mcap.close()  # the summary and footer (after a failure: what it can)
            except RuntimeError as exc:
                self._failed = self._failed or OSError(errno.EIO, str(exc))
            for channel in [*self._channels.values(), *self._derived_channels.values()]:
                channel.close()
        if self._failed is not None:
            log.error("%s: the trace could not be finished (%s); it is readable up to its last chunk",
                      self.path, self._failed.strerror or self._failed)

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
    truncated: bool = False  # set by `records`: the file ended without its footer (a killed writer)
    memory: list[tuple[str, bytes]] | None = None  # the JSON records as written (TraceWriter.kept): read instead of the file

    def records(self, wanted: Callable[[str, str], bool] | None = None) -> Iterator[tuple[str, dict]]:
        """(topic, message) for every valid record after the meta record; what was rejected at
        recording or fails validation now is counted in `self.rejected` and skipped. Once the
        iteration ends, `truncated` says whether the file ended early. wanted(topic, kind): only
        the records it accepts are decoded and given (the others are neither validated nor
        counted; what was rejected at recording always is). A team record (protocol/team.py) is
        given as the per-robot records it stands for (team.rows, in its order), each judged by
        `wanted` under its own topic and kind; one that fails validation, or does not fit the
        world (team_shape), is counted and gives none."""
        decoder = schemas.Decoder.for_world(self.world)
        self.rejected = decoder.counts
        mcap = self.memory is not None or _is_mcap(self.path)
        ending: dict = {}
        rows_wanted: dict[str, frozenset[str]] = {}  # [aux prefix +] team kind -> the row topics `wanted` takes
        for topic, payload in (self.memory if self.memory is not None else raw_records(self.path, ending)):
            if topic == META_TOPIC:
                continue
            try:
                if topic == REJECTED_TOPIC and mcap:
                    msg = _from_json(payload)
                    decoder.counts[msg.get("reason", "malformed")] += 1
                    continue
                kind = keys.kind(topic)[0]
                is_team = kind in team.TEAM_KINDS
                if is_team:  # its rows' keys keep a delivery's aux/<dest>/
                    prefix = topic[:topic.index("team/")]
                if is_team and wanted is not None:
                    taken = rows_wanted.get(prefix + kind)
                    if taken is None:
                        taken = rows_wanted[prefix + kind] = self._rows_wanted(kind, prefix, wanted)
                    if not taken:
                        continue
                elif wanted is not None and not wanted(topic, kind):
                    continue
                if not mcap:
                    msg = schemas.check_kind(kind, decoder.decode(payload))
                else:
                    msg = schemas.check_kind(kind, decoder.check(_from_json(payload)))
                if not is_team:
                    yield topic, msg
                    continue
                for row_topic, row in team.rows(kind, msg, self.world.ids):  # Rejected team_shape: none given
                    row_topic = prefix + row_topic
                    if wanted is None or row_topic in taken:
                        yield row_topic, row
            except schemas.Rejected as exc:
                decoder.reject(exc, f"{self.path}:{topic}")
            except ValueError:
                decoder.counts["malformed"] += 1
        self.truncated = bool(ending.get("truncated"))

    def _rows_wanted(self, kind: str, prefix: str, wanted: Callable[[str, str], bool]) -> frozenset[str]:
        """The topics of a team kind's possible rows (team.rows: every world robot's state,
        command or nominal key, after `prefix`) that wanted(topic, kind) takes, asked once per
        records() call and team kind: a team record none of whose rows could be wanted is not
        decoded."""
        row_kind, key_of = team.ROWS[kind]
        return frozenset(t for t in (prefix + key_of(r) for r in self.world.ids) if wanted(t, row_kind))



def _is_mcap(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC


def raw_records(path: str | Path, ending: dict | None = None) -> Iterator[tuple[str, bytes]]:
    """(topic, data) in file order: JSON for MCAP traces, msgpack payloads for legacy ones.
    MCAP is streamed record by record (no footer needed): a file that ends early, or in a
    damaged record, ends the iteration with a warning and ending["truncated"] = True."""
    path = Path(path)
    ending = {} if ending is None else ending
    ending["truncated"] = False
    if _is_mcap(path):
        channels: dict[int, str] = {}
        complete = False
        with open(path, "rb") as f:
            try:
                for record in StreamReader(f, record_size_limit=64 * 1024 * 1024).records:
                    if isinstance(record, Channel):
                        if record.message_encoding == "json":  # not the derived (scene) channels
                            channels[record.id] = record.topic.lstrip("/")
                    elif isinstance(record, Message):
                        topic = channels.get(record.channel_id)
                        if topic is not None:
                            yield topic, record.data
                    elif isinstance(record, Footer):
                        complete = True
            except Exception as exc:  # noqa: BLE001 - a cut or damaged file: mcap raises several types
                log.warning("%s: the trace ends in a damaged or cut record (%s); read up to there", path, exc)
        if not complete:
            ending["truncated"] = True
            log.warning("%s: the trace has no footer (its writer was killed or its disk filled): read up to its "
                        "last complete chunk", path)
        return
    with open(path, "rb") as f:
        unpacker = msgpack.Unpacker(f, raw=False, max_buffer_size=64 * 1024 * 1024)
        try:
            first = True
            for rec in unpacker:
                if isinstance(rec, list) and len(rec) == 2 and isinstance(rec[0], str) and isinstance(rec[1], bytes):
                    yield rec[0], rec[1]
                elif first:  # not a trace at all (a text file reads as msgpack integers): no warning per byte
                    return
                else:
                    log.warning("%s: skipping a malformed record", path)
                first = False
        except (msgpack.exceptions.ExtraData, ValueError) as exc:
            log.warning("%s: trace ends in a damaged record (%s); reading stopped there", path, exc)


class TraceError(DistreconError, ValueError):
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
