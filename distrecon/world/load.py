"""Loading a world: TOML text or a dict -> checked `World`, with faults and overrides laid over it.

`load_world(path, faults=None, overrides=None)` reads the file, lays the faults file's
`[channel]` over it and the overrides (dotted keys, `world.overrides`) over that, and validates
the result table by table (`from_dict`), so an override is checked exactly like the file.
`from_dict(data)` is the same validation for a world built in code (plain dicts and lists as
TOML would give them; dataclasses of `world.model` and numpy values are accepted in their
place), and `to_dict(world)` its inverse: `from_dict(to_dict(w)) == w`. `parse_world` is the
older name of `from_dict`.
A key left out takes its dataclass's default (`Control.polygon_sides`, `Runtime.cmd_timeout`, ...):
every default is written once, in `world.model`, and read from there.
Physics checks that need the controller's geometry (starts clear of walls and of each other,
discrete-time invariance of the safety barrier) live in `control.checks`.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import re
import tomllib
from pathlib import Path
from typing import Any, Callable, Mapping

from distrecon.world import overrides as _overrides
from distrecon.world.union import auto_union_graph, replan_candidates
from distrecon.world.model import (
    AUX_MODES,
    CLASS_K,
    DEFAULT_ALPHA,
    DEFAULT_C,
    DEFAULT_M,
    DEFAULT_RHO,
    DYNAMICS,
    ENGINES,
    HOLD_RELEASES,
    PATROL,
    PHI_KINDS,
    REACHES,
    ORDERS,
    REPLANS,
    RESERVED_IDS,
    RESTART_POLICIES,
    SPEED_BOUNDS,
    WINDOW_MODES,
    Arena,
    Burst,
    ChannelConfig,
    Control,
    DataConfig,
    Hold,
    LinkConfig,
    LocalLayer,
    Nominal,
    Obstacle,
    Outage,
    Partition,
    Patrol,
    Phi,
    PyBulletOptions,
    Reconnection,
    Robot,
    Runtime,
    Safety,
    Unicycle,
    Window,
    World,
)
from distrecon.world.policy import Policy, PolicyError
from distrecon.world.reader import Table as _Table
from distrecon.world.reader import MAX_ITEMS, WorldError

MAX_TIME = 1.0e6  # s: durations and times of a world file (11.6 days)
MAX_TICKS = 10**8  # control ticks of a run
MAX_WINDOWS = 10**6  # reconnection windows of a run
MAX_ROBOTS = 10_000  # robots of a world
PROJECTION_MIN = 1e-3  # m: the smallest unicycle.projection l
LOCAL_HORIZON_MAX = 60.0  # s: the longest a local command may stand ([local] horizon)
# "package.module:callable", an attribute path allowed after the colon (as in entry points)
_IMPORT_PATH = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")


def load_world(path: str | Path, faults: str | Path | None = None,
               overrides: Mapping[str, Any] | None = None) -> World:
    """Read and validate a world file, with a faults file and overrides (dotted keys, see
    `world.overrides`) laid over it. Raises `WorldError` with one clear message, naming the
    faults file or the override when the bad value came from there."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise WorldError(source, "", "an existing world file (no such file)", has_got=False) from None
    except OSError as exc:
        raise WorldError(source, "", f"a readable file ({exc.strerror})", has_got=False) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise WorldError(source, "", f"valid TOML ({exc})", has_got=False) from None
    if faults is not None:
        fdata, _ = load_faults(faults)
        data = merge_faults(data, fdata, str(faults))
    if overrides:
        data = _overrides.apply(data, overrides, source)
    try:
        return from_dict(data, source=source, default_name=path.stem)
    except WorldError as exc:
        override = _overrides.responsible(overrides or {}, exc.key)
        if override is not None:
            raise WorldError(f"{source} with override {override}", exc.key, exc.expected, has_got=False) from None
        if faults is not None and exc.key.startswith("channel"):
            raise WorldError(f"{source} + {faults}", exc.key, exc.expected, has_got=False) from None
        raise


