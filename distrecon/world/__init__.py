"""The experiment description: what a world file says, validated once into frozen dataclasses.

    model.py      the dataclasses (World and one per table) and the option names
    reader.py     Table: reading TOML tables with errors that name the file and the key
    load.py       load_world / parse_world, the faults overlay
    overrides.py  the one form of overrides (dotted keys), `--set`
    policy.py     Policy: the reconnection policy names of world files and the command line
    generate.py   seeded patrol worlds of any size (sweeps, benchmarks)

Nothing here imports anything else of distrecon but `errors`: every other layer builds on it.
"""

from distrecon.world.load import load_faults, load_world, merge_faults, parse_world
from distrecon.world.model import World
from distrecon.world.policy import Policy, PolicyError
from distrecon.world.reader import WorldError

__all__ = ["World", "WorldError", "Policy", "PolicyError", "load_world", "parse_world", "load_faults", "merge_faults"]
