"""Message schemas: the only place that encodes and decodes what crosses a process boundary.

Every message is a msgpack map with `schema` ("distrecon.<Name>/<major>") and a `header`
{robot, seq, stamp}: the sender's robot id (or a role such as "coordinator"), a per-publisher
sequence number and the stamp in seconds (simulation time in lockstep, the sender's clock in
realtime: the run's clock, t = wall clock - the run's epoch, which RunStart and the recorder
serve). SI units, world frame, yaw in rad.

    world -> all           RobotState (a robot's pose, twist, the command in force and the newest
                           heard), RunStart (realtime: the run's t = 0 on the wall clock), RunEnd
    team messages          TeamState, TeamCommand, TeamNominal: what a simulator, a coordinator (or
                           shard) and an agent process send under `up` with aux = "direct" instead
                           of a tick's per-robot RobotStates, Commands and Nominals (protocol/team.py)
    coordinator -> world   Command; -> agents: Plan (the local layer); -> all: CoordStatus (a tick's
                           decisions: u_nom, u, QP stats, edges, events)
    shards (M > 1)         Schedule (the scheduling shard's decisions of a tick: window, edges,
                           events, the robots' shards), per shard a CoordStatus of its own robots on
                           coord/shard/<i>/status; the scheduling shard's merge is coord/status
    agent -> coordinator   Nominal, Exchange (per peer, in sync or not); -> world: LocalCommand;
                           mesh: Beacon (holdings), Bundle (data items), Inventory
    channel -> all         ChannelTick (a lockstep tick delivered, one direction), Batch (items
                           [[key, payload], ...] delivered at one instant, simulated runs under
                           `up` only: see `encode_batch`)
    every process          NodeStatus (its counters); a trace's first record: TraceMeta

Each message is defined once, as a msgspec Struct (`_structs`: fields in wire order, types,
bounds, units): the builders (`robot_state(...)`, ...) take their fields, order and types from
it, `Decoder` validates against it in C (refusing by size and shape before building anything,
Rejected(reason) counted by the caller), and the JSON schemas a trace declares (`JSON_SCHEMAS`)
are generated from it. Encoding is msgspec's, plain msgpack: a sender needs no msgspec.
"""

from __future__ import annotations

import logging
import math
import operator
import sys
import time
from collections import Counter
from dataclasses import dataclass
from typing import Annotated, Any, Callable, Literal, Optional, Union

import msgspec
import numpy as np
from msgspec import Meta, ValidationError, defstruct
from msgspec import inspect as mi

from distrecon.errors import DistreconError
from distrecon.protocol.processes import COORDINATOR, ROLES, WORLD
from distrecon.world.model import CLOCKS

log = logging.getLogger(__name__)

MAX_PAYLOAD = 4 * 1024 * 1024  # bytes: no message of any kind is longer (a CoordStatus for 1000 robots is ~100 kB)

ROBOT_STATE = "distrecon.RobotState/1"
NOMINAL = "distrecon.Nominal/1"
COMMAND = "distrecon.Command/1"
LOCAL_COMMAND = "distrecon.LocalCommand/1"
PLAN = "distrecon.Plan/1"
COORD_STATUS = "distrecon.CoordStatus/1"
SCHEDULE = "distrecon.Schedule/1"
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
# team messages (protocol/team.py): a tick's per-robot messages of one kind as one, columns per robot
TEAM_STATE = "distrecon.TeamState/1"
TEAM_COMMAND = "distrecon.TeamCommand/1"
TEAM_NOMINAL = "distrecon.TeamNominal/1"
REJECTED = "distrecon.Rejected/1"  # a trace's record of a refused message (trace.REJECTED_TOPIC), never sent


class Rejected(DistreconError, ValueError):
    """A message that a decoder refused. `reason` is a short label for counting."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def header(robot: str, seq: int, stamp: float) -> dict:
    return {"robot": robot, "seq": int(seq), "stamp": float(stamp)}


# --------------------------------------------------------------------------------------------
# The definition


@dataclass(frozen=True)
class Limits:
    """What a decoder accepts beyond types: every number bounded to what is physically or
    protocol-wise meaningful, so that no accepted value can overflow an int64 array, make a
    float non-finite downstream, or cost more than its share of a tick. `for_world` gives a
    world's; the defaults are for tools that read messages of any world.

    n_robots: the length of per-robot lists (None: any up to max_list). max_seq: sequence
    numbers and ticks. max_time: |stamp| and times inside messages, s. max_position: |x|, |y|,
    m. max_speed: |velocities| in states, nominals and commands, m/s or rad/s. max_count:
    data item counts and indices. max_list: list lengths. max_text: string lengths. max_edges:
    the union graph's edges (None: any up to max_list), what a tick's edges and events are bounded by.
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
    max_edges: int | None = None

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
                   max_counters=max(10_000, 8 * world.n * world.n),  # the channel counts per mesh pair
                   max_edges=len(world.union_edges))


FINITE = sys.float_info.max  # a bound that only inf and nan exceed
MODES = ("single_integrator", "unicycle")


