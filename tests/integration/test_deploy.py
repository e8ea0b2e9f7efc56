"""Deployment on loopback: `distrecon deploy` output, a run through a router with every process a
client, and a run over TLS with user/password authentication whose access control refuses an
intruder's commands while the run goes on unaffected."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from runtime_helpers import ROOT, WORLDS, UpRun, wait_for_sim_time

from distrecon.launch.deploy import Deployment, TlsFiles
from distrecon.protocol import keys, schemas
from distrecon.protocol.trace import open_trace
from distrecon.transport.zenoh_bus import SessionOptions, ZenohBus, free_port
from distrecon.world.load import load_world

LAB3 = WORLDS / "lab3.toml"
MARK_TICK = 777_777  # the intruders' messages carry this seq and tick (valid, unused): the trace must hold none


def make_certs(out: Path, *hosts: str) -> TlsFiles:
    subprocess.run(["bash", str(ROOT / "deploy" / "make-certs.sh"), str(out), *hosts], check=True,
                   capture_output=True)
    return TlsFiles(out / "ca.pem", out / "router.pem", out / "router.key")


def deployment(tmp_path, world=LAB3, endpoint=None, tls=None, listen=None) -> Deployment:
    endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
    return Deployment(load_world(world), str(world), endpoint, listen=listen, tls=tls,
                      install_dir=tmp_path / "out" / "base", world_text=Path(world).read_text(),
                      insecure=endpoint.startswith("tcp/"))


# --- what deploy writes ------------------------------------------------------------------------


def test_every_written_config_is_one_zenoh_accepts(tmp_path):
    dep = deployment(tmp_path, tls=make_certs(tmp_path / "certs", "127.0.0.1"), endpoint="tls/127.0.0.1:7447")
    written = dep.write(tmp_path / "out")
    configs = [p for p in written if p.suffix == ".json5"]
    assert len(configs) == len(dep.users()) + 1  # every user, and the router
    for path in configs:
        conf = zenoh.Config.from_file(str(path))
        mode = json.loads(conf.get_json("mode"))
        assert mode == ("router" if path.stem == "router" else "client")
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
        assert stat.S_IMODE(path.stat().st_mode) == 0o600  # credentials inside


def test_deploying_again_replaces_the_earlier_set_and_a_foreign_directory_is_refused(tmp_path):
    """A second deploy into the same --out (here: the agents moved to the robots) leaves none
    of the first set's files that it does not write again (the base's agent configs held
    passwords the new credentials.txt no longer lists); a directory deploy did not write is
    refused before anything is written into it."""
    from distrecon.launch.deploy import MANIFEST

    first = deployment(tmp_path)
    first.write(tmp_path / "out")
    assert (tmp_path / "out" / "base" / "agent-r1.json5").exists()
    moved = Deployment(load_world(LAB3), str(LAB3), first.endpoint, install_dir=tmp_path / "out" / "base",
                       world_text=LAB3.read_text(), insecure=True, agents_on_robots=True)
    written = moved.write(tmp_path / "out")
    on_disk = {p for p in (tmp_path / "out").rglob("*") if p.is_file() and p.name != MANIFEST}
    assert on_disk == set(written) and not (tmp_path / "out" / "base" / "agent-r1.json5").exists()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    with pytest.raises(ValueError, match="not empty and not an earlier deployment"):
        first.write(tmp_path / "mine")
    assert [p.name for p in (tmp_path / "mine").iterdir()] == ["notes.txt"]


def test_a_robot_gets_its_own_credentials_and_nothing_else(tmp_path):
    dep = deployment(tmp_path, tls=make_certs(tmp_path / "certs", "127.0.0.1"), endpoint="tls/127.0.0.1:7447")
    dep.write(tmp_path / "out")
    robot = sorted(p.relative_to(tmp_path / "out" / "robot-r1").as_posix()
                   for p in (tmp_path / "out" / "robot-r1").rglob("*") if p.is_file())
    assert robot == ["bridge-r1.json5", "lab3.toml", "systemd/distrecon-bridge@.service", "tls/ca.pem"]
    lines = (tmp_path / "out" / "base" / "credentials.txt").read_text().splitlines()
    assert sorted(line.split(":")[0] for line in lines) == sorted(dep.users())
    assert len({line.split(":", 1)[1] for line in lines}) == len(lines)  # a password each


def puts_of(acl: dict) -> dict[str, set[str]]:
    """user -> the key expressions it may put, from an access_control section."""
    rules = {r["id"]: r for r in acl["rules"]}
    out: dict[str, set[str]] = {}
    for policy in acl["policies"]:
        for rule in (rules[r] for r in policy["rules"]):
            if rule["permission"] == "allow" and "put" in rule["messages"] and "ingress" in rule["flows"]:
                for user in policy["subjects"]:
                    out.setdefault(user, set()).update(rule["key_exprs"])
    return out


def test_access_control_denies_by_default_and_lets_each_put_only_its_own_keys(tmp_path):
    dep = deployment(tmp_path, world=WORLDS / "patrol5.toml")  # with the channel process
    acl = dep.acl()
    assert acl["default_permission"] == "deny" and all(r["permission"] == "allow" for r in acl["rules"])
    puts = puts_of(acl)
    who = lambda key: {u for u, exprs in puts.items() if key in exprs}  # noqa: E731
    assert who("distrecon/lab/robot/*/cmd") == {"coordinator"}
    assert who("distrecon/lab/robot/r3/nominal") == {"agent-r3"}
    assert who("distrecon/lab/robot/r3/exchange") == {"agent-r3"}
    assert who("distrecon/lab/robot/r3/state") == {"bridge-r3"} and who("distrecon/lab/robot/*/state") == {"world"}
    assert who("distrecon/lab/aux/**") == {"channel"}
    assert who("distrecon/lab/run/end") == {"world", "recorder"}  # the run's owners; never a bridge
    assert all(e.startswith("distrecon/lab/") for exprs in puts.values() for e in exprs)  # this run only
    assert "operator" not in puts and "up" not in puts
    assert not any("**" in e and not e.endswith("/aux/**") for exprs in puts.values() for e in exprs)
    answer = [p for p in acl["policies"] if "answer" in p["rules"]]
    assert [p["subjects"] for p in answer] == [["recorder"]]


def test_a_process_hosting_several_agents_owns_their_nominals(tmp_path):
    dep = deployment(tmp_path, world=WORLDS / "scale100.toml")
    puts = puts_of(dep.acl())
    assert {u for u, exprs in puts.items() if "distrecon/lab/robot/r7/nominal" in exprs} == {"agents-r1.r25"}


@pytest.mark.parametrize("endpoint,tls,message", [
    ("tls/127.0.0.1:7447", False, "needs --tls-ca"),
    ("tcp/127.0.0.1:7447", True, "need a tls/ endpoint"),
    ("udp/127.0.0.1:7447", False, "expected tcp/HOST:PORT or tls/HOST:PORT"),
    ("tcp/127.0.0.1:7447 listen tls/127.0.0.1:7447", False, "give both the same protocol"),
])
def test_inconsistent_deploy_options_are_refused(tmp_path, endpoint, tls, message):
    certs = make_certs(tmp_path / "certs", "127.0.0.1") if tls else None
    endpoint, _, listen = endpoint.partition(" listen ")
    with pytest.raises(ValueError, match=message):
        deployment(tmp_path, endpoint=endpoint, tls=certs, listen=listen or None)


def test_deploy_cli_reports_missing_tls_parts(tmp_path):
    out = subprocess.run([sys.executable, "-m", "distrecon", "deploy", str(LAB3), "--out", str(tmp_path / "d"),
                          "--router", "tls/127.0.0.1:7447", "--tls-ca", "x.pem"], capture_output=True, text=True)
    assert out.returncode == 2 and "needs all of --tls-ca, --tls-cert and --tls-key" in out.stderr
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("flags,message", [
    (["--install-dir", "etc/distrecon"], "--install-dir must be an absolute path"),
    (["--out", "/proc/distrecon-cannot-write-here"], "/proc/distrecon-cannot-write-here"),
])
def test_deploy_cli_refuses_unusable_paths_in_one_line(tmp_path, flags, message):
    args = [sys.executable, "-m", "distrecon", "deploy", str(LAB3), "--out", str(tmp_path / "d"),
            "--router", "tcp/127.0.0.1:7447", "--insecure", *flags]
    out = subprocess.run(args, capture_output=True, text=True)
    assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_the_bridge_unit_serves_run_after_run_and_base_runs_never_overwrite(tmp_path):
    units = deployment(tmp_path).units()
    bridge, base = units["distrecon-bridge@.service"], units["distrecon-base.service"]
    assert " --serve" in bridge and "Restart=always" in bridge
    assert "--out" not in base and "WorkingDirectory=/var/lib/distrecon" in base


# --- runs ----------------------------------------------------------------------------------------


def router_sessions(session, timeout: float = 2.0) -> list[dict]:
    """The sessions a router lists in its admin space."""
    out = []
    for reply in session.get("@/*/router", timeout=timeout):
        if reply.ok:
            out += json.loads(reply.ok.payload.to_string()).get("sessions", [])
    return out


@pytest.mark.realtime
@pytest.mark.slow
def test_a_run_through_a_router_with_every_process_a_client(tmp_path):
    with UpRun("lab3.toml", tmp_path / "run", "--router", "--clock", "realtime", "--duration", "6",
               "--no-report") as up:
        manifest = up.manifest()
        assert manifest["router"]
        expected = len(manifest["processes"]) - 1 + 1 + 1  # the children but the router, up, us
        # batch: a local run's sessions batch (the coordinator's status rides in its commands' batch)
        with ZenohBus(SessionOptions(mode="client", listen=(), connect=(manifest["hub"],),
                                     batch=manifest.get("batch", False)), manifest["run"]) as bus:
            wait_for_sim_time(bus, 1.0)
            deadline = time.monotonic() + 20
            while len(sessions := router_sessions(bus.session)) < expected:
                assert time.monotonic() < deadline, sessions
            assert len(sessions) == expected
            assert {s["whatami"] for s in sessions} == {"client"}, sessions
        code, _, err = up.wait(120)
    assert code == 0, err
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["run_complete"] and metrics["safety_ok"]


class Intruder:
    """A session with one process's valid credentials that tries everything outside that
    process's role: to end the run, to command, state, nominate or report for others, to put on
    wildcards and on another run's prefix, to declare others' liveliness and to answer the
    recorder's queries with a forged epoch. The router's access control must refuse all of it."""

    FORGED_EPOCH = 12345.0

    def __init__(self, config: Path, run: str, user: str):
        self.session = zenoh.open(zenoh.Config.from_file(str(config)))
        self.run, self.user = run, user
        self.seen_status = threading.Event()
        self.session.declare_subscriber(keys.absolute(run, keys.status()), lambda s: self.seen_status.set())

    def attempts(self) -> list[tuple[str, bytes]]:
        """(full key, payload) of every put outside the user's role, each marked (MARK_TICK)."""
        r, u = self.run, self.user
        out = []
        if u not in ("world", "recorder"):
            out.append((keys.absolute(r, keys.run_end()), marked("end")))
        if u != "coordinator":
            out += [(keys.absolute(r, keys.cmd("r1")), marked("cmd")), (keys.absolute(r, keys.status()), marked("status"))]
        if u not in ("world", "bridge-r1"):
            out.append((keys.absolute(r, keys.state("r1")), marked("state")))
        if u != "agent-r1":
            out.append((keys.absolute(r, keys.nominal("r1")), marked("nominal")))
        if u != "world":
            out.append((keys.absolute(r, keys.node_status("world")), marked("node")))
        out.append((keys.absolute("other-run", keys.cmd("r1")), marked("cmd")))  # another run: no one
        wide = [keys.absolute(r, "**"), "distrecon/**", "**"] + ([] if u == "coordinator" else
                                                                 [keys.absolute(r, "robot/*/cmd")])
        out += [(w, marked("cmd")) for w in wide]  # robot/*/cmd is the coordinator's own right
        return [(k, v) for k, v in out]

    def attack(self, count: int = 10) -> None:
        import msgpack

        forged = msgpack.packb({"epoch": self.FORGED_EPOCH})
        if self.user != "recorder":
            self.session.declare_queryable(keys.absolute(self.run, keys.run_epoch()),
                                           lambda q: q.reply(keys.absolute(self.run, keys.run_epoch()), forged))
        self.session.liveliness().declare_token(keys.absolute(self.run, keys.alive(f"intruder-{self.user}")))
        if self.user != "coordinator":
            self.session.liveliness().declare_token(keys.absolute(self.run, keys.alive("coordinator")))
        for _ in range(count):
            for key, payload in self.attempts():
                self.session.put(key, payload)
            time.sleep(0.02)  # a stream of attempts over the run

    def close(self) -> None:
        self.session.close()


