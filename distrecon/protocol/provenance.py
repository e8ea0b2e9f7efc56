"""What produced a run: the versions of distrecon, Python and the libraries that shape its
numbers (solver, simulator, transport), and the git revision of a checkout it runs from.

Written into every trace's meta record and every metrics.json (`versions`), and printed by
`distrecon --version`. Package versions are read from the installed metadata (nothing is
imported: pybullet prints a banner on import).
"""

from __future__ import annotations

import functools
import platform
import subprocess
from importlib import metadata
from pathlib import Path

# distribution name -> key in the versions dict
PACKAGES = {"distrecon": "distrecon", "numpy": "numpy", "scipy": "scipy", "piqp": "piqp",
            "eclipse-zenoh": "zenoh", "pybullet": "pybullet", "msgpack": "msgpack", "mcap": "mcap"}


def git_revision(path: Path | None = None) -> str | None:
    """The commit of the git checkout whose top is `path` (default: the one this package is a
    folder of), with "-dirty" if it has uncommitted changes; None when it is not a checkout's
    top (an installed wheel) or git is missing."""
    root = path or Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():  # a wheel in a venv inside some checkout is not that checkout
        return None
    where = str(root)
    try:
        rev = subprocess.run(["git", "-C", where, "rev-parse", "--short=12", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        if rev.returncode:
            return None
        dirty = subprocess.run(["git", "-C", where, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return rev.stdout.strip() + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


@functools.cache
def versions() -> dict[str, str]:
    """{"distrecon": "0.1.0", "python": "3.11.7", "numpy": ..., "git": "<rev>" or absent}."""
    out = {"python": platform.python_version()}
    for dist, key in PACKAGES.items():
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[key] = "not installed"
    rev = git_revision()
    if rev:
        out["git"] = rev
    return dict(sorted(out.items()))


def version_line() -> str:
    """One line for --version: distrecon's version, then the rest."""
    v = versions()
    rest = ", ".join(f"{k} {x}" for k, x in v.items() if k != "distrecon")
    return f"distrecon {v['distrecon']} ({rest})"