def _structs(lim: Limits) -> dict[str, type]:
    """One msgspec Struct per schema, fields in wire order, bounds from `lim`: the messages'
    definition. A field a Struct does not name is refused; fields with a default are optional
    (sent only when set, validated when present). Floats accept ints, ints refuse floats and
    bools, every float is finite."""

    def doc(tp, text: str):
        return Annotated[tp, Meta(description=text)]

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
        n = lim.n_robots
        return bounded(item) if n is None else Annotated[list[item], Meta(min_length=n, max_length=n)]

    def struct(name: str, fields: list) -> type:
        return defstruct(name, fields, kw_only=True, forbid_unknown_fields=True)

    pos, t, v, secs = lim.max_position, lim.max_time, lim.max_speed, doc(num(lim.max_time), "s")
    seq, count, rid = integer(0, lim.max_seq), integer(0, lim.max_count), text(64)  # rid: a robot id
    ids, pair = bounded(rid, lim.n_robots), tuple[rid, rid]  # robots, an edge by its robots' ids
    robot_index = integer(0, (lim.n_robots or lim.max_list) - 1)
    e, n = lim.max_edges, lim.n_robots  # a tick: at most one window_start, a trigger, connected, done per edge
    (edges, events), pairs = (e, 1 + 3 * e) if e else (None, None), n * (n - 1) // 2 if n and n > 1 else None
    header = struct("Header", [("robot", doc(rid, "sender: a robot id or a role")), ("seq", seq), ("stamp", doc(
        num(t), "s: simulation time in lockstep, the sender's clock in realtime"))])
    since = Optional[tuple[integer(-1, lim.max_seq), num(t)]]  # [tick or -1, run time]
    u2 = doc(vec(v, v), "(vx, vy) m/s, or (v m/s, omega rad/s) for unicycles")
    maybe, mode, by_kind = Optional[num()], Literal[MODES], Annotated[dict[text(64), integer(0, 2**40)], Meta(max_length=64)]
    qp = struct("QP", [
        ("status", doc(text(64), "the solver's status: solved, or why the tick fell back")), ("fallback", bool),
        ("solve_ms", num(ge=0.0)), ("assemble_ms", num(), 0.0), ("rows", doc(by_kind, "the QP's rows by kind"), {}),
        ("slack_total", num(), 0.0), ("backend", doc(text(64), "the solver that answered"), ""),
        ("recovery", doc(by_kind, "violated barriers being recovered, by kind"), {}),
        ("recovering", doc(ids, "robots with a recovery row"), []),
        ("fallback_robots", doc(ids, "robots braked because their QP failed"), []),
        ("clusters", doc(integer(0, lim.max_list), "clusters solved one by one after the joint solve failed"), 0)])
    edge = struct("EdgeStatus", [
        ("edge", pair), ("state", text(64)), ("h", doc(num(), "h_c, m^2")), ("weight", maybe, None),
        ("slack", num(), 0.0), ("hold_slack", num(), 0.0), ("tau", doc(maybe, "trigger time, s"), None),
        ("tp", doc(maybe, "prescribed time, s"), None), ("connected_at", doc(maybe, "s"), None)])
    window = struct("Window", [("index", seq), ("start", secs), ("t_max_trigger", Optional[secs], None),
                               ("deadline", secs)])
    event = struct("Event", [  # a scheduler event (control.scheduler); its fields by kind
        ("kind", doc(text(64), "window_start, trigger, connected or done")), ("window", Optional[seq], None),
        ("edge", Optional[pair], None), ("t", Optional[secs], None), ("t_max_trigger", Optional[secs], None),
        ("deadline", Optional[secs], None), ("required", Optional[bounded(pair, edges)], None), ("lost", Optional[ids], None),
        ("h", maybe, None), ("tp", maybe, None), ("weight", maybe, None), ("forced", Optional[bool], None),
        ("beyond_reach", Optional[bool], None), ("by", Optional[text(64)], None), ("triggered", Optional[bool], None)])
    shard = struct("Shard", [  # a shard's part of a tick (control.shards), or the merge's
        ("index", doc(integer(-1, lim.max_list), "the shard (-1: the merge of every shard's status)")),
        ("m", doc(integer(1, lim.max_list), "shards in the run")),
        ("robots", doc(ids, "the robots it commanded (the merge: of the shards whose status came)")),
        ("cut", doc(integer(0, 2**40), "rows shared across the cut (its shares)")),
        ("share_slack", doc(num(ge=0.0), "slack its shares of reconnection and hold rows took, row units")),
        ("missing", doc(Optional[bounded(integer(0, lim.max_list))], "the merge: shards whose status did not come"),
         None)])
    prediction = struct("Prediction", [
        ("horizon_max", doc(num(), "s")), ("margin_max", doc(num(), "m")),
        ("slowed", doc(ids, "robots whose speed is scaled down")), ("down_ms", doc(per_robot(num()), "per robot"))])
    item = tuple[robot_index, count, num(t)]  # origin, seq, created
    text_file, held = text(16 * 1024 * 1024), doc(per_robot(count), "items held per origin robot")
    fields: dict[str, list] = {
        ROBOT_STATE: [
            ("pose", doc(vec(pos, pos, 1e6), "x m, y m, yaw rad (world frame)")),
            ("twist", doc(vec(v, v, v), "vx m/s, vy m/s, yaw rate rad/s (world frame)")),
            ("applied", doc(since, "the command in force: its tick (-1: none, stopped), the run time it began to act, s"),
             None),
            ("heard", doc(since, "the newest command that arrived, accepted or not: its tick (-1: none), the run time "
                                 "it arrived, s"), None),
            ("local", doc(bool, "executing its agent's local command (sent only when true)"), False)],
        NOMINAL: [("u", doc(vec(v, v), "control-point velocity, m/s")), ("target", doc(vec(pos, pos), "m"))],
        COMMAND: [("mode", mode), ("v", u2), ("tick", seq),
                  ("valid_until", doc(Optional[num(t)], "run time after which it must not act, s"), None),
                  ("instance", doc(Optional[Annotated[float, Meta(gt=0.0, lt=1e10)]],
                                   "the run instance (its epoch, UNIX s): a world serving another refuses it"), None),
                  ("shard", doc(Optional[integer(0, lim.max_list)], "the coordinator shard that sent it (sharded runs: "
                                                                     "a world refuses one not owning the robot)"), None)],
        LOCAL_COMMAND: [("mode", mode), ("v", u2), ("tick", seq),
                        ("valid_until", doc(num(t), "run time after which it must not act, s")),
                        ("status", doc(text(64), "the local QP's status")),
                        ("fallback", doc(bool, "the local QP failed: v is the brake"))],
        PLAN: [("edges", bounded(struct("PlanEdge", [
            ("partner", rid), ("tau", doc(num(t), "trigger time, s")), ("tp", doc(num(t, ge=0.0), "prescribed time, s")),
            ("point", doc(vec(pos, pos), "the partner's control point as last known, m"))]), lim.n_robots))],
        COORD_STATUS: [("tick", seq), ("policy", text()), ("window", Optional[window]), ("u_nom", per_robot(u2)),
                       ("u", per_robot(u2)), ("qp", qp), ("edges", bounded(edge, edges)),
                       ("hold_edges", doc(bounded(pair, pairs), "pairs held connected"), []),
                       ("events", bounded(event, events)),
                       ("stale", doc(ids, "robots planned around without a fresh state"), []),
                       ("missing_nominal", doc(ids, "robots with no nominal"), []),
                       ("prediction", Optional[prediction], None), ("shard", Optional[shard], None)],
        SCHEDULE: [("tick", seq), ("window", Optional[window]), ("edges", bounded(edge, edges)),
                   ("events", bounded(event, events)),
                   ("owner", doc(per_robot(integer(0, lim.max_list)), "each robot's shard at this tick")),
                   ("m", doc(integer(1, lim.max_list), "shards in the run")),
                   ("instance", doc(Optional[Annotated[float, Meta(gt=0.0, lt=1e10)]],
                                    "the run instance (its epoch, UNIX s), as on Command"), None)],
        TRACE_META: [("world_text", text_file), ("world_source", text()),
                     ("overrides", doc(Annotated[dict[text(), Any], Meta(max_length=1000)], "dotted world keys")),
                     ("created", doc(Optional[Annotated[float, Meta(gt=0.0, lt=1e11)]], "the run's wall-clock start, "
                                                                                        "UNIX s"), None),
                     ("versions", doc(Optional[Annotated[dict[text(64), text(200)], Meta(max_length=64)]],
                                      "distrecon, python and library versions, git revision (protocol.provenance)"), None),
                     ("clock", Optional[Literal[CLOCKS]], None), ("faults_text", Optional[text_file], None)],
        NODE_STATUS: [("node", text(200)), ("counters", Annotated[dict[text(200), Union[
            integer(-10**15, 10**15), num(1e15)]], Meta(max_length=lim.max_counters)]), ("final", bool)],
        RUN_END: [("ticks", seq), ("reason", text(64))],
        BEACON: [("counts", held), ("pose", doc(Optional[vec(pos, pos, 1e6)], "the sender's at the stamp: x m, y m, "
                                                                                "yaw rad"), None),
                 ("twist", doc(Optional[vec(v, v, v)], "the sender's at the stamp: vx m/s, vy m/s, omega rad/s"), None),
                 ("local", doc(bool, "the sender runs on its local layer"), False)],
        BUNDLE: [("peer", rid), ("items", doc(bounded(item), "[origin index, seq, created s]")),
                 ("size", doc(integer(0, MAX_PAYLOAD * 1024), "bytes"))],
        EXCHANGE: [("peers", bounded(struct("Peer", [("peer", rid), ("in_sync", bool)]), lim.n_robots))],
        INVENTORY: [("counts", held), ("newest", doc(per_robot(num(t)), "the newest item's creation per origin, s; "
                                                                       "-1 where none"))],
        CHANNEL_TICK: [("tick", seq), ("direction", Literal["up", "down"]), ("delivered", integer(0, 2**40)),
                       ("dropped", integer(0, 2**40))],
        TEAM_STATE: [
            ("pose", doc(per_robot(vec(pos, pos, 1e6)), "every robot's RobotState pose, world order")),
            ("twist", doc(per_robot(vec(v, v, v)), "every robot's RobotState twist")),
            ("applied", doc(per_robot(tuple[integer(-1, lim.max_seq), num(t)]), "every robot's RobotState applied")),
            ("heard", doc(per_robot(tuple[integer(-1, lim.max_seq), num(t)]), "every robot's RobotState heard")),
            ("local", doc(Optional[per_robot(bool)], "every robot's RobotState local (sent when one is true)"),
             None)],
        TEAM_COMMAND: [
            ("robots", doc(bounded(robot_index, lim.n_robots), "the robots commanded, by index in world order")),
            ("mode", doc(bounded(mode, lim.n_robots), "per robot commanded, as Command's")), ("v", bounded(u2, lim.n_robots)),
            ("tick", seq), ("valid_until", doc(bounded(num(t), lim.n_robots), "per robot commanded, s")),
            ("instance", doc(Optional[Annotated[float, Meta(gt=0.0, lt=1e10)]], "as Command's"), None),
            ("shard", doc(Optional[integer(0, lim.max_list)], "as Command's"), None)],
        TEAM_NOMINAL: [
            ("robots", doc(bounded(robot_index, lim.n_robots), "the robots, by index in world order")),
            ("seq", doc(bounded(seq, lim.n_robots), "each Nominal's header seq")),
            ("stamp", doc(bounded(num(t), lim.n_robots), "each Nominal's header stamp, s")),
            ("u", bounded(u2, lim.n_robots)), ("target", bounded(vec(pos, pos), lim.n_robots))],
        RUN_START: [("epoch", doc(Annotated[float, Meta(gt=1e9, lt=1e10)], "UNIX s of the run's t = 0")),
                    ("ticks", seq), ("dt", doc(Annotated[float, Meta(gt=0.0, le=60.0)], "s"))],
    }
    return {schema: struct(schema.partition(".")[2].partition("/")[0],
                           [("schema", Literal[schema]), ("header", header), *f]) for schema, f in fields.items()}


