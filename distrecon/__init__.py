"""distrecon: spatio-temporal reconnection for multi-robot networks with adaptive
prescribed-time CBFs, as separate processes over Zenoh.

The control core needs no processes:

    from distrecon import Controller, load_world
    ctrl = Controller(load_world("worlds/patrol5.toml"))
    step = ctrl.step(t, poses, u_nom)
"""

from distrecon.config import World, WorldError, load_world
from distrecon.controller import Controller, ControlStep
from distrecon.policies import Policy

__all__ = ["Controller", "ControlStep", "Policy", "World", "WorldError", "load_world"]
__version__ = "0.1.0"
