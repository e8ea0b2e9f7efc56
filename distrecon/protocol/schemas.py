"""Message schemas: the only place that encodes and decodes what crosses a process boundary.

Every message is a msgpack map with `schema` ("distrecon.<Name>/<major>") and a `header`
{robot, seq, stamp}: the sender's robot id (or a role such as "coordinator"), a per-publisher
sequence number and the stamp in seconds (simulation time in lockstep, the sender's clock in
realtime: the run's clock, t = wall clock - the run's epoch, which RunStart and the recorder
serve). SI units, world frame, yaw in rad. Optional fields are validated when present.

    RobotState/1   pose [x, y, yaw], twist [vx, vy, yaw rate]           world -> all
                   optional applied [tick, since]: the command in force
                   (its tick, -1 for none: stopped) and when it began to act;
                   heard [tick, at]: the newest command that arrived (accepted
                   or not) and when
    Nominal/1      u [ux, uy] control-point velocity, target [x, y]     agent -> coordinator
    Command/1      mode, v: (vx, vy) for single integrators,             coordinator -> world
                   (v, omega) for unicycles; tick; optional valid_until:
                   the run time after which it must not act (s), and instance:
                   the run's epoch it belongs to (a world of another refuses it)
    RunStart/1     epoch: the wall-clock time (UNIX s) of the run's t = 0  world (realtime)
    CoordStatus/1  the tick's decisions: u_nom, u, QP stats, edges, events
    NodeStatus/1   a process's counters (rejections by reason, watchdog stops, ...)
    RunEnd/1       the world's last word: the run is over after `ticks` ticks
    Beacon/1       an agent's holdings, one count per origin robot (mesh)
    Bundle/1       data items [origin, seq, created] for one peer, and their size in bytes (mesh)
    Exchange/1     an agent's contacts: per peer, whether the pair is in sync (auxiliary layer)
    Inventory/1    an agent's holdings and the creation time of the newest item per origin
    ChannelTick/1  the channel has delivered everything due in a lockstep tick, one direction
    TraceMeta/1    the first record of a trace: the world file and the run's overrides

`Decoder.decode` rejects a wrong schema or major version, wrong types, non-finite numbers,
unknown robot ids and oversized payloads by raising `Rejected(reason)`; the caller counts the
reason and carries on (see `Decoder.counts`).
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable

import msgpack

from distrecon.protocol.processes import ROLES

log = logging.getLogger(__name__)

MAX_PAYLOAD = 4 * 1024 * 1024  # bytes; a CoordStatus for 1000 robots is ~100 kB

ROBOT_STATE = "distrecon.RobotState/1"
NOMINAL = "distrecon.Nominal/1"
COMMAND = "distrecon.Command/1"
COORD_STATUS = "distrecon.CoordStatus/1"
TRACE_META = "distrecon.TraceMeta/1"
NODE_STATUS = "distrecon.NodeStatus/1"
RUN_END = "distrecon.RunEnd/1"
BEACON = "distrecon.Beacon/1"
BUNDLE = "distrecon.Bundle/1"
EXCHANGE = "distrecon.Exchange/1"
INVENTORY = "distrecon.Inventory/1"
CHANNEL_TICK = "distrecon.ChannelTick/1"
RUN_START = "distrecon.RunStart/1"


class Rejected(ValueError):
    """A message that a decoder refused. `reason` is a short label for counting."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def header(robot: str, seq: int, stamp: float) -> dict:
    return {"robot": robot, "seq": int(seq), "stamp": float(stamp)}


def _floats(values, n: int | None = None) -> list[float]:
    out = [float(v) for v in values]
    if n is not None and len(out) != n:
        raise ValueError(f"expected {n} numbers, got {len(out)}")
    return out


def robot_state(robot: str, seq: int, stamp: float, pose, twist, applied=None, heard=None) -> dict:
    """applied: (tick of the command in force or -1, run time it began to act); heard: (tick of
    the newest command that arrived, accepted or not, or -1, run time it arrived); or None."""
    msg = {"schema": ROBOT_STATE, "header": header(robot, seq, stamp),
           "pose": _floats(pose, 3), "twist": _floats(twist, 3)}
    if applied is not None:
        msg["applied"] = [int(applied[0]), float(applied[1])]
    if heard is not None:
        msg["heard"] = [int(heard[0]), float(heard[1])]
    return msg