def _wire_bound(t) -> float:
    """The most msgpack bytes a value of type `t` (msgspec.inspect) can take; inf if unbounded.
    Strings count 4 bytes a character (UTF-8's most), scalars 9, every header 5."""
    if isinstance(t, mi.Metadata):
        return _wire_bound(t.type)
    if isinstance(t, (mi.NoneType, mi.BoolType, mi.IntType, mi.FloatType)):
        return 9
    if isinstance(t, mi.StrType):
        return math.inf if t.max_length is None else 5 + 4 * t.max_length
    if isinstance(t, mi.LiteralType):
        return max(5 + 4 * len(str(x)) for x in t.values)
    if isinstance(t, mi.UnionType):
        return max(map(_wire_bound, t.types))
    if isinstance(t, mi.TupleType):
        return 5 + sum(map(_wire_bound, t.item_types))
    if isinstance(t, mi.ListType):
        return math.inf if t.max_length is None else 5 + t.max_length * _wire_bound(t.item_type)
    if isinstance(t, mi.DictType):
        return math.inf if t.max_length is None else \
            5 + t.max_length * (_wire_bound(t.key_type) + _wire_bound(t.value_type))
    if isinstance(t, mi.StructType):
        return 5 + sum(5 + len(f.encode_name) + _wire_bound(f.type) for f in t.fields)
    return math.inf  # Any