def marked(kind: str) -> bytes:
    """A message of `kind` that no process of the run would send: its seq/tick is MARK_TICK."""
    if kind == "end":
        return schemas.encode(schemas.run_end(MARK_TICK, 0.0, MARK_TICK))
    if kind == "cmd":
        return schemas.encode(schemas.command("r1", MARK_TICK, 0.0, "unicycle", [0.6, 2.0], MARK_TICK))
    if kind == "state":
        return schemas.encode(schemas.robot_state("r1", MARK_TICK, 0.0, [9.0, 9.0, 0.0], [0, 0, 0]))
    if kind == "nominal":
        return schemas.encode(schemas.nominal("r1", MARK_TICK, 0.0, [0.6, 0.6], [9.0, 9.0]))
    if kind == "node":
        return schemas.encode(schemas.node_status("world", "world", MARK_TICK, 0.0, {"watchdog_stops": MARK_TICK}))
    return schemas.encode({"schema": schemas.COORD_STATUS, "header": schemas.header("coordinator", MARK_TICK, 0.0)})


MARKERS = {marked(k) for k in ("end", "cmd", "state", "nominal", "node", "status")}


class Watcher:
    """A legitimate session (operator): what reaches a subscriber to the whole run, and to
    another run's prefix."""

    def __init__(self, config: Path, run: str):
        self.session = zenoh.open(zenoh.Config.from_file(str(config)))
        self.run = run
        self.marked = 0
        self.marked_keys: set[str] = set()
        self.alive: set[str] = set()

        def on_sample(sample):
            if sample.payload.to_bytes() in MARKERS:
                self.marked += 1
                self.marked_keys.add(str(sample.key_expr))

        self.session.declare_subscriber(keys.absolute(run, "**"), on_sample)
        self.session.declare_subscriber(keys.absolute("other-run", "**"), on_sample)
        self.session.liveliness().declare_subscriber(keys.absolute(run, keys.alive("**")),
                                                     lambda s: self.alive.add(str(s.key_expr)), history=True)

    def epochs(self) -> list[float]:
        import msgpack

        return [msgpack.unpackb(r.ok.payload.to_bytes())["epoch"]
                for r in self.session.get(keys.absolute(self.run, keys.run_epoch()), timeout=2.0) if r.ok]

    def close(self) -> None:
        self.session.close()


