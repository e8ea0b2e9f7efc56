"""Safe seams with real processes: the world's command watchdog and command checks, the
coordinator's handling of stale states and missing nominals. The test plays the other side of
each contract over a real Zenoh session on loopback."""

import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from runtime_helpers import WORLDS

from distrecon.protocol import keys, processes, schemas
from distrecon.transport.zenoh_bus import SessionOptions, ZenohBus, free_port
from distrecon.world.load import load_world

pytestmark = [pytest.mark.slow, pytest.mark.realtime]
PATROL5 = WORLDS / "patrol5.toml"


class Process:
    """One distrecon process joined to the test's hub; killed by PID at the end."""

    def __init__(self, *argv, hub, run, log_path):
        self.log = open(log_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "distrecon", *argv, "--run", run, "--connect", hub],
                                     stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self.log.close()


@pytest.fixture
def hub(tmp_path):
    port = free_port()
    run = f"seams-{port}"
    with ZenohBus(SessionOptions(listen=(f"tcp/127.0.0.1:{port}",)), run) as bus:
        bus.hub = f"tcp/127.0.0.1:{port}"
        procs = []

        def start(*argv):
            p = Process(*argv, hub=bus.hub, run=run, log_path=tmp_path / f"{argv[0]}.log")
            procs.append(p)
            return p

        bus.start = start
        try:
            yield bus
        finally:
            for p in procs:
                p.stop()


def collect(bus, pattern, expect):
    """Decoded messages on `pattern`, appended as they arrive (thread-safe list)."""
    out, decoder = [], schemas.Decoder(load_world(PATROL5).ids)

    def on(key, payload):
        try:
            out.append((time.monotonic(), key, decoder.decode(payload, expect)))
        except schemas.Rejected:
            pass

    bus.subscribe(pattern, on)
    return out


def wait_until(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)  # polling with a deadline


def wait_alive(bus, name, timeout=30):
    seen = threading.Event()
    bus.watch(keys.alive(name), lambda key, alive: alive and seen.set())
    assert seen.wait(timeout), f"{name} never came up"


def test_world_watchdog_stops_a_robot_whose_commands_stop(hub):
    hub.start("world", str(PATROL5), "--engine", "kinematic", "--clock", "realtime", "--no-wait", "--duration", "30",
              "--aux", "direct")
    states = collect(hub, keys.state("r1"), schemas.ROBOT_STATE)
    status = collect(hub, keys.node_status("world"), schemas.NODE_STATUS)
    starts = collect(hub, keys.run_start(), schemas.RUN_START)
    wait_alive(hub, "world")
    wait_until(lambda: states and starts, 30, "world states and its run/start")
    epoch = starts[-1][2]["epoch"]  # commands carry the run instance the world serves
    # drive r1 forward at 0.4 m/s for 1 s, plus bad commands that must be refused
    for k in range(20):
        hub.publish(keys.cmd("r1"), schemas.encode(schemas.command("r1", k, 0.0, "unicycle", [0.4, 0.0], k + 10_000,
                                                                   instance=epoch)))
        hub.publish(keys.cmd("r1"), schemas.encode(schemas.command("r1", k, 0.0, "single_integrator", [9.0, 0.0], 0)))
        hub.publish(keys.cmd("r2"), schemas.encode(schemas.command("r1", k, 0.0, "unicycle", [9.0, 0.0], 0)))
        time.sleep(0.05)  # a 20 Hz command stream
    last_cmd = time.monotonic()
    wait_until(lambda: any(t > last_cmd and np.allclose(m["twist"], 0) for t, _, m in states), 5, "the robot to stop")
    stopped_at = min(t for t, _, m in states if t > last_cmd and np.allclose(m["twist"], 0))
    moving = [m for t, _, m in states if t < last_cmd and np.linalg.norm(m["twist"][:2]) > 0.3]
    assert moving, "the valid commands were applied"
    timeout = load_world(PATROL5).runtime.cmd_timeout
    assert stopped_at - last_cmd <= timeout + 0.15  # one tick of 50 ms and delivery
    wait_until(lambda: any(m["counters"].get("watchdog_stops", 0) >= 1 for _, _, m in status), 5, "the stop counted")
    counters = status[-1][2]["counters"]
    assert counters.get("rejected.wrong_mode", 0) >= 20 and counters.get("rejected.wrong_robot", 0) >= 20