_ANY_WORLD = _structs(Limits())  # the bounds of tools that read messages of any world
# --------------------------------------------------------------------------------------------
# Builders: a message from its fields, in its Struct's order and types (what each field means:
# its description there)


_SCALARS = {mi.FloatType: float, mi.BoolType: bool, mi.IntType: int, mi.StrType: str, mi.LiteralType: str}


def _converter(t) -> Callable:
    """value -> what a field of type `t` (msgspec.inspect) carries on the wire: Python floats,
    ints and bools (of numpy scalars too), lists (of arrays too, through one tolist()), maps in
    the order given. A list of fixed length is checked (ValueError)."""
    if isinstance(t, mi.Metadata):
        return _converter(t.type)
    if type(t) in _SCALARS:
        return _SCALARS[type(t)]
    if isinstance(t, mi.UnionType):
        kinds = [x for x in t.types if not isinstance(x, mi.NoneType)]
        if len(kinds) > 1:  # a counter: int or float, as it is
            return lambda x: float(x) if isinstance(x, float) else int(x)
        inner = _converter(kinds[0])
        return lambda x: None if x is None else inner(x)
    if isinstance(t, (mi.TupleType, mi.ListType)):
        items = [_converter(x) for x in t.item_types] if isinstance(t, mi.TupleType) else [_converter(t.item_type)]
        n = len(items) if isinstance(t, mi.TupleType) else t.min_length if t.min_length == t.max_length else None
        one = items[0] if len(set(items)) == 1 else None
        shape = _float_shape(t)
        shape = shape if shape is not None and len(shape) >= 2 else None  # a flat list converts as fast

        def as_list(x):
            if shape is not None and isinstance(x, np.ndarray) and x.dtype.kind == "f" and _fits(x.shape, shape):
                return x.tolist()  # Python floats already, nested as the field is: no element to convert
            x = x if type(x) is list or not hasattr(x, "tolist") else x.tolist()  # an array's in one call
            out = list(map(one, x)) if one else list(map(operator.call, items, x))
            if n is not None and (len(out) != n or not one and len(x) != n):
                raise ValueError(f"expected {n} items, got {len(x)}")
            return out
        return as_list
    if isinstance(t, mi.DictType):
        key, value = _converter(t.key_type), _converter(t.value_type)
        return lambda x: {key(k): value(y) for k, y in x.items()}
    if isinstance(t, mi.StructType):  # from a map (its keys, in its order) or a tuple (the fields in order)
        fields = {f.name: _converter(f.type) for f in t.fields}
        names = list(fields)
        return lambda x: ({k: None if y is None else fields[k](y) for k, y in x.items()} if isinstance(x, dict)
                          else {k: fields[k](y) for k, y in zip(names, x, strict=True)})
    return lambda x: x  # Any


