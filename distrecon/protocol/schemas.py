"""Message schemas: the only place that encodes and decodes what crosses a process boundary.

Every message is a msgpack map with `schema` ("distrecon.<Name>/<major>") and a `header`
{robot, seq, stamp}: the sender's robot id (or a role such as "coordinator"), a per-publisher
sequence number and the stamp in seconds (simulation time in lockstep, the sender's clock in
realtime: the run's clock, t = wall clock - the run's epoch, which RunStart and the recorder
serve). SI units, world frame, yaw in rad. Optional fields are validated when present.

    RobotState/1   pose [x, y, yaw], twist [vx, vy, yaw rate]           world -> all
                   optional applied [tick, since]: the command in force
                   (its tick, -1 for none: stopped) and when it began to act
    Nominal/1      u [ux, uy] control-point velocity, target [x, y]     agent -> coordinator
    Command/1      mode, v: (vx, vy) for single integrators,             coordinator -> world
                   (v, omega) for unicycles; tick; optional valid_until:
                   the run time after which it must not act (s)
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


def robot_state(robot: str, seq: int, stamp: float, pose, twist, applied=None) -> dict:
    """applied: (tick of the command in force or -1, run time it began to act), or None."""
    msg = {"schema": ROBOT_STATE, "header": header(robot, seq, stamp),
           "pose": _floats(pose, 3), "twist": _floats(twist, 3)}
    if applied is not None:
        msg["applied"] = [int(applied[0]), float(applied[1])]
    return msg


def nominal(robot: str, seq: int, stamp: float, u, target) -> dict:
    return {"schema": NOMINAL, "header": header(robot, seq, stamp),
            "u": _floats(u, 2), "target": _floats(target, 2)}


def command(robot: str, seq: int, stamp: float, mode: str, v, tick: int, valid_until: float | None = None) -> dict:
    msg = {"schema": COMMAND, "header": header(robot, seq, stamp), "mode": mode, "v": _floats(v, 2), "tick": int(tick)}
    if valid_until is not None:
        msg["valid_until"] = float(valid_until)
    return msg


def run_start(seq: int, epoch: float, ticks: int, dt: float) -> dict:
    """The world's first word in realtime: the run's t = 0 on the wall clock (UNIX s)."""
    return {"schema": RUN_START, "header": header("world", seq, 0.0), "epoch": float(epoch), "ticks": int(ticks),
            "dt": float(dt)}


def node_status(sender: str, node: str, seq: int, stamp: float, counters: dict, final: bool = False) -> dict:
    return {"schema": NODE_STATUS, "header": header(sender, seq, stamp), "node": node,
            "counters": {str(k): (float(v) if isinstance(v, float) else int(v)) for k, v in counters.items()},
            "final": bool(final)}


def run_end(seq: int, stamp: float, ticks: int, reason: str = "duration") -> dict:
    return {"schema": RUN_END, "header": header("world", seq, stamp), "ticks": int(ticks), "reason": reason}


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


def _vec(n: int) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, list) and len(v) == n and all(_is_num(x) for x in v)


def _matrix(width: int) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, list) and all(_vec(width)(row) for row in v)


_FIELDS: dict[str, dict[str, Callable[[Any], bool]]] = {
    ROBOT_STATE: {"pose": _vec(3), "twist": _vec(3)},
    NOMINAL: {"u": _vec(2), "target": _vec(2)},
    COMMAND: {"mode": lambda v: v in ("single_integrator", "unicycle"), "v": _vec(2),
              "tick": lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0},
    COORD_STATUS: {"tick": lambda v: isinstance(v, int) and v >= 0, "policy": lambda v: isinstance(v, str),
                   "u_nom": _matrix(2), "u": _matrix(2), "qp": lambda v: isinstance(v, dict),
                   "edges": lambda v: isinstance(v, list), "events": lambda v: isinstance(v, list),
                   "window": lambda v: v is None or isinstance(v, dict)},
    TRACE_META: {"world_text": lambda v: isinstance(v, str), "world_source": lambda v: isinstance(v, str),
                 "overrides": lambda v: isinstance(v, dict)},
    NODE_STATUS: {"node": lambda v: isinstance(v, str),
                  "counters": lambda v: isinstance(v, dict) and all(isinstance(k, str) and _is_num(x)
                                                                    for k, x in v.items()),
                  "final": lambda v: isinstance(v, bool)},
    RUN_END: {"ticks": lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
              "reason": lambda v: isinstance(v, str)},
    BEACON: {"counts": lambda v: isinstance(v, list) and all(_is_int(x) and x >= 0 for x in v)},
    BUNDLE: {"peer": lambda v: isinstance(v, str),
             "items": lambda v: isinstance(v, list) and all(
                 isinstance(it, list) and len(it) == 3 and _is_int(it[0]) and _is_int(it[1]) and it[0] >= 0
                 and it[1] >= 0 and _is_num(it[2]) for it in v),
             "size": lambda v: _is_int(v) and v >= 0},
    EXCHANGE: {"peers": lambda v: isinstance(v, list) and all(
        isinstance(p, dict) and isinstance(p.get("peer"), str) and isinstance(p.get("in_sync"), bool) for p in v)},
    INVENTORY: {"counts": lambda v: isinstance(v, list) and all(_is_int(x) and x >= 0 for x in v),
                "newest": lambda v: isinstance(v, list) and all(_is_num(x) for x in v)},
    CHANNEL_TICK: {"tick": lambda v: _is_int(v) and v >= 0, "direction": lambda v: v in ("up", "down"),
                   "delivered": lambda v: _is_int(v) and v >= 0, "dropped": lambda v: _is_int(v) and v >= 0},
    RUN_START: {"epoch": lambda v: _is_num(v) and v > 0, "ticks": lambda v: _is_int(v) and v >= 0,
                "dt": lambda v: _is_num(v) and v > 0},
}
# fields that may be absent (older senders, bridges); validated when present
_OPTIONAL: dict[str, dict[str, Callable[[Any], bool]]] = {
    ROBOT_STATE: {"applied": lambda v: isinstance(v, list) and len(v) == 2 and _is_int(v[0]) and v[0] >= -1
                  and _is_num(v[1])},
    COMMAND: {"valid_until": _is_num},
}


class Decoder:
    """Decodes and validates messages for one world's robots, counting rejections by reason."""

    def __init__(self, robot_ids, *, max_payload: int = MAX_PAYLOAD, log_every: float = 5.0):
        self.robot_ids = frozenset(robot_ids)
        self.max_payload = max_payload
        self.counts: Counter[str] = Counter()
        self._log_every = log_every
        self._last_log = -math.inf

    def decode(self, raw: bytes, expect: str | None = None) -> dict:
        """Decode raw bytes into a validated message dict; raises Rejected."""
        if len(raw) > self.max_payload:
            raise Rejected("oversized", f"{len(raw)} bytes > {self.max_payload}")
        try:
            msg = msgpack.unpackb(raw, raw=False, strict_map_key=True)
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
        if schema not in _FIELDS:
            known = {s.partition("/")[0] for s in _FIELDS}
            raise Rejected("wrong_version" if name in known else "wrong_schema", schema)
        if expect is not None and schema != expect:
            raise Rejected("wrong_schema", f"{schema}, expected {expect}")
        hdr = msg.get("header")
        if not (isinstance(hdr, dict) and isinstance(hdr.get("robot"), str)
                and isinstance(hdr.get("seq"), int) and not isinstance(hdr.get("seq"), bool)
                and _is_num(hdr.get("stamp"))):
            raise Rejected("bad_header", repr(hdr)[:80])
        if schema != TRACE_META and hdr["robot"] not in self.robot_ids and hdr["robot"] not in ROLES:
            raise Rejected("unknown_robot", hdr["robot"])
        for key, ok in _FIELDS[schema].items():
            if key not in msg:
                raise Rejected("missing_field", f"{schema}.{key}")
            if not ok(msg[key]):
                raise Rejected("bad_field", f"{schema}.{key}")
        for key, ok in _OPTIONAL.get(schema, {}).items():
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
                        f" on {source}" if source else "", exc, dict(self.counts))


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
                                                                "stopped) and the run time it began to act, s")},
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
                                     "overrides": {"type": "object"}, "faults_text": {"type": "string"}},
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
