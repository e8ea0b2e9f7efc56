"""Traces: every message of a run, in order, in one file; metrics are computed from it.

`trace.msgpack` is a stream of msgpack arrays [topic, payload]: topic is the key relative to the
run (`robot/r1/state`, `coord/status`, ...) and payload the message exactly as it was encoded on
the wire (schemas.py). The first record is a TraceMeta holding the world file's text and the
run's overrides, so a trace is self-contained. A stream survives a crash of its writer: a reader
stops at the last complete record.
"""

from __future__ import annotations

import logging
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator

import msgpack

from distrecon import schemas
from distrecon.config import ENGINES, World, merge_faults, parse_world
from distrecon.policies import Policy

log = logging.getLogger(__name__)

TRACE_NAME = "trace.msgpack"
META_TOPIC = "meta"


def meta_message(world: World, world_text: str, policy: Policy, faults_text: str | None = None, **extra) -> dict:
    """The TraceMeta record for a run of `world` (already carrying its overrides and faults)."""
    meta = {"schema": schemas.TRACE_META, "header": schemas.header("runner", 0, 0.0),
            "world_text": world_text, "world_source": world.source,
            "overrides": {"policy": str(policy), "duration": world.duration, "seed": world.seed,
                          "engine": world.engine},
            "created": time.time(), **extra}
    if faults_text is not None:
        meta["faults_text"] = faults_text
    return meta


class TraceWriter:
    """Appends [topic, payload] records. Use as a context manager; flushes every `flush_every`."""

    def __init__(self, path: str | Path, flush_every: int = 256):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO = open(self.path, "wb")
        self._packer = msgpack.Packer(use_bin_type=True)
        self._n = 0
        self._flush_every = flush_every

    def write_raw(self, topic: str, payload: bytes) -> None:
        self._f.write(self._packer.pack([topic, payload]))
        self._n += 1
        if self._n % self._flush_every == 0:
            self._f.flush()

    def write(self, topic: str, msg: dict) -> None:
        self.write_raw(topic, schemas.encode(msg))

    @property
    def records(self) -> int:
        return self._n

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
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
        """(topic, message) for every valid record after the meta record; invalid ones are
        counted in `self.rejected` and skipped."""
        decoder = schemas.Decoder(self.world.ids)
        self.rejected = decoder.counts
        for topic, payload in _raw_records(self.path):
            if topic == META_TOPIC:
                continue
            try:
                yield topic, decoder.decode(payload)
            except schemas.Rejected as exc:
                decoder.reject(exc, f"{self.path}:{topic}")


def _raw_records(path: Path) -> Iterator[tuple[str, bytes]]:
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


def open_trace(path: str | Path) -> Trace:
    """Open a trace file (or a run directory holding trace.msgpack)."""
    path = Path(path)
    if path.is_dir():
        path = path / TRACE_NAME
    if not path.exists():
        raise TraceError(f"{path}: no such trace")
    first = next(_raw_records(path), None)
    if first is None or first[0] != META_TOPIC:
        raise TraceError(f"{path}: not a distrecon trace (no meta record first)")
    try:
        meta = schemas.Decoder(()).decode(first[1], expect=schemas.TRACE_META)
    except schemas.Rejected as exc:
        raise TraceError(f"{path}: bad meta record ({exc})") from None
    data = tomllib.loads(meta["world_text"])
    if isinstance(meta.get("faults_text"), str):
        data = merge_faults(data, tomllib.loads(meta["faults_text"]), f"{path} (faults)")
    world = parse_world(data, source=meta["world_source"], check_assets=False)
    ov = meta["overrides"]
    policy = Policy.parse(ov.get("policy", str(world.reconnection.policy)))
    world = world.with_overrides(policy=policy, duration=ov.get("duration"), seed=ov.get("seed"))
    if ov.get("engine") in ENGINES and ov["engine"] != world.engine:
        from dataclasses import replace

        world = replace(world, engine=ov["engine"])  # the model file need not be here to read a trace
    return Trace(path=path, meta=meta, world=world, policy=policy)