def _float_shape(t) -> tuple | None:
    """The shape of a field that is floats only, nested lists or tuples of them (None: any
    length at that level), or None if anything but floats is in it."""
    if isinstance(t, mi.Metadata):
        return _float_shape(t.type)
    if isinstance(t, mi.FloatType):
        return ()
    if isinstance(t, mi.TupleType):
        inner = {_float_shape(x) for x in t.item_types}
        return None if len(inner) != 1 or None in inner else (len(t.item_types), *inner.pop())
    if isinstance(t, mi.ListType):
        inner = _float_shape(t.item_type)
        return None if inner is None else (t.min_length if t.min_length == t.max_length else None, *inner)
    return None


def _fits(shape: tuple, expected: tuple) -> bool:
    return len(shape) == len(expected) and all(e is None or e == s for s, e in zip(shape, expected))


def _field(f: mi.Field) -> tuple[str, Callable, bool]:
    """(name, converter, required) of a message's field (None never reaches an optional one's)."""
    t = f.type.type if isinstance(f.type, mi.Metadata) else f.type
    if isinstance(t, mi.UnionType) and len(t.types) == 2 and isinstance(t.types[1], mi.NoneType):
        t = t.types[0]
    return f.name, _converter(t), f.required


_FIELDS = {schema: tuple(map(_field, mi.type_info(struct).fields[2:])) for schema, struct in _ANY_WORLD.items()}
_NAMES = {schema: frozenset(f[0] for f in fields) for schema, fields in _FIELDS.items()}


def message(schema: str, head: dict, **values) -> dict:
    """A message of `schema` with header `head` and the fields given, in its Struct's order and
    types; an optional field given None is left out (TypeError: a name the schema has not)."""
    fields = _FIELDS[schema]
    msg = {"schema": schema, "header": head}
    for name, convert, required in fields:
        value = values.get(name)
        if value is not None:
            msg[name] = convert(value)
        elif required:
            msg[name] = None
    if not values.keys() <= _NAMES[schema]:
        raise TypeError(f"{schema} has no field {', '.join(sorted(values.keys() - _NAMES[schema]))}")
    return msg


def robot_state(robot: str, seq: int, stamp: float, pose, twist, applied=None, heard=None, local: bool = False) -> dict:
    """applied, heard: (tick or -1, run time) or None; local is sent only when true."""
    return message(ROBOT_STATE, header(robot, seq, stamp), pose=pose, twist=twist, applied=applied, heard=heard,
                   local=True if local else None)


def nominal(robot: str, seq: int, stamp: float, u, target) -> dict:
    return message(NOMINAL, header(robot, seq, stamp), u=u, target=target)


def command(robot: str, seq: int, stamp: float, mode: str, v, tick: int, valid_until: float | None = None,
            instance: float | None = None, shard: int | None = None) -> dict:
    return message(COMMAND, header(robot, seq, stamp), mode=mode, v=v, tick=tick, valid_until=valid_until,
                   instance=instance, shard=shard)


def local_command(robot: str, seq: int, stamp: float, mode: str, v, valid_until: float, status: str,
                  fallback: bool) -> dict:
    """An agent's command to its own robot (the local safety layer, control/local.py): acts only
    while no coordinator command is in force."""
    return message(LOCAL_COMMAND, header(robot, seq, stamp), mode=mode, v=v, tick=seq, valid_until=valid_until,
                   status=str(status)[:64], fallback=fallback)


def plan(robot: str, seq: int, stamp: float, edges) -> dict:
    """The coordinator's word to robot `robot`'s agent (the local layer): its active reconnections,
    each (partner id, tau, tp, point). Sent on a change and once a second while any is active."""
    return message(PLAN, header(robot, seq, stamp), edges=edges)


def run_start(seq: int, epoch: float, ticks: int, dt: float) -> dict:
    """The world's first word in realtime: the run's t = 0 on the wall clock (UNIX s)."""
    return message(RUN_START, header("world", seq, 0.0), epoch=epoch, ticks=ticks, dt=dt)


