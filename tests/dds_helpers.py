"""DDS test helpers: a domain id no one on this host uses, so that tests (and anything else on
the host speaking DDS) never meet; the Fast DDS stand-in robot, built. Every DDS participant of
the tests runs on loopback only (Cyclone: codec.LOOPBACK_CYCLONE_CONFIG, the default of DdsBus
without CYCLONEDDS_URI; Fast DDS: its transport whitelisted to 127.0.0.1, unicast peers)."""

from __future__ import annotations

import atexit
import os
import shutil
import subprocess
import tempfile
from pathlib import Path


def free_domain() -> int:
    """A ROS_DOMAIN_ID no participant on this host uses (dds.free_domain), never one that another
    pytest-xdist worker of this run may pick (each worker its own residue class)."""
    from distrecon.bridges.ros2.dds import free_domain as free

    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    return free(share=(int(worker[2:]) % count if worker[2:].isdigit() else 0, count))


FASTDDS_ROBOT = Path(__file__).parent / "fastdds" / "fastdds_robot.cpp"
_built: dict[str, Path | str] = {}


def fastdds_robot() -> Path:
    """The Fast DDS stand-in robot (tests/fastdds/fastdds_robot.cpp), compiled once per test
    session with g++ against the system's Fast DDS (Debian's libfastrtps-dev; .ci/run installs
    it); pytest.skip with the reason where it cannot be built."""
    import pytest

    if "robot" not in _built:
        build = tempfile.mkdtemp(prefix="distrecon-fastdds-")
        atexit.register(shutil.rmtree, build, True)
        out = Path(build) / "fastdds_robot"
        compiler = shutil.which("g++")
        if compiler is None or not Path("/usr/include/fastdds/dds/domain/DomainParticipant.hpp").is_file():
            _built["robot"] = "Fast DDS not installed (apt-get install libfastrtps-dev g++)"
        else:
            built = subprocess.run([compiler, "-std=c++17", "-O1", "-o", str(out), str(FASTDDS_ROBOT), "-lfastrtps",
                                    "-lfastcdr"], capture_output=True, text=True, timeout=300)
            _built["robot"] = (out if built.returncode == 0
                               else f"the Fast DDS robot does not build: {built.stderr[-500:]}")
    if isinstance(_built["robot"], str):
        pytest.skip(_built["robot"])
    return _built["robot"]
