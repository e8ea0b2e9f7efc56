"""`distrecon deploy`: the Zenoh configurations, credentials and service units of a multi-host run,
written from its world file (deploy/README.md is the guide).

The topology is a star: one Zenoh router on the base station, every process of the run, on the
base station and on the robots, its client. The router is the one place that admits sessions
(user/password, over TLS when certificates are given) and filters what they send (access
control on its ingress), so a robot's processes talk to the base station only through it.

Each process has a user of its own, named like the process (`coordinator`, `agent-r1`,
`bridge-r1`, ...), and <user>.json5 holds its session: the router's endpoint, its credentials,
the CA that signed the router's certificate. The output has a directory per host, to be copied
to `install_dir` there: base/ (the router's config, key and credential list, the base
processes' configs) and robot-<id>/ (that robot's bridge config and the CA, nothing else).
`up --zenoh-config-dir base` and the service units pick the configs up by name. The router's access control (default allow, explicit
denies, which take precedence) leaves everything else to everyone and keeps the control keys
to their owners:

    robot/<id>/cmd            coordinator            aux/world/**   channel
    robot/<id>/nominal        the agent of <id>      aux/base/**    channel
    robot/<id>/state          world, bridge-<id>     coord/status   coordinator
    run/end                   world, every bridge    ROS cmd_vel of <id> (same network): bridge-<id>

`operator` is a user for people's tools (watching a run, `distrecon` commands run by hand): it
may read everything and put none of the above.
"""

from __future__ import annotations

import json
import secrets
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path

from distrecon import keys
from distrecon.config import World
from distrecon.session import CONNECT_TIMEOUT_MS, LEASE_MS