def node_status(sender: str, node: str, seq: int, stamp: float, counters: dict, final: bool = False) -> dict:
    return message(NODE_STATUS, header(sender, seq, stamp), node=node, counters=counters, final=final)


def run_end(seq: int, stamp: float, ticks: int, reason: str = "duration", sender: str = "world") -> dict:
    """The run's end, from its owner (processes.RUN_OWNERS: the world, or the recorder)."""
    return message(RUN_END, header(sender, seq, stamp), ticks=ticks, reason=reason)


def beacon(robot: str, seq: int, stamp: float, counts, pose=None, twist=None, local: bool = False) -> dict:
    """pose, twist and local are sent when the world has a local layer (the neighbours' local QPs
    need them)."""
    sent = pose is not None
    return message(BEACON, header(robot, seq, stamp), counts=counts, pose=pose, twist=twist if sent else None,
                   local=bool(local) if sent else None)


def bundle(robot: str, seq: int, stamp: float, peer: str, items, size: int) -> dict:
    return message(BUNDLE, header(robot, seq, stamp), peer=peer, items=items, size=size)


def exchange(robot: str, seq: int, stamp: float, in_sync: dict[str, bool]) -> dict:
    return message(EXCHANGE, header(robot, seq, stamp),
                   peers=[{"peer": p, "in_sync": v} for p, v in sorted(in_sync.items())])


def inventory(robot: str, seq: int, stamp: float, counts, newest) -> dict:
    """newest: None where none (sent as -1)."""
    return message(INVENTORY, header(robot, seq, stamp), counts=counts, newest=[-1.0 if t is None else t for t in newest])


def channel_tick(seq: int, stamp: float, tick: int, direction: str, delivered: int, dropped: int) -> dict:
    return message(CHANNEL_TICK, header("channel", seq, stamp), tick=tick, direction=direction, delivered=delivered,
                   dropped=dropped)


def _finite_or_none(x: float):
    return float(x) if math.isfinite(x) else None


def window_record(window) -> dict | None:
    """A scheduler.WindowInfo (or None) as CoordStatus and Schedule carry it."""
    return None if window is None else {"index": window.index, "start": window.start,
                                        "t_max_trigger": window.t_max_trigger, "deadline": window.deadline}


def event_records(events, ids) -> list[dict]:
    """Scheduler events (edges by robot index) as messages carry them (by robot id)."""

    def pair(e):
        return [ids[e[0]], ids[e[1]]]

    out = []
    for ev in events:
        ev = dict(ev)
        if "edge" in ev:
            ev["edge"] = pair(ev["edge"])
        if "required" in ev:  # window_start with replan = "window"
            ev["required"] = [pair(e) for e in ev["required"]]
            ev["lost"] = [ids[i] for i in ev.get("lost", [])]
        out.append({k: (_finite_or_none(v) if isinstance(v, float) else v) for k, v in ev.items()})
    return out


def schedule(seq: int, stamp: float, tick: int, window, edges, events, owner, m: int, ids,
             instance: float | None = None) -> dict:
    """The scheduling shard's decisions of tick `tick` (sharded runs), which every shard applies:
    the window (scheduler.WindowInfo or None), each union edge's state (controller.EdgeReport
    list), the scheduler's events, owner (N,) each robot's shard at this tick, m shards;
    instance: the run's epoch (realtime, once known), by which a world refuses another run's."""
    return message(SCHEDULE, header("coordinator", seq, stamp), tick=tick, window=window_record(window),
                   edges=[{"edge": [ids[e.edge[0]], ids[e.edge[1]]], "state": e.state, "h": e.h,
                           "weight": _finite_or_none(e.weight), "tau": e.tau, "tp": e.tp,
                           "connected_at": e.connected_at} for e in edges],
                   events=event_records(events, ids), owner=owner, m=m, instance=instance)


def coord_status(seq: int, stamp: float, tick: int, policy: str, window, u_nom, step, ids,
                 stale=(), missing_nominal=(), prediction: dict | None = None, shard: dict | None = None,
                 sender: str = "coordinator") -> dict:
    """The coordinator's record of one tick. `step` is a controller.ControlStep, `window` a
    scheduler.WindowInfo or None, ids the robot ids in world order (edges are named by id).
    prediction (realtime): {horizon_max, margin_max (s, m), slowed: ids, down_ms: per robot}.
    shard (sharded runs): {index, m, robots, cut, share_slack} of the shard that sent it."""

    def pair(e):
        return [ids[e[0]], ids[e[1]]]

    return message(
        COORD_STATUS, header(sender, seq, stamp), tick=tick, policy=policy, window=window_record(window),
        u_nom=u_nom, u=step.u,
        qp={"status": step.status, "fallback": step.fallback, "solve_ms": step.solve_ms,
            "assemble_ms": step.assemble_ms, "rows": step.rows, "slack_total": step.slack_total,
            "backend": step.backend, "recovery": step.recovery, "recovering": [ids[i] for i in step.recovering],
            "fallback_robots": [ids[i] for i in step.fallback_robots], "clusters": step.clusters},
        edges=[{"edge": pair(e.edge), "state": e.state, "h": e.h, "weight": _finite_or_none(e.weight), "slack": e.slack,
                "hold_slack": e.hold_slack, "tau": e.tau, "tp": e.tp, "connected_at": e.connected_at}
               for e in step.edges],
        hold_edges=[pair(e) for e in step.hold_edges], events=event_records(step.events, ids),
        stale=[ids[i] for i in stale], missing_nominal=[ids[i] for i in missing_nominal], prediction=prediction,
        shard=shard)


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