def nominal(robot: str, seq: int, stamp: float, u, target) -> dict:
    return {"schema": NOMINAL, "header": header(robot, seq, stamp),
            "u": _floats(u, 2), "target": _floats(target, 2)}


def command(robot: str, seq: int, stamp: float, mode: str, v, tick: int, valid_until: float | None = None,
            instance: float | None = None) -> dict:
    """instance: the run instance it belongs to (the run's epoch, UNIX s): a world serving another
    instance of the same run id refuses it."""
    msg = {"schema": COMMAND, "header": header(robot, seq, stamp), "mode": mode, "v": _floats(v, 2), "tick": int(tick)}
    if valid_until is not None:
        msg["valid_until"] = float(valid_until)
    if instance is not None:
        msg["instance"] = float(instance)
    return msg


def run_start(seq: int, epoch: float, ticks: int, dt: float) -> dict:
    """The world's first word in realtime: the run's t = 0 on the wall clock (UNIX s)."""
    return {"schema": RUN_START, "header": header("world", seq, 0.0), "epoch": float(epoch), "ticks": int(ticks),
            "dt": float(dt)}


def node_status(sender: str, node: str, seq: int, stamp: float, counters: dict, final: bool = False) -> dict:
    return {"schema": NODE_STATUS, "header": header(sender, seq, stamp), "node": node,
            "counters": {str(k): (float(v) if isinstance(v, float) else int(v)) for k, v in counters.items()},
            "final": bool(final)}


def run_end(seq: int, stamp: float, ticks: int, reason: str = "duration", sender: str = "world") -> dict:
    """The run's end, from its owner (processes.RUN_OWNERS: the world, or the recorder)."""
    return {"schema": RUN_END, "header": header(sender, seq, stamp), "ticks": int(ticks), "reason": reason}


def beacon(robot: str, seq: int, stamp: float, counts) -> dict:
    return {"schema": BEACON, "header": header(robot, seq, stamp), "counts": [int(c) for c in counts]}


def bundle(robot: str, seq: int, stamp: float, peer: str, items, size: int) -> dict:
    return {"schema": BUNDLE, "header": header(robot, seq, stamp), "peer": peer,
            "items": [[int(o), int(q), float(c)] for o, q, c in items], "size": int(size)}


def exchange(robot: str, seq: int, stamp: float, in_sync: dict[str, bool]) -> dict:
    return {"schema": EXCHANGE, "header": header(robot, seq, stamp),
            "peers": [{"peer": p, "in_sync": bool(v)} for p, v in sorted(in_sync.items())]}


def inventory(robot: str, seq: int, stamp: float, counts, newest) -> dict:
    return {"schema": INVENTORY, "header": header(robot, seq, stamp), "counts": [int(c) for c in counts],
            "newest": [-1.0 if t is None else float(t) for t in newest]}


def channel_tick(seq: int, stamp: float, tick: int, direction: str, delivered: int, dropped: int) -> dict:
    return {"schema": CHANNEL_TICK, "header": header("channel", seq, stamp), "tick": int(tick),
            "direction": direction, "delivered": int(delivered), "dropped": int(dropped)}


def _finite_or_none(x: float):
    return float(x) if math.isfinite(x) else None


