"""Argument types and flag groups shared by the verbs, each defined once.

`load(args)` is how every verb gets its world: the file, its faults file and its overrides
(the shorthand flags and `--set`, one dotted-key dict: `world.overrides`), validated and checked
for the controller. Option values come from the layer that owns them (world.model, the ROS 2
codec), never spelled again here.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from distrecon import load_world
from distrecon.errors import UsageError
from distrecon.protocol import keys
from distrecon.transport.zenoh_bus import SessionConfigError, SessionOptions
from distrecon.world import overrides as ov
from distrecon.world import shipped
from distrecon.world.model import AUX_MODES, CLOCKS, ENGINES, RESTART_POLICIES, World
from distrecon.world.policy import Policy, PolicyError
from distrecon.world.reader import WorldError

GULP_MAX = 1.0  # s: --gulp longer than this would be a process that lags, not one that waits for a burst


# --- types --------------------------------------------------------------------------------------
def policy(text: str) -> Policy:
    try:
        return Policy.parse(text)
    except PolicyError as exc:
        raise argparse.ArgumentTypeError(f"expected {exc}, got {text!r}") from None


def policies(text: str) -> list[str]:
    out = []
    for name in text.split(","):
        try:
            p = str(Policy.parse(name))
        except PolicyError as exc:
            raise argparse.ArgumentTypeError(f"{name!r}: expected {exc}") from None
        if p in out:
            raise argparse.ArgumentTypeError(f"{name!r}: the policy {p} is given twice")
        out.append(p)
    return out


def shards_flag(p) -> None:
    """--shards M: the coordinator cut into M sub-team coordinators (docs/design.md, section 8)."""
    p.add_argument("--shards", type=positive_int, default=1, metavar="M",
                   help="coordinator shards: the team cut into M sub-teams by position, each solved by its own "
                        "coordinator (default 1: one coordinator for the whole team; M > 1 needs runtime.aux = direct)")


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return value


def positive_number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def gulp_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 <= value <= GULP_MAX:
        raise argparse.ArgumentTypeError(f"expected seconds from 0 to {GULP_MAX:g}, got {text!r}")
    return value


def port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port 1..65535, got {text!r}")
    return value


def epoch(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value == value and 0 < value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a UNIX time in seconds such as 1765500000.0, got {text!r}")
    return value


def times(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected times in seconds like 0,15,30, got {text!r}") from None
    if not values or any(t < 0 or t != t for t in values):
        raise argparse.ArgumentTypeError(f"expected non-negative times in seconds like 0,15,30, got {text!r}")
    return values


def csv(kind):
    def parse(text: str):
        try:
            values = [kind(x) for x in text.split(",") if x.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}") from None
        if not values:
            raise argparse.ArgumentTypeError("expected at least one value")
        if len(set(values)) < len(values):
            raise argparse.ArgumentTypeError(f"a value is given twice in {text!r}")
        return values
    return parse


def world_file(text: str) -> str:
    """A shipped world's name as its path; any other text as given (`load` reports a missing
    file in one line, naming the shipped worlds)."""
    try:
        return str(shipped.world_path(text))
    except WorldError:
        return text


def faults_file(text: str) -> str:
    """A shipped fault file's name as its path; any other text as given."""
    try:
        return str(shipped.faults_path(text))
    except WorldError:
        return text