def _reason(exc: ValidationError) -> str:
    """The rejection reason of a msgspec validation error: `bad_header`, `missing_field`,
    `unknown_field` or `bad_field` (its message names the field or the path, `$.header.seq`)."""
    text = str(exc)
    if "`$.header" in text or text.endswith("field `header`"):
        return "bad_header"
    if text.startswith("Object missing required field"):
        return "missing_field"
    return "unknown_field" if text.startswith("Object contains unknown field") else "bad_field"


def _valid(read: Callable, raw, schema: str):
    """read(raw), or Rejected by the reason of its failure."""
    try:
        return read(raw)
    except ValidationError as exc:
        raise Rejected(_reason(exc), f"{schema}: {str(exc)[:120]}") from None
    except Exception as exc:  # noqa: BLE001 - garbage input fails in many ways (RecursionError too)
        raise Rejected("malformed", type(exc).__name__) from None


def _no_ext(code: int, data: memoryview):
    raise ValueError(f"msgpack extension type {code}")  # no schema carries one


_Named = defstruct("Named", [("schema", str)])  # any map with a schema name; the rest is skipped, not built
_NAMED = msgspec.msgpack.Decoder(_Named)
# the schema every kind of key carries (protocol.keys.kind); mesh deliveries carry either of two
SCHEMA_OF_KIND = {"state": (ROBOT_STATE,), "cmd": (COMMAND,), "local": (LOCAL_COMMAND,), "plan": (PLAN,), "nominal": (NOMINAL,), "status": (COORD_STATUS,),
                  "shard_status": (COORD_STATUS,), "schedule": (SCHEDULE,), "end": (RUN_END,), "start": (RUN_START,), "node_status": (NODE_STATUS,), "exchange": (EXCHANGE,),
                  "inventory": (INVENTORY,), "beacon": (BEACON,), "bundle": (BUNDLE,), "mesh": (BEACON, BUNDLE),
                  "tick": (CHANNEL_TICK,), "team_state": (TEAM_STATE,), "team_cmd": (TEAM_COMMAND,),
                  "team_nominal": (TEAM_NOMINAL,)}


def check_kind(kind: str, msg: dict) -> dict:
    """msg, if its schema is one the kind of key it came on carries (Rejected wrong_schema else;
    a key of no known kind carries nothing)."""
    if msg["schema"] not in SCHEMA_OF_KIND.get(kind, ()):
        raise Rejected("wrong_schema", f"{msg['schema']} on a {kind[:32]} key")
    return msg


# a team message's columns (protocol/team.py): one entry per robot each, so of one length; robots unique
_TEAM_COLUMNS = {TEAM_STATE: ("pose", "twist", "applied", "heard", "local"),
                 TEAM_COMMAND: ("robots", "mode", "v", "valid_until"),
                 TEAM_NOMINAL: ("robots", "seq", "stamp", "u", "target")}


_TEAM_SENDERS = {TEAM_STATE: WORLD, TEAM_COMMAND: COORDINATOR}  # a TeamNominal's: its key's robot


def _team_shape(msg: dict, columns: tuple[str, ...]) -> None:
    """Rejected("team_shape") unless the columns present are of one length and no robot twice;
    Rejected("wrong_robot") for a TeamState not from the world, a TeamCommand not from a coordinator."""
    sender = _TEAM_SENDERS.get(msg["schema"])
    if sender is not None and msg["header"]["robot"] != sender:
        raise Rejected("wrong_robot", f"{msg['schema']} from {msg['header']['robot'][:64]}")
    lengths = {len(msg[c]) for c in columns if msg.get(c) is not None}
    if len(lengths) > 1:
        raise Rejected("team_shape", f"{msg['schema']}: columns of lengths {sorted(lengths)}")
    robots = msg.get("robots")
    if robots is not None and len(set(robots)) != len(robots):
        raise Rejected("team_shape", f"{msg['schema']}: a robot twice")