def from_dict(data: Mapping[str, Any], *, source: str = "<dict>", default_name: str = "world",
              check_assets: bool = True) -> World:
    """Validate a world given as data: the tables of a world file as nested dicts (what
    `tomllib` returns, or what code builds), exactly as `load_world` validates a file.

    Values may also be dataclasses of `world.model` (an `Arena`, a `Robot`, a `Safety`, ...),
    tuples and numpy arrays or scalars; they are read as the equivalent TOML values. Units:
    m, s, rad, m/s, Hz. `source` names the world in error messages (and is the folder that
    relative asset paths are resolved against). check_assets=False skips looking for the
    engine's files and importing the nominal controller (a trace read on another machine still
    has its world). Raises `WorldError` (a ValueError) naming the key.

    Minimal example, two single integrators with safety rows only (no [reconnection] table
    needed when there is nothing to reconnect):

        from_dict({"duration": 10.0, "arena": {"x": [-2, 2], "y": [-2, 2]},
                   "communication": {"range": 2.5}, "safety": {"radius": 0.4, "gamma": 2.0},
                   "control": {"rate": 20.0},
                   "robots": [{"id": "a", "start": [-1, 0, 0], "dynamics": "single_integrator",
                               "speed_limit": 1.0, "waypoints": [[1, 0]]},
                              {"id": "b", "start": [1, 0, 0], "dynamics": "single_integrator",
                               "speed_limit": 1.0, "waypoints": [[-1, 0]]}]})
    """
    return _parse(_plain(data), source=source, default_name=default_name, check_assets=check_assets)


def parse_world(data: dict, *, source: str = "<world>", default_name: str = "world",
                check_assets: bool = True) -> World:
    """The older name of `from_dict` (a world already parsed from TOML)."""
    return from_dict(data, source=source, default_name=default_name, check_assets=check_assets)


def to_dict(world: World) -> dict:
    """The world as world-file data (plain dicts, lists, numbers and strings; None values left
    out): `from_dict(to_dict(w), source=w.source) == w`, and `tomli_w.dumps(to_dict(w))` is a
    world file."""
    out = {"name": world.name, "duration": world.duration, "seed": world.seed, "engine": world.engine,
           "arena": _plain(world.arena), "communication": {"range": world.comm_range},
           "safety": _plain(world.safety), "control": _plain(world.control), "patrol": _plain(world.patrol),
           "nominal": _plain(world.nominal), "runtime": _plain(world.runtime),
           "reconnection": _plain(world.reconnection), "pybullet": _plain(world.pybullet),
           "channel": _plain(world.channel), "data": _plain(world.data), "local": _plain(world.local),
           "robots": [_plain(r) for r in world.robots]}
    if world.unicycle is not None:
        out["unicycle"] = _plain(world.unicycle)
    if not world.nominal.params:
        del out["nominal"]["params"]
    if out["reconnection"].pop("union_auto"):  # chosen at load: said as the file said it
        out["reconnection"]["union_graph"] = "auto"
    return out


def _plain(value: Any) -> Any:
    """World data as TOML would give it: dataclasses as tables (None fields left out), tuples
    and arrays as lists, numpy scalars as numbers, policies as their names. A World becomes
    `to_dict(world)`."""
    if isinstance(value, World):
        return to_dict(value)
    if isinstance(value, Policy):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if getattr(value, f.name) is not None}
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    tolist = getattr(value, "tolist", None)  # numpy arrays and scalars
    if tolist is not None and type(value).__module__ == "numpy":
        return _plain(tolist())
    return value


def import_callable(path: str, source: str = "<world>", key: str = "nominal.controller") -> Callable:
    """The callable an import path "package.module:attr[.attr]" names, imported with the
    interpreter's sys.path (an installed package, or a module on PYTHONPATH). Raises one
    WorldError naming `key` when the path is malformed, the import fails or the attribute is
    missing or not callable."""
    if not isinstance(path, str) or not _IMPORT_PATH.match(path):
        raise WorldError(source, key, '"patrol" or an import path "package.module:callable"', path)
    module_name, _, attrs = path.partition(":")
    try:
        obj = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 - whatever the user's module raises, one line
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise WorldError(source, key, f"an importable module (importing {module_name!r} failed: "
                         f"{type(exc).__name__}{': ' + first if first else ''})", path) from None
    for attr in attrs.split("."):
        if not hasattr(obj, attr):
            raise WorldError(source, key, f"a callable in {module_name!r} (it has no {attrs!r})", path)
        obj = getattr(obj, attr)
    if not callable(obj):
        raise WorldError(source, key, f"a callable ({attrs!r} in {module_name!r} is a {type(obj).__name__})", path)
    return obj