def refused(config: zenoh.Config) -> bool:
    try:
        zenoh.open(config).close()
    except Exception as exc:  # noqa: BLE001 - zenoh raises a plain ZError
        return "Unable to connect" in str(exc)
    return False


@pytest.mark.realtime
@pytest.mark.slow
def test_tls_with_credentials_and_access_control_refuses_every_role_outside_its_own(tmp_path):
    """Every process role, with its own valid credentials, tries every put, token and queryable
    outside its role: 0 get through, and the run's trace and metrics are those of a clean run."""
    port = free_port()
    dep = deployment(tmp_path, tls=make_certs(tmp_path / "certs", "127.0.0.1"), endpoint=f"tls/127.0.0.1:{port}")
    dep.write(tmp_path / "out")
    base = tmp_path / "out" / "base"
    robots = tmp_path / "out"
    run = dep.run  # the access rules are scoped to the deployment's run
    users = [u for u in dep.users() if u != "operator"]
    with UpRun("lab3.toml", tmp_path / "run", "--router", "--zenoh-config-dir", str(base), "--run", run,
               "--clock", "realtime", "--duration", "8", "--no-report") as up:
        up.manifest()
        watcher = Watcher(base / "operator.json5", run)
        intruders = [Intruder((robots / f"robot-{u[len('bridge-'):]}" if u.startswith("bridge-") else base)
                              / f"{u}.json5", run, u) for u in users]
        try:
            assert intruders[0].seen_status.wait(60), "the intruders never saw the run: not a real attempt"
            for intruder in intruders:
                intruder.attack()
            epochs = watcher.epochs()
            assert len(epochs) == 1 and epochs[0] != Intruder.FORGED_EPOCH, epochs
            assert abs(epochs[0] - time.time()) < 120  # the recorder's
            tokens = {a.rsplit("/", 1)[-1] for a in watcher.alive}
            assert watcher.alive and not any("intruder" in a for a in watcher.alive), watcher.alive
            assert sum(1 for a in watcher.alive if a.endswith("/alive/coordinator")) == 1, tokens
            assert watcher.marked == 0, f"an intruder's put reached a subscriber: {sorted(watcher.marked_keys)}"
        finally:
            for intruder in intruders:
                intruder.close()
            watcher.close()
        # without credentials, with a wrong password, without TLS: no session at all
        nobody = SessionOptions(mode="client", listen=(), connect=(f"tls/127.0.0.1:{port}",), connect_timeout_ms=1500)
        conf = nobody.config()
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(base / "tls" / "ca.pem")))
        assert refused(conf)
        wrong = zenoh.Config.from_file(str(base / "operator.json5"))
        wrong.insert_json5("transport/auth/usrpwd/password", '"not-the-password"')
        wrong.insert_json5("connect/timeout_ms", "1500")
        assert refused(wrong)
        plain = SessionOptions(mode="client", listen=(), connect=(f"tcp/127.0.0.1:{port}",), connect_timeout_ms=1500)
        assert refused(plain.config())
        code, _, err = up.wait(120)
    assert code == 0, err
    commands = nominals = 0
    trace = open_trace(tmp_path / "run")
    for topic, msg in trace.records():
        assert msg["header"]["seq"] != MARK_TICK and msg.get("tick") != MARK_TICK, f"an intruder's {topic} got in"
        commands += topic == keys.cmd("r1")
        nominals += topic == keys.nominal("r1")
    assert commands > 100 and nominals > 100  # the run's own went through
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["run_complete"] and metrics["safety_ok"] and not trace.rejected
    assert metrics["nodes"]["world"].get("watchdog_stops", 0) != MARK_TICK