class Decoder:
    """Decodes and validates messages for one world's robots, counting rejections by reason.
    limits: the bounds every accepted number keeps (Limits.for_world(world) in the processes);
    max_bytes[schema]: the most bytes a message of that schema can take within them (at most
    max_payload), beyond which it is refused unread."""

    def __init__(self, robot_ids, *, limits: Limits | None = None, max_payload: int = MAX_PAYLOAD,
                 log_every: float = 5.0):
        self.robot_ids = frozenset(robot_ids)
        self.limits = limits or Limits()
        self._structs = _structs(self.limits)
        self._typed = {s: msgspec.msgpack.Decoder(struct) for s, struct in self._structs.items()}
        self._known = {s.partition("/")[0] for s in self._structs}
        self._unpack = msgspec.msgpack.Decoder(ext_hook=_no_ext)
        self.max_payload = max_payload
        self.max_bytes = {s: int(min(max_payload, _wire_bound(mi.type_info(struct))))
                          for s, struct in self._structs.items()}
        self.counts: Counter[str] = Counter()
        self._log_every = log_every
        self._last_log = -math.inf

    @classmethod
    def for_world(cls, world, **kwargs) -> "Decoder":
        return cls(world.ids, limits=Limits.for_world(world), **kwargs)

    def decode(self, raw: bytes, expect: str | None = None) -> dict:
        """Decode raw bytes into a validated message dict (of schema `expect` if given); raises
        Rejected. Nothing is built before the bounds hold: a payload longer than its schema's
        max_bytes is refused by its length; its schema name is read (the rest skipped); it is
        decoded typed (a list over its bound refused at its length); only then built (a dict)."""
        bound = self.max_bytes.get(expect, self.max_payload)
        if len(raw) > bound:
            raise Rejected("oversized", f"{len(raw)} bytes > {bound}" + (f" for a {expect}" if expect else ""))
        schema, _ = self._named(_NAMED.decode, raw, expect)
        if len(raw) > self.max_bytes[schema]:
            raise Rejected("oversized", f"{len(raw)} bytes > {self.max_bytes[schema]} for a {schema}")
        _valid(self._typed[schema].decode, raw, schema)
        return self._sent_by_ours(_valid(self._unpack.decode, raw, schema))

    def decode_of(self, raw: bytes, carried: tuple[str, ...]) -> dict:
        """`decode`, for bytes that came on a key carrying the schemas `carried` (SCHEMA_OF_KIND;
        the trace writer's, which takes every kind): with one, validated straight against it (its
        `schema` field is a Literal, so what it accepts is of it), one pass fewer; anything
        else goes through `decode`, which finds why it is refused. The same message, or the
        same refusal, as `decode`."""
        if len(carried) == 1 and len(raw) <= self.max_bytes.get(carried[0], -1):
            try:
                self._typed[carried[0]].decode(raw)
            except Exception:  # noqa: BLE001 - refused: `decode` says why
                return self.decode(raw)
            return self._sent_by_ours(_valid(self._unpack.decode, raw, carried[0]))
        return self.decode(raw)

    def check(self, msg: Any, expect: str | None = None) -> dict:
        """msg itself if it is a valid message (of schema `expect` if given); raises Rejected.
        The types and bounds are checked in C (msgspec, `_structs`), the sender here."""
        schema, struct = self._named(lambda m: msgspec.convert(m, _Named), msg, expect)
        _valid(lambda m: msgspec.convert(m, struct), msg, schema)
        return self._sent_by_ours(msg)

    def _named(self, read: Callable, raw, expect: str | None) -> tuple[str, type]:
        """The schema name `read` finds in raw, and its Struct; Rejected if it is not a
        message of a schema of ours (or not of `expect`)."""
        try:
            schema = read(raw).schema
        except ValidationError as exc:  # no map, or no schema name in it
            raise Rejected("wrong_schema" if "schema`" in str(exc) else "malformed", str(exc)[:120]) from None
        except Exception as exc:  # noqa: BLE001 - garbage input fails in many ways (RecursionError too)
            raise Rejected("malformed", type(exc).__name__) from None
        struct = self._structs.get(schema)
        if struct is None:
            raise Rejected("wrong_version" if schema.partition("/")[0] in self._known else "wrong_schema", schema[:80])
        if expect is not None and schema != expect:
            raise Rejected("wrong_schema", f"{schema[:80]}, expected {expect}")
        return schema, struct

    def _sent_by_ours(self, msg: dict) -> dict:
        robot = msg["header"]["robot"]
        if msg["schema"] != TRACE_META and robot not in self.robot_ids and robot not in ROLES:
            raise Rejected("unknown_robot", robot)
        columns = _TEAM_COLUMNS.get(msg["schema"])
        if columns is not None:
            _team_shape(msg, columns)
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
# can show every field: generated from the Structs (the bounds of any world: `Limits()`).

_RejectedRecord = defstruct("Rejected", [  # a trace's /rejected record (protocol.trace)
    ("schema", Literal[REJECTED]), ("topic", str), ("reason", str), ("length", Annotated[int, Meta(description=(
        "bytes of the payload"))]), ("sha256", Annotated[str, Meta(description="of the whole payload")]),
    ("payload_base64", Annotated[str, Meta(description="its first bytes (at most 256)")])], forbid_unknown_fields=True)


def _json_schema(name: str, struct: type) -> dict:
    """A message's JSON schema (draft 2020-12): its Struct's, with the definitions it uses."""
    defs = msgspec.json.schema(struct)["$defs"]
    own = defs.pop(struct.__name__)
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **own, "title": name, "$defs": defs}


JSON_SCHEMAS = {name: _json_schema(name, struct) for name, struct in {**_ANY_WORLD, REJECTED: _RejectedRecord}.items()}