PREFIX = f"{keys.ROOT}/*"  # every run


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
    ros_connect: str | None = None  # the robot's own ROS 2 Zenoh router, if it has one
    passwords: dict[str, str] = field(default_factory=dict)  # user -> password; the others random
    world_text: str | None = None

    def __post_init__(self):
        proto = self.endpoint.split("/", 1)[0]
        if proto not in ("tcp", "tls") or "/" not in self.endpoint:
            raise ValueError(f"router endpoint {self.endpoint!r}: expected tcp/HOST:PORT or tls/HOST:PORT")
        if (proto == "tls") != (self.tls is not None):
            raise ValueError("a tls/ endpoint needs --tls-ca, --tls-cert and --tls-key, and they need a tls/ endpoint")
        unknown = set(self.passwords) - set(self.users())
        if unknown:
            raise ValueError(f"passwords for unknown users: {', '.join(sorted(unknown))}")
        fresh = {u: secrets.token_urlsafe(18) for u in self.users() if u not in self.passwords}
        object.__setattr__(self, "passwords", {**self.passwords, **fresh})

    # --- who is who ---------------------------------------------------------------------------
    def agent_users(self) -> dict[str, list[str]]:
        """agent process user -> the robots it hosts."""
        groups = keys.agent_groups(self.world.ids, self.world.runtime.agents_per_process)
        return {user_of(keys.agent_process(g)): g for g in groups}

    def users(self) -> list[str]:
        base = ["up", "recorder", "coordinator"] + (["channel"] if self.world.runtime.aux == "channel" else [])
        return base + list(self.agent_users()) + ["world"] + [f"bridge-{r}" for r in self.world.ids] + ["operator"]

    # --- access control -----------------------------------------------------------------------
    def acl(self) -> dict:
        """The router's access_control section: (rule id, key expressions, who may put them)."""
        owners: list[tuple[str, list[str], set[str]]] = [
            ("commands", [f"{PREFIX}/robot/*/cmd"], {"coordinator"}),
            ("world-deliveries", [f"{PREFIX}/{keys.AUX}/{keys.WORLD}/**"], {"channel"}),
            ("base-deliveries", [f"{PREFIX}/{keys.AUX}/{keys.BASE}/**"], {"channel"}),
            ("coordinator-status", [f"{PREFIX}/{keys.status()}"], {"coordinator"}),
            ("run-end", [f"{PREFIX}/{keys.run_end()}"], {"world"} | {f"bridge-{r}" for r in self.world.ids}),
        ]
        hosts = {r: u for u, rids in self.agent_users().items() for r in rids}
        for r in self.world.ids:
            owners.append((f"nominal-{r}", [f"{PREFIX}/{keys.nominal(r)}"], {hosts[r]}))
            owners.append((f"state-{r}", [f"{PREFIX}/{keys.state(r)}"], {"world", f"bridge-{r}"}))
            ns = r  # the bridge's default ROS namespace
            owners.append((f"ros-cmd_vel-{r}", [f"*/{ns}/cmd_vel/**", f"{ns}/cmd_vel"], {f"bridge-{r}"}))
        users = self.users()
        rules, policies = [], []
        for rule_id, exprs, allowed in owners:
            others = [u for u in users if u not in allowed]
            rules.append({"id": rule_id, "permission": "deny", "flows": ["ingress"], "messages": ["put", "delete"],
                          "key_exprs": exprs})
            policies.append({"rules": [rule_id], "subjects": others})
        subjects = [{"id": u, "usernames": [u]} for u in users]
        return {"enabled": True, "default_permission": "allow", "rules": rules, "subjects": subjects,
                "policies": policies}

    # --- files --------------------------------------------------------------------------------
    def _path(self, name: str) -> str:
        return str(self.install_dir / name)

    def _tls_client(self) -> dict:
        return {"root_ca_certificate": self._path("tls/ca.pem")} if self.tls else {}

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
                                                "root_ca_certificate": self._path("tls/ca.pem")}
        return conf

    def client_config(self, user: str) -> dict:
        link = {"tx": {"lease": LEASE_MS}}
        if self.tls:
            link["tls"] = self._tls_client()
        return {
            "mode": "client",
            "connect": {"endpoints": [self.endpoint], "timeout_ms": CONNECT_TIMEOUT_MS,
                        "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}},
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}},
            "timestamping": {"enabled": {"router": True, "peer": True, "client": True}},
            "transport": {"auth": {"usrpwd": {"user": user, "password": self.passwords[user]}}, "link": link},
        }

    def units(self) -> dict[str, str]:
        """systemd units: the router and the base station's run on the base station, a
        template bridge unit (distrecon-bridge@r1) on each robot."""
        d, cmd, world = self.install_dir, self.command, shlex.quote(self.world_path)
        # the same install_dir on every host: each host's directory is copied there
        ros = f" --ros-connect {self.ros_connect}" if self.ros_connect else ""
        common = "[Install]\nWantedBy=multi-user.target\n"
        return {
            "distrecon-router.service": (
                "[Unit]\nDescription=distrecon Zenoh router (base station)\nAfter=network-online.target\n"
                "Wants=network-online.target\n\n[Service]\n"
                f"ExecStart={cmd} router --zenoh-config {d}/router.json5\nRestart=always\nRestartSec=1\n"
                f"User=distrecon\n\n{common}"),
            "distrecon-base.service": (
                "[Unit]\nDescription=distrecon base station: recorder, coordinator and agents of one run\n"
                "After=distrecon-router.service\nRequires=distrecon-router.service\n\n[Service]\n"
                f"ExecStart={cmd} up {world} --without world --clock realtime --run {self.run} "
                f"--zenoh-config-dir {d} --out /var/lib/distrecon/runs/{self.run} -q\n"
                "Restart=no\nKillSignal=SIGINT\nTimeoutStopSec=20\nUser=distrecon\n"
                "StateDirectory=distrecon\n# a run has an end: start it by hand (systemctl start), do not enable it\n"),
            "distrecon-bridge@.service": (
                "[Unit]\nDescription=distrecon ROS 2 bridge for robot %i\nAfter=network-online.target\n"
                "Wants=network-online.target\n\n[Service]\n"
                f"ExecStart={cmd} bridge ros2 {world} --robot %i --run {self.run} "
                f"--zenoh-config {d}/bridge-%i.json5{ros}\n"
                "Restart=on-failure\nRestartSec=1\nKillSignal=SIGINT\nUser=distrecon\n\n" + common),
        }

    def files(self) -> dict[str, tuple[str | bytes, int]]:
        """Relative path -> (content, file mode), one directory per host: base/ for the base
        station (the router, its credentials and key, the base processes' configs), robot-<id>/
        for each robot (its bridge's config and the CA only). Secrets are mode 0600."""
        out: dict[str, tuple[str | bytes, int]] = {}
        hosts = {"base": [u for u in self.users() if not u.startswith("bridge-")]}
        hosts.update({f"robot-{r}": [f"bridge-{r}"] for r in self.world.ids})
        units = self.units()
        for host, users in hosts.items():
            for user in users:
                out[f"{host}/{user}.json5"] = (_json(self.client_config(user)), 0o600)
            if self.world_text is not None:
                out[f"{host}/{Path(self.world_path).name}"] = (self.world_text, 0o644)
            if self.tls:
                out[f"{host}/tls/ca.pem"] = (Path(self.tls.ca).read_bytes(), 0o644)
            names = ["distrecon-router.service", "distrecon-base.service"] if host == "base" \
                else ["distrecon-bridge@.service"]
            for name in names:
                out[f"{host}/systemd/{name}"] = (units[name], 0o644)
        out["base/router.json5"] = (_json(self.router_config()), 0o600)
        out["base/credentials.txt"] = ("".join(f"{u}:{self.passwords[u]}\n" for u in self.users()), 0o600)
        if self.tls:
            out["base/tls/router.pem"] = (Path(self.tls.cert).read_bytes(), 0o644)
            out["base/tls/router.key"] = (Path(self.tls.key).read_bytes(), 0o600)
        return out

    def write(self, out_dir: Path) -> list[Path]:
        written = []
        for rel, (content, mode) in self.files().items():
            path = out_dir / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(content, bytes):
                path.write_bytes(content)
            else:
                path.write_text(content)
            path.chmod(mode)
            written.append(path)
        return written


def user_of(process: str) -> str:
    """The user (and config file stem) of a process name: agent/r1 -> agent-r1."""
    return process.replace("/", "-")


def _json(obj) -> str:
    return json.dumps(obj, indent=2) + "\n"  # JSON is JSON5
