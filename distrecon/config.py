"""World files: TOML loaded and validated once into frozen dataclasses.

A world file describes one experiment: the arena, the robots and their patrols, the radios
(R_c), the safety barrier (R_s, gamma), the reconnection method and its schedule, the control
rate, the duration and the seed. Everything downstream takes the `World` dataclass; nothing
re-reads TOML. Every problem is reported as one `WorldError` naming the file, the key and what
was expected. Unknown keys are errors, so a typo never passes silently.

Units: metres, seconds, radians, m/s, rad/s, Hz.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from distrecon.policies import Policy, PolicyError

DYNAMICS = ("single_integrator", "unicycle")
CLASS_K = ("linear", "cubic")
WINDOW_MODES = ("periodic", "cyclic")
PHI_KINDS = ("paper", "logistic")
SPEED_BOUNDS = ("polygon", "box")
AUX_MODES = ("channel", "direct")
ENGINES = ("kinematic", "pybullet")


class WorldError(ValueError):
    """A world file that cannot be used. `str()` is the one message shown to the user."""

    def __init__(self, source: str, key: str, expected: str, got: Any = None, *, has_got: bool = True):
        self.source, self.key, self.expected = source, key, expected
        where = f"{source}: {key}" if key else source
        msg = f"{where}: expected {expected}"
        if has_got:
            msg += f", got {got!r}"
        super().__init__(msg)


# --------------------------------------------------------------------------------------------
# The dataclasses


@dataclass(frozen=True)
class Obstacle:
    """A static disc obstacle: centre (m) and radius (m)."""

    center: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class Arena:
    """Axis-aligned arena [x_min, x_max] x [y_min, y_max] (m) with disc obstacles."""

    x: tuple[float, float]
    y: tuple[float, float]
    obstacles: tuple[Obstacle, ...] = ()

    @property
    def diagonal(self) -> float:
        """D, the arena diagonal (m): the largest possible separation of two robots."""
        return math.hypot(self.x[1] - self.x[0], self.y[1] - self.y[0])


@dataclass(frozen=True)
class Robot:
    """One robot of the team.

    start: (x m, y m, yaw rad). speed_limit: a_i, bound on ||u_i|| of its control point (m/s).
    patrol_speed: saturation of the nominal patrol (m/s). waypoints: patrol route (m), visited
    in a cycle; one waypoint means "stay there".
    """

    id: str
    start: tuple[float, float, float]
    dynamics: str
    speed_limit: float
    patrol_speed: float
    waypoints: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Safety:
    """Inter-robot safety barrier h_s = ||x_i - x_j||^2 - R_s^2 with class-K term."""

    radius: float  # R_s, centre to centre, m
    gamma: float  # class-K gain (linear: 1/s; cubic: 1/(s m^4))
    class_k: str = "linear"


@dataclass(frozen=True)
class Unicycle:
    """Near-identity projection and wheel limits shared by every unicycle of the world."""

    projection: float  # l, m: the control point is l ahead of the axle
    track_width: float  # b, m: distance between the two driven wheels
    wheel_speed_limit: float  # m/s at the rim of each driven wheel


@dataclass(frozen=True)
class Control:
    """Coordinator tick and QP options."""

    rate: float  # Hz
    speed_bound: str = "polygon"  # ||u_i|| <= a_i as an inscribed polygon, or a box
    polygon_sides: int = 12
    slack_weight: float = 1.0e4  # linear penalty per unit of slack (row units: m^2/s)
    dense_max_robots: int = 9  # PIQP dense up to this many robots, sparse beyond (measured crossover ~10)
    mu_cap: float = 1.0e4  # mu(t) never exceeds this (the blow-up near Tp is capped)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate


@dataclass(frozen=True)
class Phi:
    """Temporal term phi(s) of the spatio-temporal weight, s = t - t_k (window start).

    paper:    phi(s) = gain * s / (s_max - s) + offset
    logistic: phi(s) = gain * sigma(steepness * (s - midpoint)) / (1 - s / s_max) + offset
              (a logistic ramp that blows up at s_max; sigma is the logistic function)
    s_max = t_max_trigger - t_k.
    """

    kind: str = "paper"
    gain: float = 0.4
    offset: float = 1.0
    steepness: float = 2.0  # 1/s, logistic only
    midpoint: float | None = None  # s after the window start, logistic only; default s_max / 2


@dataclass(frozen=True)
class Window:
    """Reconnection windows.

    periodic: window k is [start + kT, start + (k+1)T).
    cyclic:   a new cycle begins as soon as every required edge of the current one is done
              (connected and held); each cycle's deadline is its start + T.
    t_max_trigger: latest trigger time after the window start (s); None derives it as
              T - Tp_max so that a trigger at the latest still reconnects inside the window.
    """

    mode: str
    length: float  # T, s
    start: float = 0.0  # t0, s
    t_max_trigger: float | None = None


@dataclass(frozen=True)
class Hold:
    """What happens after an edge reconnects: the hold CBF keeps the pair within
    R_c - margin while it exchanges data, then the edge is done. release = "dwell": after
    `dwell` seconds; "exchange": when the agents report their exchange complete over the
    auxiliary layer, or after `dwell` seconds at the most."""

    dwell: float = 1.0  # s
    margin: float = 0.05  # m
    release: str = "dwell"


@dataclass(frozen=True)
class Reconnection:
    policy: Policy
    c: float
    rho: float
    alpha: float
    m: int
    union_graph: tuple[tuple[str, str], ...]
    window: Window
    phi: Phi
    hold: Hold
    accept_infeasible: bool = False


@dataclass(frozen=True)
class Patrol:
    """Nominal patrol controller: u_nom = sat(gain * (waypoint - p), patrol_speed)."""

    gain: float = 1.0  # 1/s
    arrive_radius: float = 0.15  # m: the next waypoint is taken inside this radius


@dataclass(frozen=True)
class PyBulletOptions:
    """The PyBullet engine: the robot model and its drive."""

    robot: str = "assets/diffbot/diffbot.urdf"  # URDF, relative to the world file's folder
    wheel_radius: float = 0.05  # m, must match the URDF
    wheel_torque: float = 0.5  # N m, the most each wheel motor gives
    physics_rate: float = 240.0  # Hz, an integer multiple of the control rate

    def robot_path(self, world_source: str) -> Path:
        path = Path(self.robot)
        return path if path.is_absolute() else Path(world_source).resolve().parent / path


@dataclass(frozen=True)
class Burst:
    """Gilbert-Elliott bursty loss: a two-state (good/bad) Markov chain per link, stepped once per
    message; a message is lost with loss_good or loss_bad depending on the state."""

    p_good_to_bad: float = 0.0
    p_bad_to_good: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0


@dataclass(frozen=True)
class LinkConfig:
    """One direction of the auxiliary layer (per robot): robot->base (uplink) or base->robot."""

    latency: float = 0.0  # s
    jitter: float = 0.0  # s, the delay is latency + U(-jitter, +jitter), never negative
    loss: float = 0.0  # probability a message is lost, independently
    duplicate: float = 0.0  # probability a delivered message is delivered twice
    reorder: float = 0.0  # probability a message is held back by reorder_delay (overtaken)
    reorder_delay: float = 0.1  # s
    bandwidth: float | None = None  # bytes/s; None: unlimited
    burst: Burst | None = None

    @property
    def perfect(self) -> bool:
        return self == LinkConfig()


@dataclass(frozen=True)
class Outage:
    robot: str
    start: float  # s
    end: float  # s


@dataclass(frozen=True)
class Partition:
    """`robots` lose the auxiliary layer and their short-range links to everyone else."""

    robots: tuple[str, ...]
    start: float  # s
    end: float  # s


@dataclass(frozen=True)
class ChannelConfig:
    """The explicit model of the auxiliary layer (and of who can reach whom on the mesh)."""

    seed: int | None = None  # None: the world's seed (so --seed changes the channel's draws too)
    base: tuple[float, float] = (0.0, 0.0)  # the base station, m
    range: float | None = None  # m from the base; None: everywhere
    uplink: LinkConfig = field(default_factory=LinkConfig)
    downlink: LinkConfig = field(default_factory=LinkConfig)
    outages: tuple[Outage, ...] = ()
    partitions: tuple[Partition, ...] = ()
    queue_limit: int = 1_000_000  # bytes waiting on a bandwidth-capped link before tail drop


@dataclass(frozen=True)
class DataConfig:
    """Bulk data: each agent produces an item of item_size bytes every item_period seconds; two
    agents within R_c exchange what the other lacks at mesh_bandwidth bytes/s."""

    item_size: int = 200_000  # bytes
    item_period: float = 2.0  # s
    mesh_bandwidth: float = 5.0e6  # bytes/s per short-range link
    enabled: bool = True  # False: no beacons, bundles or reports (a hold then ends on its dwell)


@dataclass(frozen=True)
class Runtime:
    """Options of the distributed runtime (processes over Zenoh)."""

    cmd_timeout: float = 0.5  # s: a world stops a robot whose last valid command is older
    state_timeout: float = 0.5  # s: the coordinator treats an older state as unknown
    aux: str = "channel"
    delay_margin: float = 0.0  # s of loop delay the coordinator cannot see, added to its safety margins
    restart: str = "never"  # `up` restarts a process that dies: "never" or "on-failure"
    max_restarts: int = 3  # per process
    agents_per_process: int = 1  # `up` hosts this many robots' agents in one process


@dataclass(frozen=True)
class World:
    """A validated world file. `robots` keeps the file's order; arrays are indexed by it."""

    name: str
    source: str
    arena: Arena
    robots: tuple[Robot, ...]
    comm_range: float  # R_c, m
    safety: Safety
    control: Control
    reconnection: Reconnection
    patrol: Patrol
    duration: float  # s
    seed: int
    unicycle: Unicycle | None = None
    runtime: Runtime = field(default_factory=Runtime)
    engine: str = "kinematic"
    pybullet: PyBulletOptions = field(default_factory=PyBulletOptions)
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    data: DataConfig = field(default_factory=DataConfig)

    @property
    def n(self) -> int:
        return len(self.robots)

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.robots)

    def index(self, robot_id: str) -> int:
        return self.ids.index(robot_id)

    @property
    def ticks(self) -> int:
        """K, the run's last tick: states are published for ticks 0..K (t = k dt), commands
        for 0..K-1. Every process derives it from here so that all agree."""
        return int(round(self.duration * self.control.rate))

    @property
    def union_edges(self) -> tuple[tuple[int, int], ...]:
        """E_u as index pairs (i < j), in file order."""
        out = []
        for a, b in self.reconnection.union_graph:
            i, j = self.index(a), self.index(b)
            out.append((min(i, j), max(i, j)))
        return tuple(out)

    @property
    def projection(self) -> float:
        """l of the control points (0 for a team of single integrators), m."""
        has_unicycle = any(r.dynamics == "unicycle" for r in self.robots)
        return self.unicycle.projection if has_unicycle and self.unicycle else 0.0

    @property
    def safe_radius_ctrl(self) -> float:
        """R_s for the control points, R_s + 2 l: keeps the robot centres R_s apart (m)."""
        return self.safety.radius + 2.0 * self.projection

    @property
    def comm_radius_ctrl(self) -> float:
        """R_c for the control points, R_c - 2 l: control points within it put the robot
        centres within R_c (m). The reconnection rows target it."""
        return self.comm_range - 2.0 * self.projection

    @property
    def hold_radius_ctrl(self) -> float:
        """The radius the hold CBF keeps a connected pair within (control points, m)."""
        return self.comm_radius_ctrl - self.reconnection.hold.margin

    def with_overrides(self, *, policy: Policy | None = None, duration: float | None = None,
                       seed: int | None = None, engine: str | None = None, aux: str | None = None) -> "World":
        """A copy with CLI overrides applied."""
        from dataclasses import replace

        w = self
        if aux is not None:
            if aux not in AUX_MODES:
                raise WorldError("--aux", "", f"one of {', '.join(AUX_MODES)}", aux)
            w = replace(w, runtime=replace(w.runtime, aux=aux))
        if engine is not None:
            w = replace(w, engine=engine)
            _check_engine(w, "--engine")
        if policy is not None:
            w = replace(w, reconnection=replace(w.reconnection, policy=policy))
        if duration is not None:
            if not (math.isfinite(duration) and duration > 0):
                raise WorldError("--duration", "", "a positive number of seconds", duration)
            w = replace(w, duration=float(duration))
        if seed is not None:
            w = replace(w, seed=int(seed))
        return w