def coord_status(seq: int, stamp: float, tick: int, policy: str, window, u_nom, step, ids,
                 stale=(), missing_nominal=(), prediction: dict | None = None) -> dict:
    """The coordinator's record of one tick. `step` is a controller.ControlStep, `window` a
    scheduler.WindowInfo or None, ids the robot ids in world order (edges are named by id).
    prediction (realtime): {horizon_max, margin_max (s, m), slowed: ids, down_ms: per robot}."""

    def pair(e):
        return [ids[e[0]], ids[e[1]]]

    events = []
    for ev in step.events:
        ev = dict(ev)
        if "edge" in ev:
            ev["edge"] = pair(ev["edge"])
        events.append({k: (_finite_or_none(v) if isinstance(v, float) else v) for k, v in ev.items()})
    return {
        "schema": COORD_STATUS, "header": header("coordinator", seq, stamp), "tick": int(tick),
        "policy": policy,
        "window": None if window is None else {"index": window.index, "start": window.start,
                                               "t_max_trigger": window.t_max_trigger,
                                               "deadline": window.deadline},
        "u_nom": [_floats(r) for r in u_nom], "u": [_floats(r) for r in step.u],
        "qp": {"status": step.status, "fallback": bool(step.fallback), "solve_ms": float(step.solve_ms),
               "assemble_ms": float(step.assemble_ms), "rows": dict(step.rows),
               "slack_total": float(step.slack_total), "backend": step.backend,
               "recovery": dict(step.recovery), "recovering": [ids[i] for i in step.recovering],
               "fallback_robots": [ids[i] for i in step.fallback_robots], "clusters": int(step.clusters)},
        "edges": [{"edge": pair(e.edge), "state": e.state, "h": float(e.h),
                   "weight": _finite_or_none(e.weight), "slack": float(e.slack),
                   "hold_slack": float(e.hold_slack), "tau": e.tau, "tp": e.tp, "connected_at": e.connected_at}
                  for e in step.edges],
        "hold_edges": [pair(e) for e in step.hold_edges],
        "events": events,
        "stale": [ids[i] for i in stale],
        "missing_nominal": [ids[i] for i in missing_nominal],
        **({"prediction": prediction} if prediction is not None else {}),
    }


def encode(msg: dict) -> bytes:
    return msgpack.packb(msg, use_bin_type=True)


# --------------------------------------------------------------------------------------------
# Validation


def _is_num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


@dataclass(frozen=True)
class Limits:
    """What a decoder accepts beyond types: every number bounded to what is physically or
    protocol-wise meaningful, so that no accepted value can overflow an int64 array, make a
    float non-finite downstream, or cost more than its share of a tick. `for_world` gives a
    world's; the defaults are for tools that read messages of any world.

    n_robots: the length of per-robot lists (None: any up to max_list). max_seq: sequence
    numbers and ticks. max_time: |stamp| and times inside messages, s. max_position: |x|, |y|,
    m. max_speed: |velocities| in states, nominals and commands, m/s or rad/s. max_count:
    data item counts and indices. max_list: list lengths. max_text: string lengths.
    """

    n_robots: int | None = None
    max_seq: int = 2**31 - 1
    max_time: float = 1.0e7
    max_position: float = 1.0e6
    max_speed: float = 1.0e3
    max_count: int = 2**31 - 1
    max_list: int = 100_000
    max_text: int = 4096
    max_counters: int = 10_000

    @classmethod
    def for_world(cls, world) -> "Limits":
        """Bounds for `world` (a world.model.World): a run's ticks, time, arena and robots, each
        with generous headroom (a resumed world, a bridge's clock, a robot off course)."""
        a = world.arena
        extent = max(abs(a.x[0]), abs(a.x[1]), abs(a.y[0]), abs(a.y[1]), a.diagonal)
        items = int(world.duration / world.data.item_period) + 10
        return cls(n_robots=world.n, max_seq=max(10 * world.ticks, 10**6), max_time=max(10.0 * world.duration, 1e5),
                   max_position=100.0 * extent + 100.0, max_speed=100.0 * max(r.speed_limit for r in world.robots) + 100.0,
                   max_count=items, max_list=max(100 * world.n, 10_000),
                   max_counters=max(10_000, 8 * world.n * world.n))  # the channel counts per mesh pair


