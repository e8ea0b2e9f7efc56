"""The control core imports neither Zenoh nor PyBullet (STYLE.md: pure core, thin nodes)."""

import subprocess
import sys

CORE = ["config", "policies", "barriers", "laws", "scheduler", "qp", "unicycle", "patrol", "controller",
        "feasibility", "kinematic", "metrics", "runner"]


def test_core_modules_do_no_transport_or_simulator_imports():
    code = ("import sys\n" + "".join(f"import distrecon.{m}\n" for m in CORE)
            + "bad = [m for m in ('zenoh', 'pybullet') if m in sys.modules]\nprint(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
