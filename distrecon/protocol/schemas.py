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
    Batch/1        items [[key, payload], ...]: messages the channel delivers at one   channel -> all
                   instant, each as it would have been published alone (simulated
                   runs under `up` only: see `encode_batch`)

`Decoder.decode` rejects a wrong schema or major version, wrong types, non-finite numbers,
unknown robot ids and oversized payloads by raising `Rejected(reason)`; the caller counts the
reason and carries on (see `Decoder.counts`). Each schema is a msgspec Struct (`_structs`):
types and bounds are checked in C, and the message is returned as it came (a dict). Encoding
is msgspec's, plain msgpack: a sender needs no msgspec.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections import Counter
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Optional

import msgspec
from msgspec import Meta, ValidationError, defstruct

from distrecon.protocol.processes import ROLES

log = logging.getLogger(__name__)

MAX_PAYLOAD = 4 * 1024 * 1024  # bytes; a CoordStatus for 1000 robots is ~100 kB

ROBOT_STATE = "distrecon.RobotState/1"
NOMINAL = "distrecon.Nominal/1"
COMMAND = "distrecon.Command/1"
LOCAL_COMMAND = "distrecon.LocalCommand/1"
PLAN = "distrecon.Plan/1"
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
BATCH = "distrecon.Batch/1"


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


def _rows(rows) -> list[list[float]]:
    """Rows of numbers as lists of floats; an array's rows through its tolist(), one call for all."""
    return [_floats(r) for r in (rows.tolist() if hasattr(rows, "tolist") else rows)]


def robot_state(robot: str, seq: int, stamp: float, pose, twist, applied=None, heard=None, local: bool = False) -> dict:
    """applied: (tick of the coordinator's command in force or -1, run time it began to act); heard:
    (tick of the newest command that arrived, accepted or not, or -1, run time it arrived); or None.
    local: the robot is executing its agent's local command (the field is sent only then)."""
    msg = {"schema": ROBOT_STATE, "header": header(robot, seq, stamp),
           "pose": _floats(pose, 3), "twist": _floats(twist, 3)}
    if applied is not None:
        msg["applied"] = [int(applied[0]), float(applied[1])]
    if heard is not None:
        msg["heard"] = [int(heard[0]), float(heard[1])]
    if local:
        msg["local"] = True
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


def local_command(robot: str, seq: int, stamp: float, mode: str, v, valid_until: float, status: str,
                  fallback: bool) -> dict:
    """An agent's command to its own robot (the local safety layer, control/local.py): acts only
    while no coordinator command is in force, until valid_until (run time, s). status: the local
    QP's; fallback: it failed and v is the brake."""
    return {"schema": LOCAL_COMMAND, "header": header(robot, seq, stamp), "mode": mode, "v": _floats(v, 2),
            "tick": int(seq), "valid_until": float(valid_until), "status": str(status)[:64], "fallback": bool(fallback)}


def plan(robot: str, seq: int, stamp: float, edges) -> dict:
    """The coordinator's word to robot `robot`'s agent (the local layer): its active reconnections,
    each (partner id, trigger time tau s, prescribed time tp s, the partner's control point [x, y]
    m as the coordinator last knew it). Sent on a change and once a second while any is active."""
    return {"schema": PLAN, "header": header(robot, seq, stamp),
            "edges": [{"partner": str(p), "tau": float(tau), "tp": float(tp), "point": _floats(point, 2)}
                      for p, tau, tp, point in edges]}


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


def beacon(robot: str, seq: int, stamp: float, counts, pose=None, twist=None, local: bool = False) -> dict:
    """counts: items held per origin; pose [x, y, yaw], twist [vx, vy, omega]: the sender's at the
    stamp, and local: whether it runs on its own local layer (sent when the world has a local
    layer: the neighbours' local QPs need them)."""
    msg = {"schema": BEACON, "header": header(robot, seq, stamp), "counts": [int(c) for c in counts]}
    if pose is not None:
        msg["pose"], msg["twist"], msg["local"] = _floats(pose, 3), _floats(twist, 3), bool(local)
    return msg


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
        if "required" in ev:  # window_start with replan = "window"
            ev["required"] = [pair(e) for e in ev["required"]]
            ev["lost"] = [ids[i] for i in ev.get("lost", [])]
        events.append({k: (_finite_or_none(v) if isinstance(v, float) else v) for k, v in ev.items()})
    return {
        "schema": COORD_STATUS, "header": header("coordinator", seq, stamp), "tick": int(tick),
        "policy": policy,
        "window": None if window is None else {"index": window.index, "start": window.start,
                                               "t_max_trigger": window.t_max_trigger,
                                               "deadline": window.deadline},
        "u_nom": _rows(u_nom), "u": _rows(step.u),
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


def _scalar(obj):
    """numpy scalars (np.float64 from array arithmetic) as the Python numbers they hold."""
    if type(obj).__module__ == "numpy" and hasattr(obj, "item"):
        return obj.item()
    raise TypeError(f"cannot encode a {type(obj).__name__} in a message")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_scalar)


