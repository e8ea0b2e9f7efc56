"""The worlds and fault files shipped with distrecon, as package data, addressable by name.

They live in `distrecon/data/worlds/` (a checkout also has the link `worlds/` to it): world
files `<name>.toml`, fault files `faults/<name>.toml`, the robot model under `assets/`. Every
command takes a world as a path or as a shipped name (`distrecon up patrol5`), and a faults file
the same way (`--faults latency200`); a path that exists always wins over a name.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from distrecon.world.reader import WorldError

WORLDS_DIR = Path(__file__).resolve().parents[1] / "data" / "worlds"
FAULTS_DIR = WORLDS_DIR / "faults"


@dataclass(frozen=True)
class Shipped:
    """A shipped file: its name (what commands accept), its path and a one-line summary."""

    name: str
    path: Path
    summary: str


def _summary_of_world(path: Path) -> str:
    """The first sentence of the comment block a world file starts with."""
    lines = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if not line.startswith("#"):
            break
        lines.append(line.lstrip("#").strip())
    text = " ".join(x for x in lines if x)
    end = text.find(". ")
    return text if end < 0 else text[:end + 1]


def _summary_of_faults(path: Path) -> str:
    try:
        return str(tomllib.loads(path.read_text(encoding="utf-8")).get("description", ""))
    except tomllib.TOMLDecodeError:
        return ""


def worlds() -> list[Shipped]:
    """Every shipped world file, by name."""
    return [Shipped(p.stem, p, _summary_of_world(p)) for p in sorted(WORLDS_DIR.glob("*.toml"))]


def faults() -> list[Shipped]:
    """Every shipped fault file, by name."""
    return [Shipped(p.stem, p, _summary_of_faults(p)) for p in sorted(FAULTS_DIR.glob("*.toml"))]


def _resolve(text: str, folder: Path, what: str, known: list[Shipped]) -> Path:
    path = Path(text)
    if path.is_file():
        return path
    name = text[:-5] if text.endswith(".toml") else text
    if "/" not in name and (folder / f"{name}.toml").is_file():
        return folder / f"{name}.toml"
    raise WorldError(text, "", f"an existing {what} file (no such file) or the name of a shipped one "
                     f"({', '.join(s.name for s in known)})", has_got=False)


def world_path(text: str) -> Path:
    """The world file `text` names: an existing path, else a shipped world's name."""
    return _resolve(text, WORLDS_DIR, "world", worlds())


def faults_path(text: str) -> Path:
    """The fault file `text` names: an existing path, else a shipped fault file's name."""
    return _resolve(text, FAULTS_DIR, "faults", faults())