def _parse(data: dict, *, source: str, default_name: str, check_assets: bool) -> World:
    top = _Table(source, "", data)
    name = top.string("name", default_name)
    duration = top.number("duration", low=0.0, low_open=True, high=MAX_TIME)
    seed = top.integer("seed", World.seed, low=0, high=2**63 - 1)
    engine = top.string("engine", World.engine, choices=ENGINES)

    arena = _arena(top.table("arena", required=True))
    comm = top.table("communication", required=True)
    comm_range = comm.number("range", low=0.0, low_open=True, high=1e5)
    comm.close()

    safety = _safety(top.table("safety", required=True))
    if safety.radius >= comm_range:
        raise WorldError(source, "safety.radius", f"R_s < R_c = {comm_range:g} m", safety.radius)
    control = _control(top.table("control", required=True))
    patrol = _patrol(top.table("patrol"))
    runtime = _runtime(top.table("runtime"))

    robots_raw = top.raw("robots")
    if not isinstance(robots_raw, list) or not robots_raw or len(robots_raw) > MAX_ROBOTS:
        raise WorldError(source, "robots", f"a non-empty array of at most {MAX_ROBOTS} [[robots]] tables",
                         robots_raw if not isinstance(robots_raw, list) else f"{len(robots_raw)} tables")
    robots = tuple(_robot(_Table(source, f"robots[{k}]", r)) for k, r in enumerate(robots_raw))
    ids = [r.id for r in robots]
    for k, rid in enumerate(ids):
        if ids.index(rid) != k:
            raise WorldError(source, f"robots[{k}].id", "a unique robot id", rid)

    unicycle = None
    if top.has("unicycle") or any(r.dynamics == "unicycle" for r in robots):
        if not top.has("unicycle"):
            raise WorldError(source, "unicycle", "a [unicycle] table (some robots are unicycles)",
                             has_got=False)
        unicycle = _unicycle(top.table("unicycle"))

    reconnection = _reconnection(top.table("reconnection"), robots, comm_range, top.has("reconnection"), duration)
    nominal = _nominal(top.table("nominal"), check_assets)
    pyb = _pybullet(top.table("pybullet"))
    channel = _channel(top.table("channel"), ids)
    data = _data(top.table("data"))
    local = _local(top.table("local"), runtime, control)
    top.close()

    world = World(name=name, source=source, arena=arena, robots=robots, comm_range=comm_range,
                  safety=safety, control=control, reconnection=reconnection, patrol=patrol,
                  duration=duration, seed=seed, unicycle=unicycle, runtime=runtime, engine=engine,
                  pybullet=pyb, channel=channel, data=data, nominal=nominal, local=local)
    _check_consistency(world)
    _check_engine(world, "engine", check_assets)
    return world


def _probability(t: _Table, name: str, default: float) -> float:
    return t.number(name, default, low=0.0, high=1.0)


def _link(t: _Table) -> LinkConfig:
    burst = None
    if t.has("burst"):
        b = t.table("burst")
        burst = Burst(**{f: _probability(b, f, getattr(Burst, f))
                         for f in ("p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad")})
        b.close()
    d = LinkConfig
    bw = t.number("bandwidth", d.bandwidth, low=0.0, low_open=True, high=1e12)
    link = LinkConfig(latency=t.number("latency", d.latency, low=0.0, high=3600.0),
                      jitter=t.number("jitter", d.jitter, low=0.0, high=3600.0),
                      loss=_probability(t, "loss", d.loss), duplicate=_probability(t, "duplicate", d.duplicate),
                      reorder=_probability(t, "reorder", d.reorder),
                      reorder_delay=t.number("reorder_delay", d.reorder_delay, low=0.0, high=3600.0),
                      bandwidth=bw, burst=burst)
    t.close()
    return link