def encode(msg: dict) -> bytes:
    """The wire bytes of a message: plain msgpack (str as str, bytes as bin, floats as float64),
    byte for byte what msgpack-python's packb(use_bin_type=True) writes."""
    return _ENCODER.encode(msg)


# --------------------------------------------------------------------------------------------
# Batches: one Zenoh message for what one sender publishes at one instant. The transport
# (ZenohBus with `batch` on) sends and unpacks them, so nodes see the messages one by one, in
# order, as if each had come alone; each item is then decoded and validated like any message.
# A batch's items bypass per-key access control, so only local simulated runs use them (`up`
# without a deployment's configs): robots, bridges and deployments never do.

BATCH_MAX_ITEMS = 100_000
BATCH_MAX_BYTES = 16 * MAX_PAYLOAD
BATCH_MAX_KEY = 512  # characters of an item's key


class _Batch(msgspec.Struct):
    schema: Literal["distrecon.Batch/1"]
    items: Annotated[list[tuple[Annotated[str, Meta(max_length=BATCH_MAX_KEY)],
                                Annotated[bytes, Meta(max_length=MAX_PAYLOAD)]]],
                     Meta(max_length=BATCH_MAX_ITEMS)]


_BATCH_DECODER = msgspec.msgpack.Decoder(_Batch)


def encode_batch(items) -> bytes:
    """The wire bytes of a Batch of (relative key, payload) items, in order."""
    return _ENCODER.encode({"schema": BATCH, "items": [[k, p] for k, p in items]})


def decode_batch(raw: bytes) -> list[tuple[str, bytes]]:
    """A Batch's items; Rejected (oversized, malformed) for anything else."""
    if len(raw) > BATCH_MAX_BYTES:
        raise Rejected("oversized", f"a batch of {len(raw)} bytes > {BATCH_MAX_BYTES}")
    try:
        return _BATCH_DECODER.decode(raw).items
    except Exception as exc:  # noqa: BLE001 - garbage fails in many ways
        raise Rejected("malformed", f"batch: {type(exc).__name__}") from None


# --------------------------------------------------------------------------------------------
# Validation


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


FINITE = sys.float_info.max  # a bound that only inf and nan exceed