def variation(text: str) -> tuple[str, list[float]]:
    """'reconnection.c=0.3,0.5' -> ('reconnection.c', [0.3, 0.5]): a dotted world key and the
    numbers a sweep gives it (distinct, finite)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise argparse.ArgumentTypeError(f"expected KEY=V1,V2,... with a dotted world-file key such as "
                                         f"reconnection.c=0.3,0.5, got {text!r}")
    try:
        values = [float(x) for x in raw.split(",") if x.strip()]
    except ValueError:
        values = []
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{key}: expected finite numbers such as 0.3,0.5, got {raw!r}")
    if len(set(values)) < len(values):
        raise argparse.ArgumentTypeError(f"{key}: a value is given twice in {raw!r}")
    values = [int(v) if v.is_integer() and "." not in raw and "e" not in raw.lower() else v for v in values]
    return key, values


def assignment(text: str):
    try:
        return ov.parse_assignment(text)
    except WorldError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


# --- flag groups ---------------------------------------------------------------------------------
def world_arg(p, what: str = "world file (TOML), or a shipped world's name (distrecon worlds)") -> None:
    p.add_argument("world", type=world_file, help=what)


def override_flags(p, policy_flag: bool = True, aux: bool = True, restart: bool = False) -> None:
    """The flags that override a world file's values (world.overrides.FLAGS, and --set for any
    key). aux: offered only where processes run (the in-process runner always models the channel)."""
    if policy_flag:
        p.add_argument("--policy", type=policy, help="adaptive_ptcbf, ptcbf:<Tp>, ftcbf, mccst or nominal")
    p.add_argument("--duration", type=float, help="seconds of simulation time")
    p.add_argument("--seed", type=int, help="seed (default from the world file)")
    p.add_argument("--engine", choices=ENGINES, help="world engine (default from the world file)")
    p.add_argument("--faults", metavar="FILE", type=faults_file,
                   help="a faults file laid over the world's [channel], or a shipped one's name (distrecon worlds)")
    if aux:
        p.add_argument("--aux", choices=AUX_MODES, help="through the channel process (its link model), or direct: "
                       "real radios (default: runtime.aux)")
    if restart:
        p.add_argument("--restart", choices=RESTART_POLICIES,
                       help="restart a world, coordinator, channel or agent that dies (default: runtime.restart)")
    p.add_argument("--set", action="append", type=assignment, metavar="KEY=VALUE",
                   help="override any world-file value by its dotted key, e.g. reconnection.c=0.4, "
                        "robots.*.speed_limit=0.8 (repeatable; checked like the file)")


def clock_flag(p, help_text: str | None = None) -> None:
    p.add_argument("--clock", choices=CLOCKS, default="lockstep",
                   help=help_text or "lockstep: simulation time, reproducible; realtime: wall clock (default lockstep)")


def gulp_flag(p) -> None:
    p.add_argument("--gulp", type=gulp_seconds, default=0.0, metavar="S",
                   help="wait S seconds after the first message of a quiet inbox, then handle everything "
                        "waiting at once (up sets it for processes off the loop's path on its shared host; "
                        f"0 to {GULP_MAX:g}, default 0)")


def team_flag(p) -> None:
    p.add_argument("--team", action="store_true",
                   help="send a tick's per-robot messages of a kind as one team message (protocol/team.py), for "
                        "receivers that are all processes of this run (up sets it with runtime.aux = direct)")


def announce_after_flag(p) -> None:
    p.add_argument("--announce-after", action="append", metavar="NAME",
                   help="declare this process alive only once process NAME is (up: recorder, so the trace "
                        "misses nothing)")


def session_flags(p) -> None:
    """The Zenoh session flags every process shares."""
    g = p.add_argument_group("zenoh session")
    g.add_argument("--run", default="default", type=keys.run_id, help="run id: every key is under distrecon/<run>/ "
                   "(default: default)")
    g.add_argument("--mode", choices=("peer", "client", "router"), default=None, help="zenoh mode (default peer)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on (default tcp/127.0.0.1:0 for peers; repeatable)")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE", help="a Zenoh config file, used as is")
    g.add_argument("--batch", action="store_true",
                   help="send and unpack batched messages (up sets it for local simulated runs; never with "
                        "--zenoh-config: a batch's items would bypass its access control)")


def session(args) -> SessionOptions:
    """The SessionOptions of the session flags (loopback peer by default)."""
    if args.zenoh_config and (args.mode or args.listen or args.connect):
        raise SessionConfigError("--zenoh-config is used as is: give its mode and endpoints in the file, "
                                 "not with --mode, --listen or --connect")
    mode = args.mode or "peer"
    listen = tuple(args.listen) if args.listen else (("tcp/127.0.0.1:0",) if mode != "client" else ())
    options = SessionOptions(mode=mode, listen=listen, connect=tuple(args.connect or ()), config_file=args.zenoh_config,
                             batch=bool(getattr(args, "batch", False)))
    return options.for_lockstep() if getattr(args, "clock", None) == "lockstep" else options


# --- loading --------------------------------------------------------------------------------------
def overrides(args) -> dict:
    """The overrides an argparse namespace holds: its shorthand flags (world.overrides.FLAGS,
    where given) and then its --set assignments."""
    out: dict = {}
    for flag, key in ov.FLAGS.items():
        value = getattr(args, flag, None)
        if value is not None:
            out[key] = str(value) if flag == "policy" else value
    for key, value in getattr(args, "set", None) or ():
        out[key] = value
    return out


def load(args) -> tuple[World, str]:
    """The world of a command's arguments (faults file and overrides laid over it, checked for
    the controller) and its file's text."""
    shipped.world_path(args.world)  # a missing file: one line naming the shipped worlds
    if getattr(args, "faults", None):
        shipped.faults_path(args.faults)
    world = load_world(args.world, faults=getattr(args, "faults", None), overrides=overrides(args))
    return world, Path(args.world).read_text(encoding="utf-8")


