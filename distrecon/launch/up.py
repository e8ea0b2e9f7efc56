"""`distrecon up`: start every process of a run, watch it, stop it, and report.

By default the `up` process opens the hub peer (listening on a free tcp/127.0.0.1 port) that every
child connects to; children listen on loopback too and mesh through gossip. A `Topology` says
otherwise: with `router`, up starts a Zenoh router and every process, up included, is its
client; with `config_dir`, each process opens its session from DIR/<name>.json5 (or
DIR/default.json5) as `distrecon deploy` writes them (TLS, credentials, a remote router); with
`without = {"world"}`, robot bridges on the robots take the world's place (with `"channel"` or
`"agents"` beside a simulated world, those are started elsewhere: up waits for them as for its
own, and names them if they never come; with `"coordinators"` the coordinator or its shards run
on hosts of their own, `deploy --shard-hosts`, and up waits for them with or without a world).
Children run in their own
sessions (process groups), so a Ctrl-C reaches only `up`, which then stops them in order:
SIGINT, then SIGTERM, then SIGKILL, by PID. Readiness and crashes are seen through liveliness
tokens and process exits, never sleeps. Each child logs to DIR/logs/<name>.log. What to start is
decided before anything starts (`launch.plan.plan`), whether a death fails the run or is
restarted by `launch.supervision` (exit_verdict, restart_decision); this module acts on their
answers. Supervision ends in a `Supervised` record; `report` turns it and the recorder's trace into metrics.json, the
summary and the exit code, with the same code as `distrecon run`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import secrets
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from distrecon.analysis.metrics import compute_metrics, outcome, write_metrics
from distrecon.analysis.pages import summary
from distrecon.errors import EXIT_FAIL, EXIT_INTERRUPTED
from distrecon.launch.plan import ProcessSpec, plan
from distrecon.launch.run import check_sharded
from distrecon.launch.supervision import GiveUp, exit_verdict, restart_decision, supervised_env
from distrecon.protocol import keys, processes, schemas
from distrecon.protocol.processes import user_of
from distrecon.protocol.trace import LEGACY_NAME, TRACE_NAME, TraceError, open_trace
from distrecon.stopping import stop_on_signals
from distrecon.transport.bus import Inbox
from distrecon.transport.zenoh_bus import SessionOptions, ZenohBus, connect_endpoints, free_port
from distrecon.world.model import World

log = logging.getLogger(__name__)

READY_TIMEOUT = 60.0  # s for every process to announce itself
STOP_GRACE = (5.0, 3.0, 2.0)  # s after SIGINT, SIGTERM, SIGKILL
END_GRACE = 15.0  # s for the processes to exit by themselves after run/end (longer while the recorder writes)
END_MAX = 120.0  # s after run/end at most, however long a lagging recorder still writes
PROGRESS_TIMEOUT = 30.0  # s of wall time a lockstep run may go without its simulation time advancing


@dataclass(frozen=True)
class Topology:
    """How the processes of a run reach each other (see the module docstring)."""

    router: bool = False
    listen: str | None = None  # the router's endpoint (default tcp/127.0.0.1:<free port>)
    config_dir: Path | None = None
    without: frozenset[str] = frozenset()  # processes not started here: processes.OPTIONAL

    def __post_init__(self):
        unknown = self.without - set(processes.OPTIONAL)
        if unknown:
            raise ValueError(f"--without takes {' or '.join(processes.OPTIONAL)}, not {', '.join(sorted(unknown))}")
        if self.config_dir is not None:
            if not self.config_dir.is_dir():
                raise ValueError(f"{self.config_dir}: no such directory of Zenoh configs")
            if self.config_file("up") is None:  # the children's are checked with them
                raise ValueError(f"{self.config_dir}: no up.json5 (nor default.json5)")

    def config_file(self, name: str) -> Path | None:
        """DIR/<name>.json5 for a process name (agent/r1 -> agent-r1.json5), else DIR/default.json5."""
        if self.config_dir is None:
            return None
        for candidate in (user_of(name), "default"):
            path = self.config_dir / f"{candidate}.json5"
            if path.is_file():
                return path
        return None


@dataclass
class Child:
    """A process of the plan (`spec`) and what supervision knows of it: its Popen, whether its
    exit is expected, its restarts and when the next is due."""

    spec: ProcessSpec
    proc: subprocess.Popen | None = None
    exit_expected: bool = False
    restarts: int = 0
    restart_at: float | None = None  # monotonic s: due for its restart (runtime.restart_delay)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def log_path(self) -> Path:
        return self.spec.log_path

    def start(self, env, resume: bool = False) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        logf = open(self.log_path, "ab")
        argv = list(self.spec.argv) + (["--resume"] if resume and self.spec.resumes else [])
        if resume:
            logf.write(f"\n--- restarted by up ({self.restarts}): {' '.join(argv)}\n".encode())
            logf.flush()
        self.proc = subprocess.Popen(argv, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True, env=env)
        logf.close()
        if self.spec.nice:  # before the child starts its threads (they inherit it): Python takes ~0.1 s to get there
            try:
                os.setpriority(os.PRIO_PROCESS, self.proc.pid, os.getpriority(os.PRIO_PROCESS, 0) + self.spec.nice)
            except OSError as exc:
                log.warning("%s: could not lower its CPU priority (%s)", self.name, exc)

    def tail(self, lines: int = 20) -> str:
        try:
            text = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return "(no log)"
        return "\n".join(text[-lines:])

    def describe_exit(self) -> str:
        rc = self.proc.returncode
        if rc is None:
            return "still running"
        if rc < 0:
            return f"killed by {signal.Signals(-rc).name}"
        return f"exit code {rc}"


@dataclass
class Progress:
    """What the terminal shows, from coord/status and node/*/status messages."""

    sim_time: float = 0.0
    window: int | None = None
    realised: set = field(default_factory=set)
    solve_ms: float = 0.0
    messages: dict = field(default_factory=dict)
    counters: dict = field(default_factory=dict)

    def on_status(self, msg: dict) -> None:
        self.sim_time = msg["header"]["stamp"]
        if msg["window"] is not None and msg["window"]["index"] != self.window:
            self.window = msg["window"]["index"]
            self.realised = set()
        for ev in msg["events"]:
            if ev.get("kind") == "connected":
                self.realised.add(tuple(ev["edge"]))
        self.solve_ms = msg["qp"]["solve_ms"]

    def postfix(self, n_edges: int) -> str:
        rec = self.counters.get(processes.RECORDER, {}).get("recorded", 0)
        rej = sum(v for c in self.counters.values() for k, v in c.items() if k.startswith("rejected."))
        return (f"window {self.window if self.window is not None else '-'} "
                f"edges {len(self.realised)}/{n_edges} qp {self.solve_ms:.2f} ms "
                f"msgs {rec} rejected {rej}")


class Up:
    def __init__(self, world: World, world_path: str, out: Path, clock: str, overrides: dict,
                 progress: bool = True, report: bool = True, topology: Topology = Topology(),
                 run_id: str | None = None, faults: str | None = None, live: int | None = None, shards: int = 1):
        if "world" in topology.without and clock != "realtime":
            raise ValueError("without a world process (robot bridges instead) the clock must be realtime")
        # M coordinator shards (docs/design.md, section 8): checked here, before anything starts
        # (UsageError in one line: more shards than robots, or M > 1 with the channel process)
        self.shards = check_sharded(world, shards)
        self.world, self.out, self.clock, self.topology = world, out, clock, topology
        self.live = live  # a port: serve the run over the Foxglove WebSocket protocol (launch.live)
        self.run_id = run_id or f"{world.name}-{secrets.token_hex(4)}"
        if topology.config_dir is not None and topology.listen:
            raise ValueError("--listen and --zenoh-config-dir: the router's endpoints are in router.json5")
        if topology.config_dir is not None:  # the configs say where everyone connects
            self.hub = ", ".join(connect_endpoints(topology.config_file("up"))) or "(peers)"
        else:
            self.hub = topology.listen or f"tcp/127.0.0.1:{free_port()}"
        router = None
        if topology.router:
            router_conf = topology.config_file("router")
            router = ["--zenoh-config", str(router_conf)] if router_conf else ["--listen", self.hub]
        self.children = [Child(spec) for spec in plan(
            world, world_path, self.run_id, self._session_flags, out, clock, overrides, topology.without,
            str(Path(faults).resolve()) if faults else None, deployed=topology.config_dir is not None, router=router,
            shards=shards)]
        self.router = self.children[0] if router is not None else None
        if topology.config_dir is not None:
            missing = [c.name for c in self.children if topology.config_file(c.name) is None]
            if missing:
                raise ValueError(f"{topology.config_dir}: no Zenoh config for "
                                 f"{', '.join(user_of(m) + '.json5' for m in missing)} (nor default.json5)")
        self.inbox = Inbox()
        self.alive: set[str] = set()
        self.progress = Progress()
        self.show_progress = progress
        self.print_report = report
        self.interrupted = threading.Event()
        self.ended = False
        self.failure: str | None = None
        self.decoder = schemas.Decoder.for_world(world)
        self.known_nodes = {c.name for c in self.children} | set(self._elsewhere())
        self._early_exit: dict[str, float] = {}
        self.env = supervised_env(dict(os.environ, PYTHONUNBUFFERED="1"))  # children die with up
        self.ready_at: float | None = None
        self.ended_at: float | None = None  # monotonic s: the run/end first seen
        self.stopped_at: float | None = None  # monotonic s: supervision stopped (the end, an interrupt, a failure)

    @property
    def batch(self) -> bool:
        """Batched channel deliveries (SessionOptions.batch): local runs, not a deployment's configs."""
        return self.topology.config_dir is None

    def _session_flags(self, name: str) -> list[str]:
        conf = self.topology.config_file(name)
        if conf is not None:
            return ["--zenoh-config", str(conf)]
        batch = ["--batch"] if self.batch else []
        if self.topology.router:
            return ["--mode", "client", "--connect", self.hub, *batch]
        return ["--connect", self.hub, *batch]

    def _own_session(self) -> SessionOptions:
        conf = self.topology.config_file("up")
        if conf is not None:
            return SessionOptions(config_file=str(conf))
        own = (SessionOptions(mode="client", listen=(), connect=(self.hub,), batch=self.batch) if self.topology.router
               else SessionOptions(listen=(self.hub,), batch=self.batch))
        return own.for_lockstep() if self.clock == "lockstep" else own

    # --- supervision --------------------------------------------------------------------------
    def run(self) -> int:
        self.out.mkdir(parents=True, exist_ok=True)
        self._clear_earlier_run()
        # SIGHUP too: a closed terminal or ssh session must not leave the children unsupervised
        # (set from a thread of its own, distrecon.stopping: a held Ctrl-C cannot deadlock a handler)
        release = stop_on_signals(self.interrupted, signals=(signal.SIGINT, signal.SIGTERM, signal.SIGHUP))
        env = self.env
        try:
            if self.router is not None:  # up's own session is a client: the router comes first
                self.router.start(env)
            with ZenohBus(self._own_session(), self.run_id) as bus, self._live_view(bus):
                try:
                    bus.watch(keys.alive("**"), self.inbox.on_liveliness)
                    for pattern in (keys.status(), "node/**", keys.run_end()):
                        bus.subscribe(pattern, self.inbox.on_message)
                    log.info("run %s: %s %s, %d processes, logs in %s", self.run_id,
                             "router" if self.topology.router else "hub", self.hub, len(self.children),
                             self.out / "logs")
                    for child in self.children:
                        if child.proc is None:
                            child.start(env)
                    self._write_manifest()
                    if self._wait_ready():
                        self._watch()
                finally:  # the robots stop first: closing a viewer (or up's session) must not keep them moving
                    self.stopped_at = time.monotonic()  # an interrupt or a failure ends the run's wall time here
                    self._stop_all(keep=self.router)
        finally:
            self._stop_all()  # the router, after up's session (its client) closed; anything left
            release()
        return report(self.out, self.supervised(), self.print_report)

    def _live_view(self, bus):
        """The Foxglove WebSocket view of `up --live PORT` on 127.0.0.1, or nothing."""
        if self.live is None:
            return contextlib.nullcontext()
        from distrecon.launch.live import LiveView

        log.info("live view: open Foxglove, connection ws://127.0.0.1:%d", self.live)
        return LiveView(self.world, bus, port=self.live)

    def _clear_earlier_run(self) -> None:
        """A run directory named again (--out) is this run's: an earlier run's outputs go first,
        so that nothing of it (a trace the new recorder never got to replace) is reported as
        this run's."""
        earlier = [self.out / name for name in (TRACE_NAME, LEGACY_NAME, "metrics.json", "report.md",
                                                 "processes.json") if (self.out / name).exists()]
        earlier += sorted((self.out / "figures").glob("*.png"))
        if earlier:
            log.warning("%s held an earlier run: replacing its trace, metrics, report and figures", self.out)
            for path in earlier:
                path.unlink()

    def _write_manifest(self) -> None:
        """DIR/processes.json: the run id, the hub endpoint and every child's PID, so that a user
        (or a test) can reach the run's keys or a process while it runs."""
        manifest = {"run": self.run_id, "hub": self.hub, "router": self.topology.router, "clock": self.clock,
                    "batch": self.batch, "shards": self.shards,
                    "up_pid": os.getpid(), "processes": {c.name: c.proc.pid for c in self.children}}
        (self.out / "processes.json").write_text(json.dumps(manifest, indent=2) + "\n")

    def _poll_children(self) -> None:
        """A process that exits is a failure, unless it exits 0 because the run ended (its run/end
        may reach us a moment after its exit: supervision.exit_verdict), or it is restarted
        (supervision.restart_decision)."""
        now = time.monotonic()
        for c in self.children:
            if c.restart_at is not None:
                if now >= c.restart_at and not self.ended:
                    c.restart_at = None
                    c.start(self.env, resume=True)
                    self._write_manifest()
                continue
            if c.proc.poll() is None or c.exit_expected or self.failure:
                continue
            first_seen = self._early_exit.setdefault(c.name, now)  # when up first saw this exit
            verdict = exit_verdict(c.proc.returncode, self.ended, first_seen, now)
            if verdict == "expected":
                c.exit_expected = True
            if verdict != "failed":
                continue
            died = f"process {c.name} (pid {c.proc.pid}) died: {c.describe_exit()}"
            rt = self.world.runtime
            decision = restart_decision(rt, c.spec.restartable, c.restarts, self.ended, now)
            if isinstance(decision, GiveUp):
                log.debug("%s: no restart (%s)", c.name, decision.reason)
                self.failure = died
                continue
            c.restarts = decision.count
            self._early_exit.pop(c.name, None)  # the new process gets its own grace
            log.warning("%s; restarting it (%d of %d)%s", died, c.restarts, rt.max_restarts,
                        f" in {rt.restart_delay:g} s" if rt.restart_delay else "")
            if decision.at > now:
                c.restart_at = decision.at
            else:
                c.start(self.env, resume=True)
                self._write_manifest()

    def _drain(self, timeout: float) -> None:
        ev = self.inbox.get(timeout)
        while ev is not None:
            kind, key, value = ev
            if kind == "alive":
                name = key[len("alive/"):]
                (self.alive.add if value else self.alive.discard)(name)
            else:
                self._on_message(key, value)
            ev = self.inbox.get(0)

    def _on_message(self, key: str, payload: bytes) -> None:
        """A status or run/end: validated, a node's counters filed under the key they came on
        (never under what the payload says), anything unexpected counted and dropped."""
        kind, who = keys.kind(key)
        try:
            if kind == "status":
                self.progress.on_status(self.decoder.decode(payload, schemas.COORD_STATUS))
            elif kind == "node_status":
                msg = self.decoder.decode(payload, schemas.NODE_STATUS)
                if who in self.known_nodes or who.startswith("bridge/"):
                    self.progress.counters[who] = msg["counters"]
            elif kind == "end":
                msg = self.decoder.decode(payload, schemas.RUN_END)
                if msg["header"]["robot"] not in processes.RUN_OWNERS:  # only the run's owner ends it
                    raise schemas.Rejected("not_owner", msg["header"]["robot"][:64])
                self.ended = True
        except schemas.Rejected as exc:
            self.decoder.reject(exc, key)
        except Exception as exc:  # noqa: BLE001 - a status that breaks the progress line is dropped
            self.decoder.reject(schemas.Rejected("unusable", f"{type(exc).__name__}: {exc}"[:200]), key)

    def _elsewhere(self) -> list[str]:
        """The liveliness names up waits for but does not start (`--without`): those the
        simulated world waits for, or without a world the coordinators left out (the run has no
        commands without them; bridges and agents on robots are not waited for)."""
        names = {t for c in self.children for t in c.spec.announces}
        if processes.WORLD not in self.topology.without:
            wanted = processes.world_waits_for(self.world, self.shards)
        elif processes.COORDINATORS in self.topology.without:
            wanted = processes.coordinator_names(self.shards)
        else:
            wanted = []
        return [n for n in wanted if n not in names]

    def _wait_ready(self) -> bool:
        """Every process started here announced itself, and so did those `--without` left to
        someone else that the run waits for (`_elsewhere`: a channel or coordinator shards
        started on another host): a run that cannot start fails here, naming them, not in the
        world's first tick."""
        names = {t for c in self.children for t in c.spec.announces}
        elsewhere = set(self._elsewhere())
        if elsewhere:
            log.info("waiting for %s, not started here (--without)", ", ".join(sorted(elsewhere)))
        names |= elsewhere
        deadline = time.monotonic() + READY_TIMEOUT
        while not names <= self.alive:
            self._drain(0.05)
            self._poll_children()
            if self.failure or self.interrupted.is_set():
                return False
            if time.monotonic() > deadline:
                ours, theirs = sorted((names - self.alive) - elsewhere), sorted((names - self.alive) & elsewhere)
                parts = ([", ".join(ours)] if ours else []) + ([
                    f"{', '.join(theirs)} (not started here: --without; start it elsewhere"
                    + (", or run with --aux direct" if processes.CHANNEL in theirs else "") + ")"] if theirs else [])
                self.failure = f"not ready after {READY_TIMEOUT:.0f} s: {'; '.join(parts)}"
                return False
        log.info("ready: %d liveliness tokens (%d processes started here)", len(names), len(self.children))
        self.ready_at = time.monotonic()
        return True

    def _watch(self) -> None:
        bar = tqdm(total=round(self.world.duration, 2), unit="sim s", desc=f"{self.world.name} [{self.clock}]",
                   disable=not self.show_progress, bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s "
                   "[{elapsed}<{remaining}] {postfix}")
        n_edges = len(self.world.union_edges)
        last_line = time.monotonic()
        ended_at = None
        recorded_seen, recording_at = -1, time.monotonic()
        progressed_at, progressed_to = time.monotonic(), self.progress.sim_time
        while True:
            self._drain(0.1)
            self._poll_children()
            if self.progress.sim_time != progressed_to:
                progressed_at, progressed_to = time.monotonic(), self.progress.sim_time
            elif (self.clock == "lockstep" and not self.ended and not self.failure
                  and time.monotonic() - progressed_at > PROGRESS_TIMEOUT):
                self.failure = (f"no progress for {PROGRESS_TIMEOUT:.0f} s: simulation time stuck at "
                                f"{self.progress.sim_time:.2f} s; {self._who_waits()}")
            bar.n = min(self.progress.sim_time, bar.total)
            bar.set_postfix_str(self.progress.postfix(n_edges), refresh=False)
            bar.refresh()
            if not self.show_progress and time.monotonic() - last_line > 5.0:
                log.info("t = %.1f s  %s", self.progress.sim_time, self.progress.postfix(n_edges))
                last_line = time.monotonic()
            if self.failure or self.interrupted.is_set():
                break
            if self.ended:
                ended_at = ended_at or time.monotonic()
                self.ended_at = self.ended_at or ended_at
                if all(c.proc.poll() is not None for c in self.children if c is not self.router):
                    break  # the router is stopped with the rest
                recorded = self.progress.counters.get(processes.RECORDER, {}).get("recorded", 0)
                if recorded != recorded_seen:  # a recorder still writing what it received is waited for
                    recorded_seen, recording_at = recorded, time.monotonic()
                late = time.monotonic() - ended_at
                if late > END_GRACE and (time.monotonic() - recording_at > END_GRACE or late > END_MAX):
                    log.warning("processes still running %.0f s after the run ended: %s", late,
                                ", ".join(c.name for c in self.children if c.proc.poll() is None))
                    break
        bar.close()

    def _who_waits(self) -> str:
        """Who waits for whom, from the processes' own words (their logs' last "wait" lines)."""
        said = []
        for c in self.children:
            lines = [ln for ln in c.tail(40).splitlines() if "wait" in ln]
            if lines:
                said.append(f"{c.name}: {lines[-1].split(': ', 1)[-1][:160]}")
        return "; ".join(said) or "no process says what it waits for (see the logs)"

    def _stop_all(self, keep: Child | None = None) -> None:
        """SIGINT, then SIGTERM, then SIGKILL, each to the PIDs still running (but `keep`'s)."""
        for sig, grace in zip((signal.SIGINT, signal.SIGTERM, signal.SIGKILL), STOP_GRACE):
            running = [c for c in self.children if c.proc is not None and c.proc.poll() is None and c is not keep]
            if not running:
                if keep is None or keep.proc is None or keep.proc.poll() is not None:
                    log.debug("every process stopped")
                return
            for c in running:
                c.exit_expected = True
                try:
                    os.kill(c.proc.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + grace
            for c in running:
                try:
                    c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass

    def _wall_s(self) -> float | None:
        """Wall time (s) from every process ready to the run's end: its run/end, else when
        supervision stopped (an interrupt, a failure); None if the run never became ready."""
        end = self.ended_at or self.stopped_at
        return end - self.ready_at if end is not None and self.ready_at is not None else None

    def supervised(self) -> "Supervised":
        """What supervision saw, for the report."""
        named = set(re.split(r"[\s,:()]+", self.failure)) if self.failure else set()  # agent/r1 is not agent/r10
        return Supervised(self.run_id, self.clock, self.failure, self.interrupted.is_set(), self.ended,
                          {c.name: c.describe_exit() for c in self.children},
                          {c.name: c.restarts for c in self.children if c.restarts},
                          self._wall_s(),
                          [(c.log_path, c.tail()) for c in self.children if c.name in named])


@dataclass(frozen=True)
class Supervised:
    """The end of a supervised run: who failed (failure names the process), whether it was
    interrupted or ended, each process's exit, the restarts, the wall time from ready to the end
    (run/end, or the interrupt or failure that stopped supervision; None if never ready),
    and the log tails of the processes the failure names."""

    run_id: str
    clock: str
    failure: str | None
    interrupted: bool
    ended: bool
    processes: dict
    restarts: dict
    wall_s: float | None
    failed_logs: list

    @property
    def stopped_by(self) -> str:
        """What ended supervision: "failure" (a process failed or never became ready),
        "interrupt" (a signal to up), "run_end" (the run's owner announced its end, which
        says nothing of when: metrics' run_complete judges that from the trace), else "unknown"."""
        if self.failure:
            return "failure"
        return "interrupt" if self.interrupted else "run_end" if self.ended else "unknown"


def report(out: Path, sup: Supervised, print_summary: bool = True) -> int:
    """metrics.json from the recorder's trace (with up's own "run" section), the summary, and
    the exit code: 1 a process failed, 130 interrupted, else the run's outcome (analysis.metrics
    .outcome: 0 complete, safe and every judged window satisfied; 3 otherwise)."""
    code = 0
    if sup.failure:
        print(f"distrecon up: {sup.failure}", file=sys.stderr)
        for path, tail in sup.failed_logs:
            print(f"--- last lines of {path} ---\n{tail}", file=sys.stderr)
        code = EXIT_FAIL
    elif sup.interrupted:
        print("distrecon up: interrupted; stopped every process", file=sys.stderr)
        code = EXIT_INTERRUPTED
    try:
        metrics = compute_metrics(open_trace(out / TRACE_NAME))
    except TraceError as exc:
        print(f"distrecon up: no metrics ({exc})", file=sys.stderr)
        return code or EXIT_FAIL
    # how supervision ended, beside the trace's verdict: whether the run reached its duration is
    # metrics["run_complete"] alone (from the states recorded), never said here a second time
    metrics["run"] = {"id": sup.run_id, "clock": sup.clock, "stopped_by": sup.stopped_by,
                      "processes": sup.processes, "restarts": sup.restarts, "wall_s": sup.wall_s}
    write_metrics(out, metrics)
    if print_summary:
        print(summary(metrics))
        print(f"trace: {out / TRACE_NAME}\nmetrics: {out / 'metrics.json'}\nlogs: {out / 'logs'}")
    return code or outcome(metrics)[0]