def _structs(lim: Limits) -> dict[str, type]:
    """One msgspec Struct per schema, its bounds from `lim`: what `Decoder.check` validates a
    message against, in C. Fields a Struct does not name are allowed and kept (the decoder
    returns the message as sent); optional fields (older senders, bridges) are validated when
    present. Floats accept ints, ints refuse floats and bools, every float is finite."""

    def num(bound: float = FINITE, ge: float | None = None):
        return Annotated[float, Meta(ge=-bound if ge is None else ge, le=bound)]

    def vec(*bounds: float):
        if len(set(bounds)) == 1:
            return Annotated[list[num(bounds[0])], Meta(min_length=len(bounds), max_length=len(bounds))]
        return tuple[tuple(num(b) for b in bounds)]

    def integer(lo: int, hi: int):
        return Annotated[int, Meta(ge=lo, le=hi)]

    def text(n: int = lim.max_text):
        return Annotated[str, Meta(max_length=n)]

    def bounded(item, n: int | None = None):
        return Annotated[list[item], Meta(max_length=n or lim.max_list)]

    def per_robot(item):
        if lim.n_robots is None:
            return bounded(item)
        return Annotated[list[item], Meta(min_length=lim.n_robots, max_length=lim.n_robots)]

    def struct(name: str, fields: list) -> type:
        return defstruct(name, fields, kw_only=True)

    pos, t, v = lim.max_position, lim.max_time, lim.max_speed
    seq, count = integer(0, lim.max_seq), integer(0, lim.max_count)
    header = struct("Header", [("robot", text(64)), ("seq", seq), ("stamp", num(t))])
    since = tuple[integer(-1, lim.max_seq), num(t)]  # [tick or -1, run time]
    u2 = vec(v, v)
    optional_num = Optional[num()]
    qp = struct("QP", [("status", text(64)), ("fallback", bool), ("solve_ms", num(ge=0.0)),
                       ("assemble_ms", num(), 0.0), ("slack_total", num(), 0.0),
                       ("rows", dict, {}), ("recovery", dict, {})])
    edge = struct("EdgeStatus", [("edge", tuple[text(), text()]), ("state", text()), ("h", num()),
                                 ("weight", optional_num, None), ("tau", optional_num, None), ("tp", optional_num, None),
                                 ("connected_at", optional_num, None), ("slack", num(), 0.0),
                                 ("hold_slack", num(), 0.0)])
    window = struct("Window", [("index", seq), ("start", num(t)), ("deadline", num(t)),
                               ("t_max_trigger", optional_num, None)])
    event = Annotated[dict[str, Any], Meta(max_length=32)]  # and a text `kind`: Decoder.check
    item = tuple[integer(0, (lim.n_robots or lim.max_list) - 1), count, num(t)]  # origin, seq, created
    peer = struct("Peer", [("peer", text(64)), ("in_sync", bool)])
    counters = Annotated[dict[text(200), num(1e15)], Meta(max_length=lim.max_counters)]
    versions = Annotated[dict[text(64), text(200)], Meta(max_length=64)]
    fields: dict[str, list] = {
        ROBOT_STATE: [("pose", vec(pos, pos, 1e6)), ("twist", vec(v, v, v)),
                      ("applied", since, None), ("heard", since, None), ("local", bool, False)],
        NOMINAL: [("u", u2), ("target", vec(pos, pos))],
        COMMAND: [("mode", Literal["single_integrator", "unicycle"]), ("v", u2), ("tick", seq),
                  ("valid_until", num(t), None), ("instance", Annotated[float, Meta(gt=0.0, lt=1e10)], None)],
        LOCAL_COMMAND: [("mode", Literal["single_integrator", "unicycle"]), ("v", u2), ("tick", seq),
                        ("valid_until", num(t)), ("status", text(64)), ("fallback", bool)],
        PLAN: [("edges", bounded(struct("PlanEdge", [("partner", text(64)), ("tau", num(t)), ("tp", num(t, ge=0.0)),
                                                     ("point", vec(pos, pos))]), lim.n_robots))],
        COORD_STATUS: [("tick", seq), ("policy", text()), ("u_nom", per_robot(u2)), ("u", per_robot(u2)), ("qp", qp),
                       ("edges", bounded(edge)), ("events", bounded(event)), ("window", Optional[window])],
        TRACE_META: [("world_text", text(16 * 1024 * 1024)), ("world_source", text()),
                     ("overrides", Annotated[dict, Meta(max_length=1000)]), ("versions", versions, None)],
        NODE_STATUS: [("node", text(200)), ("counters", counters), ("final", bool)],
        RUN_END: [("ticks", seq), ("reason", text(64))],
        BEACON: [("counts", per_robot(count)), ("pose", Optional[vec(pos, pos, 1e6)], None),
                 ("twist", Optional[vec(v, v, v)], None), ("local", bool, False)],
        BUNDLE: [("peer", text(64)), ("items", bounded(item)), ("size", integer(0, MAX_PAYLOAD * 1024))],
        EXCHANGE: [("peers", bounded(peer, lim.n_robots))],
        INVENTORY: [("counts", per_robot(count)), ("newest", per_robot(num(t)))],
        CHANNEL_TICK: [("tick", seq), ("direction", Literal["up", "down"]), ("delivered", integer(0, 2**40)),
                       ("dropped", integer(0, 2**40))],
        RUN_START: [("epoch", Annotated[float, Meta(gt=1e9, lt=1e10)]), ("ticks", seq),
                    ("dt", Annotated[float, Meta(gt=0.0, le=60.0)])],
    }
    return {schema: struct(schema.partition(".")[2].partition("/")[0],
                           [("schema", str), ("header", header), *f]) for schema, f in fields.items()}


def _reason(exc: ValidationError) -> str:
    """The rejection reason of a msgspec validation error: `bad_header`, `missing_field` or
    `bad_field` (its message names the field or the path, `$.header.seq`)."""
    text = str(exc)
    if "`$.header" in text or text.endswith("field `header`"):
        return "bad_header"
    return "missing_field" if text.startswith("Object missing required field") else "bad_field"


def _no_ext(code: int, data: memoryview):
    raise ValueError(f"msgpack extension type {code}")  # no schema carries one


