"""The experiment description: frozen dataclasses, one per table of a world file.

A world file describes one experiment: the arena, the robots and their nominal task (patrol,
or a user's controller, `Nominal`), the radios (R_c), the safety barrier (R_s, gamma), the
reconnection method and its schedule, the control rate, the duration and the seed. Everything
downstream takes the `World` dataclass; nothing re-reads TOML (`world.load` reads and validates
the file once, and a key the file leaves out takes its field's default here: every default is
written once, in these dataclasses). A World is built in code with `world.from_dict` (the same validation as a file);
`world.to_dict` is its inverse.

Units: metres, seconds, radians, m/s, rad/s, Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from distrecon.world.policy import Policy

DYNAMICS = ("single_integrator", "unicycle")
CLASS_K = ("linear", "cubic")
WINDOW_MODES = ("periodic", "cyclic")
PHI_KINDS = ("paper", "logistic")
SPEED_BOUNDS = ("polygon", "box")
AUX_MODES = ("channel", "direct")
ENGINES = ("kinematic", "pybullet")
CLOCKS = ("lockstep", "realtime")
RESTART_POLICIES = ("never", "on-failure")
HOLD_RELEASES = ("dwell", "exchange")
REACHES = ("task", "arena")  # where Tp_max comes from (Reconnection.reach)
REPLANS = ("none", "window")  # whether each window re-chooses its required edges (Reconnection.replan)
ORDERS = ("weights", "tree")  # what may trigger first (Reconnection.order)
# names the processes of a run use as senders and in keys (protocol.processes): never a robot's id
RESERVED_IDS = ("coordinator", "world", "recorder", "channel", "up", "runner", "router", "base", "operator",
                "agent", "agents", "bridge")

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
    in a cycle; one waypoint means "stay there". region: points (m) whose convex hull holds
    the robot's task, for a task the waypoints do not describe (a user's nominal controller);
    empty: the start and the waypoints (`control.reach`).
    """

    id: str
    start: tuple[float, float, float]
    dynamics: str
    speed_limit: float
    patrol_speed: float
    waypoints: tuple[tuple[float, float], ...]
    region: tuple[tuple[float, float], ...] = ()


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


# What a world without anything to reconnect (no [reconnection] table, policy "nominal" or
# "mccst", or no union graph) gets for the method's parameters: those of worlds/patrol5.toml.
# They are never used to schedule a reconnection, only reported.
DEFAULT_C, DEFAULT_RHO, DEFAULT_ALPHA, DEFAULT_M = 0.5, 0.9, 0.5, 2


@dataclass(frozen=True)
class Reconnection:
    """The reconnection method: its policy, the law's parameters (paper eq. 13-15), the union
    graph E_u (robot ids) and the schedule (windows, phi, hold).

    c: gain (1/s in h units); rho in (0, 1); alpha > 0 (mu(0) = 1 + alpha); m: positive even
    integer. An empty union graph means nothing to reconnect (only safety rows).

    reach: where Tp_max comes from (`control.reach`): "task", the largest separation a union
    edge can have at its trigger given the robots' tasks (each within reach_margin m of its
    route's hull; default margin R_s), or "arena", the arena diagonal (the paper's, loose).

    replan: "none" (every edge of union_graph is required in every window) or "window": the
    union graph holds candidates and each window requires the minimum spanning tree of the
    robots live at its start over them (`world.union.live_tree`; "auto" makes the candidates
    the team's tree and the trees without each robot). A robot is live unless its state has
    been stale for more than lost_after s (a late message under jitter does not drop a robot
    from a whole window).

    order: "weights" (the paper's: any edge whose weight turns positive triggers) or "tree":
    each window's required edges are rooted at one end of their longest path and an edge
    triggers on its weight only once the edge above it has connected, so contacts run outward
    along time-respecting paths (`world.union.path_order`); the t_max_trigger rule is the
    same, so the deadline guarantee is too."""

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
    reach: str = "task"
    reach_margin: float | None = None  # m; None: the safety radius R_s
    union_auto: bool = False  # union_graph was "auto": chosen from the tasks (world.union)
    replan: str = "none"  # "window": union_graph holds candidates, each window needs a tree of the live robots
    lost_after: float = 1.0  # s a robot's state must be stale at a window start for a re-planned window to leave it out
    order: str = "weights"  # "tree": an edge triggers on its weight only after the edge above it connected


@dataclass(frozen=True)
class Patrol:
    """Nominal patrol controller: u_nom = sat(gain * (waypoint - p), patrol_speed)."""

    gain: float = 1.0  # 1/s
    arrive_radius: float = 0.15  # m: the next waypoint is taken inside this radius