# --- the shipped examples ----------------------------------------------------------------------

EXAMPLE = ROOT / "deploy" / "example-lab3"
NOT_SHIPPED = ("credentials.txt", ".pem", ".key")  # secrets and certificates stay out of the repository


def example_files(tmp_path) -> dict[str, str]:
    """What `distrecon deploy` writes for deploy/example-lab3 (placeholders for the passwords)."""
    world = load_world(LAB3)
    users = Deployment(world, "/etc/distrecon/lab3.toml", "tcp/192.168.1.10:7447", insecure=True).users()
    dep = Deployment(world, "/etc/distrecon/lab3.toml", "tls/192.168.1.10:7447",
                     tls=make_certs(tmp_path / "certs", "192.168.1.10"), install_dir=Path("/etc/distrecon"),
                     command="/opt/distrecon/venv/bin/distrecon", ros_connect="tcp/127.0.0.1:7447",
                     passwords={u: f"CHANGE-ME-{u}" for u in users}, world_text=LAB3.read_text())
    return {rel: content for rel, (content, _) in dep.files().items() if not rel.endswith(NOT_SHIPPED)}


def test_the_shipped_example_is_what_deploy_writes(tmp_path):
    """deploy/example-lab3 must not drift from the generator (DISTRECON_WRITE_EXAMPLE=1 rewrites it)."""

    files = example_files(tmp_path)
    if os.environ.get("DISTRECON_WRITE_EXAMPLE"):
        for rel, content in files.items():
            (EXAMPLE / rel).parent.mkdir(parents=True, exist_ok=True)
            (EXAMPLE / rel).write_text(content)
    shipped = {p.relative_to(EXAMPLE).as_posix(): p.read_text() for p in EXAMPLE.rglob("*")
               if p.is_file() and p.name != "README.md"}
    assert shipped == files


