"""What a run looks like, as data: the view that `animate` draws and the Foxglove scene channels.

Two layers, both pure (no I/O):

* `edge_view(world, status, t)`: the union graph's edges at time t from the coordinator's newest
  CoordStatus record: each edge's life-cycle state (waiting / active / connected / done), its h_c,
  the time left to its deadline tau + Tp while active, and whether that deadline was missed
  (active past tau + Tp, or not done when its window closed). `animate` and the scene share it.

* `SceneDeriver(world)`: fed every (topic, message) a trace gets, in order (`on`), it returns the
  extra MCAP records of the scene channels, encoded with the Foxglove SDK's well-known protobuf
  schemas (foxglove.SceneUpdate, foxglove.FrameTransforms, foxglove.Log):

      /foxglove/tf      FrameTransforms  world -> <robot id>, every robot, once per control tick
      /foxglove/scene   SceneUpdate      arena, obstacles, robots (footprint + heading), R_s and
                                         R_c discs, union-graph edges by state, h_c labels of
                                         the active reconnections; at most every SCENE_PERIOD
      /foxglove/log     Log              trigger, connected, done, window start, fallback,
                                         watchdog stop, rejected message

  Times: a message's timestamp (and its MCAP log time) is the run's wall-clock start (the meta
  record's `created`, UNIX s) plus its run time; the writer states that epoch in the trace's
  `distrecon.time` metadata record. The deriver holds only the newest pose per robot and the
  previous tick's command state, so its cost per tick is bounded by the team and the union graph.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from distrecon.protocol import keys, schemas
from distrecon.world.model import World

SCENE_PERIOD = 0.1  # s of run time between scene updates (frame transforms go every tick)
SCENE_ROBOTS = 10  # beyond this many robots the periods grow with the team (the recorder's cost
# stays that of about ten robots: 100 robots get a scene every 1 s and transforms every 0.5 s)
TOPIC_TF = "foxglove/tf"
TOPIC_SCENE = "foxglove/scene"
TOPIC_LOG = "foxglove/log"
WORLD_FRAME = "world"

WAITING, ACTIVE, CONNECTED, DONE, MISSED = "waiting", "active", "connected", "done", "missed"
# RGBA 0-1, one palette for the animation and the 3D scene
STATE_COLOURS = {WAITING: (0.6, 0.6, 0.6, 0.8), ACTIVE: (1.0, 0.6, 0.0, 1.0), CONNECTED: (0.1, 0.7, 0.2, 1.0),
                 DONE: (0.15, 0.4, 0.85, 1.0), MISSED: (0.85, 0.1, 0.1, 1.0)}
ROBOT_COLOURS = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74),
                 (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)]


@dataclass(frozen=True)
class EdgeView:
    i: int
    j: int
    state: str  # waiting / active / connected / done (the scheduler's)
    missed: bool  # its deadline passed without a connection (drawn red)
    h: float | None  # h_c = R_c^2 - d^2 (m^2), as the coordinator computed it
    time_left: float | None  # s to tau + Tp while active

    @property
    def colour(self) -> tuple[float, float, float, float]:
        return STATE_COLOURS[MISSED if self.missed else self.state]


def footprint(world: World) -> float:
    """The radius (m) a robot is drawn with: half the safety radius (two footprints touch when
    the pair is exactly R_s apart), no larger than half a unicycle's track plus its wheels."""
    r = world.safety.radius / 2
    if world.unicycle is not None and any(world.unicycle_mask):
        r = min(r, max(world.unicycle.track_width / 2 + 0.02, 0.05))
    return r


def edge_view(world: World, status: dict | None, t: float) -> list[EdgeView]:
    """The union graph's edges at time t, from `status` (the newest CoordStatus record at or
    before t, or None: every edge waiting)."""
    index = {rid: k for k, rid in enumerate(world.ids)}
    recs = {}
    if status is not None:
        for e in status.get("edges", ()):
            a, b = e["edge"]
            if a in index and b in index:
                recs[tuple(sorted((index[a], index[b])))] = e
    window = (status or {}).get("window") or {}
    deadline = window.get("deadline")
    out = []
    for i, j in world.union_edges:
        e = recs.get((min(i, j), max(i, j)))
        if e is None:
            out.append(EdgeView(i, j, WAITING, False, None, None))
            continue
        state = e.get("state", WAITING)
        tau, tp = e.get("tau"), e.get("tp")
        left = (tau + tp - t) if state == ACTIVE and tau is not None and tp is not None else None
        missed = (left is not None and left < 0) or (
            state in (WAITING, ACTIVE) and deadline is not None and t >= deadline)
        out.append(EdgeView(i, j, state, bool(missed), e.get("h"), left))
    return out