PATROL = "patrol"  # the built-in nominal controller (control.patrol)


@dataclass(frozen=True)
class Nominal:
    """The agents' nominal task controller (the `[nominal]` table).

    controller: "patrol" (the built-in patrol of `[patrol]` and each robot's waypoints), or a
    user's factory by import path "package.module:callable" (an attribute path after the colon
    is allowed). The factory is called once per robot as factory(world, robot_id, **params) and
    returns an object with step(t, pose) -> (u_nominal, target) (`control.patrol.NominalController`).
    params: keyword arguments for the factory (a TOML table; none for patrol).
    """

    controller: str = PATROL
    params: dict = field(default_factory=dict, hash=False)

    @property
    def builtin(self) -> bool:
        return self.controller == PATROL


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
class LocalLayer:
    """Every robot's agent as a safety layer of its own (cores/agent.py, control/local.py): when
    its robot has had no new central command for `after` s, the agent filters its nominal task
    through a local QP over its mesh neighbours, walls and obstacles and sends that to its
    robot, valid `horizon` s; the world applies it only while no central command is in force
    (the central QP stays the normal path, the watchdog the last resort)."""

    enabled: bool = False
    after: float = 0.2  # s without a new central command before the agent computes local commands
    horizon: float = 0.25  # s a local command stays valid at its robot


@dataclass(frozen=True)
class Runtime:
    """Options of the distributed runtime (processes over Zenoh)."""

    cmd_timeout: float = 0.5  # s: a world stops a robot whose last valid command is older
    state_timeout: float = 0.5  # s: the coordinator treats an older state as unknown
    aux: str = "channel"
    delay_margin: float = 0.0  # s of loop delay the coordinator cannot see, added to its safety margins
    # realtime: the coordinator predicts each robot to when its command will act; what that
    # prediction cannot know grows the robot's safety margin by speed x jitter + model_error m
    # per s predicted, and a robot whose margin would exceed margin_budget m (default R_s) is
    # slowed until it does not
    model_error: float = 0.1  # m/s
    margin_budget: float | None = None  # m
    # realtime: how long a tick whose states are all in waits for the same tick's nominals
    # (0: plan with each robot's newest nominal, one tick old, and keep the agents off the
    # loop's critical path)
    nominal_grace: float = 0.0  # s
    restart: str = "never"  # `up` restarts a process that dies: "never" or "on-failure"
    max_restarts: int = 3  # per process
    restart_delay: float = 0.0  # s `up` waits before it restarts a process that died
    # robots whose agents one process hosts (None: `up` hosts SIM_AGENTS_PER_PROCESS, a deployment
    # one per robot; see agents_per_process_for)
    agents_per_process: int | None = None
    # realtime: the largest share of the run's ticks the coordinator may leave unsolved, and of
    # its commands that may reach the world expired, for the run to count as having kept real
    # time; beyond either, `up` exits 3 (analysis.metrics.kept_real_time). A jittered link skips
    # ticks too (a newer tick's states came first): patrol5 under latency200 ~10%, latency500 ~20%
    max_unsolved_share: float = 0.25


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
    seed: int = 0  # of every random draw of the run (the channel's too unless [channel] seed)
    unicycle: Unicycle | None = None
    runtime: Runtime = field(default_factory=Runtime)
    engine: str = "kinematic"
    pybullet: PyBulletOptions = field(default_factory=PyBulletOptions)
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    nominal: Nominal = field(default_factory=Nominal)
    local: LocalLayer = field(default_factory=LocalLayer)

    @property
    def n(self) -> int:
        return len(self.robots)

    @cached_property  # asked for per message and per tick: computed once (the world is frozen)
    def ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.robots)

    @cached_property
    def _index(self) -> dict[str, int]:
        return {rid: i for i, rid in enumerate(self.ids)}

    def index(self, robot_id: str) -> int:
        """The position of robot `robot_id` in `robots`; ValueError if it is not one."""
        try:
            return self._index[robot_id]
        except KeyError:
            raise ValueError(f"{robot_id!r} is not a robot of this world") from None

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

    @property
    def wall_margin(self) -> float:
        """How far (m) the control points are kept from the arena walls: R_s / 2 + l, so that
        the robot centre stays R_s / 2 (half the safety distance) inside."""
        return self.safety.radius / 2 + self.projection

    @property
    def unicycle_mask(self) -> tuple[bool, ...]:
        """(N,) whether each robot is a unicycle, in world order."""
        return tuple(r.dynamics == "unicycle" for r in self.robots)
