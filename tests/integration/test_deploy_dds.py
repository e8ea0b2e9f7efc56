"""`distrecon deploy --ros-style dds`: each robot host's Cyclone DDS config (interfaces, peers,
domain) and a bridge unit the CLI takes as written; the DDS bridge and a DDS robot meet through
the written config; with the agents on the robots the local safety layer is on in every unit
unless the world file says otherwise."""

from __future__ import annotations

import shlex
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import pytest
from dds_helpers import free_domain
from runtime_helpers import WORLDS

from distrecon.launch.deploy import Deployment
from distrecon.world.load import load_world

LAB3 = WORLDS / "lab3.toml"
NS = {"c": "https://cdds.io/config"}


def dds_deployment(tmp_path, **options) -> Deployment:
    return Deployment(load_world(LAB3), str(tmp_path / "lab3.toml"), "tcp/10.0.0.1:7447", insecure=True,
                      install_dir=tmp_path, ros_style="dds", world_text=LAB3.read_text(), **options)


def exec_args(unit: str) -> list[str]:
    """The distrecon arguments of a unit's ExecStart (after `-m distrecon`), %i as r1."""
    line = next(line for line in unit.splitlines() if line.startswith("ExecStart="))
    argv = shlex.split(line[len("ExecStart="):].replace("%i", "r1"))
    return argv[argv.index("distrecon") + 1:]


def test_a_dds_robot_host_gets_its_cyclone_config_and_a_bridge_unit_the_cli_takes(tmp_path):
    from distrecon.cli import build_parser

    dep = dds_deployment(tmp_path, ros_domain=42, dds_interfaces=("eth0",), dds_peers=("10.0.0.21",))
    files = dep.files()
    root = ET.fromstring(files["robot-r1/cyclonedds.xml"][0])
    assert root.find("c:Domain", NS).attrib == {"id": "42"}
    assert [e.attrib for e in root.find("c:Domain/c:General/c:Interfaces", NS)] == [{"name": "eth0"}]
    assert root.find("c:Domain/c:General/c:AllowMulticast", NS).text == "false"
    assert [p.attrib for p in root.findall("c:Domain/c:Discovery/c:Peers/c:Peer", NS)] == [{"address": "10.0.0.21"}]
    assert "base/cyclonedds.xml" not in files  # the base station speaks no DDS
    args = build_parser().parse_args(exec_args(files["robot-r1/systemd/distrecon-bridge@.service"][0]))
    assert (args.style, args.domain_id, args.dds_config) == ("dds", "42", str(tmp_path / "cyclonedds.xml"))
    assert args.ros_connect is None and args.serve and args.robot == "r1"


def test_the_bridge_and_a_dds_robot_meet_through_the_written_config(tmp_path):
    """The written robot-host config (loopback: the robot's ROS 2 nodes on the bridge's
    computer) is one Cyclone DDS takes, and a bridge and a robot using it discover each other."""
    domain = free_domain()
    dep = dds_deployment(tmp_path, ros_domain=domain)
    config = tmp_path / "cyclonedds.xml"
    config.write_text(dep.files()["robot-r1/cyclonedds.xml"][0])
    common = [str(LAB3), "--robot", "r1", "--style", "dds", "--domain-id", str(domain), "--dds-config", str(config)]
    robot = subprocess.Popen([sys.executable, "-m", "distrecon", "fake-ros2-robot", *common],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:  # a run that is over: the bridge exits 1 once its robot's topics matched
        bridge = subprocess.run([sys.executable, "-m", "distrecon", "bridge", "ros2", *common, "--robot-wait", "30",
                                 "--epoch", f"{time.time() - 100:.3f}", "--duration", "1"],
                                capture_output=True, text=True, timeout=60)
    finally:
        robot.terminate()
        robot.wait(10)
    assert f"the robot's topics matched on DDS domain {domain}" in bridge.stderr, bridge.stderr[-2000:]


@pytest.mark.parametrize("options,message", [
    (dict(ros_connect="tcp/127.0.0.1:7448"), "--ros-connect 'tcp/127.0.0.1:7448' is a Zenoh router"),
    (dict(dds_interfaces=("eth0\"/><x",)), "network interfaces"),
    (dict(dds_peers=()), "DDS peers"),
    (dict(ros_domain=233), "ROS domain id 233"),
])
def test_odd_dds_deploy_options_are_refused(tmp_path, options, message):
    with pytest.raises(ValueError, match=message):
        dds_deployment(tmp_path, **options)


@pytest.mark.parametrize("flags,message", [
    (["--ros-style", "dds", "--dds-peer", "not-an-ip"], "DDS peer 'not-an-ip': expected an IP address literal"),
    (["--ros-style", "dds", "--dds-peer", "no-such-host-qa"], "host names are not resolved"),
    (["--ros-style", "dds", "--dds-peer", "::1"], "DDS peer '::1' is IPv6, the DDS interfaces IPv4"),
    (["--ros-style", "dds", "--dds-interface", "::1", "--dds-peer", "127.0.0.1"], "is IPv4, the DDS interfaces IPv6"),
    (["--ros-style", "rmw_zenoh", "--dds-interface", "eth0"], "--dds-interface configures DDS: it needs --ros-style dds"),
    (["--dds-peer", "10.0.0.2"], "--dds-peer configures DDS: it needs --ros-style dds (not rmw_zenoh)"),
    (["--ros-style", "ros2dds", "--dds-peer", "10.0.0.2"], "it needs --ros-style dds (not ros2dds)"),
])
def test_deploy_refuses_a_peer_cyclone_would_abort_on_and_dds_flags_without_dds(tmp_path, capsys, flags, message):
    """Cyclone SIGABRTs on a peer it cannot resolve or of the other family (a crash loop under
    Restart=always): deploy writes none, in one line, exit 2; a DDS flag of another style is not ignored."""
    from distrecon.cli import main

    code = main(["deploy", str(LAB3), "--out", str(tmp_path / "out"), "--router", "tcp/127.0.0.1:7447", "--insecure",
                 "--install-dir", "/etc/distrecon", *flags])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "out").exists()


def test_agents_on_robots_turn_the_local_layer_on_unless_the_world_file_says(tmp_path):
    units = ("base/systemd/distrecon-base.service", "robot-r1/systemd/distrecon-bridge@.service",
             "robot-r1/systemd/distrecon-agent@.service")
    files = dds_deployment(tmp_path, agents_on_robots=True).files()
    for unit in units:
        assert "--set local.enabled=true" in files[unit][0], unit
    said = LAB3.read_text() + "\n[local]\nenabled = false\n"
    files = Deployment(load_world(LAB3), str(tmp_path / "lab3.toml"), "tcp/10.0.0.1:7447", insecure=True,
                       agents_on_robots=True, world_text=said).files()
    assert not any("local.enabled" in files[unit][0] for unit in units)
    files = dds_deployment(tmp_path).files()  # agents at the base station: the world file's value
    assert "local.enabled" not in files["robot-r1/systemd/distrecon-bridge@.service"][0]
