"""The library's examples run as a user runs them: examples/*.py as subprocesses, and every
```python block of docs/library.md as it stands. Plus the nominal-controller contract through
the agent's core (the user's controller answers the states, errors name the key)."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from distrecon.cores.agent import AgentCore
from distrecon.protocol import schemas
from distrecon.world import WorldError, from_dict

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
MIN_DISTANCE = re.compile(r"min pair distance ([0-9.]+) m \(safety radius ([0-9.]+) m\)")


def run_example(*args, timeout=120):
    proc = subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    found = MIN_DISTANCE.search(proc.stdout)
    assert found, proc.stdout
    return float(found.group(1)), float(found.group(2)), proc.stdout


@pytest.mark.parametrize("flags", [[], ["--unicycle"]], ids=["single_integrators", "unicycles"])
def test_the_safety_filter_loop_keeps_every_pair_apart(flags):
    d, r_s, out = run_example(EXAMPLES / "safety_filter_loop.py", "--robots", "12", "--steps", "350", *flags)
    assert r_s == 0.4 and d >= r_s - 1e-4, out
    assert "12/12 reached their goal" in out and "0 fallbacks" in out


def test_the_custom_nominal_example_runs_its_controller_in_the_runner(tmp_path):
    d, r_s, out = run_example(EXAMPLES / "custom_nominal.py", "--duration", "3", "--out", tmp_path)
    assert d >= r_s - 1e-6 and "custom_nominal:make_controller" in out and "-> ok" in out, out
    assert (tmp_path / "world.toml").is_file() and (tmp_path / "trace.mcap").is_file()


@pytest.fixture
def examples_importable(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    yield
    sys.modules.pop("custom_nominal", None)


def test_the_agent_answers_with_the_users_controller(examples_importable):
    import custom_nominal

    world = from_dict(custom_nominal.world_data(3.0))
    core = AgentCore(world, "r2")
    assert isinstance(core.nominal, custom_nominal.Orbit) and core.nominal.direction == -1.0
    pose = list(world.robots[1].start)
    (key, msg), = core.step(schemas.robot_state("r2", 0, 0.0, pose, [0.0, 0.0, 0.0], None, None))
    u, target = custom_nominal.make_controller(world, "r2").step(0.0, np.array(pose))
    assert key.endswith("robot/r2/nominal") and np.allclose(msg["u"], u) and np.allclose(msg["target"], target)


def test_a_bad_user_controller_fails_naming_the_key(examples_importable):
    import custom_nominal

    data = custom_nominal.world_data(3.0)
    with pytest.raises(WorldError, match=r"<dict>: nominal.params: expected arguments custom_nominal:make_controller"):
        AgentCore(from_dict({**data, "nominal": {**data["nominal"], "params": {"radius": 1.0, "sped": 0.5}}}), "r1")
    custom_nominal.not_a_factory = lambda world, robot_id: 42
    with pytest.raises(WorldError, match=r"nominal.controller: expected a factory returning an object with step"):
        AgentCore(from_dict({**data, "nominal": {"controller": "custom_nominal:not_a_factory"}}), "r1")
    custom_nominal.bad_output = lambda world, robot_id: type("Bad", (), {"step": lambda self, t, pose: (1.0, None)})()
    core = AgentCore(from_dict({**data, "nominal": {"controller": "custom_nominal:bad_output"}}), "r1")
    with pytest.raises(ValueError, match="nominal controller of r1 returned"):
        core.step(schemas.robot_state("r1", 0, 0.0, list(data["robots"][0]["start"]), [0.0, 0.0, 0.0], None, None))


@pytest.mark.parametrize("k", range(len(re.findall(r"```python\n", (ROOT / "docs" / "library.md").read_text()))))
def test_the_library_page_samples_run(k):
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "library.md").read_text(), re.S)
    exec(compile(blocks[k], f"docs/library.md block {k}", "exec"), {"__name__": f"library_md_{k}"})
    sys.modules.pop("my_tasks", None)