def _fields(lim: Limits) -> dict[str, dict[str, Callable[[Any], bool]]]:
    """The validators of every schema's required fields, bounded by `lim`."""

    def num(bound: float) -> Callable[[Any], bool]:
        return lambda v: _is_num(v) and abs(v) <= bound

    def vec(*bounds: float) -> Callable[[Any], bool]:
        return lambda v: isinstance(v, list) and len(v) == len(bounds) and all(
            _is_num(x) and abs(x) <= b for x, b in zip(v, bounds))

    def count(v) -> bool:
        return _is_int(v) and 0 <= v <= lim.max_count

    def seq(v) -> bool:
        return _is_int(v) and 0 <= v <= lim.max_seq

    def text(v) -> bool:
        return isinstance(v, str) and len(v) <= lim.max_text

    def per_robot(item) -> Callable[[Any], bool]:
        return lambda v: isinstance(v, list) and (len(v) == lim.n_robots if lim.n_robots is not None
                                                  else len(v) <= lim.max_list) and all(item(x) for x in v)

    def bounded_list(item, n: int | None = None) -> Callable[[Any], bool]:
        return lambda v: isinstance(v, list) and len(v) <= (n or lim.max_list) and all(item(x) for x in v)

    pos, t, v = lim.max_position, lim.max_time, lim.max_speed
    pose = vec(pos, pos, 1e6)
    velocity = vec(v, v, v)
    u2 = vec(v, v)

    def qp(q) -> bool:
        return (isinstance(q, dict) and isinstance(q.get("status"), str) and len(q["status"]) <= 64
                and isinstance(q.get("fallback"), bool) and _is_num(q.get("solve_ms")) and q["solve_ms"] >= 0
                and all(_is_num(q.get(k, 0.0)) for k in ("assemble_ms", "slack_total"))
                and all(isinstance(q.get(k, {}), dict) for k in ("rows", "recovery")))

    def edge(e) -> bool:
        return (isinstance(e, dict) and isinstance(e.get("edge"), list) and len(e["edge"]) == 2
                and all(text(x) for x in e["edge"]) and text(e.get("state")) and _is_num(e.get("h"))
                and all(e.get(k) is None or _is_num(e.get(k)) for k in ("weight", "tau", "tp", "connected_at"))
                and all(_is_num(e.get(k, 0.0)) for k in ("slack", "hold_slack")))

    def event(ev) -> bool:
        return isinstance(ev, dict) and text(ev.get("kind")) and len(ev) <= 32

    def window(w) -> bool:
        return w is None or (isinstance(w, dict) and _is_int(w.get("index")) and 0 <= w["index"] <= lim.max_seq
                             and all(_is_num(w.get(k)) and abs(w[k]) <= t for k in ("start", "deadline"))
                             and (w.get("t_max_trigger") is None or _is_num(w["t_max_trigger"])))

    return {
        ROBOT_STATE: {"pose": pose, "twist": velocity},
        NOMINAL: {"u": u2, "target": vec(pos, pos)},
        COMMAND: {"mode": lambda m: m in ("single_integrator", "unicycle"), "v": u2, "tick": seq},
        COORD_STATUS: {"tick": seq, "policy": text, "u_nom": per_robot(u2), "u": per_robot(u2), "qp": qp,
                       "edges": bounded_list(edge), "events": bounded_list(event), "window": window},
        TRACE_META: {"world_text": lambda x: isinstance(x, str) and len(x) <= 16 * 1024 * 1024,
                     "world_source": text, "overrides": lambda x: isinstance(x, dict) and len(x) <= 1000},
        NODE_STATUS: {"node": lambda x: text(x) and len(x) <= 200,
                      "counters": lambda c: isinstance(c, dict) and len(c) <= lim.max_counters and all(
                          isinstance(k, str) and len(k) <= 200 and _is_num(x) and abs(x) <= 1e15 for k, x in c.items()),
                      "final": lambda x: isinstance(x, bool)},
        RUN_END: {"ticks": seq, "reason": lambda x: text(x) and len(x) <= 64},
        BEACON: {"counts": per_robot(count)},
        BUNDLE: {"peer": lambda x: text(x) and len(x) <= 64,
                 "items": bounded_list(lambda it: isinstance(it, list) and len(it) == 3 and _is_int(it[0])
                                       and 0 <= it[0] < (lim.n_robots or lim.max_list) and count(it[1])
                                       and _is_num(it[2]) and abs(it[2]) <= t),
                 "size": lambda x: _is_int(x) and 0 <= x <= MAX_PAYLOAD * 1024},
        EXCHANGE: {"peers": bounded_list(lambda p: isinstance(p, dict) and isinstance(p.get("peer"), str)
                                         and len(p["peer"]) <= 64 and isinstance(p.get("in_sync"), bool),
                                         lim.n_robots)},
        INVENTORY: {"counts": per_robot(count), "newest": per_robot(lambda x: _is_num(x) and abs(x) <= t)},
        CHANNEL_TICK: {"tick": seq, "direction": lambda x: x in ("up", "down"),
                       "delivered": lambda x: _is_int(x) and 0 <= x <= 2**40,
                       "dropped": lambda x: _is_int(x) and 0 <= x <= 2**40},
        RUN_START: {"epoch": lambda x: _is_num(x) and 1e9 < x < 1e10, "ticks": seq,
                    "dt": lambda x: _is_num(x) and 0 < x <= 60.0},
    }