SCHEMAS = tuple(_structs(Limits()))
# the schema every kind of key carries (protocol.keys.kind); mesh deliveries carry either of two
SCHEMA_OF_KIND = {"state": (ROBOT_STATE,), "cmd": (COMMAND,), "local": (LOCAL_COMMAND,), "plan": (PLAN,), "nominal": (NOMINAL,), "status": (COORD_STATUS,),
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
        self._structs = _structs(self.limits)
        self._known = {s.partition("/")[0] for s in self._structs}
        self._unpack = msgspec.msgpack.Decoder(ext_hook=_no_ext)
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
            msg = self._unpack.decode(raw)
        except Exception as exc:  # noqa: BLE001 - garbage input fails in many ways (RecursionError too)
            raise Rejected("malformed", type(exc).__name__) from None
        return self.check(msg, expect)

    def check(self, msg: Any, expect: str | None = None) -> dict:
        """msg itself if it is a valid message (of schema `expect` if given); raises Rejected.
        The types and bounds are checked in C (msgspec, `_structs`), the sender here."""
        if not isinstance(msg, dict):
            raise Rejected("malformed", "not a map")
        schema = msg.get("schema")
        if not isinstance(schema, str):
            raise Rejected("wrong_schema", "no schema name")
        struct = self._structs.get(schema)
        if struct is None:
            raise Rejected("wrong_version" if schema.partition("/")[0] in self._known else "wrong_schema", schema[:80])
        if expect is not None and schema != expect:
            raise Rejected("wrong_schema", f"{schema}, expected {expect}")
        try:
            msgspec.convert(msg, struct)
        except ValidationError as exc:
            raise Rejected(_reason(exc), f"{schema}: {str(exc)[:120]}") from None
        robot = msg["header"]["robot"]
        if schema != TRACE_META and robot not in self.robot_ids and robot not in ROLES:
            raise Rejected("unknown_robot", robot)
        if schema == COORD_STATUS and not all(isinstance(ev.get("kind"), str) and len(ev["kind"]) <= self.limits.max_text
                                              for ev in msg["events"]):
            raise Rejected("bad_field", f"{schema}.events")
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
                                                              "its tick (-1: none) and the run time it arrived, s"),
                                       "local": {"type": "boolean", "description": "executing its agent's local "
                                                                                   "command (sent only when true)"}},
                         ["pose", "twist"]),
    NOMINAL: _schema(NOMINAL, {"u": _num_array(2, "control-point velocity, m/s"), "target": _num_array(2, "m")},
                     ["u", "target"]),
    COMMAND: _schema(COMMAND, {"mode": {"enum": ["single_integrator", "unicycle"]},
                               "v": _num_array(2, "(vx, vy) m/s or (v m/s, omega rad/s)"),
                               "tick": {"type": "integer", "minimum": 0},
                               "valid_until": {"type": "number", "description": "run time s after which it must "
                                                                                "not act"}},
                        ["mode", "v", "tick"]),
    LOCAL_COMMAND: _schema(LOCAL_COMMAND, {"mode": {"enum": ["single_integrator", "unicycle"]},
                                           "v": _num_array(2, "(vx, vy) m/s or (v m/s, omega rad/s)"),
                                           "tick": {"type": "integer", "minimum": 0},
                                           "valid_until": {"type": "number", "description": "run time s after "
                                                                                            "which it must not act"},
                                           "status": {"type": "string", "description": "the local QP's status"},
                                           "fallback": {"type": "boolean", "description": "the local QP failed: "
                                                                                          "v is the brake"}},
                           ["mode", "v", "tick", "valid_until", "status", "fallback"]),
    PLAN: _schema(PLAN, {"edges": {"type": "array", "items": {
        "type": "object", "required": ["partner", "tau", "tp", "point"],
        "properties": {"partner": {"type": "string"}, "tau": {"type": "number", "description": "trigger time, s"},
                       "tp": {"type": "number", "description": "prescribed time, s"},
                       "point": _num_array(2, "the partner's control point as last known, m")}}}}, ["edges"]),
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
    BEACON: _schema(BEACON, {"counts": {"type": "array", "items": {"type": "integer", "minimum": 0}},
                             "pose": _num_array(3, "the sender's pose at the stamp: x m, y m, yaw rad"),
                             "twist": _num_array(3, "the sender's twist at the stamp: vx m/s, vy m/s, omega rad/s"),
                             "local": {"type": "boolean", "description": "the sender runs on its local layer"}},
                    ["counts"]),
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
