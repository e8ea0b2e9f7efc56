"""Overrides: the one form in which a run changes its world file's values.

An override is a dotted key of the world file and a value, e.g.

    {"duration": 30.0, "reconnection.policy": "ftcbf", "runtime.aux": "direct",
     "robots.*.speed_limit": 0.8, "robots.r2.patrol_speed": 0.5}

They are laid over the file's TOML data *before* validation (`apply`), so an override is
checked exactly like the file and a bad one is reported by its key. `robots.*.KEY` sets KEY in
every `[[robots]]` table, `robots.<id>.KEY` in the robot with that id. On the command line
`--set KEY=VALUE` takes any key (VALUE is read as a TOML value, else as a string), and the
shorthand flags map to keys (`FLAGS`); `up` hands its overrides to the processes it starts as
`--set` arguments (`to_args`), and traces record them (TraceMeta.overrides) so a trace rebuilds
the world it ran.
"""

from __future__ import annotations

import copy
import tomllib
from typing import Any, Mapping

import tomli_w

from distrecon.world.reader import WorldError

# the shorthand flags of the command line and the keys they set
FLAGS = {"policy": "reconnection.policy", "duration": "duration", "seed": "seed", "engine": "engine",
         "aux": "runtime.aux", "restart": "runtime.restart"}


def parse_assignment(text: str) -> tuple[str, Any]:
    """'section.key=value' -> ('section.key', value); value as TOML (30, 0.5, true, [1, 2],
    "text"), else the text itself (ptcbf:0.5). Raises WorldError."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise WorldError("--set", "", "KEY=VALUE with a dotted world-file key, such as duration=30 or "
                         "reconnection.c=0.4", text)
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def apply(data: dict, overrides: Mapping[str, Any], source: str = "<world>") -> dict:
    """A copy of TOML data with every override set (tables created where missing)."""
    out = copy.deepcopy(data)
    for key, value in overrides.items():
        parts = key.split(".")
        if parts[0] == "robots" and len(parts) >= 3:
            robots = out.get("robots")
            if not isinstance(robots, list):
                raise WorldError(source, key, "a world with [[robots]] tables to override", has_got=False)
            chosen = [r for r in robots if isinstance(r, dict) and (parts[1] == "*" or r.get("id") == parts[1])]
            if not chosen:
                raise WorldError(f"{source} with override {key}", "robots", f"a robot with id {parts[1]!r}",
                                 has_got=False)
            for robot in chosen:
                _set(robot, parts[2:], value, source, key)
        else:
            _set(out, parts, value, source, key)
    return out


def _set(table: dict, parts: list[str], value: Any, source: str, key: str) -> None:
    for k, part in enumerate(parts[:-1]):
        nxt = table.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise WorldError(f"{source} with override {key}", ".".join(parts[:k + 1]), "a table to set a key in",
                             nxt)
        table = nxt
    table[parts[-1]] = copy.deepcopy(value)


def responsible(overrides: Mapping[str, Any], error_key: str) -> str | None:
    """The override ('key=value') that set the value a WorldError names (its key, or a key
    inside a table it set), if one did."""
    for key, value in overrides.items():
        parts = key.split(".")
        if parts[0] == "robots" and len(parts) >= 3:  # robots.<id|*>.k names robots[n].k
            head, _, rest = error_key.partition("].")
            if head.startswith("robots[") and (rest == ".".join(parts[2:]) or rest.startswith(".".join(parts[2:]) + ".")):
                return f"{key}={value!r}"
        elif error_key == key or error_key.startswith(key + "."):
            return f"{key}={value!r}"
    return None


def to_args(overrides: Mapping[str, Any]) -> list[str]:
    """The overrides as command-line arguments: ['--set', 'duration=30.0', ...]."""
    out = []
    for key, value in overrides.items():
        out += ["--set", f"{key}={_toml_value(value)}"]
    return out


def _toml_value(value: Any) -> str:
    return tomli_w.dumps({"v": value}).partition("=")[2].strip()