# --------------------------------------------------------------------------------------------
# Reading tables with errors that name the file and the key


class _Table:
    """A TOML table being read: every key read is marked, and `close()` rejects the rest."""

    def __init__(self, source: str, path: str, data: Any):
        self.source, self.path = source, path
        if not isinstance(data, dict):
            raise WorldError(source, path or "(top level)", "a table", data)
        self.data = data
        self.seen: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def fail(self, name: str, expected: str, got: Any = None, *, has_got: bool = True):
        raise WorldError(self.source, self.key(name), expected, got, has_got=has_got)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = ..., ) -> Any:
        self.seen.add(name)
        if name not in self.data:
            if default is ...:
                self.fail(name, "this required key", has_got=False)
            return default
        return self.data[name]

    def table(self, name: str, required: bool = False) -> "_Table":
        value = self.raw(name, ... if required else {})
        return _Table(self.source, self.key(name), value)

    def number(self, name: str, default: Any = ..., *, low: float | None = None,
               high: float | None = None, low_open: bool = False, high_open: bool = False,
               what: str | None = None) -> float:
        value = self.raw(name, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        return self.check_number(name, value, low, high, low_open, high_open, what)

    def check_number(self, name, value, low=None, high=None, low_open=False, high_open=False,
                     what=None) -> float:
        expected = what or _range_text(low, high, low_open, high_open)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(name, expected, value)
        value = float(value)
        if not math.isfinite(value):
            self.fail(name, expected, value)
        if low is not None and (value < low or (low_open and value == low)):
            self.fail(name, expected, value)
        if high is not None and (value > high or (high_open and value == high)):
            self.fail(name, expected, value)
        return value

    def integer(self, name: str, default: Any = ..., *, low: int | None = None,
                what: str | None = None) -> int:
        value = self.raw(name, default)
        expected = what or ("an integer" + (f" >= {low}" if low is not None else ""))
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(name, expected, value)
        if low is not None and value < low:
            self.fail(name, expected, value)
        return int(value)

    def string(self, name: str, default: Any = ..., *, choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(name, default)
        expected = f"one of {', '.join(repr(c) for c in choices)}" if choices else "a string"
        if not isinstance(value, str) or (choices and value not in choices):
            self.fail(name, expected, value)
        return value

    def boolean(self, name: str, default: Any = ...) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            self.fail(name, "true or false", value)
        return value

    def point(self, name: str, value: Any, dim: int = 2) -> tuple[float, ...]:
        expected = f"a list of {dim} finite numbers"
        if not isinstance(value, list) or len(value) != dim:
            self.fail(name, expected, value)
        return tuple(self.check_number(name, v, what=expected) for v in value)

    def close(self) -> None:
        unknown = sorted(set(self.data) - self.seen)
        if unknown:
            known = ", ".join(sorted(self.seen)) or "none"
            raise WorldError(self.source, self.key(unknown[0]),
                             f"no such key (known keys here: {known})", has_got=False)


def _range_text(low, high, low_open, high_open) -> str:
    if low is None and high is None:
        return "a finite number"
    if high is None:
        return f"a number {'>' if low_open else '>='} {low:g}"
    if low is None:
        return f"a number {'<' if high_open else '<='} {high:g}"
    lb = "(" if low_open else "["
    rb = ")" if high_open else "]"
    return f"a number in {lb}{low:g}, {high:g}{rb}"


# --------------------------------------------------------------------------------------------
# Loading


def load_world(path: str | Path, faults: str | Path | None = None) -> World:
    """Read and validate a world file (and a faults file laid over it). Raises `WorldError`
    with one clear message."""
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
        source_note = f"{source} + {faults}"
        try:
            return parse_world(data, source=source, default_name=path.stem)
        except WorldError as exc:
            if exc.key.startswith("channel"):
                raise WorldError(source_note, exc.key, exc.expected, has_got=False) from None
            raise
    return parse_world(data, source=source, default_name=path.stem)


def parse_world(data: dict, *, source: str = "<world>", default_name: str = "world",
                check_assets: bool = True) -> World:
    """Validate a world already parsed from TOML (a dict). check_assets=False skips looking for
    the engine's files (a trace read on another machine still has its world)."""
    top = _Table(source, "", data)
    name = top.string("name", default_name)
    duration = top.number("duration", low=0.0, low_open=True)
    seed = top.integer("seed", 0, low=0)
    engine = top.string("engine", "kinematic", choices=ENGINES)

    arena = _arena(top.table("arena", required=True))
    comm = top.table("communication", required=True)
    comm_range = comm.number("range", low=0.0, low_open=True)
    comm.close()

    safety = _safety(top.table("safety", required=True))
    if safety.radius >= comm_range:
        raise WorldError(source, "safety.radius", f"R_s < R_c = {comm_range:g} m", safety.radius)
    control = _control(top.table("control", required=True))
    patrol = _patrol(top.table("patrol"))
    runtime = _runtime(top.table("runtime"))

    robots_raw = top.raw("robots")
    if not isinstance(robots_raw, list) or not robots_raw:
        raise WorldError(source, "robots", "a non-empty array of [[robots]] tables", robots_raw)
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

    reconnection = _reconnection(top.table("reconnection", required=True), ids)
    pyb = _pybullet(top.table("pybullet"))
    channel = _channel(top.table("channel"), ids)
    data = _data(top.table("data"))
    top.close()

    world = World(name=name, source=source, arena=arena, robots=robots, comm_range=comm_range,
                  safety=safety, control=control, reconnection=reconnection, patrol=patrol,
                  duration=duration, seed=seed, unicycle=unicycle, runtime=runtime, engine=engine,
                  pybullet=pyb, channel=channel, data=data)
    _check_geometry(world)
    _check_engine(world, "engine", check_assets)
    return world


def _probability(t: _Table, name: str, default: float) -> float:
    return t.number(name, default, low=0.0, high=1.0)


def _link(t: _Table) -> LinkConfig:
    burst = None
    if t.has("burst"):
        b = t.table("burst")
        burst = Burst(p_good_to_bad=_probability(b, "p_good_to_bad", 0.0), p_bad_to_good=_probability(b, "p_bad_to_good", 1.0),
                      loss_good=_probability(b, "loss_good", 0.0), loss_bad=_probability(b, "loss_bad", 1.0))
        b.close()
    bw = t.number("bandwidth", None, low=0.0, low_open=True)
    link = LinkConfig(latency=t.number("latency", 0.0, low=0.0), jitter=t.number("jitter", 0.0, low=0.0),
                      loss=_probability(t, "loss", 0.0), duplicate=_probability(t, "duplicate", 0.0),
                      reorder=_probability(t, "reorder", 0.0), reorder_delay=t.number("reorder_delay", 0.1, low=0.0),
                      bandwidth=bw, burst=burst)
    t.close()
    return link


def _interval(t: _Table) -> tuple[float, float]:
    start = t.number("start", low=0.0)
    end = t.number("end", low=start, low_open=True, what=f"a time after start = {start:g} s")
    return start, end


def _channel(t: _Table, ids: list[str]) -> ChannelConfig:
    outages, partitions = [], []
    for k, raw in enumerate(t.raw("outages", [])):
        o = _Table(t.source, t.key(f"outages[{k}]"), raw)
        robot = o.string("robot", choices=tuple(ids))
        start, end = _interval(o)
        o.close()
        outages.append(Outage(robot, start, end))
    for k, raw in enumerate(t.raw("partitions", [])):
        p = _Table(t.source, t.key(f"partitions[{k}]"), raw)
        robots = p.raw("robots")
        if not isinstance(robots, list) or not robots or any(r not in ids for r in robots):
            p.fail("robots", f"a non-empty list of robot ids from [[robots]] ({', '.join(ids)})", robots)
        start, end = _interval(p)
        p.close()
        partitions.append(Partition(tuple(robots), start, end))
    seed = t.raw("seed", None)
    c = ChannelConfig(seed=None if seed is None else t.integer("seed", low=0),
                      base=t.point("base", t.raw("base", [0.0, 0.0])),  # type: ignore[arg-type]
                      range=t.number("range", None, low=0.0, low_open=True),
                      uplink=_link(t.table("uplink")), downlink=_link(t.table("downlink")),
                      outages=tuple(outages), partitions=tuple(partitions),
                      queue_limit=t.integer("queue_limit", 1_000_000, low=1))
    t.close()
    return c


def _data(t: _Table) -> DataConfig:
    d = DataConfig(item_size=t.integer("item_size", 200_000, low=1),
                   item_period=t.number("item_period", 2.0, low=0.0, low_open=True),
                   mesh_bandwidth=t.number("mesh_bandwidth", 5.0e6, low=0.0, low_open=True),
                   enabled=t.boolean("enabled", True))
    t.close()
    return d


def merge_faults(world_data: dict, faults_data: dict, faults_source: str) -> dict:
    """The world's TOML data with a faults file laid over it. A faults file holds a [channel]
    table (merged key by key into the world's) and an optional description."""
    import copy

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
    o = PyBulletOptions(robot=t.string("robot", PyBulletOptions.robot),
                        wheel_radius=t.number("wheel_radius", 0.05, low=0.0, low_open=True),
                        wheel_torque=t.number("wheel_torque", 0.5, low=0.0, low_open=True),
                        physics_rate=t.number("physics_rate", 240.0, low=1.0, high=10000.0))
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
    if not isinstance(raw, list):
        t.fail("obstacles", "an array of {center = [x, y], radius = r} tables", raw)
    for k, o in enumerate(raw):
        ot = _Table(t.source, t.key(f"obstacles[{k}]"), o)
        center = ot.point("center", ot.raw("center"))
        radius = ot.number("radius", low=0.0, low_open=True)
        ot.close()
        obstacles.append(Obstacle(center=center, radius=radius))  # type: ignore[arg-type]
    t.close()
    return Arena(x=x, y=y, obstacles=tuple(obstacles))  # type: ignore[arg-type]


def _safety(t: _Table) -> Safety:
    s = Safety(radius=t.number("radius", low=0.0, low_open=True),
               gamma=t.number("gamma", low=0.0, low_open=True),
               class_k=t.string("class_k", "linear", choices=CLASS_K))
    t.close()
    return s


def _control(t: _Table) -> Control:
    c = Control(rate=t.number("rate", low=0.0, low_open=True, high=10000.0),
                speed_bound=t.string("speed_bound", "polygon", choices=SPEED_BOUNDS),
                polygon_sides=t.integer("polygon_sides", 12, low=4),
                # the slack is an exact penalty only while W exceeds the rows' multipliers; these
                # are O(1) for the worlds' speeds, and W = 0.1 already lets slack in needlessly
                slack_weight=t.number("slack_weight", 1.0e4, low=100.0),
                dense_max_robots=t.integer("dense_max_robots", 9, low=0),
                mu_cap=t.number("mu_cap", 1.0e4, low=2.0))
    t.close()
    return c


def _patrol(t: _Table) -> Patrol:
    p = Patrol(gain=t.number("gain", 1.0, low=0.0, low_open=True),
               arrive_radius=t.number("arrive_radius", 0.15, low=0.0, low_open=True))
    t.close()
    return p


def _runtime(t: _Table) -> Runtime:
    r = Runtime(cmd_timeout=t.number("cmd_timeout", 0.5, low=0.0, low_open=True),
                state_timeout=t.number("state_timeout", 0.5, low=0.0, low_open=True),
                aux=t.string("aux", "channel", choices=AUX_MODES),
                delay_margin=t.number("delay_margin", 0.0, low=0.0),
                restart=t.string("restart", "never", choices=("never", "on-failure")),
                max_restarts=t.integer("max_restarts", 3, low=0),
                agents_per_process=t.integer("agents_per_process", 1, low=1))
    t.close()
    return r


def _unicycle(t: _Table) -> Unicycle:
    u = Unicycle(projection=t.number("projection", low=0.0, low_open=True),
                 track_width=t.number("track_width", low=0.0, low_open=True),
                 wheel_speed_limit=t.number("wheel_speed_limit", low=0.0, low_open=True))
    t.close()
    return u


def _robot(t: _Table) -> Robot:
    rid = t.string("id")
    if not rid or not all(ch.isalnum() or ch in "_-" for ch in rid):
        t.fail("id", "a non-empty id of letters, digits, '_' or '-' (it becomes part of a key)", rid)
    start = t.point("start", t.raw("start"), 3)
    dynamics = t.string("dynamics", choices=DYNAMICS)
    speed_limit = t.number("speed_limit", low=0.0, low_open=True)
    patrol_speed = t.number("patrol_speed", speed_limit, low=0.0, high=speed_limit,
                            what=f"a number in [0, speed_limit = {speed_limit:g}]")
    raw = t.raw("waypoints", None)
    if raw is None:
        waypoints = (start[:2],)
    else:
        if not isinstance(raw, list) or not raw:
            t.fail("waypoints", "a non-empty list of [x, y] points", raw)
        waypoints = tuple(t.point("waypoints", p) for p in raw)
    t.close()
    return Robot(id=rid, start=start, dynamics=dynamics, speed_limit=speed_limit,  # type: ignore[arg-type]
                 patrol_speed=patrol_speed, waypoints=waypoints)  # type: ignore[arg-type]


def _reconnection(t: _Table, ids: list[str]) -> Reconnection:
    raw_policy = t.string("policy", "adaptive_ptcbf")
    try:
        policy = Policy.parse(raw_policy)
    except PolicyError as exc:
        t.fail("policy", str(exc), raw_policy)
    c = t.number("c", low=0.0, low_open=True)
    rho = t.number("rho", low=0.0, high=1.0, low_open=True, high_open=True)
    alpha = t.number("alpha", low=0.0, low_open=True)
    m = t.integer("m", 2, low=2, what="a positive even integer")
    if m % 2:
        t.fail("m", "a positive even integer", m)
    raw_edges = t.raw("union_graph")
    if not isinstance(raw_edges, list) or not raw_edges:
        t.fail("union_graph", "a non-empty list of [id, id] pairs", raw_edges)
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
    window = _window(t.table("window", required=True))
    phi = _phi(t.table("phi"))
    hold = _hold(t.table("hold"))
    accept = t.boolean("accept_infeasible", False)
    t.close()
    return Reconnection(policy=policy, c=c, rho=rho, alpha=alpha, m=m, union_graph=tuple(edges),
                        window=window, phi=phi, hold=hold, accept_infeasible=accept)


def _window(t: _Table) -> Window:
    mode = t.string("mode", choices=WINDOW_MODES)
    length = t.number("length", low=0.0, low_open=True)
    start = t.number("start", 0.0, low=0.0)
    tmax = t.number("t_max_trigger", None, low=0.0, low_open=True, high=length, high_open=True,
                    what=f"seconds after the window start in (0, length = {length:g})")
    t.close()
    return Window(mode=mode, length=length, start=start, t_max_trigger=tmax)


def _phi(t: _Table) -> Phi:
    kind = t.string("kind", "paper", choices=PHI_KINDS)
    p = Phi(kind=kind, gain=t.number("gain", 0.4, low=0.0, low_open=True),
            offset=t.number("offset", 1.0),
            steepness=t.number("steepness", 2.0, low=0.0, low_open=True),
            midpoint=t.number("midpoint", None, low=0.0))
    t.close()
    return p


def _hold(t: _Table) -> Hold:
    h = Hold(dwell=t.number("dwell", 1.0, low=0.0), margin=t.number("margin", 0.05, low=0.0),
             release=t.string("release", "dwell", choices=("dwell", "exchange")))
    t.close()
    return h


def wall_margin(w: World) -> float:
    """How far (m) the control points are kept from the arena walls: R_s / 2 + l, so that the
    robot centre stays R_s / 2 (half the safety distance) inside."""
    return w.safety.radius / 2 + w.projection


def _check_geometry(w: World) -> None:
    """Checks that need the whole world: starts inside the arena and apart, radii consistent."""
    src = w.source
    l = w.projection
    r_safe = w.safe_radius_ctrl
    if w.hold_radius_ctrl <= r_safe:
        raise WorldError(src, "communication.range",
                         f"R_c - 2 l - hold margin > R_s + 2 l (the control points' radii; l = {l:g} m)",
                         w.comm_range)
    wall = wall_margin(w)
    for k, r in enumerate(w.robots):
        # the QP keeps the control point `wall` inside the arena: it must start there
        x, y = r.start[0] + l * math.cos(r.start[2]), r.start[1] + l * math.sin(r.start[2])
        if not (w.arena.x[0] + wall <= x <= w.arena.x[1] - wall
                and w.arena.y[0] + wall <= y <= w.arena.y[1] - wall):
            raise WorldError(src, f"robots[{k}].start",
                             f"a position at least {wall:g} m inside the arena", list(r.start))
        for o in w.arena.obstacles:
            if math.hypot(x - o.center[0], y - o.center[1]) < o.radius + wall:
                raise WorldError(src, f"robots[{k}].start",
                                 f"a position clear of the obstacle at {list(o.center)}", list(r.start))
        for q, p in enumerate(r.waypoints):
            # a waypoint the QP keeps the robot away from would stall the patrol there
            reach = max(0.0, wall - w.patrol.arrive_radius)
            if not (w.arena.x[0] + reach <= p[0] <= w.arena.x[1] - reach
                    and w.arena.y[0] + reach <= p[1] <= w.arena.y[1] - reach):
                raise WorldError(src, f"robots[{k}].waypoints[{q}]",
                                 f"a point the robot can reach, at least {reach:g} m inside the arena", list(p))
            for o in w.arena.obstacles:
                if math.hypot(p[0] - o.center[0], p[1] - o.center[1]) < o.radius + wall - w.patrol.arrive_radius:
                    raise WorldError(src, f"robots[{k}].waypoints[{q}]",
                                     f"a point the robot can reach, clear of the obstacle at {list(o.center)}", list(p))
    for i in range(w.n):
        for j in range(i + 1, w.n):
            a, b = w.robots[i].start, w.robots[j].start
            # the control points must start safe too: check them, not only the centres
            pa = (a[0] + l * math.cos(a[2]), a[1] + l * math.sin(a[2]))
            pb = (b[0] + l * math.cos(b[2]), b[1] + l * math.sin(b[2]))
            if math.dist(pa, pb) < r_safe or math.dist(a[:2], b[:2]) < w.safety.radius:
                raise WorldError(src, f"robots[{j}].start",
                                 f"a start at least R_s = {w.safety.radius:g} m from {w.robots[i].id}"
                                 + (f" (control points {r_safe:g} m)" if l else ""), list(b))
    if w.control.mu_cap <= 1.0 + w.reconnection.alpha:
        raise WorldError(src, "control.mu_cap", f"a cap above mu(0) = 1 + alpha = "
                         f"{1 + w.reconnection.alpha:g}", w.control.mu_cap)
    if w.control.speed_bound == "polygon" and w.control.polygon_sides % 2:
        raise WorldError(src, "control.polygon_sides", "an even number of sides (>= 4)",
                         w.control.polygon_sides)
    if w.safety.class_k == "linear" and w.safety.gamma * w.control.dt > 1.0:
        raise WorldError(src, "safety.gamma",
                         f"gamma * dt <= 1 so the safety barrier stays invariant between ticks "
                         f"(dt = {w.control.dt:g} s)", w.safety.gamma)
    if w.safety.class_k == "cubic":
        # a tick keeps h_s >= 0 only if gamma h^2 dt <= 1 wherever a row can bind, i.e. up to
        # the cull distance of the fastest pair
        from distrecon.barriers import cull_distance

        vmax = max(r.speed_limit for r in w.robots)
        d_b = cull_distance(2.0 * vmax, r_safe, w.safety.gamma, "cubic")
        h_b = d_b**2 - r_safe**2
        if w.safety.gamma * h_b**2 * w.control.dt > 1.0:
            raise WorldError(src, "safety.gamma",
                             f"gamma * h^2 * dt <= 1 up to the binding distance {d_b:.3g} m (h = {h_b:.3g} m^2) "
                             f"so the cubic safety barrier stays invariant between ticks (dt = {w.control.dt:g} s)",
                             w.safety.gamma)