def test_the_local_peer_config_is_what_processes_use_by_default():
    conf = zenoh.Config.from_file(str(ROOT / "deploy" / "local" / "peer.json5"))
    default = SessionOptions(listen=("tcp/127.0.0.1:0",)).config()
    for key in ("mode", "listen/endpoints", "scouting/multicast/enabled", "transport/link/tx/lease",
                "timestamping/enabled"):
        assert json.loads(conf.get_json(key)) == json.loads(default.get_json(key)), key


# --- what a compromised host can and cannot make of the generated files --------------------------


def test_unit_values_are_quoted_for_systemd_and_endpoints_checked(tmp_path):
    from distrecon.launch.deploy import systemd_quote

    odd = Path("/opt/robot 100%$HOME/\"x\"")
    dep = Deployment(load_world(LAB3), str(odd / "lab3.toml"), "tcp/10.0.0.1:7447", install_dir=odd, insecure=True,
                     command="'/opt/my venv/bin/distrecon'")  # a command line, as a shell reads it
    bridge = dep.units()["distrecon-bridge@.service"]
    exec_line = next(line for line in bridge.splitlines() if line.startswith("ExecStart="))
    assert '"/opt/robot 100%%$$HOME/\\"x\\"/lab3.toml"' in exec_line  # one argument, read back as written
    assert '"/opt/my venv/bin/distrecon"' in exec_line and "--robot %i" in exec_line
    assert '"/opt/robot 100%%$$HOME/\\"x\\"/bridge-%i.json5"' in exec_line  # %i stays a specifier
    assert systemd_quote("/etc/distrecon") == "/etc/distrecon"
    for bad in ("tcp/127.0.0.1:7447 --robot r2", "tcp/1.2.3.4:7447\nExecStartPre=/bin/sh", "robot2"):
        with pytest.raises(ValueError, match="ros-connect"):
            Deployment(load_world(LAB3), "/etc/distrecon/lab3.toml", "tcp/10.0.0.1:7447", ros_connect=bad,
                       insecure=True)
    with pytest.raises(ValueError, match="plain tcp"):
        Deployment(load_world(LAB3), "/etc/distrecon/lab3.toml", "tcp/10.0.0.1:7447")