class SceneDeriver:
    """The scene channels of a trace, derived from the messages it records (see the module
    docstring). `on(topic, msg)` returns a list of (topic, schema, data, log_time_ns) where
    schema is the SDK's foxglove.Schema (name, encoding "protobuf", data)."""

    def __init__(self, world: World, scene_period: float = SCENE_PERIOD):
        from foxglove import messages as fm  # the SDK's well-known schemas (protobuf)

        self.fm = fm
        self.world = world
        self.index = {rid: k for k, rid in enumerate(world.ids)}
        scale = max(1.0, world.n / SCENE_ROBOTS)
        self.period = scene_period * scale
        self.tf_period = world.control.dt * scale if scale > 1 else 0.0  # 0: every tick
        self.last_tf: float | None = None
        self.epoch: float | None = None  # UNIX s of the run's t = 0 (the meta record's created)
        self.poses: list[list[float] | None] = [None] * world.n
        self.stopped = [False] * world.n  # the world reported the robot stopped (watchdog)
        self.commanded = [False] * world.n
        self.last_scene: float | None = None
        self.last_t = 0.0  # the newest stamp of a state or status, s (a rejected message has none of its own)
        self.radius = footprint(world)
        self._static = self._static_entities()
        self._robots = self._robot_primitives()
        self._origin = self._pose()  # the world frame's own pose, of every edge line
        self._colours = {rgba: self._colour(rgba) for rgba in STATE_COLOURS.values()}  # an edge's, by its state
        self.schemas = {TOPIC_TF: fm.FrameTransforms.get_schema(), TOPIC_SCENE: fm.SceneUpdate.get_schema(),
                        TOPIC_LOG: fm.Log.get_schema()}

    # --- the records ------------------------------------------------------------------------
    def on(self, topic: str, msg: dict) -> list[tuple[str, object, bytes, int]]:
        if topic == "meta":
            created = msg.get("created")
            if isinstance(created, (int, float)) and math.isfinite(created):
                self.epoch = float(created)
            return []
        if self.epoch is None or not self.wants(topic):
            return []
        if topic == "rejected":
            return [self._log(self.last_t, "warning", "rejected",
                              f"rejected ({msg.get('reason')}) on {msg.get('topic')} near t = {self.last_t:.2f} s")]
        kind, robot = keys.kind(topic)
        stamp = (msg.get("header") or {}).get("stamp")
        if isinstance(stamp, (int, float)) and math.isfinite(stamp) and stamp > self.last_t:
            self.last_t = float(stamp)
        if kind == "state":
            return self._state(self.index[robot], msg)
        if kind == "team_state":
            return self._team_state(msg)
        if msg.get("schema") == schemas.COORD_STATUS:
            return self._status(msg)
        return []

    def wants(self, topic: str) -> bool:
        """Whether messages on `topic` can change the scene (`on` ignores the others): the meta
        record, rejections, the world's robots' states (per robot or as a TeamState) and the
        coordinator's status, not their deliveries (aux/...: the ground truth is what was
        published). A writer asks once per topic and gives `on` only these."""
        if topic in ("meta", "rejected"):
            return True
        if topic.startswith(keys.AUX + "/"):
            return False
        kind, robot = keys.kind(topic)
        return (kind == "state" and robot in self.index) or kind in ("status", "team_state")

    def _ts(self, t: float):
        total = self.epoch + max(t, 0.0)
        sec = int(math.floor(total))
        return self.fm.Timestamp(sec=sec, nsec=min(int(round((total - sec) * 1e9)), 999_999_999))

    def log_ns(self, t: float) -> int:
        return int(round((self.epoch + max(t, 0.0)) * 1e9))

    def _log(self, t: float, level: str, name: str, text: str):
        fm = self.fm
        lv = {"info": fm.LogLevel.Info, "warning": fm.LogLevel.Warning, "error": fm.LogLevel.Error}[level]
        log = fm.Log(timestamp=self._ts(t), level=lv, message=text, name=name, file="", line=0)
        return TOPIC_LOG, self.schemas[TOPIC_LOG], log.encode(), self.log_ns(t)

    def _state(self, i: int, msg: dict) -> list:
        self.poses[i] = msg["pose"]
        applied = msg.get("applied")
        return [] if applied is None else self._applied(i, applied[0], msg["header"]["stamp"])

    def _team_state(self, msg: dict) -> list:
        """A TeamState (protocol/team.py): every robot's `_state` of its tick, in world order,
        from its columns (pose (N, 3), applied (N, 2)); [] for one not of the world's team."""
        poses, applied = msg["pose"], msg["applied"]
        if len(poses) != len(self.poses):
            return []
        self.poses = list(poses)
        t = msg["header"]["stamp"]
        return [record for i, (tick, _) in enumerate(applied) for record in self._applied(i, tick, t)]

    def _applied(self, i: int, tick: int, t: float) -> list:
        """Robot i's command in force at its state's stamp t (s): `tick`, -1 when stopped; a
        watchdog stop of a robot that was commanded is one warning record."""
        if tick >= 0:
            self.commanded[i], self.stopped[i] = True, False
        elif self.commanded[i] and not self.stopped[i]:
            self.stopped[i] = True
            return [self._log(t, "warning", "world", f"watchdog stop: {self.world.ids[i]} stopped at t = {t:.2f} s")]
        return []

    def _status(self, msg: dict) -> list:
        t = msg["header"]["stamp"]
        out = []
        for ev in msg.get("events", ()):
            kind = ev.get("kind")
            edge = "-".join(ev["edge"]) if isinstance(ev.get("edge"), list) else ""
            if kind == "trigger":
                tp = ev.get("tp")
                text = f"trigger {edge} (window {ev.get('window')})" + (f", Tp {tp:.2f} s" if isinstance(tp, float) else "")
            elif kind in ("connected", "done"):
                text = f"{kind} {edge} (window {ev.get('window')})"
            elif kind == "window_start":
                text = f"window {ev.get('window')} starts"
            else:
                text = f"{kind} {edge}".strip()
            out.append(self._log(t, "info", "coordinator", f"{text} at t = {t:.2f} s"))
        qp = msg.get("qp") or {}
        if qp.get("fallback"):
            who = ", ".join(qp.get("fallback_robots") or ()) or "all"
            out.append(self._log(t, "error", "coordinator",
                                 f"QP fallback ({qp.get('status')}): braking {who} at t = {t:.2f} s"))
        if any(p is None for p in self.poses):
            return out
        if self.last_tf is None or t >= self.last_tf + self.tf_period - 1e-9:
            self.last_tf = t
            out.append(self._tf(t))
        if self.last_scene is None or t >= self.last_scene + self.period - 1e-9:
            self.last_scene = t
            out.append(self._scene(t, msg))
        return out

    # --- geometry ---------------------------------------------------------------------------
    def _pose(self, x=0.0, y=0.0, z=0.0, yaw=0.0):
        fm = self.fm
        return fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=float(z)),
                       orientation=fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))

    def _colour(self, rgba):
        return self.fm.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])

    def _tf(self, t: float):
        fm = self.fm
        ts = self._ts(t)
        tfs = [fm.FrameTransform(timestamp=ts, parent_frame_id=WORLD_FRAME, child_frame_id=rid,
                                 translation=fm.Vector3(x=p[0], y=p[1], z=0.0),
                                 rotation=fm.Quaternion(x=0.0, y=0.0, z=math.sin(p[2] / 2), w=math.cos(p[2] / 2)))
               for rid, p in zip(self.world.ids, self.poses)]
        return TOPIC_TF, self.schemas[TOPIC_TF], fm.FrameTransforms(transforms=tfs).encode(), self.log_ns(t)

    def _disc(self, x, y, r, height, rgba, z=0.0):
        fm = self.fm
        return fm.CylinderPrimitive(pose=self._pose(x, y, z + height / 2), size=fm.Vector3(x=2 * r, y=2 * r, z=height),
                                    bottom_scale=1.0, top_scale=1.0, color=self._colour(rgba))

    def _static_entities(self) -> list:
        """Arena walls and obstacles: the same every update (Foxglove replaces entities by id)."""
        fm = self.fm
        ar = self.world.arena
        (x0, x1), (y0, y1) = ar.x, ar.y
        corners = [fm.Point3(x=x, y=y, z=0.0) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
        walls = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, pose=self._pose(), thickness=0.04,
                                 scale_invariant=False, points=corners, color=self._colour((0.3, 0.3, 0.3, 1.0)))
        floor = fm.CubePrimitive(pose=self._pose((x0 + x1) / 2, (y0 + y1) / 2, -0.005),
                                 size=fm.Vector3(x=x1 - x0, y=y1 - y0, z=0.01), color=self._colour((0.95, 0.95, 0.93, 1)))
        obstacles = [self._disc(o.center[0], o.center[1], o.radius, 0.4, (0.8, 0.45, 0.2, 1.0))
                     for o in ar.obstacles]
        return [("arena", dict(lines=[walls], cubes=[floor])), ("obstacles", dict(cylinders=obstacles))]

    def _robot_primitives(self) -> list[dict]:
        """Each robot's drawing in its own frame (the frame transforms move it): footprint,
        heading, R_s and R_c discs, its id; the same every update."""
        fm, w = self.fm, self.world
        out = []
        for i, rid in enumerate(w.ids):
            rgb = ROBOT_COLOURS[i % len(ROBOT_COLOURS)]
            body = self._disc(0.0, 0.0, self.radius, 0.1, (*rgb, 1.0))
            heading = fm.ArrowPrimitive(pose=self._pose(0.0, 0.0, 0.11), shaft_length=self.radius * 1.2,
                                        shaft_diameter=0.03, head_length=0.08, head_diameter=0.08,
                                        color=self._colour((0.1, 0.1, 0.1, 1.0)))
            rs = self._disc(0.0, 0.0, w.safety.radius, 0.005, (*rgb, 0.25))
            rc = self._disc(0.0, 0.0, w.comm_range, 0.002, (*rgb, 0.06))
            label = fm.TextPrimitive(pose=self._pose(0.0, 0.0, 0.35), billboard=True, font_size=14.0,
                                     scale_invariant=True, color=self._colour((0.1, 0.1, 0.1, 1.0)), text=rid)
            out.append(dict(cylinders=[rc, rs, body], arrows=[heading], texts=[label]))
        return out

    def _entity(self, ts, eid: str, frame: str = WORLD_FRAME, **prims):
        return self.fm.SceneEntity(timestamp=ts, frame_id=frame, id=eid, frame_locked=frame != WORLD_FRAME, **prims)

    def _scene(self, t: float, status: dict):
        fm = self.fm
        w = self.world
        ts = self._ts(t)
        ents = [self._entity(ts, eid, **prims) for eid, prims in self._static]
        ents += [self._entity(ts, f"robot/{rid}", frame=rid, **prims) for rid, prims in zip(w.ids, self._robots)]
        lines, texts = [], []
        origin = self._origin
        for e in edge_view(w, status, t):
            a, b = self.poses[e.i], self.poses[e.j]
            thick = 0.03 if e.state == WAITING else 0.06
            lines.append(fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineList, pose=origin, thickness=thick,
                                          scale_invariant=False,
                                          points=[fm.Point3(x=a[0], y=a[1], z=0.15), fm.Point3(x=b[0], y=b[1], z=0.15)],
                                          color=self._colours[e.colour]))
            if e.state == ACTIVE and e.h is not None:
                left = f", {e.time_left:.1f} s to Tp" if e.time_left is not None else ""
                texts.append(fm.TextPrimitive(pose=self._pose((a[0] + b[0]) / 2, (a[1] + b[1]) / 2, 0.3), billboard=True,
                                              font_size=12.0, scale_invariant=True, color=self._colour(e.colour),
                                              text=f"h_c {e.h:.2f}{left}"))
        ents.append(self._entity(ts, "edges", lines=lines, texts=texts))
        window = status.get("window")
        if window:
            text = f"t = {t:.2f} s  window {window['index']} [{window['start']:.1f}, {window['deadline']:.1f}) s"
            ar = w.arena
            ents.append(self._entity(ts, "clock", texts=[fm.TextPrimitive(
                pose=self._pose(ar.x[0], ar.y[1] + 0.3, 0.0), billboard=True, font_size=16.0, scale_invariant=True,
                color=self._colour((0.1, 0.1, 0.1, 1.0)), text=text)]))
        return TOPIC_SCENE, self.schemas[TOPIC_SCENE], fm.SceneUpdate(entities=ents).encode(), self.log_ns(t)
