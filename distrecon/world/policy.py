"""Reconnection policies by name, the same names in world files and on the command line.

    adaptive_ptcbf   the paper's adaptive prescribed-time CBF (Tp fixed at the trigger from h)
    ptcbf:<Tp>       prescribed-time CBF with a fixed, user-given Tp in seconds (Abel et al.)
    ftcbf            finite-time CBF (Li et al.), bound T_FT from h at the trigger
    mccst            persistent connectivity: hold the minimum spanning tree of the current
                     communication graph every tick (Luo, Yi, Sycara 2020)
    nominal          safety rows only, no reconnection
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from distrecon.errors import UsageError

KINDS = ("adaptive_ptcbf", "ptcbf", "ftcbf", "mccst", "nominal")


class PolicyError(UsageError, ValueError):
    pass


@dataclass(frozen=True)
class Policy:
    kind: str
    tp: float | None = None  # s, only for ptcbf

    @classmethod
    def parse(cls, text: str) -> "Policy":
        """Parse `adaptive_ptcbf`, `ptcbf:<Tp seconds>`, `ftcbf`, `mccst` or `nominal`."""
        name, sep, arg = text.strip().partition(":")
        if name not in KINDS:
            raise PolicyError("a policy among adaptive_ptcbf, ptcbf:<Tp seconds>, ftcbf, mccst, nominal")
        if name == "ptcbf":
            try:
                tp = float(arg)
            except ValueError:
                raise PolicyError("ptcbf:<Tp seconds>, e.g. ptcbf:15") from None
            if not (math.isfinite(tp) and tp > 0):
                raise PolicyError("ptcbf:<Tp seconds> with Tp > 0")
            return cls("ptcbf", tp)
        if sep:
            raise PolicyError(f"{name} without an argument")
        return cls(name)

    @property
    def schedules(self) -> bool:
        """True when the spatio-temporal scheduler triggers edges and adds their rows."""
        return self.kind in ("adaptive_ptcbf", "ptcbf", "ftcbf")

    def __str__(self) -> str:
        return f"ptcbf:{self.tp:g}" if self.kind == "ptcbf" else self.kind
