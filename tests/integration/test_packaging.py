"""distrecon as a wheel: the shipped worlds, fault files, robot model and typing marker are in
it, and every command that needs them works from it, run from a directory that is not the
checkout (so nothing is found through the source tree)."""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from distrecon.world import shipped

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("wheel")]  # one worker builds the wheel


@pytest.fixture(scope="module")
def wheel_install(tmp_path_factory):
    """The project built as a wheel and unpacked into a directory of its own (its dependencies
    are this environment's)."""
    tmp = tmp_path_factory.mktemp("wheel")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q", "-w", str(tmp)],
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr
    wheel = next(tmp.glob("distrecon-*.whl"))
    target = tmp / "site"
    install = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                              str(wheel)], capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stderr
    return wheel, target


def distrecon(target: Path, cwd: Path, *argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(target)}
    return subprocess.run([sys.executable, "-m", "distrecon", *argv], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_the_wheel_carries_every_shipped_file(wheel_install):
    wheel, _ = wheel_install
    names = set(zipfile.ZipFile(wheel).namelist())
    for s in shipped.worlds() + shipped.faults():
        assert f"distrecon/{s.path.relative_to(ROOT / 'distrecon')}" in names, s.name
    assert "distrecon/data/worlds/assets/diffbot/diffbot.urdf" in names
    assert "distrecon/py.typed" in names
    assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith(".dist-info/LICENSE") for n in names)


def test_commands_work_from_the_wheel_outside_the_checkout(wheel_install, tmp_path):
    _, target = wheel_install
    where = subprocess.run(
        [sys.executable, "-c", "import distrecon; print(distrecon.__file__)"], cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(target)}, capture_output=True, text=True)
    assert where.stdout.strip().startswith(str(target)), where.stdout  # the wheel's, not the checkout's

    listing = distrecon(target, tmp_path, "worlds", "--json")
    assert listing.returncode == 0, listing.stderr
    names = {w["name"] for w in json.loads(listing.stdout)["worlds"]}
    assert {"patrol5", "reconnect2", "obstacles", "lab3", "scale100"} <= names

    valid = distrecon(target, tmp_path, "validate", "patrol5", "--json")
    assert valid.returncode == 0 and json.loads(valid.stdout)["ok"], valid.stderr

    run = distrecon(target, tmp_path, "run", "reconnect2", "--duration", "2", "--faults", "loss10", "--json",
                    "--out", str(tmp_path / "run"))
    result = json.loads(run.stdout)  # JSON alone on stdout: the summary went to stderr
    assert "safety: min pair distance" in run.stderr
    assert result["metrics"]["versions"]["distrecon"] and result["metrics"]["safety_ok"]

    sim = distrecon(target, tmp_path, "bench", "sim", "--seconds", "0.5")  # PyBullet loads the shipped URDF
    assert sim.returncode == 0, sim.stderr
    assert json.loads(sim.stdout)

    version = distrecon(target, tmp_path, "up", "--version")
    assert version.returncode == 0 and version.stdout.startswith("distrecon ") and "piqp" in version.stdout


def test_a_world_name_that_is_not_shipped_is_one_line_naming_the_shipped_ones(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "distrecon", "validate", "patrol7"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "patrol7" in proc.stderr and "patrol5" in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0, proc.stderr