def _optional(lim: Limits) -> dict[str, dict[str, Callable[[Any], bool]]]:
    """Fields that may be absent (older senders, bridges); validated when present."""
    return {
        ROBOT_STATE: {key: (lambda v: isinstance(v, list) and len(v) == 2 and _is_int(v[0])
                            and -1 <= v[0] <= lim.max_seq and _is_num(v[1]) and abs(v[1]) <= lim.max_time)
                      for key in ("applied", "heard")},
        COMMAND: {"valid_until": lambda v: _is_num(v) and abs(v) <= lim.max_time,
                  "instance": lambda v: _is_num(v) and 0 < v < 1e10},
        TRACE_META: {"versions": lambda v: isinstance(v, dict) and len(v) <= 64 and all(
            isinstance(k, str) and isinstance(x, str) and len(k) <= 64 and len(x) <= 200 for k, x in v.items())},
    }


SCHEMAS = tuple(_fields(Limits()))
# the schema every kind of key carries (protocol.keys.kind); mesh deliveries carry either of two
SCHEMA_OF_KIND = {"state": (ROBOT_STATE,), "cmd": (COMMAND,), "nominal": (NOMINAL,), "status": (COORD_STATUS,),
                  "end": (RUN_END,), "start": (RUN_START,), "node_status": (NODE_STATUS,), "exchange": (EXCHANGE,),
                  "inventory": (INVENTORY,), "beacon": (BEACON,), "bundle": (BUNDLE,), "mesh": (BEACON, BUNDLE),
                  "tick": (CHANNEL_TICK,)}


def check_kind(kind: str, msg: dict) -> dict:
    """msg, if its schema is one the kind of key it came on carries (Rejected wrong_schema else;
    a key of no known kind carries nothing)."""
    if msg["schema"] not in SCHEMA_OF_KIND.get(kind, ()):
        raise Rejected("wrong_schema", f"{msg['schema']} on a {kind[:32]} key")
    return msg


