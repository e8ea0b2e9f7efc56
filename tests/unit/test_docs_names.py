"""What the docstrings, comments and docs name exists: every dotted name of the package
(`distrecon.world.load.from_dict`, or relative as `world.union.live_tree`), every file path under
a package folder (`control/rows.py`), every `*.py` file and every `module.Class` named in them
(a renamed module or class otherwise leaves its old name behind, as `coordination.py` did), and
the layer order is stated once, in pyproject.toml's import-linter contracts, not copied."""

import ast
import dataclasses
import importlib
import io
import re
import tokenize
import tomllib
from pathlib import Path

import pytest

from distrecon.world import model

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "distrecon"
TOP = sorted({p.name for p in PKG.iterdir() if (p / "__init__.py").exists()}
             | {p.stem for p in PKG.glob("*.py") if not p.stem.startswith("__")})
DOTTED = re.compile(r"(?<![\w./-])(?:distrecon\.)?((?:%s)(?:\.[A-Za-z_]\w*)+)" % "|".join(TOP))
PATH = re.compile(r"(?<![\w./-])(?:distrecon/)?((?:%s)/[a-z0-9_/]*[a-z0-9_]\.py)\b" % "|".join(TOP))
FILES = {p.name for p in ROOT.rglob("*.py") if not {".git", "build"} & set(p.parts)}
SUFFIX = re.compile(r"\.(toml|py|json5?|md|mcap|png|gif|mp4|log|urdf|sh|txt)$")
# a world file's tables: `control.rate` names a key, not a module
TABLES = {"control": model.Control, "runtime": model.Runtime, "local": model.LocalLayer, "channel": model.ChannelConfig,
          "data": model.DataConfig, "pybullet": model.PyBulletOptions, "reconnection": model.Reconnection,
          "safety": model.Safety, "patrol": model.Patrol, "nominal": model.Nominal, "unicycle": model.Unicycle}
OTHER = {"nodes.recorder.cpu_s"}  # a key of metrics.json


def _texts():
    """(file, text) for each docstring and comment of the package and each of README and docs/."""
    for path in sorted(PKG.rglob("*.py")):
        src = path.read_text(encoding="utf-8")
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                doc = ast.get_docstring(node, clean=False)
                if doc:
                    yield path, doc
        for tok in tokenize.generate_tokens(io.StringIO(src).readline):
            if tok.type == tokenize.COMMENT:
                yield path, tok.string
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        yield path, path.read_text(encoding="utf-8")


TEXTS = list(_texts())


def _is_field(cls, name: str) -> bool:
    return name in {f.name for f in dataclasses.fields(cls)} or hasattr(cls, name)


def _resolves(dotted: str) -> bool:
    """Whether a dotted name of the package is a module, an attribute of one (a dataclass field
    too), a world-file key (`control.rate`) or an attribute of a World (`world.union_edges`)."""
    parts = dotted.split(".")
    if parts[0] in TABLES and _is_field(TABLES[parts[0]], parts[1]):
        return True
    if parts[0] == "world" and _is_field(model.World, parts[1]):
        return True
    for k in range(len(parts), 0, -1):
        name = "distrecon." + ".".join(parts[:k])
        try:
            obj = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and (name == exc.name or name.startswith(exc.name + ".")):
                continue  # not a module: an attribute of a shorter one
            raise
        for attr in parts[k:]:
            if dataclasses.is_dataclass(obj) and attr in {f.name for f in dataclasses.fields(obj)}:
                return True
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def test_every_dotted_name_and_path_in_the_docs_exists():
    bad = set()
    for path, text in TEXTS:
        where = path.relative_to(ROOT)
        for m in DOTTED.finditer(text):
            name = m.group(1)
            if not SUFFIX.search(name) and name not in OTHER and not _resolves(name):
                bad.add(f"{where}: {name}")
        for m in PATH.finditer(text):
            if not (PKG / m.group(1)).exists():
                bad.add(f"{where}: {m.group(1)}")
        for m in re.finditer(r"(?<![\w/.-])([a-z_]\w*\.py)\b", text):
            if m.group(1) not in FILES:
                bad.add(f"{where}: {m.group(1)}")
    assert not bad, "\n".join(sorted(bad))


def test_every_module_dot_class_names_the_module_that_has_it():
    homes: dict[str, set[str]] = {}  # class name -> basenames of the modules (and packages) defining it
    for path in PKG.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef):
                homes.setdefault(node.name, set()).update({path.stem, path.parent.name})
    bad = {f"{path.relative_to(ROOT)}: {m.group(0)}" for path, text in TEXTS
           for m in re.finditer(r"(?<![\w/.-])([a-z_]\w*)\.([A-Z]\w+)", text)
           if m.group(2) in homes and m.group(1) not in homes[m.group(2)] | {"distrecon"}}
    assert not bad, "\n".join(sorted(bad))


def test_the_layer_order_is_stated_once():
    """pyproject.toml's layers contract is the statement: every folder of the package is in it,
    and no doc or docstring copies its order (a copy drifts: three had)."""
    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    layers = next(c for c in contracts if c["type"] == "layers")["layers"]
    named = {name.strip().removeprefix("distrecon.") for layer in layers for name in layer.split("|")}
    folders = {p.name for p in PKG.iterdir() if (p / "__init__.py").exists()}
    assert folders <= named and all(n in folders or (PKG / f"{n}.py").exists() for n in named)
    chain = re.compile(r"\b(%s)\s*>\s*(%s)\b" % ("|".join(named), "|".join(named)))
    copies = {f"{path.relative_to(ROOT)}: {m.group(0)}" for path, text in TEXTS for m in chain.finditer(text)}
    assert not copies, "\n".join(sorted(copies))


@pytest.mark.parametrize("stale", ["distrecon.world.nowhere", "control.rows.no_such_builder", "launch.up.gulp_of"])
def test_a_name_that_is_gone_does_not_resolve(stale):
    assert not _resolves(stale)