def _interval(t: _Table) -> tuple[float, float]:
    start = t.number("start", low=0.0, high=MAX_TIME)
    end = t.number("end", low=start, low_open=True, high=MAX_TIME, what=f"a time after start = {start:g} s")
    return start, end


def _channel(t: _Table, ids: list[str]) -> ChannelConfig:
    outages, partitions = [], []
    for k, raw in enumerate(t.items("outages", "{robot, start, end} tables")):
        o = _Table(t.source, t.key(f"outages[{k}]"), raw)
        robot = o.string("robot", choices=tuple(ids))
        start, end = _interval(o)
        o.close()
        outages.append(Outage(robot, start, end))
    for k, raw in enumerate(t.items("partitions", "{robots, start, end} tables")):
        p = _Table(t.source, t.key(f"partitions[{k}]"), raw)
        robots = p.raw("robots")
        if not isinstance(robots, list) or not robots or any(r not in ids for r in robots):
            p.fail("robots", f"a non-empty list of robot ids from [[robots]] ({', '.join(ids)})", robots)
        start, end = _interval(p)
        p.close()
        partitions.append(Partition(tuple(robots), start, end))
    d = ChannelConfig
    c = ChannelConfig(seed=d.seed if t.raw("seed", None) is None else t.integer("seed", low=0, high=2**63 - 1),
                      base=t.point("base", t.raw("base", list(d.base))),  # type: ignore[arg-type]
                      range=t.number("range", d.range, low=0.0, low_open=True, high=1e7),
                      uplink=_link(t.table("uplink")), downlink=_link(t.table("downlink")),
                      outages=tuple(outages), partitions=tuple(partitions),
                      queue_limit=t.integer("queue_limit", d.queue_limit, low=1, high=2**40))
    t.close()
    return c


def _data(t: _Table) -> DataConfig:
    d = DataConfig
    out = DataConfig(item_size=t.integer("item_size", d.item_size, low=1, high=2**30),
                     item_period=t.number("item_period", d.item_period, low=1e-3, high=MAX_TIME),
                     mesh_bandwidth=t.number("mesh_bandwidth", d.mesh_bandwidth, low=0.0, low_open=True, high=1e12),
                     enabled=t.boolean("enabled", d.enabled))
    t.close()
    return out


def _local(t: _Table, runtime: Runtime, control) -> LocalLayer:
    """[local]: `after` must leave the agent time to take over before the world's watchdog
    (runtime.cmd_timeout) stops the robot, and a local command must outlive one control tick
    (checked where the layer runs: a slow control rate is no error in a world without it)."""
    dt = 1.0 / control.rate
    enabled = t.boolean("enabled", LocalLayer.enabled)
    if enabled and dt > LOCAL_HORIZON_MAX:
        raise WorldError(t.source, "control.rate", f"at least 1/{LOCAL_HORIZON_MAX:g} Hz with [local] enabled (a local "
                         f"command must outlive a control tick, for at most {LOCAL_HORIZON_MAX:g} s)", control.rate)
    lo = LocalLayer(enabled=enabled,
                    after=t.number("after", LocalLayer.after, low=0.0, high=runtime.cmd_timeout, high_open=True),
                    horizon=t.number("horizon", max(LocalLayer.horizon, dt) if enabled else LocalLayer.horizon,
                                     low=dt if enabled else 0.0, low_open=not enabled, high=LOCAL_HORIZON_MAX))
    t.close()
    return lo


def merge_faults(world_data: dict, faults_data: dict, faults_source: str) -> dict:
    """The world's TOML data with a faults file laid over it. A faults file holds a [channel]
    table (merged key by key into the world's) and an optional description."""
    allowed = {"channel", "description"}
    for key in faults_data:
        if key not in allowed:
            raise WorldError(faults_source, key, "a faults file key: channel or description", has_got=False)

    def merge(base: dict, over: dict) -> dict:
        out = copy.deepcopy(base)
        for k, v in over.items():
            out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
        return out

    return merge(world_data, {"channel": faults_data.get("channel", {})})