class Decoder:
    """Decodes and validates messages for one world's robots, counting rejections by reason.
    limits: the bounds every accepted number keeps (Limits.for_world(world) in the processes)."""

    def __init__(self, robot_ids, *, limits: Limits | None = None, max_payload: int = MAX_PAYLOAD,
                 log_every: float = 5.0):
        self.robot_ids = frozenset(robot_ids)
        self.limits = limits or Limits()
        self._fields, self._optional = _fields(self.limits), _optional(self.limits)
        self.max_payload = max_payload
        self.counts: Counter[str] = Counter()
        self._log_every = log_every
        self._last_log = -math.inf

    @classmethod
    def for_world(cls, world, **kwargs) -> "Decoder":
        return cls(world.ids, limits=Limits.for_world(world), **kwargs)

    def decode(self, raw: bytes, expect: str | None = None) -> dict:
        """Decode raw bytes into a validated message dict; raises Rejected."""
        if len(raw) > self.max_payload:
            raise Rejected("oversized", f"{len(raw)} bytes > {self.max_payload}")
        try:
            msg = msgpack.unpackb(raw, raw=False, strict_map_key=True, max_bin_len=self.max_payload,
                                  max_str_len=self.max_payload, max_array_len=10 * self.limits.max_list,
                                  max_map_len=10 * self.limits.max_list)
        except Exception as exc:  # msgpack raises several unrelated types for garbage input
            raise Rejected("malformed", type(exc).__name__) from None
        return self.check(msg, expect)

    def check(self, msg: Any, expect: str | None = None) -> dict:
        if not isinstance(msg, dict):
            raise Rejected("malformed", "not a map")
        schema = msg.get("schema")
        if not isinstance(schema, str):
            raise Rejected("wrong_schema", "no schema name")
        name, _, major = schema.partition("/")
        if schema not in self._fields:
            known = {s.partition("/")[0] for s in self._fields}
            raise Rejected("wrong_version" if name in known else "wrong_schema", schema[:80])
        if expect is not None and schema != expect:
            raise Rejected("wrong_schema", f"{schema}, expected {expect}")
        hdr = msg.get("header")
        lim = self.limits
        if not (isinstance(hdr, dict) and isinstance(hdr.get("robot"), str) and len(hdr["robot"]) <= 64
                and _is_int(hdr.get("seq")) and 0 <= hdr["seq"] <= lim.max_seq
                and _is_num(hdr.get("stamp")) and abs(hdr["stamp"]) <= lim.max_time):
            raise Rejected("bad_header", repr(hdr)[:80])
        if schema != TRACE_META and hdr["robot"] not in self.robot_ids and hdr["robot"] not in ROLES:
            raise Rejected("unknown_robot", hdr["robot"])
        for key, ok in self._fields[schema].items():
            if key not in msg:
                raise Rejected("missing_field", f"{schema}.{key}")
            if not ok(msg[key]):
                raise Rejected("bad_field", f"{schema}.{key}")
        for key, ok in self._optional.get(schema, {}).items():
            if key in msg and not ok(msg[key]):
                raise Rejected("bad_field", f"{schema}.{key}")
        return msg

    def reject(self, exc: Rejected, source: str = "") -> None:
        """Count a rejection and log it, at most once every `log_every` seconds."""
        self.counts[exc.reason] += 1
        now = time.monotonic()
        if now - self._last_log >= self._log_every:
            self._last_log = now
            log.warning("rejected message%s: %s (rejections so far: %s)",
                        f" on {source[:120]}" if source else "", exc, dict(self.counts))


# --------------------------------------------------------------------------------------------
# JSON schemas, declared in traces (MCAP, jsonschema encoding) so that tools such as Foxglove
# can show every field. They describe the same messages as the validators above.

def _num_array(n: int | None = None, description: str = "") -> dict:
    a = {"type": "array", "items": {"type": "number"}}
    if n is not None:
        a.update(minItems=n, maxItems=n)
    if description:
        a["description"] = description
    return a


_HEADER = {"type": "object", "required": ["robot", "seq", "stamp"], "properties": {
    "robot": {"type": "string", "description": "sender: a robot id or a role"},
    "seq": {"type": "integer", "minimum": 0},
    "stamp": {"type": "number", "description": "s: simulation time in lockstep, the sender's clock in realtime"}}}


def _schema(name: str, properties: dict, required: list[str]) -> dict:
    props = {"schema": {"const": name}, "header": _HEADER, **properties}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": name, "type": "object",
            "required": ["schema", "header", *required], "properties": props}


