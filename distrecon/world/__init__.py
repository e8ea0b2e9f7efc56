"""The experiment description: what a world file says, validated once into frozen dataclasses.

    model.py      the dataclasses (World and one per table) and the option names
    reader.py     Table: reading TOML tables with errors that name the file and the key
    load.py       load_world, from_dict / to_dict (a World built in code), the faults overlay
    overrides.py  the one form of overrides (dotted keys), `--set`
    policy.py     Policy: the reconnection policy names of world files and the command line
    generate.py   seeded patrol worlds of any size (sweeps, benchmarks)

A World in code: `from_dict(data)` validates nested dicts (the tables of a world file; the
dataclasses of `model` are accepted in their place) exactly like `load_world` validates a file;
`to_dict(world)` is its inverse. docs/library.md shows both.

Nothing here imports anything else of distrecon but `errors`: every other layer builds on it.
"""

from distrecon.world.load import (from_dict, import_callable, load_faults, load_world, merge_faults, parse_world,
                                  to_dict)
from distrecon.world.model import (Arena, Control, Hold, Nominal, Obstacle, Patrol, Phi, Reconnection, Robot, Safety,
                                   Unicycle, Window, World)
from distrecon.world.policy import Policy, PolicyError
from distrecon.world.reader import WorldError

__all__ = ["World", "WorldError", "Policy", "PolicyError", "load_world", "from_dict", "to_dict", "parse_world",
           "import_callable", "load_faults", "merge_faults", "Arena", "Obstacle", "Robot", "Safety", "Control",
           "Unicycle", "Patrol", "Nominal", "Reconnection", "Window", "Phi", "Hold"]
