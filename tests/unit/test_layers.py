"""The folders are the layers: import-linter checks the contracts of pyproject.toml
([tool.importlinter]): each folder imports only those below it, only transport imports zenoh,
only engines and snapshots import pybullet, only cli parses arguments, the cores do no I/O."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_import_contracts_hold():
    proc = subprocess.run([sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command; "
                           "sys.exit(lint_imports_command())"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "BROKEN" not in proc.stdout and proc.stdout.count("KEPT") >= 5, proc.stdout


def test_the_control_core_imports_no_transport_or_simulator_at_run_time():
    """What import-linter sees statically, checked in a fresh interpreter too."""
    code = ("import sys\nimport distrecon.control.controller, distrecon.control.feasibility, distrecon.cores.agent\n"
            "import distrecon.cores.coordinator, distrecon.cores.channel, distrecon.cores.world\n"
            "import distrecon.analysis.metrics, distrecon.launch.run\n"
            "print(','.join(m for m in ('zenoh', 'pybullet') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == ""
