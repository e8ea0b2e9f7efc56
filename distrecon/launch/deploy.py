"""`distrecon deploy`: the Zenoh configurations, credentials and service units of a multi-host run,
written from its world file (deploy/README.md is the guide).

The topology is a star: one Zenoh router on the base station, every process of the run, on the
base station and on the robots, its client. The router is the one place that admits sessions
(user/password, over TLS when certificates are given) and filters what they send (access
control on its ingress), so a robot's processes talk to the base station only through it.

Each process has a user of its own, named like the process (`coordinator`, `agent-r1`,
`bridge-r1`, ...; with `shards` = M > 1 a coordinator shard each, `coordinator-0` ...), and
<user>.json5 holds its session: the router's endpoint, its credentials, the CA that signed the
router's certificate. The output has a directory per host, to be copied to `install_dir` there:
base/ (the router's config, key and credential list, the base processes' configs), robot-<id>/
(that robot's bridge config, the CA, the world file and the bridge unit) and, with `shard_hosts`,
shards-<host>/ (its coordinator shards' configs and units, the CA, the world file). A host other
than the base station holds no one else's password and no key.
`up --zenoh-config-dir base` and the service units pick the configs up by name.

The router's access control denies by default: every user may read the run (subscribe, watch
liveliness, query the recorder) and receive anything, and each may put only its own keys and
declare only its own liveliness tokens (`processes()`); only the recorder may answer queries:

    coordinator     robot/*/cmd, coord/status          world        robot/*/state, run/end
    agent of <id>   robot/<id>/nominal|exchange|...    bridge-<id>  robot/<id>/state
    channel         aux/**                             recorder     run/end (bridge runs), answers
                                                                    recorder/last|epoch
    coordinator-<i> robot/*/cmd|plan, coord/shard/<i>/status; coordinator-0 (the scheduling
                    shard) also coord/schedule and coord/status

The coordinator shards (`shards` = M > 1, docs/design.md section 8) run on the base station,
started by its unit (`up --shards M`), each with its own user and config; or, with `shard_hosts`
(host names, at most one per shard), on hosts of their own: the shards are dealt to the hosts in
contiguous blocks in shard order (`shard_placement`: M = 5 on a, b is a: 0, 1, 2 and b: 3, 4), so
the scheduling shard 0 is on the first host. Each host gets one unit per shard it runs,
distrecon-coordinator-<i>.service: the coordinator's command line as `up --shards M` gives it
(`processes.run_processes`: `--shard i/M --announce-after recorder`, the run, the realtime
clock, the units' `--set`s) with `--resume` (systemd cannot tell a restart from a first start,
and a resume with no recorded status is a fresh start), restarted on failure. The base unit
then says `--without coordinators`: `up` starts and supervises everything but them and waits for
their liveliness as for its own processes.

Ending a run is its owner's right: the world's, or in a run of robot bridges the recorder's (at
the run's duration); a bridge ends only its own participation.

Allowed keys are exact or single-chunk wildcards (aux/** for the channel alone), so a put on a
broader expression (robot/**, **) is included in none of them and refused. The channel process,
when the world has one (`aux = "channel"`), relays every robot<->base message, commands
included: it is trusted as the coordinator is. Real deployments usually set `aux = "direct"`
(the real radios are the channel). `operator` is a user for people's tools (watching a run): it
may read everything and put nothing.

The robot's side of a bridge (`ros_style`): rmw_zenoh (or zenoh-bridge-ros2dds) through the
robot's own Zenoh router (`ros_connect`), or dds: the bridge a DDS participant of the robot's
ROS_DOMAIN_ID (`ros_domain`), configured by robot-<id>/cyclonedds.xml (the interfaces DDS may use
and the unicast peers it discovers, multicast off; by default loopback: the bridge and the
robot's ROS 2 nodes on the same computer, the ROS graph never on the run's network).

With the agents on the robots the local safety layer is on in the deployment (every unit says
`--set local.enabled=true`) unless the world file sets `[local] enabled` itself.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shlex
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from distrecon.bridges.ros2 import codec as ros2

from distrecon.cores.sharding import SCHEDULING
from distrecon.errors import UsageError
from distrecon.launch.run import check_sharded
from distrecon.protocol import keys, processes
from distrecon.protocol.processes import user_of
from distrecon.transport.zenoh_bus import CONNECT_TIMEOUT_MS, LEASE_MS
from distrecon.world.model import World

ENDPOINT = re.compile(r"(tcp|tls|udp|quic|ws|unixsock-stream)/[A-Za-z0-9_.:\[\]-]+(:\d+)?")  # one endpoint, no spaces
MANIFEST = ".distrecon-deploy"  # in a deployment's --out: the relative paths it wrote, a line each
ROS_ZENOH_ROUTER = "tcp/127.0.0.1:7447"  # the robot's own ROS 2 Zenoh router (rmw_zenoh's default port)
CYCLONE_CONFIG = "cyclonedds.xml"  # dds: the robot host's Cyclone DDS config, beside the bridge's
HOST_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,62}")  # a shard host, its directory shards-<host>



@dataclass(frozen=True)
class TlsFiles:
    """PEM files: the CA that signed the router's certificate, and the router's certificate and key."""

    ca: Path
    cert: Path
    key: Path

    def __post_init__(self):
        for name in ("ca", "cert", "key"):
            path = getattr(self, name)
            if not Path(path).is_file():
                raise ValueError(f"TLS {name}: no such file {path}")


@dataclass(frozen=True)
class Deployment:
    """What `distrecon deploy` writes, for one world file."""

    world: World
    world_path: str  # the world file on the hosts (units); written beside the configs with world_text
    endpoint: str  # the router as clients reach it: tls/<base station>:7447 or tcp/...
    listen: str | None = None  # what the router listens on (default: endpoint)
    tls: TlsFiles | None = None
    run: str = "lab"
    install_dir: Path = Path("/etc/distrecon")  # where these files live on each host
    command: str = f"{sys.executable} -m distrecon"  # how a host starts distrecon
    # the robot's own ROS 2 Zenoh router (rmw_zenoh's default port): the ROS graph stays on the
    # robot; the run's router admits only distrecon's users
    ros_connect: str | None = ROS_ZENOH_ROUTER
    passwords: dict[str, str] = field(default_factory=dict)  # user -> password; the others random
    world_text: str | None = None
    mtls: Path | None = None  # a directory of client certificates <user>.pem / <user>.key (make-certs.sh --clients)
    insecure: bool = False  # accept a plain tcp/ router: credentials and commands in the clear
    agents_on_robots: bool = False  # each robot's agent on its robot, beside its bridge (the local layer's place)
    ros_style: str = "rmw_zenoh"  # how each bridge reaches its robot (codec.STYLES)
    ros_domain: int = 0  # the robots' ROS_DOMAIN_ID
    dds_interfaces: tuple[str, ...] = ("127.0.0.1",)  # dds: the interfaces (names or addresses) DDS uses on a robot
    dds_peers: tuple[str, ...] = ("127.0.0.1",)  # dds: where the robot's ROS 2 participants are (unicast discovery)
    shards: int = 1  # coordinator shards (M): coordinator-0 ... for M > 1, on the base station
    shard_hosts: tuple[str, ...] = ()  # hosts of the coordinator shards (shards-<host>/), else the base station

    def __post_init__(self):
        keys.run_id(self.run)
        try:
            check_sharded(self.world, self.shards)
        except UsageError as exc:
            raise ValueError(str(exc)) from None
        self._check_shard_hosts()
        if self.ros_style not in ros2.STYLES:
            raise ValueError(f"--ros-style must be one of {', '.join(ros2.STYLES)}, not {self.ros_style!r}")
        ros2.check_domain_id(self.ros_domain)
        if self.ros_style == "dds":
            if self.ros_connect not in (None, ROS_ZENOH_ROUTER):
                raise ValueError(f"--ros-connect {self.ros_connect!r} is a Zenoh router: --ros-style dds reaches the "
                                 "robot over DDS (--dds-interface, --dds-peer)")
            object.__setattr__(self, "ros_connect", None)  # rmw_zenoh's router is no part of a DDS robot
            ros2.cyclone_config(tuple(self.dds_interfaces), tuple(self.dds_peers))  # ValueError for an odd name
        if self.agents_on_robots and self.world.runtime.agents_per_process not in (None, 1):
            raise ValueError("--agents-on-robots runs one agent per robot: the world's runtime.agents_per_process "
                             f"is {self.world.runtime.agents_per_process}")
        proto = self.endpoint.split("/", 1)[0]
        if proto not in ("tcp", "tls") or "/" not in self.endpoint:
            raise ValueError(f"router endpoint {self.endpoint!r}: expected tcp/HOST:PORT or tls/HOST:PORT")
        if (proto == "tls") != (self.tls is not None):
            raise ValueError("a tls/ endpoint needs --tls-ca, --tls-cert and --tls-key, and they need a tls/ endpoint")
        if self.mtls is not None:
            if self.tls is None:
                raise ValueError("--mtls needs TLS (a tls/ endpoint and --tls-ca, --tls-cert, --tls-key)")
            missing = [f"{u}.{ext}" for u in self.users() for ext in ("pem", "key")
                       if not (Path(self.mtls) / f"{u}.{ext}").is_file()]
            if missing:
                raise ValueError(f"--mtls {self.mtls}: no client certificate for {', '.join(missing[:6])}"
                                 f"{' ...' if len(missing) > 6 else ''} (deploy/make-certs.sh --clients)")
        if self.listen is not None and self.listen.split("/", 1)[0] != proto:
            raise ValueError(f"the router listens on {self.listen!r} but clients reach it as {self.endpoint!r}: "
                             "give both the same protocol")
        if proto == "tcp" and not self.insecure:
            raise ValueError(f"router endpoint {self.endpoint!r}: plain tcp sends every password and command in the "
                             "clear; use tls/ (deploy/make-certs.sh), or --insecure to accept that on a trusted network")
        if self.ros_connect is not None and not ENDPOINT.fullmatch(self.ros_connect):
            raise ValueError(f"--ros-connect {self.ros_connect!r}: expected one Zenoh endpoint such as "
                             "tcp/127.0.0.1:7447")
        for what, p in (("--install-dir", str(self.install_dir)), ("the world file", self.world_path)):
            if any(ord(ch) < 32 for ch in p):
                raise ValueError(f"{what} {p!r}: control characters cannot go into the units")
        groups = [processes.agent_process(g) for g in processes.agent_groups(
            self.world.ids, processes.agents_per_process_for(self.world, deployed=True))]
        if len(set(map(user_of, groups))) != len(groups):  # cannot happen (agent_process): checked all the same
            raise ValueError(f"agent processes with the same name: {groups}")
        unknown = set(self.passwords) - set(self.users())
        if unknown:
            raise ValueError(f"passwords for unknown users: {', '.join(sorted(unknown))}")
        fresh = {u: secrets.token_urlsafe(18) for u in self.users() if u not in self.passwords}
        object.__setattr__(self, "passwords", {**self.passwords, **fresh})

    def _check_shard_hosts(self) -> None:
        """ValueError in one line unless `shard_hosts` are distinct host names (HOST_NAME), at
        most one per shard, with M > 1 shards."""
        hosts = tuple(self.shard_hosts)
        object.__setattr__(self, "shard_hosts", hosts)
        if not hosts:
            return
        if self.shards == 1:
            raise ValueError(f"--shard-hosts {','.join(hosts)}: places coordinator shards on hosts of their own; "
                             "it needs --shards M > 1 (one coordinator runs on the base station)")
        if len(hosts) > self.shards:
            raise ValueError(f"--shard-hosts: {len(hosts)} hosts for {self.shards} shards; at most one host per shard")
        for h in hosts:
            if not isinstance(h, str) or not HOST_NAME.fullmatch(h):
                raise ValueError(f"--shard-hosts: {h!r} is not a host name (letters, digits, '.', '_', '-', "
                                 "at most 63, a letter or digit first): it names the host's directory shards-<host>")
        twice = sorted({h for h in hosts if hosts.count(h) > 1})
        if twice:
            raise ValueError(f"--shard-hosts: {', '.join(twice)} given twice")

    # --- who is who ---------------------------------------------------------------------------
    def shard_placement(self) -> dict[str, list[int]]:
        """Shard host -> the shards it runs, in contiguous blocks of shard order (sizes M // H or
        M // H + 1, the larger first; the scheduling shard 0 on the first host); {} when the
        shards run on the base station."""
        hosts, m = self.shard_hosts, self.shards
        out, start = {}, 0
        for k, host in enumerate(hosts):
            size = m // len(hosts) + (k < m % len(hosts))
            out[host] = list(range(start, start + size))
            start += size
        return out

    def agent_users(self) -> dict[str, list[str]]:
        """agent process user -> the robots it hosts."""
        groups = processes.agent_groups(self.world.ids, processes.agents_per_process_for(self.world, deployed=True))
        return {user_of(processes.agent_process(g)): g for g in groups}

    def coordinators(self) -> list[str]:
        """The coordinator's process names: coordinator, or its shards coordinator/0 ..."""
        return processes.coordinator_names(self.shards)

    def users(self) -> list[str]:
        base = (["up", "recorder"] + [user_of(c) for c in self.coordinators()]
                + (["channel"] if self.world.runtime.aux == "channel" else []))
        return base + list(self.agent_users()) + ["world"] + [f"bridge-{r}" for r in self.world.ids] + ["operator"]

    # --- access control -----------------------------------------------------------------------
    def processes(self) -> dict[str, tuple[list[str], list[str]]]:
        """user -> (the keys it may put, the liveliness names it may declare), relative to a run.
        Exact keys or single-chunk wildcards only: a put on a broader expression (robot/**, **)
        is included in none of them, so it is refused like anything not listed."""
        out: dict[str, tuple[list[str], list[str]]] = {
            "up": ([], []),
            "recorder": ([keys.node_status("recorder"), keys.run_end()], ["recorder"]),  # a run nobody ended
        }
        for i, name in enumerate(self.coordinators()):
            # a shard commands its robots (which they are changes as they move: every robot's key);
            # the merged coord/status and the Schedule are the scheduling shard's alone
            puts = [keys.cmd("*"), keys.plan("*")]
            if self.shards == 1:
                puts.append(keys.status())
            else:
                puts.append(keys.shard_status(i))
                if i == SCHEDULING:
                    puts += [keys.schedule(), keys.status()]
            out[user_of(name)] = (puts + [keys.node_status(name)], [name])
        out["world"] = ([keys.state("*"), keys.run_start(), keys.run_end(), keys.node_status("world")], ["world"])
        out["operator"] = ([], [])
        if self.world.runtime.aux == "channel":
            out["channel"] = ([f"{keys.AUX}/**", keys.node_status("channel")], ["channel"])
        for user, rids in self.agent_users().items():
            puts = [keys.node_status(processes.agent_process(rids))]
            for r in rids:
                puts += [keys.nominal(r), keys.exchange(r), keys.inventory(r), keys.beacon(r), keys.bundle(r, "*"),
                         keys.local_cmd(r)]
            out[user] = (puts, [processes.agent_name(r) for r in rids])
        for r in self.world.ids:
            name = f"bridge/{r}"
            out[user_of(name)] = ([keys.state(r), keys.node_status(name)], [name])  # never run/end: not its run
        return out

    def acl(self) -> dict:
        """The router's access_control section: deny by default; every user may read the run
        (subscribe, query the recorder, watch liveliness) and receive anything; each may put
        only its own keys and declare only its own liveliness tokens; only the recorder answers
        queries. Rules act on the router's ingress (what a session sends) and egress."""
        prefix = f"{keys.ROOT}/{self.run}"  # this deployment's run only: no right reaches another run
        run = f"{prefix}/**"
        recorder = [f"{prefix}/{keys.recorder_last()}", f"{prefix}/{keys.run_epoch()}"]
        rules = [
            {"id": "receive", "permission": "allow", "flows": ["egress"], "key_exprs": [run],
             "messages": ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                          "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]},
            {"id": "read", "permission": "allow", "flows": ["ingress"], "key_exprs": [run],
             "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]},
            {"id": "ask-recorder", "permission": "allow", "flows": ["ingress"], "key_exprs": recorder,
             "messages": ["query"]},
            {"id": "answer", "permission": "allow", "flows": ["ingress"], "key_exprs": recorder,
             "messages": ["declare_queryable", "reply"]},
        ]
        everyone = self.users()
        policies = [{"rules": ["receive", "read", "ask-recorder"], "subjects": everyone},
                    {"rules": ["answer"], "subjects": ["recorder"]}]
        for user, (puts, tokens) in self.processes().items():
            own = []
            if puts:
                rules.append({"id": f"put-{user}", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                              "key_exprs": [f"{prefix}/{k}" for k in puts]})
                own.append(f"put-{user}")
            if tokens:
                rules.append({"id": f"alive-{user}", "permission": "allow", "flows": ["ingress"],
                              "messages": ["liveliness_token"],
                              "key_exprs": [f"{prefix}/{keys.alive(t)}" for t in tokens]})
                own.append(f"alive-{user}")
            if own:
                policies.append({"rules": own, "subjects": [user]})
        subjects = [{"id": u, "usernames": [u]} for u in everyone]
        return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
                "policies": policies}

    def local_by_default(self) -> bool:
        """Whether the units turn the local safety layer on: agents on the robots, and the world
        file (its text) saying nothing of `[local] enabled` (it may say false)."""
        if not self.agents_on_robots or self.world.local.enabled:
            return False
        text = self.world_text
        if text is None and self.world.source and Path(self.world.source).is_file():
            text = Path(self.world.source).read_text()
        try:
            said = "enabled" in tomllib.loads(text or "").get("local", {})
        except tomllib.TOMLDecodeError:  # loaded already: cannot happen
            said = True
        return not said

    def cyclone_config(self) -> str:
        """dds: a robot host's Cyclone DDS config (its interfaces and peers, multicast off)."""
        return ros2.cyclone_config(tuple(self.dds_interfaces), tuple(self.dds_peers), domain=self.ros_domain)

    # --- files --------------------------------------------------------------------------------
    def _path(self, name: str) -> str:
        return str(self.install_dir / name)

    def _tls_client(self, user: str) -> dict:
        """A client's TLS: the CA, the router's name checked against its certificate (written,
        not left to Zenoh's default), and with mTLS the user's own certificate."""
        if not self.tls:
            return {}
        conf = {"root_ca_certificate": self._path("tls/ca.pem"), "verify_name_on_connect": True}
        if self.mtls is not None:
            conf.update(enable_mtls=True, connect_certificate=self._path(f"tls/{user}.pem"),  # Zenoh sends it only
                        connect_private_key=self._path(f"tls/{user}.key"))                   # with enable_mtls
        return conf

    def router_config(self) -> dict:
        conf = {
            "mode": "router",
            "listen": {"endpoints": [self.listen or self.endpoint]},
            "connect": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
            "timestamping": {"enabled": {"router": True, "peer": True, "client": True}},
            "adminspace": {"enabled": True, "permissions": {"read": True, "write": False}},
            "transport": {"auth": {"usrpwd": {"dictionary_file": self._path("credentials.txt")}},
                          "link": {"tx": {"lease": LEASE_MS}}},
            "access_control": self.acl(),
        }
        if self.tls:
            conf["transport"]["link"]["tls"] = {"listen_certificate": self._path("tls/router.pem"),
                                                "listen_private_key": self._path("tls/router.key"),
                                                "root_ca_certificate": self._path("tls/ca.pem"),
                                                "enable_mtls": self.mtls is not None}
        return conf

    def client_config(self, user: str) -> dict:
        link = {"tx": {"lease": LEASE_MS}}
        if self.tls:
            link["tls"] = self._tls_client(user)
        return {
            "mode": "client",
            "connect": {"endpoints": [self.endpoint], "timeout_ms": CONNECT_TIMEOUT_MS,
                        "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}},
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}},
            "timestamping": {"enabled": {"router": True, "peer": True, "client": True}},
            "transport": {"auth": {"usrpwd": {"user": user, "password": self.passwords[user]}}, "link": link},
        }

    def coordinator_unit(self, index: int) -> str:
        """The systemd unit of coordinator shard `index` on its shard host: the command line
        `up --shards M` gives the shard (its process table row: verb and args, announce_after;
        the run, the realtime clock, the units' --set) with its own config and --resume."""
        (p,) = [p for p in processes.run_processes(self.world, frozenset({processes.WORLD}), deployed=True,
                                                   shards=self.shards)
                if p.name == processes.coordinator_name(index, self.shards)]
        cmd = " ".join(systemd_quote(part) for part in shlex.split(self.command))
        after = "".join(f" --announce-after {a}" for a in p.announce_after)
        local = " --set local.enabled=true" if self.local_by_default() else ""
        conf = systemd_quote(str(self.install_dir / f"{user_of(p.name)}.json5"))
        return (f"[Unit]\nDescription=distrecon coordinator shard {index} of {self.shards}"
                f"{' (the scheduling shard)' if index == SCHEDULING else ''}\n"
                "After=network-online.target\nWants=network-online.target\n\n[Service]\n"
                f"ExecStart={cmd} {p.verb} {systemd_quote(self.world_path)} {' '.join(p.args)} --clock realtime"
                f"{after} --run {self.run} --zenoh-config {conf}{local}{' --resume' if p.resumes else ''}\n"
                "# one run: it waits for the run's recorder, ends with the run; start it for each run, before\n"
                "# or after the base station's (which waits for it); --resume: systemd cannot tell a restart\n"
                "# from a first start, and with nothing recorded a resume is a fresh start\n"
                f"Restart={'on-failure' if p.restartable else 'no'}\nRestartSec=1\nKillSignal=SIGINT\n"
                "TimeoutStopSec=20\nUser=distrecon\n")

    def units(self) -> dict[str, str]:
        """systemd units: the router and the base station's run on the base station, a
        template bridge unit (distrecon-bridge@r1) on each robot, one unit per coordinator
        shard on its shard host (`coordinator_unit`). Every value from the user
        (paths, the command, the endpoint) is quoted for systemd (`systemd_quote`), so a path
        holding '%', '$', spaces or quotes stays one argument, read as written."""
        d = self.install_dir
        cmd = " ".join(systemd_quote(part) for part in shlex.split(self.command))
        world = systemd_quote(self.world_path)

        def path(name: str) -> str:
            return systemd_quote(str(d / name))

        ros = f" --ros-connect {systemd_quote(self.ros_connect)}" if self.ros_connect else ""
        if self.ros_style != "rmw_zenoh":
            ros += f" --style {self.ros_style}"
        if self.ros_domain or self.ros_style == "dds":
            ros += f" --domain-id {self.ros_domain}"
        if self.ros_style == "dds":
            ros += f" --dds-config {path(CYCLONE_CONFIG)}"
        local = " --set local.enabled=true" if self.local_by_default() else ""
        common = "[Install]\nWantedBy=multi-user.target\n"
        without = " --without world" + (" --without agents" if self.agents_on_robots else "") \
            + (f" --without {processes.COORDINATORS}" if self.shard_hosts else "")
        base_does = "recorder and agents (the coordinator shards on their hosts)" if self.shard_hosts \
            else "recorder, coordinator and agents"
        shard_units = {f"distrecon-coordinator-{i}.service": self.coordinator_unit(i)
                       for i in range(self.shards)} if self.shard_hosts else {}
        return shard_units | {
            "distrecon-router.service": (
                "[Unit]\nDescription=distrecon Zenoh router (base station)\nAfter=network-online.target\n"
                "Wants=network-online.target\n\n[Service]\n"
                f"ExecStart={cmd} router --zenoh-config {path('router.json5')}\nRestart=always\nRestartSec=1\n"
                f"User=distrecon\n\n{common}"),
            "distrecon-base.service": (
                f"[Unit]\nDescription=distrecon base station: {base_does} of one run\n"
                "After=distrecon-router.service\nRequires=distrecon-router.service\n\n[Service]\n"
                f"ExecStart={cmd} up {world}{without} "
                f"--clock realtime --run {self.run}{local}{f' --shards {self.shards}' if self.shards > 1 else ''} "
                f"--zenoh-config-dir {systemd_quote(str(d))} -q\n"
                "# each run in a directory of its own under runs/: <world>-<policy>-realtime, then -2, -3, ...\n"
                "WorkingDirectory=/var/lib/distrecon\nStateDirectory=distrecon\n"
                "Restart=no\nKillSignal=SIGINT\nTimeoutStopSec=20\nUser=distrecon\n"
                "# a run has an end: start it by hand (systemctl start), do not enable it\n"),
            "distrecon-bridge@.service": (
                "[Unit]\nDescription=distrecon ROS 2 bridge for robot %i\nAfter=network-online.target\n"
                "Wants=network-online.target\n\n[Service]\n"
                f"ExecStart={cmd} bridge ros2 {world} --robot %i --run {self.run} "
                f"--zenoh-config {systemd_quote(str(d), '/bridge-%i.json5')}{ros}{local} --serve\n"
                "# --serve: one run after another, as the base station starts them\n"
                "Restart=always\nRestartSec=2\nKillSignal=SIGINT\nUser=distrecon\n\n" + common),
            "distrecon-agent@.service": (
                "[Unit]\nDescription=distrecon agent of robot %i (its task, its data, its local safety layer)\n"
                "After=network-online.target\nWants=network-online.target\n\n[Service]\n"
                f"ExecStart={cmd} agent {world} --robot %i --run {self.run} --clock realtime "
                f"--zenoh-config {systemd_quote(str(d), '/agent-%i.json5')}{local}\n"
                "Restart=always\nRestartSec=2\nKillSignal=SIGINT\nUser=distrecon\n\n" + common),
        }

    def files(self) -> dict[str, tuple[str | bytes, int]]:
        """Relative path -> (content, file mode), one directory per host: base/ for the base
        station (the router, its credentials and key, the base processes' configs), robot-<id>/
        for each robot (its bridge's config and the CA only), shards-<host>/ for each shard host
        (its shards' configs and units, the CA). Secrets are mode 0600."""
        out: dict[str, tuple[str | bytes, int]] = {}
        on_robot = {f"agent-{r}": r for r in self.world.ids} if self.agents_on_robots else {}
        shard_hosts = {f"shards-{h}": [user_of(processes.coordinator_name(i, self.shards)) for i in shards]
                       for h, shards in self.shard_placement().items()}
        elsewhere = {u for users in shard_hosts.values() for u in users}
        hosts = {"base": [u for u in self.users()
                          if not u.startswith("bridge-") and u not in on_robot and u not in elsewhere]}
        hosts.update({f"robot-{r}": [f"bridge-{r}"] + ([f"agent-{r}"] if on_robot else []) for r in self.world.ids})
        hosts.update(shard_hosts)
        units = self.units()
        for host, users in hosts.items():
            for user in users:
                out[f"{host}/{user}.json5"] = (_json(self.client_config(user)), 0o600)
                if self.mtls is not None:  # each host holds its own users' keys only
                    out[f"{host}/tls/{user}.pem"] = ((Path(self.mtls) / f"{user}.pem").read_bytes(), 0o644)
                    out[f"{host}/tls/{user}.key"] = ((Path(self.mtls) / f"{user}.key").read_bytes(), 0o600)
            if self.world_text is not None:
                out[f"{host}/{Path(self.world_path).name}"] = (self.world_text, 0o644)
            if self.tls:
                out[f"{host}/tls/ca.pem"] = (Path(self.tls.ca).read_bytes(), 0o644)
            if host.startswith("robot-") and self.ros_style == "dds":
                out[f"{host}/{CYCLONE_CONFIG}"] = (self.cyclone_config(), 0o644)
            if host == "base":
                names = ["distrecon-router.service", "distrecon-base.service"]
            elif host in shard_hosts:
                names = [f"distrecon-{user}.service" for user in users]
            else:
                names = ["distrecon-bridge@.service"] + (["distrecon-agent@.service"] if on_robot else [])
            for name in names:
                out[f"{host}/systemd/{name}"] = (units[name], 0o644)
        out["base/router.json5"] = (_json(self.router_config()), 0o600)
        out["base/credentials.txt"] = ("".join(f"{u}:{self.passwords[u]}\n" for u in self.users()), 0o600)
        if self.tls:
            out["base/tls/router.pem"] = (Path(self.tls.cert).read_bytes(), 0o644)
            out["base/tls/router.key"] = (Path(self.tls.key).read_bytes(), 0o600)
        return out

    def write(self, out_dir: Path) -> list[Path]:
        """Write every file, each created with its final mode (a secret is never readable by
        others, not even for an instant); host directories are 0700. Into a new or empty
        directory, or over an earlier deployment (its MANIFEST lists what it wrote): the files
        of the earlier set this one does not write are removed (a config left with an old
        password works no more); ValueError for any other directory with files in it."""
        files = self.files()
        manifest = out_dir / MANIFEST
        if manifest.is_file():
            earlier = [rel for rel in manifest.read_text().splitlines() if rel]
            root = out_dir.resolve()
            for rel in sorted(set(earlier) - set(files)):
                path = (out_dir / rel).resolve()
                if path.is_relative_to(root) and path != root:  # only what lies inside: a manifest is no licence
                    path.unlink(missing_ok=True)
        elif out_dir.is_dir() and any(out_dir.iterdir()):
            raise ValueError(f"{out_dir}: not empty and not an earlier deployment (no {MANIFEST}): deploy writes a "
                             f"whole set of credentials and configs; give it a new or empty directory")
        written = []
        for rel, (content, mode) in files.items():
            path = out_dir / rel
            path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
            data = content if isinstance(content, bytes) else content.encode()
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, mode)
            with os.fdopen(fd, "wb") as f:
                os.fchmod(f.fileno(), mode)  # an existing file keeps its old mode through O_CREAT
                f.write(data)
            written.append(path)
        fd = os.open(manifest, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write("".join(f"{rel}\n" for rel in files))
        return written


def systemd_quote(value: str, specifiers: str = "") -> str:
    """One argument of a systemd unit's ExecStart, read back exactly as `value` (systemd.syntax,
    systemd.service "Command lines"): '%' is a specifier and '$' a variable unless doubled,
    backslashes and double quotes are escaped inside double quotes, which wrap the whole
    argument. `specifiers` is appended as written (e.g. "/bridge-%i.json5": systemd expands %i).
    Control characters cannot be written at all."""
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in value):
        raise ValueError(f"{value!r}: control characters cannot be written into a systemd unit")
    escaped = value.replace("%", "%%").replace("$", "$$").replace("\\", "\\\\").replace('"', '\\"') + specifiers
    plain = escaped and all(ch.isalnum() or ch in "/._-+:=,@%$" for ch in escaped)
    return escaped if plain else f'"{escaped}"'


def _json(obj) -> str:
    return json.dumps(obj, indent=2) + "\n"  # JSON is JSON5
