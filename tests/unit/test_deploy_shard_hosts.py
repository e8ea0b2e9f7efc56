"""`deploy --shards M --shard-hosts H,...`: the coordinator shards on hosts of their own. What is
written (each shard host holds its own shards' configs and units and nothing of anyone else's:
no other password, no key), the unit's command line (the one `up --shards M` gives a shard, from
the same process table row), the placement of shards on hosts, and bad input refused in one line."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from distrecon.launch.deploy import Deployment, TlsFiles
from distrecon.launch.plan import plan
from distrecon.protocol import processes
from distrecon.protocol.processes import user_of
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]
LAB3 = ROOT / "worlds" / "lab3.toml"
INSTALL = Path("/etc/distrecon")


def deployment(shards=3, hosts=("a", "b"), **kw) -> Deployment:
    world = kw.pop("world", None) or load_world(LAB3)
    return Deployment(world, str(INSTALL / "lab3.toml"), "tcp/10.0.0.1:7447", insecure=True, shards=shards,
                      shard_hosts=hosts, world_text=LAB3.read_text(), **kw)


def host_files(files: dict, host: str) -> dict:
    return {rel.split("/", 1)[1]: content for rel, (content, _) in files.items() if rel.startswith(f"{host}/")}


def test_each_shard_host_holds_its_own_shards_and_no_one_elses_password_or_key(tmp_path):
    pems = tmp_path / "pems"
    pems.mkdir()
    for name in ("ca.pem", "router.pem", "router.key"):
        (pems / name).write_text(f"-----{name}-----\n")
    clients = tmp_path / "clients"
    clients.mkdir()
    users = deployment().users()
    for u in users:
        (clients / f"{u}.pem").write_text(f"cert of {u}\n")
        (clients / f"{u}.key").write_text(f"key of {u}\n")
    dep = Deployment(load_world(LAB3), str(INSTALL / "lab3.toml"), "tls/10.0.0.1:7447",
                     tls=TlsFiles(pems / "ca.pem", pems / "router.pem", pems / "router.key"), mtls=clients,
                     install_dir=INSTALL, world_text=LAB3.read_text(), shards=3, shard_hosts=("a", "b"))
    files = dep.files()
    expected = {"a": [0, 1], "b": [2]}
    assert dep.shard_placement() == expected
    for host, shards in expected.items():
        own = [f"coordinator-{i}" for i in shards]
        assert sorted(host_files(files, f"shards-{host}")) == sorted(
            [f"{u}.json5" for u in own] + [f"systemd/distrecon-{u}.service" for u in own]
            + [f"tls/{u}.{ext}" for u in own for ext in ("pem", "key")] + ["tls/ca.pem", "lab3.toml"])
        text = "".join(c if isinstance(c, str) else c.decode() for c in host_files(files, f"shards-{host}").values())
        others = [u for u in users if u not in own]
        assert not [u for u in others if dep.passwords[u] in text]  # no one else's password
        assert all(dep.passwords[u] in text for u in own)
        assert "router.key" not in text and not [u for u in others if f"key of {u}" in text]
        assert "credentials.txt" not in host_files(files, f"shards-{host}")
        for rel, (_, mode) in files.items():
            if rel.startswith(f"shards-{host}/") and rel.endswith((".json5", ".key")):
                assert mode == 0o600, rel
    base = host_files(files, "base")
    assert not [rel for rel in base if rel.startswith(("coordinator", "tls/coordinator"))]
    assert not [u for u in ("coordinator-0", "coordinator-1", "coordinator-2")
                if any(dep.passwords[u] in c for rel, c in base.items() if rel != "credentials.txt" and
                       isinstance(c, str))]
    # the router still admits every shard, with the rights it has on the base station
    assert sorted(line.split(":")[0] for line in base["credentials.txt"].splitlines()) == sorted(users)
    on_base = deployment(hosts=())
    assert dep.processes() == on_base.processes()
    for i in range(3):
        conf = json.loads(files[f"shards-{'a' if i < 2 else 'b'}/coordinator-{i}.json5"][0])
        assert conf["transport"]["auth"]["usrpwd"]["user"] == f"coordinator-{i}"
        assert conf["transport"]["link"]["tls"]["connect_certificate"] == f"{INSTALL}/tls/coordinator-{i}.pem"


def test_a_shard_hosts_directory_holds_every_file_its_configs_and_units_name():
    files = deployment(shards=3, hosts=("a", "b", "c")).files()
    for host in ("a", "b", "c"):
        mine = host_files(files, f"shards-{host}")
        named = set()
        for content in mine.values():
            if isinstance(content, str):
                named |= {w.strip('",') for w in content.replace("=", " ").split() if w.strip('"').startswith(
                    f"{INSTALL}/")}
        assert named and {n[len(f"{INSTALL}/"):] for n in named} <= set(mine), (host, named)


def test_the_shard_unit_runs_the_command_line_up_gives_the_shard_with_resume():
    world = load_world(LAB3, overrides={"local.enabled": False})
    for dep, overrides in ((deployment(shards=3), {}),
                           (deployment(shards=2, hosts=("x",), agents_on_robots=True, world=load_world(LAB3)),
                            {"local.enabled": True})):  # the units turn the local layer on
        units = dep.units()
        session = lambda name: ["--zenoh-config", f"{INSTALL}/{user_of(name)}.json5"]  # noqa: E731
        specs = plan(world, dep.world_path, dep.run, session, Path("/tmp/out"), "realtime", overrides,
                     frozenset({processes.WORLD}), deployed=True, shards=dep.shards)
        by_name = {s.name: s for s in specs}
        for i in range(dep.shards):
            unit = units[f"distrecon-coordinator-{i}.service"]
            (line,) = [ln for ln in unit.splitlines() if ln.startswith("ExecStart=")]
            argv = shlex.split(line[len("ExecStart="):])
            assert argv == list(by_name[f"coordinator/{i}"].argv) + ["--resume"]
            assert "Restart=on-failure" in unit and "[Install]" not in unit  # one run: started for it


def test_the_base_unit_leaves_the_shards_to_their_hosts_and_waits_for_them():
    base = deployment().units()["distrecon-base.service"]
    assert "up /etc/distrecon/lab3.toml --without world --without coordinators " in base and " --shards 3 " in base
    on_base = deployment(hosts=())
    assert "--without coordinators" not in on_base.units()["distrecon-base.service"]
    assert not [rel for rel in on_base.files() if rel.startswith("shards-") or "distrecon-coordinator" in rel]
    agents = deployment(agents_on_robots=True).units()["distrecon-base.service"]
    assert "--without world --without agents --without coordinators " in agents


@given(st.integers(2, 80).flatmap(lambda m: st.tuples(st.just(m), st.integers(1, m))))
def test_shards_are_dealt_to_hosts_in_contiguous_blocks_of_even_size(m_h):
    m, h = m_h
    dep = Deployment.__new__(Deployment)  # placement only: no world needed
    object.__setattr__(dep, "shards", m)
    object.__setattr__(dep, "shard_hosts", tuple(f"h{k}" for k in range(h)))
    placed = Deployment.shard_placement(dep)
    assert list(placed) == [f"h{k}" for k in range(h)]
    assert [i for block in placed.values() for i in block] == list(range(m))  # each shard once, in order
    sizes = [len(b) for b in placed.values()]
    assert min(sizes) >= 1 and max(sizes) - min(sizes) <= 1 and sizes == sorted(sizes, reverse=True)
    assert placed["h0"][0] == 0  # the scheduling shard on the first host


@pytest.mark.parametrize("shards,hosts,says", [
    (1, ("a",), "it needs --shards M > 1"),
    (2, ("a", "b", "c"), "3 hosts for 2 shards; at most one host per shard"),
    (3, ("a", "a"), "a given twice"),
    (3, ("a", ""), "'' is not a host name"),
    (3, ("../x",), "'../x' is not a host name"),
    (3, ("a b",), "'a b' is not a host name"),
    (3, ("x" * 64,), "is not a host name"),
    (4, ("a",), "a team of 3 robots takes 1 to 3 shards"),
])
def test_bad_shard_hosts_are_refused(shards, hosts, says):
    with pytest.raises(ValueError, match=re.escape(says)):
        deployment(shards=shards, hosts=hosts)


def test_bad_shard_hosts_on_the_command_line_are_one_line_and_exit_2(tmp_path):
    out = subprocess.run([sys.executable, "-m", "distrecon", "deploy", str(LAB3), "--out", str(tmp_path / "d"),
                          "--router", "tcp/127.0.0.1:7447", "--insecure", "--shards", "2", "--shard-hosts", "a,b,c"],
                         capture_output=True, text=True)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "3 hosts for 2 shards" in out.stderr and not (tmp_path / "d").exists()