def test_agent_process_names_never_collide_whatever_the_robot_ids(tmp_path):
    """Groups of agents are named by their first and last robot with a separator robot ids
    cannot hold: adversarial ids (a, b-c | a-b, c) give distinct users, each with credentials."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from distrecon.protocol.processes import agent_groups, agent_process, user_of

    @settings(max_examples=300, deadline=None)
    @given(st.lists(st.text("ab-_1", min_size=1, max_size=4), min_size=2, max_size=12, unique=True),
           st.integers(1, 4))
    def distinct(ids, per):
        names = [user_of(agent_process(g)) for g in agent_groups(ids, per)]
        assert len(set(names)) == len(names)

    distinct()
    assert user_of(agent_process(["a", "b-c"])) != user_of(agent_process(["a-b", "c"]))


@pytest.mark.slow
def test_mutual_tls_admits_a_client_with_its_certificate_and_no_other(tmp_path):
    certs = tmp_path / "certs"
    tls = make_certs(certs, "127.0.0.1")
    port = free_port()
    dep0 = Deployment(load_world(LAB3), str(LAB3), f"tls/127.0.0.1:{port}", tls=tls)
    subprocess.run(["bash", str(ROOT / "deploy" / "make-certs.sh"), "--clients", str(certs), *dep0.users()],
                   check=True, capture_output=True)
    dep = Deployment(load_world(LAB3), str(LAB3), f"tls/127.0.0.1:{port}", tls=tls, mtls=certs / "clients",
                     install_dir=tmp_path / "out" / "base", world_text=LAB3.read_text())
    dep.write(tmp_path / "out")
    base = tmp_path / "out" / "base"
    router = json.loads((base / "router.json5").read_text())
    assert router["transport"]["link"]["tls"]["enable_mtls"] is True
    client = json.loads((base / "operator.json5").read_text())["transport"]["link"]["tls"]
    assert client["verify_name_on_connect"] is True and client["connect_certificate"].endswith("tls/operator.pem")
    assert not (tmp_path / "out" / "robot-r1" / "tls" / "operator.key").exists()  # a robot holds its own key only
    proc = subprocess.Popen([sys.executable, "-m", "distrecon", "router", "--zenoh-config", str(base / "router.json5")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while True:  # the router is up once a client with a certificate gets in
            try:
                zenoh.open(zenoh.Config.from_file(str(base / "operator.json5"))).close()
                break
            except Exception:  # noqa: BLE001 - not listening yet
                assert time.monotonic() < deadline, "the mTLS router never admitted its own operator"
                time.sleep(0.2)  # polling the router's port with a deadline
        without = zenoh.Config.from_file(str(base / "operator.json5"))
        without.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(base / "tls" / "ca.pem")}))
        without.insert_json5("connect/timeout_ms", "1500")
        assert refused(without)  # the right password, but no client certificate
    finally:
        proc.terminate()
        proc.wait(10)


def test_agents_on_robots_puts_each_agent_beside_its_bridge(tmp_path):
    """--agents-on-robots: the local safety layer's place. Each robot's host gets its agent's
    config and unit; the base station starts no agents; the agent may send its robot local
    commands and the coordinator plans, nobody else."""
    from distrecon.protocol import processes

    world = load_world(LAB3, overrides={"local.enabled": True})
    dep = Deployment(world, "/etc/distrecon/lab3.toml", "tcp/10.0.0.1:7447", insecure=True, agents_on_robots=True)
    files = dep.files()
    for r in world.ids:
        assert f"robot-{r}/agent-{r}.json5" in files and f"base/agent-{r}.json5" not in files
        assert f"robot-{r}/systemd/distrecon-agent@.service" in files
        puts, _ = dep.processes()[f"agent-{r}"]
        assert keys.local_cmd(r) in puts and keys.plan(r) not in puts
    base = files["base/systemd/distrecon-base.service"][0]
    assert "--without world --without agents" in base
    agent_unit = files[f"robot-{world.ids[0]}/systemd/distrecon-agent@.service"][0]
    assert " agent " in agent_unit and "--robot %i" in agent_unit and "/agent-%i.json5" in agent_unit
    assert keys.plan("*") in dep.processes()["coordinator"][0]
    assert not [p for p in processes.run_processes(world, frozenset({"world", "agents"})) if p.verb == "agent"]


def test_sharded_coordinators_get_a_user_each_and_only_their_own_keys(tmp_path):
    """deploy --shards M: a user and config per shard (coordinator-<i>), on the base station whose
    unit starts them (up --shards M); every shard commands the robots and puts its own shard
    status; the Schedule and the merged coord/status are the scheduling shard's alone."""
    world = load_world(LAB3)
    dep = Deployment(world, "/etc/distrecon/lab3.toml", "tcp/10.0.0.1:7447", insecure=True, shards=3)
    assert "coordinator" not in dep.users()
    files = dep.files()
    for i in range(3):
        assert f"base/coordinator-{i}.json5" in files
        assert f"coordinator-{i}:" in files["base/credentials.txt"][0]
    assert "base/coordinator.json5" not in files
    assert " --shards 3 " in files["base/systemd/distrecon-base.service"][0]
    puts = puts_of(dep.acl())
    who = lambda key: {u for u, exprs in puts.items() if key in exprs}  # noqa: E731
    shards = {f"coordinator-{i}" for i in range(3)}
    assert who("distrecon/lab/robot/*/cmd") == shards and who("distrecon/lab/robot/*/plan") == shards
    assert who("distrecon/lab/coord/schedule") == {"coordinator-0"} == who("distrecon/lab/coord/status")
    for i in range(3):
        assert who(f"distrecon/lab/{keys.shard_status(i)}") == {f"coordinator-{i}"}
        assert dep.processes()[f"coordinator-{i}"][1] == [f"coordinator/{i}"]  # its liveliness token
    one = Deployment(world, "/etc/distrecon/lab3.toml", "tcp/10.0.0.1:7447", insecure=True)
    assert "--shards" not in one.files()["base/systemd/distrecon-base.service"][0]
    assert one.processes()["coordinator"][0] == [keys.cmd("*"), keys.plan("*"), keys.status(),
                                                 keys.node_status("coordinator")]
    with pytest.raises(ValueError, match="a team of 3 robots takes 1 to 3 shards"):
        Deployment(world, "/etc/distrecon/lab3.toml", "tcp/10.0.0.1:7447", insecure=True, shards=4)


