"""Reading TOML tables with errors that name the file and the key.

`Table` wraps one table of a parsed TOML document: every key read is marked, and `close()`
rejects the keys nobody read, so a typo never passes silently. Each reader checks its value's
type and range and raises one `WorldError` naming the file, the key and what was expected.
"""

from __future__ import annotations

import difflib
import math
from typing import Any

from distrecon.errors import UsageError


MAX_POSITION = 1.0e6  # m: every coordinate of a world file
MAX_ITEMS = 100_000  # entries of an array in a world file


class WorldError(UsageError, ValueError):
    """A world file that cannot be used. `str()` is the one message shown to the user."""

    def __init__(self, source: str, key: str, expected: str, got: Any = None, *, has_got: bool = True):
        self.source, self.key, self.expected = source, key, expected
        where = f"{source}: {key}" if key else source
        msg = f"{where}: expected {expected}"
        if has_got:
            msg += f", got {_plain(got)!r}"
        super().__init__(msg)


def _plain(value: Any) -> Any:
    """A value as the user wrote it: numpy scalars (a computed point) as Python numbers, in lists
    and tuples too, so that a message reads [40.0, 0.0] and not [np.float64(40.0), ...]."""
    if isinstance(value, (list, tuple)):
        return type(value)(_plain(v) for v in value)
    if type(value).__module__ == "numpy":
        tolist = getattr(value, "tolist", None)  # a scalar's is its Python number, an array's a list
        return tolist() if callable(tolist) else value
    return value


# --------------------------------------------------------------------------------------------
# Reading tables with errors that name the file and the key


class Table:
    """A TOML table being read: every key read is marked, and `close()` rejects the rest."""

    def __init__(self, source: str, path: str, data: Any):
        self.source, self.path = source, path
        if not isinstance(data, dict):
            raise WorldError(source, path or "(top level)", "a table", data)
        self.data = data
        self.seen: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def fail(self, name: str, expected: str, got: Any = None, *, has_got: bool = True):
        raise WorldError(self.source, self.key(name), expected, got, has_got=has_got)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = ..., ) -> Any:
        self.seen.add(name)
        if name not in self.data:
            if default is ...:
                # a key not read yet (a sibling already read is no misspelling), written close to it
                near = difflib.get_close_matches(name, [k for k in self.data if isinstance(k, str) and k not in self.seen],
                                                 n=1, cutoff=0.75)
                self.fail(name, "this required key" + (f" (is {self.key(near[0])!r} a misspelling of it?)"
                                                       if near else ""), has_got=False)
            return default
        return self.data[name]

    def table(self, name: str, required: bool = False) -> "Table":
        value = self.raw(name, ... if required else {})
        return Table(self.source, self.key(name), value)

    def number(self, name: str, default: Any = ..., *, low: float | None = None,
               high: float | None = None, low_open: bool = False, high_open: bool = False,
               what: str | None = None) -> float:
        value = self.raw(name, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        return self.check_number(name, value, low, high, low_open, high_open, what)

    def check_number(self, name, value, low=None, high=None, low_open=False, high_open=False,
                     what=None) -> float:
        expected = what or _range_text(low, high, low_open, high_open)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(name, expected, value)
        value = float(value)
        if not math.isfinite(value):
            self.fail(name, expected, value)
        if low is not None and (value < low or (low_open and value == low)):
            self.fail(name, expected, value)
        if high is not None and (value > high or (high_open and value == high)):
            self.fail(name, expected, value)
        return value

    def integer(self, name: str, default: Any = ..., *, low: int | None = None, high: int = 2**31 - 1,
                what: str | None = None) -> int:
        value = self.raw(name, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        expected = what or ("an integer" + (f" in [{low}, {high}]" if low is not None else f" <= {high}"))
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(name, expected, value)
        if (low is not None and value < low) or value > high:
            self.fail(name, expected, value)
        return int(value)

    def string(self, name: str, default: Any = ..., *, choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(name, default)
        expected = f"one of {', '.join(repr(c) for c in choices)}" if choices else "a string"
        if not isinstance(value, str) or (choices and value not in choices):
            self.fail(name, expected, value)
        return value

    def boolean(self, name: str, default: Any = ...) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            self.fail(name, "true or false", value)
        return value

    def point(self, name: str, value: Any, dim: int = 2, bound: float = MAX_POSITION) -> tuple[float, ...]:
        expected = f"a list of {dim} numbers within +-{bound:g}"
        if not isinstance(value, list) or len(value) != dim:
            self.fail(name, expected, value)
        return tuple(self.check_number(name, v, low=-bound, high=bound, what=expected) for v in value)

    def items(self, name: str, what: str, limit: int = MAX_ITEMS) -> list:
        """An array (default empty) of at most `limit` entries."""
        value = self.raw(name, [])
        if not isinstance(value, list) or len(value) > limit:
            self.fail(name, f"an array of at most {limit} {what}", value if not isinstance(value, list) else
                      f"{len(value)} entries")
        return value

    def close(self) -> None:
        unknown = sorted(set(self.data) - self.seen)
        if unknown:
            known = ", ".join(sorted(self.seen)) or "none"
            raise WorldError(self.source, self.key(unknown[0]),
                             f"no such key (known keys here: {known})", has_got=False)


def _range_text(low, high, low_open, high_open) -> str:
    if low is None and high is None:
        return "a finite number"
    if high is None:
        return f"a number {'>' if low_open else '>='} {low:g}"
    if low is None:
        return f"a number {'<' if high_open else '<='} {high:g}"
    lb = "(" if low_open else "["
    rb = ")" if high_open else "]"
    return f"a number in {lb}{low:g}, {high:g}{rb}"