JSON_SCHEMAS: dict[str, dict] = {
    ROBOT_STATE: _schema(ROBOT_STATE, {"pose": _num_array(3, "x m, y m, yaw rad (world frame)"),
                                       "twist": _num_array(3, "vx m/s, vy m/s, yaw rate rad/s (world frame)"),
                                       "applied": _num_array(2, "the command in force: its tick (-1: none, "
                                                                "stopped) and the run time it began to act, s"),
                                       "heard": _num_array(2, "the newest command that arrived, accepted or not: "
                                                              "its tick (-1: none) and the run time it arrived, s")},
                         ["pose", "twist"]),
    NOMINAL: _schema(NOMINAL, {"u": _num_array(2, "control-point velocity, m/s"), "target": _num_array(2, "m")},
                     ["u", "target"]),
    COMMAND: _schema(COMMAND, {"mode": {"enum": ["single_integrator", "unicycle"]},
                               "v": _num_array(2, "(vx, vy) m/s or (v m/s, omega rad/s)"),
                               "tick": {"type": "integer", "minimum": 0},
                               "valid_until": {"type": "number", "description": "run time s after which it must "
                                                                                "not act"}},
                        ["mode", "v", "tick"]),
    COORD_STATUS: _schema(COORD_STATUS, {
        "tick": {"type": "integer"}, "policy": {"type": "string"},
        "window": {"type": ["object", "null"]},
        "u_nom": {"type": "array", "items": _num_array(2)}, "u": {"type": "array", "items": _num_array(2)},
        "qp": {"type": "object", "properties": {"status": {"type": "string"}, "fallback": {"type": "boolean"},
                                                "solve_ms": {"type": "number"}, "assemble_ms": {"type": "number"},
                                                "slack_total": {"type": "number"}}},
        "edges": {"type": "array", "items": {"type": "object"}},
        "events": {"type": "array", "items": {"type": "object"}},
        "stale": {"type": "array", "items": {"type": "string"}},
        "missing_nominal": {"type": "array", "items": {"type": "string"}}},
        ["tick", "policy", "u_nom", "u", "qp", "edges", "events", "window"]),
    TRACE_META: _schema(TRACE_META, {"world_text": {"type": "string"}, "world_source": {"type": "string"},
                                     "overrides": {"type": "object"}, "faults_text": {"type": "string"},
                                     "versions": {"type": "object", "additionalProperties": {"type": "string"},
                                                  "description": "distrecon, python and library versions, "
                                                                 "git revision (protocol.provenance)"}},
                        ["world_text", "world_source", "overrides"]),
    NODE_STATUS: _schema(NODE_STATUS, {"node": {"type": "string"},
                                       "counters": {"type": "object", "additionalProperties": {"type": "number"}},
                                       "final": {"type": "boolean"}}, ["node", "counters", "final"]),
    RUN_END: _schema(RUN_END, {"ticks": {"type": "integer", "minimum": 0}, "reason": {"type": "string"}},
                     ["ticks", "reason"]),
    BEACON: _schema(BEACON, {"counts": {"type": "array", "items": {"type": "integer", "minimum": 0}}}, ["counts"]),
    BUNDLE: _schema(BUNDLE, {"peer": {"type": "string"},
                             "items": {"type": "array", "items": {"type": "array", "minItems": 3, "maxItems": 3}},
                             "size": {"type": "integer", "minimum": 0}}, ["peer", "items", "size"]),
    EXCHANGE: _schema(EXCHANGE, {"peers": {"type": "array", "items": {
        "type": "object", "required": ["peer", "in_sync"],
        "properties": {"peer": {"type": "string"}, "in_sync": {"type": "boolean"}}}}}, ["peers"]),
    INVENTORY: _schema(INVENTORY, {"counts": {"type": "array", "items": {"type": "integer", "minimum": 0}},
                                   "newest": _num_array(None, "s; -1 where none")}, ["counts", "newest"]),
    CHANNEL_TICK: _schema(CHANNEL_TICK, {"tick": {"type": "integer", "minimum": 0},
                                         "direction": {"enum": ["up", "down"]},
                                         "delivered": {"type": "integer", "minimum": 0},
                                         "dropped": {"type": "integer", "minimum": 0}},
                          ["tick", "direction", "delivered", "dropped"]),
    RUN_START: _schema(RUN_START, {"epoch": {"type": "number", "description": "UNIX s of the run's t = 0"},
                                   "ticks": {"type": "integer", "minimum": 0}, "dt": {"type": "number"}},
                       ["epoch", "ticks", "dt"]),
}
REJECTED = "distrecon.Rejected/1"
JSON_SCHEMAS[REJECTED] = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": REJECTED,
                          "type": "object", "required": ["topic", "reason", "payload_base64"],
                          "properties": {"topic": {"type": "string"}, "reason": {"type": "string"},
                                         "length": {"type": "integer", "description": "bytes of the payload"},
                                         "sha256": {"type": "string", "description": "of the whole payload"},
                                         "payload_base64": {"type": "string",
                                                            "description": "its first bytes (at most 256)"}}}