# --- coordinator shards on hosts of their own (deploy --shards M --shard-hosts H,...) -------------


def unit_argv(unit: Path, install_dir: Path, host_dir: Path) -> list[str]:
    """The command line of a unit's ExecStart, with the install directory read as `host_dir`:
    each host's directory stands in for its install_dir on one machine (paths plain here)."""
    import shlex

    (line,) = [ln for ln in unit.read_text().splitlines() if ln.startswith("ExecStart=")]
    prefix = f"{install_dir}/"
    return [str(host_dir / a[len(prefix):]) if a.startswith(prefix) else a
            for a in shlex.split(line[len("ExecStart="):])]


@pytest.mark.realtime
@pytest.mark.slow
def test_coordinator_shards_on_hosts_of_their_own_join_a_deployed_run(tmp_path):
    """deploy --shards 3 --shard-hosts a,b over TLS with every user's credentials: the base runs
    `up --without coordinators` (a simulated world in the robots' place, as for a dry run), the
    three shards run apart from their own host directories, each from its unit's command line
    (a: shards 0 and 1, b: shard 2). up starts none of them, waits for them, and the run is
    complete and safe, each shard commanding its robots."""
    port = free_port()
    base = tmp_path / "out" / "base"
    dep = Deployment(load_world(LAB3), str(base / LAB3.name), f"tls/127.0.0.1:{port}",
                     tls=make_certs(tmp_path / "certs", "127.0.0.1"), install_dir=base, world_text=LAB3.read_text(),
                     shards=3, shard_hosts=("a", "b"))
    dep.write(tmp_path / "out")
    assert dep.shard_placement() == {"a": [0, 1], "b": [2]}
    logs = tmp_path / "shard-logs"
    logs.mkdir()
    shards: dict[int, subprocess.Popen] = {}
    with UpRun("lab3.toml", tmp_path / "run", "--router", "--zenoh-config-dir", str(base), "--run", dep.run,
               "--without", "coordinators", "--shards", "3", "--clock", "realtime", "--duration", "4",
               "--no-report") as up:
        try:
            manifest = up.manifest()
            for host, indices in dep.shard_placement().items():
                host_dir = tmp_path / "out" / f"shards-{host}"
                for i in indices:
                    argv = unit_argv(host_dir / "systemd" / f"distrecon-coordinator-{i}.service", base, host_dir)
                    assert argv[argv.index("--zenoh-config") + 1] == str(host_dir / f"coordinator-{i}.json5")
                    with open(logs / f"coordinator-{i}.log", "w") as log:
                        shards[i] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                                     stdin=subprocess.DEVNULL, start_new_session=True)
            code, _, err = up.wait(120)
            said = "".join(f"\n--- coordinator-{i}\n" + (logs / f"coordinator-{i}.log").read_text()[-1500:]
                           for i in shards)
            assert code == 0, err[-3000:] + said
            assert {i: p.wait(30) for i, p in shards.items()} == {0: 0, 1: 0, 2: 0}, said  # they end with the run
        finally:
            for p in shards.values():
                if p.poll() is None:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(10)
    assert not any(name.startswith("coordinator") for name in manifest["processes"])  # none started by up
    assert "waiting for coordinator/0, coordinator/1, coordinator/2, not started here" in err
    trace = open_trace(tmp_path / "run")
    by_shard: dict[int, int] = {}
    for topic, msg in trace.records():
        if keys.kind(topic)[0] == "cmd":
            by_shard[msg["shard"]] = by_shard.get(msg["shard"], 0) + 1
    assert sorted(by_shard) == [0, 1, 2] and min(by_shard.values()) > 10, by_shard
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["run_complete"] and metrics["safety_ok"] and not trace.rejected
    assert {f"coordinator/{i}" for i in range(3)} <= set(metrics["nodes"])


