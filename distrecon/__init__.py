"""distrecon: spatio-temporal reconnection for multi-robot networks with adaptive
prescribed-time CBFs, as separate processes over Zenoh.

The control core needs no processes:

    from distrecon import Controller, load_world
    ctrl = Controller(load_world("worlds/patrol5.toml"))
    step = ctrl.step(t, poses, u_nom)

The package's folders are its layers, each importing only those below it: their order is
stated once, in pyproject.toml's import-linter contracts (checked by tests/unit/test_layers.py;
docs/design.md section 5 says what each folder holds).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from distrecon.control.checks import check_world
    from distrecon.control.controller import Controller, ControlStep
    from distrecon.world.model import World
    from distrecon.world.policy import Policy
    from distrecon.world.reader import WorldError

__all__ = ["Controller", "ControlStep", "Policy", "World", "WorldError", "check_world", "load_world"]
__version__ = "0.1.0"

# imported when first asked for: a process that needs no controller (an agent, the recorder, the
# channel) does not pay for scipy at start (about 1 s each on a slow machine, times ~10 processes)
_LAZY = {"Controller": "distrecon.control.controller", "ControlStep": "distrecon.control.controller",
         "check_world": "distrecon.control.checks", "World": "distrecon.world.model",
         "Policy": "distrecon.world.policy", "WorldError": "distrecon.world.reader"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'distrecon' has no attribute {name!r}")


def load_world(path, faults=None, overrides=None) -> World:
    """A world file read, validated (`world.load.load_world`) and checked for the controller
    (`control.checks.check_world`): what every command runs. Raises `WorldError`."""
    from distrecon.control.checks import check_world
    from distrecon.world.load import load_world as _load_world

    return check_world(_load_world(path, faults=faults, overrides=overrides))