def feed_states(bus, world, stop, skip_after=None, nominal_for=None):
    """Play the world (and agents) at 20 Hz: states for every robot, except robots in
    skip_after once their time has come; nominals for robots in nominal_for."""
    k = 0
    start = time.monotonic()
    while not stop.is_set():
        t = time.monotonic() - start
        for i, r in enumerate(world.robots):
            if skip_after and r.id in skip_after and t > skip_after[r.id]:
                continue
            bus.publish(keys.state(r.id), schemas.encode(schemas.robot_state(r.id, k, t, r.start, [0, 0, 0])))
            if nominal_for is None or r.id in nominal_for:
                bus.publish(keys.nominal(r.id), schemas.encode(schemas.nominal(r.id, k, t, [0.1, 0.0], r.start[:2])))
        k += 1
        stop.wait(0.05)


def test_coordinator_marks_stale_states_and_missing_nominals(hub):
    world = load_world(PATROL5)
    hub.start("coordinator", str(PATROL5), "--clock", "realtime", "--duration", "600", "--aux", "direct")
    statuses = collect(hub, keys.status(), schemas.COORD_STATUS)
    cmds = collect(hub, keys.cmd("r3"), schemas.COMMAND)
    wait_alive(hub, "coordinator")
    stop = threading.Event()
    feeder = threading.Thread(target=feed_states, args=(hub, world, stop),
                              kwargs={"skip_after": {"r3": 1.0}, "nominal_for": {"r1", "r3", "r4", "r5"}}, daemon=True)
    feeder.start()
    try:
        wait_until(lambda: any("r3" in m["stale"] for _, _, m in statuses), 10, "r3 marked stale")
    finally:
        stop.set()
        feeder.join()
    fresh = [m for _, _, m in statuses if not m["stale"]]
    assert fresh and all(m["missing_nominal"] == ["r2"] for m in fresh)
    stale = [m for _, _, m in statuses if "r3" in m["stale"]]
    assert all(m["stale"] == ["r3"] for m in stale)
    first_stale = next(m["tick"] for _, _, m in statuses if "r3" in m["stale"])
    assert all(np.allclose(m["v"], 0) for _, _, m in cmds if m["tick"] >= first_stale)


def test_lockstep_coordinator_does_not_wait_for_a_missing_agent(hub):
    """No agent r2 ever appears: after its start-up wait for the agents (JOIN_WAIT), the
    coordinator answers tick 0 without waiting for r2's nominal, taking it as zero."""
    world = load_world(PATROL5)
    hub.start("coordinator", str(PATROL5), "--clock", "lockstep", "--aux", "direct")
    statuses = collect(hub, keys.status(), schemas.COORD_STATUS)
    wait_alive(hub, "coordinator")
    for name in ("r1", "r3", "r4", "r5"):
        hub.token(keys.alive(processes.agent_name(name)))
    for r in world.robots:
        hub.publish(keys.state(r.id), schemas.encode(schemas.robot_state(r.id, 0, 0.0, r.start, [0, 0, 0])))
        if r.id != "r2":
            hub.publish(keys.nominal(r.id), schemas.encode(schemas.nominal(r.id, 0, 0.0, [0.2, 0.0], r.start[:2])))
    wait_until(lambda: statuses, 30, "tick 0")
    msg = statuses[0][2]
    assert msg["tick"] == 0 and msg["missing_nominal"] == ["r2"]
    assert msg["u_nom"][1] == [0.0, 0.0] and msg["u_nom"][0] == [0.2, 0.0]


def test_router_relays_between_clients(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with open(tmp_path / "router.log", "w") as log:
        router = subprocess.Popen([sys.executable, "-m", "distrecon", "router", "--listen", endpoint],
                                  stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            client = SessionOptions(mode="client", listen=(), connect=(endpoint,))
            deadline = time.monotonic() + 30
            while True:  # the router may take a moment to listen: retry opening with a deadline
                try:
                    a = ZenohBus(client, "viarouter")
                    break
                except Exception:
                    if time.monotonic() > deadline or router.poll() is not None:
                        raise
                    time.sleep(0.1)
            with a, ZenohBus(client, "viarouter") as b:
                got = threading.Event()
                b.subscribe("hello", lambda k, p: p == b"hi" and got.set())
                seen = threading.Event()
                a.watch("alive/b", lambda k, alive: alive and seen.set())
                b.token("alive/b")
                assert seen.wait(10)
                deadline = time.monotonic() + 10
                while not got.is_set() and time.monotonic() < deadline:
                    a.publish("hello", b"hi")
                    got.wait(0.1)
                assert got.is_set()
        finally:
            router.terminate()
            router.wait(10)
    assert router.returncode == 0