@pytest.mark.slow
def test_a_base_without_world_waits_for_its_shards_and_names_them_if_they_never_come(tmp_path, monkeypatch):
    """The base unit's shape (`up --without world --without coordinators --shards 2`, robots'
    bridges in the world's place) from a deployment's configs, through its router: up starts
    no coordinator, waits for the shards (it would not wait for bridges), and a run whose
    shards never come fails at start naming them."""
    from distrecon.launch import up as up_module
    from distrecon.launch.up import Topology, Up

    monkeypatch.setattr(up_module, "READY_TIMEOUT", 8.0)  # s: long enough for the processes started here
    dep = deployment(tmp_path)
    dep = Deployment(dep.world, dep.world_path, dep.endpoint, install_dir=dep.install_dir, world_text=dep.world_text,
                     insecure=True, shards=2, shard_hosts=("a",))
    dep.write(tmp_path / "out")
    base = tmp_path / "out" / "base"
    up = Up(dep.world, str(LAB3), tmp_path / "run", "realtime", {}, progress=False, report=False, run_id=dep.run,
            topology=Topology(router=True, config_dir=base, without=frozenset({"world", "coordinators"})), shards=2)
    assert [c.name for c in up.children] == ["router", "recorder", "agent/r1", "agent/r2", "agent/r3"]
    assert up.run() == 1
    assert up.failure == (f"not ready after 8 s: coordinator/0, coordinator/1 (not started here: --without; "
                          "start it elsewhere)"), up.failure