def faults_text(args) -> str | None:
    faults = getattr(args, "faults", None)
    return Path(faults).read_text(encoding="utf-8") if faults else None


def robot(args, world: World, robot_id: str) -> str:
    """robot_id, if it is one of the world file's robots (else a usage error naming them)."""
    if robot_id not in world.ids:
        raise UsageError(f"{args.world}: no robot {robot_id!r} (robots: {', '.join(world.ids)})")
    return robot_id


def default_out(world: World, suffix: str) -> Path:
    """runs/<world>-<policy><suffix>, or the first of -2, -3, ... that is free: a run directory
    not asked for by name never overwrites an earlier run."""
    base = Path("runs") / f"{world.name}-{str(world.reconnection.policy).replace(':', '_')}{suffix}"
    path, n = base, 1
    while path.exists() and any(path.iterdir()):
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def output_dir(path: Path, flag: str = "--out") -> Path:
    """`path`, checked before any work as a place to write a run or a study into (it is made
    later, by what writes it: a command refused after this check leaves nothing behind).
    UsageError, one line, if it is a file, or the nearest part of it that exists is a file or a
    directory we may not write in. What only trying can tell (a read-only or full file system)
    fails when it is made: one line and exit 1 (`cli.main`)."""
    try:
        if path.exists() and not path.is_dir():
            raise UsageError(f"{flag} {path}: a file, not a directory")
        parent = path
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise UsageError(f"{flag} {path}: cannot make the directory ({parent} is a file)")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise UsageError(f"{flag} {path}: cannot make the directory (no permission to write in {parent})")
    except OSError as exc:  # a part of the path we may not even look at
        raise UsageError(f"{flag} {path}: unusable ({exc.strerror or exc})") from None
    return path


def progress(args) -> bool:
    return not getattr(args, "quiet", False) and sys.stderr.isatty()


# --- reporting --------------------------------------------------------------------------------------
def json_flag(p) -> None:
    p.add_argument("--json", action="store_true",
                   help="print the result as JSON alone on stdout (the readable text goes to stderr)")


def json_result(args, data) -> None:
    """With --json, `data` is what the verb prints on stdout, alone (cli.main prints it after the
    verb ran with its readable output sent to stderr)."""
    if getattr(args, "json", False):
        args.json_result = data


def plain(x):
    """x with numpy scalars as Python numbers, paths and tuples as JSON knows them, and non-finite
    floats as null: strict JSON that `jq` reads."""
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):  # numpy scalar
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