def load_faults(path: str | Path) -> tuple[dict, str]:
    """A faults file's data and text; errors as WorldError naming the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError:
        raise WorldError(str(path), "", "an existing faults file (no such file)", has_got=False) from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        raise WorldError(str(path), "", f"valid TOML ({exc})", has_got=False) from None


def _pybullet(t: _Table) -> PyBulletOptions:
    d = PyBulletOptions
    o = PyBulletOptions(robot=t.string("robot", d.robot),
                        wheel_radius=t.number("wheel_radius", d.wheel_radius, low=0.0, low_open=True, high=10.0),
                        wheel_torque=t.number("wheel_torque", d.wheel_torque, low=0.0, low_open=True, high=1e4),
                        physics_rate=t.number("physics_rate", d.physics_rate, low=1.0, high=10000.0))
    t.close()
    return o


def _check_engine(w: World, key: str, check_assets: bool = True) -> None:
    """What the PyBullet engine needs: differential-drive robots, a model file, whole physics
    steps per control tick (so lockstep stays deterministic)."""
    if w.engine != "pybullet":
        return
    bad = [r.id for r in w.robots if r.dynamics != "unicycle"]
    if bad:
        raise WorldError(w.source, key, "the kinematic engine for single-integrator robots "
                         f"(the PyBullet engine drives differential-drive unicycles; {', '.join(bad)} are not)",
                         w.engine)
    ratio = w.pybullet.physics_rate / w.control.rate
    if abs(ratio - round(ratio)) > 1e-9:
        raise WorldError(w.source, "pybullet.physics_rate",
                         f"an integer multiple of control.rate = {w.control.rate:g} Hz", w.pybullet.physics_rate)
    path = w.pybullet.robot_path(w.source)
    if check_assets and not path.is_file():
        raise WorldError(w.source, "pybullet.robot", f"an existing URDF file (looked for {path})", w.pybullet.robot)


def _arena(t: _Table) -> Arena:
    x = t.point("x", t.raw("x"))
    y = t.point("y", t.raw("y"))
    if not x[0] < x[1]:
        t.fail("x", "[x_min, x_max] with x_min < x_max", list(x))
    if not y[0] < y[1]:
        t.fail("y", "[y_min, y_max] with y_min < y_max", list(y))
    obstacles = []
    raw = t.raw("obstacles", [])
    if not isinstance(raw, list) or len(raw) > MAX_ITEMS:
        t.fail("obstacles", "an array of {center = [x, y], radius = r} tables", raw)
    for k, o in enumerate(raw):
        ot = _Table(t.source, t.key(f"obstacles[{k}]"), o)
        center = ot.point("center", ot.raw("center"))
        radius = ot.number("radius", low=0.0, low_open=True, high=1e5)
        ot.close()
        obstacles.append(Obstacle(center=center, radius=radius))  # type: ignore[arg-type]
    t.close()
    return Arena(x=x, y=y, obstacles=tuple(obstacles))  # type: ignore[arg-type]


def _safety(t: _Table) -> Safety:
    s = Safety(radius=t.number("radius", low=0.0, low_open=True, high=1e4),
               gamma=t.number("gamma", low=0.0, low_open=True, high=1e6),
               class_k=t.string("class_k", Safety.class_k, choices=CLASS_K))
    t.close()
    return s


def _control(t: _Table) -> Control:
    d = Control
    c = Control(rate=t.number("rate", low=0.0, low_open=True, high=10000.0),
                speed_bound=t.string("speed_bound", d.speed_bound, choices=SPEED_BOUNDS),
                polygon_sides=t.integer("polygon_sides", d.polygon_sides, low=4, high=64),
                # the slack is an exact penalty only while W exceeds the rows' multipliers; these
                # are O(1) for the worlds' speeds, and W = 0.1 already lets slack in needlessly
                slack_weight=t.number("slack_weight", d.slack_weight, low=100.0, high=1e10),
                dense_max_robots=t.integer("dense_max_robots", d.dense_max_robots, low=0, high=10_000),
                mu_cap=t.number("mu_cap", d.mu_cap, low=2.0, high=1e10))
    t.close()
    return c


def _patrol(t: _Table) -> Patrol:
    p = Patrol(gain=t.number("gain", Patrol.gain, low=0.0, low_open=True, high=1e3),
               arrive_radius=t.number("arrive_radius", Patrol.arrive_radius, low=0.0, low_open=True, high=1e4))
    t.close()
    return p


def _runtime(t: _Table) -> Runtime:
    d = Runtime
    r = Runtime(cmd_timeout=t.number("cmd_timeout", d.cmd_timeout, low=0.0, low_open=True, high=3600.0),
                state_timeout=t.number("state_timeout", d.state_timeout, low=0.0, low_open=True, high=3600.0),
                aux=t.string("aux", d.aux, choices=AUX_MODES),
                delay_margin=t.number("delay_margin", d.delay_margin, low=0.0, high=60.0),
                model_error=t.number("model_error", d.model_error, low=0.0, high=10.0),
                margin_budget=t.number("margin_budget", d.margin_budget, low=0.0, low_open=True, high=1e3),
                nominal_grace=t.number("nominal_grace", d.nominal_grace, low=0.0, high=1.0),
                restart=t.string("restart", d.restart, choices=RESTART_POLICIES),
                max_restarts=t.integer("max_restarts", d.max_restarts, low=0, high=1000),
                restart_delay=t.number("restart_delay", d.restart_delay, low=0.0, high=3600.0),
                agents_per_process=t.integer("agents_per_process", d.agents_per_process, low=1, high=100_000),
                max_unsolved_share=t.number("max_unsolved_share", d.max_unsolved_share, low=0.0, high=1.0))
    t.close()
    return r


def _unicycle(t: _Table) -> Unicycle:
    # l >= 1 mm: the control point's speed through the wheels is ~ l x the turn rate, which a
    # vanishing l takes to nothing (a closing speed of 0: no deadline can be promised)
    u = Unicycle(projection=t.number("projection", low=PROJECTION_MIN, high=10.0),
                 track_width=t.number("track_width", low=0.0, low_open=True, high=10.0),
                 wheel_speed_limit=t.number("wheel_speed_limit", low=0.0, low_open=True, high=1e3))
    t.close()
    return u


def _robot(t: _Table) -> Robot:
    rid = t.string("id")
    if not rid or len(rid) > 64 or not all(ch.isascii() and (ch.isalnum() or ch in "_-") for ch in rid):
        t.fail("id", "an id of 1-64 letters, digits, '_' or '-' (it becomes part of a key)", rid)
    if rid in RESERVED_IDS:
        t.fail("id", f"an id that is not a process's name ({', '.join(RESERVED_IDS)})", rid)
    start = t.point("start", t.raw("start"), 3)
    dynamics = t.string("dynamics", choices=DYNAMICS)
    speed_limit = t.number("speed_limit", low=0.0, low_open=True, high=1e3)
    patrol_speed = t.number("patrol_speed", speed_limit, low=0.0, high=speed_limit,
                            what=f"a number in [0, speed_limit = {speed_limit:g}]")
    raw = t.raw("waypoints", None)
    if raw is None:
        waypoints = (start[:2],)
    else:
        if not isinstance(raw, list) or not raw or len(raw) > MAX_ITEMS:
            t.fail("waypoints", f"a non-empty list of at most {MAX_ITEMS} [x, y] points", raw)
        waypoints = tuple(t.point("waypoints", p) for p in raw)
    raw = t.raw("region", [])
    if not isinstance(raw, list) or len(raw) > MAX_ITEMS:
        t.fail("region", f"a list of at most {MAX_ITEMS} [x, y] points (its convex hull holds the task)", raw)
    region = tuple(t.point("region", p) for p in raw)
    t.close()
    return Robot(id=rid, start=start, dynamics=dynamics, speed_limit=speed_limit,  # type: ignore[arg-type]
                 patrol_speed=patrol_speed, waypoints=waypoints, region=region)  # type: ignore[arg-type]


def _reconnection(t: _Table, robots: tuple[Robot, ...], comm_range: float, present: bool,
                  duration: float) -> Reconnection:
    """[reconnection]. Without the table the policy is "nominal" and the union graph empty;
    union_graph = "auto" chooses it from the tasks (`world.union`).
    c, rho, alpha and [reconnection.window] are required only when there is something to
    reconnect (a scheduling policy and a non-empty union graph); otherwise they default to
    DEFAULT_* and one window spanning the run (they are then only reported)."""
    ids = [r.id for r in robots]
    raw_policy = t.string("policy", "adaptive_ptcbf" if present else "nominal")
    try:
        policy = Policy.parse(raw_policy)
    except PolicyError as exc:
        t.fail("policy", str(exc), raw_policy)
    raw_edges = t.raw("union_graph", [])
    replan = t.string("replan", Reconnection.replan, choices=REPLANS)
    auto = raw_edges == "auto"
    if auto:
        choose = replan_candidates if replan == "window" else auto_union_graph
        raw_edges = [list(e) for e in choose(robots, comm_range)]
    if not isinstance(raw_edges, list) or len(raw_edges) > MAX_ITEMS:
        t.fail("union_graph", 'a list of [id, id] pairs, or "auto"', raw_edges)
    edges: list[tuple[str, str]] = []
    seen: set[frozenset] = set()
    for e in raw_edges:
        if (not isinstance(e, list) or len(e) != 2 or not all(isinstance(x, str) for x in e)):
            t.fail("union_graph", "pairs of robot ids such as [\"r1\", \"r2\"]", e)
        a, b = e
        for x in (a, b):
            if x not in ids:
                t.fail("union_graph", f"robot ids from [[robots]] ({', '.join(ids)})", x)
        if a == b:
            t.fail("union_graph", "an edge between two different robots", e)
        if frozenset(e) in seen:
            t.fail("union_graph", "each edge once", e)
        seen.add(frozenset(e))
        edges.append((a, b))
    reconnects = policy.schedules and bool(edges)
    why = f"this key (policy {policy} reconnects the union graph)"

    def needed(name: str, default):
        if reconnects and not t.has(name):
            t.fail(name, why, has_got=False)
        return ... if reconnects else default

    # c >= 1e-9: Tp ~ 1 / c, and below that the deadline of a far pair leaves the floats (inf Tp, NaN rows)
    c = t.number("c", needed("c", DEFAULT_C), low=1e-9, high=1e6)
    rho = t.number("rho", needed("rho", DEFAULT_RHO), low=0.0, high=1.0, low_open=True, high_open=True)
    alpha = t.number("alpha", needed("alpha", DEFAULT_ALPHA), low=0.0, low_open=True, high=1e6)
    m = t.integer("m", DEFAULT_M, low=2, high=64, what="an even integer in [2, 64]")
    if m % 2:
        t.fail("m", "a positive even integer", m)
    if t.has("window") or reconnects:
        needed("window", None)
        window = _window(t.table("window", required=True))
    else:
        window = Window(mode="periodic", length=duration)  # one window: the whole run
    phi = _phi(t.table("phi"))
    hold = _hold(t.table("hold"))
    d = Reconnection
    accept = t.boolean("accept_infeasible", d.accept_infeasible)
    reach = t.string("reach", d.reach, choices=REACHES)
    margin = t.number("reach_margin", low=0.0, high=1e3) if t.has("reach_margin") else d.reach_margin
    lost_after = t.number("lost_after", d.lost_after, low=0.0, high=1e6)
    order = t.string("order", d.order, choices=ORDERS)
    t.close()
    return Reconnection(policy=policy, c=c, rho=rho, alpha=alpha, m=m, union_graph=tuple(edges),
                        window=window, phi=phi, hold=hold, accept_infeasible=accept, reach=reach,
                        reach_margin=margin, union_auto=auto, replan=replan, lost_after=lost_after,
                        order=order)


def _nominal(t: _Table, check_import: bool) -> Nominal:
    """[nominal]: controller = "patrol" (default) or "package.module:callable", and a params
    table for the factory. The import path is checked for form always and imported (the
    callable looked up, not called) when check_import."""
    spec = t.string("controller", Nominal.controller)
    params = t.raw("params", {})
    if not isinstance(params, dict):
        t.fail("params", "a table of keyword arguments for the controller's factory", params)
    for k in params:
        if not k.isidentifier():
            t.fail(f"params.{k}", "a keyword argument name (letters, digits, '_')", has_got=False)
    if spec == PATROL:
        if params:
            t.fail("params", "no params for the built-in patrol (its options are the [patrol] table and "
                   "each robot's waypoints)", has_got=False)
    elif not _IMPORT_PATH.match(spec):
        t.fail("controller", '"patrol" or an import path "package.module:callable"', spec)
    elif check_import:
        import_callable(spec, t.source, t.key("controller"))
    t.close()
    return Nominal(controller=spec, params=copy.deepcopy(params))


def _window(t: _Table) -> Window:
    mode = t.string("mode", choices=WINDOW_MODES)
    length = t.number("length", low=0.0, low_open=True, high=MAX_TIME)
    start = t.number("start", Window.start, low=0.0, high=MAX_TIME)
    tmax = t.number("t_max_trigger", Window.t_max_trigger, low=0.0, low_open=True, high=length, high_open=True,
                    what=f"seconds after the window start in (0, length = {length:g})")
    t.close()
    return Window(mode=mode, length=length, start=start, t_max_trigger=tmax)


def _phi(t: _Table) -> Phi:
    p = Phi(kind=t.string("kind", Phi.kind, choices=PHI_KINDS),
            gain=t.number("gain", Phi.gain, low=0.0, low_open=True, high=1e6),
            offset=t.number("offset", Phi.offset, low=-1e12, high=1e12),
            steepness=t.number("steepness", Phi.steepness, low=0.0, low_open=True, high=1e6),
            midpoint=t.number("midpoint", Phi.midpoint, low=0.0, high=MAX_TIME))
    t.close()
    return p


def _hold(t: _Table) -> Hold:
    h = Hold(dwell=t.number("dwell", Hold.dwell, low=0.0, high=MAX_TIME),
             margin=t.number("margin", Hold.margin, low=0.0, high=1e3),
             release=t.string("release", Hold.release, choices=HOLD_RELEASES))
    t.close()
    return h


def _check_consistency(w: World) -> None:
    """Checks across tables that need no control geometry (those are `control.checks`)."""
    src = w.source
    if w.ticks > MAX_TICKS:
        raise WorldError(src, "duration", f"at most {MAX_TICKS} control ticks (duration x control.rate)", w.duration)
    if w.duration < w.control.dt * (1 - 1e-9):  # a run without a control tick would be "complete, safe", doing nothing
        raise WorldError(src, "duration", f"at least one control tick ({w.control.dt:g} s at control.rate "
                         f"{w.control.rate:g} Hz)", w.duration)
    if (w.duration - w.reconnection.window.start) / w.reconnection.window.length > MAX_WINDOWS:
        raise WorldError(src, "reconnection.window.length", f"a window length giving at most {MAX_WINDOWS} windows "
                         f"in the run's {w.duration:g} s", w.reconnection.window.length)
    if w.hold_radius_ctrl <= w.safe_radius_ctrl:
        raise WorldError(src, "communication.range", "R_c - 2 l - hold margin > R_s + 2 l (the control points' "
                         f"radii; l = {w.projection:g} m)", w.comm_range)
    if w.control.mu_cap <= 1.0 + w.reconnection.alpha:
        raise WorldError(src, "control.mu_cap", f"a cap above mu(0) = 1 + alpha = "
                         f"{1 + w.reconnection.alpha:g}", w.control.mu_cap)
    if w.control.speed_bound == "polygon" and w.control.polygon_sides % 2:
        raise WorldError(src, "control.polygon_sides", "an even number of sides (>= 4)",
                         w.control.polygon_sides)
