"""The `distrecon` command line. Each verb is a small function; errors in the user's input
(a bad world file, a bad flag value) print one line and exit with code 2."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from distrecon.config import World, WorldError, load_world
from distrecon.policies import Policy, PolicyError

log = logging.getLogger("distrecon")

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


class UsageError(Exception):
    """Bad input from the user: shown as one line, exit code 2."""


def _policy(text: str) -> Policy:
    try:
        return Policy.parse(text)
    except PolicyError as exc:
        raise argparse.ArgumentTypeError(f"expected {exc}, got {text!r}") from None


def _load(args) -> tuple[World, str]:
    world = load_world(args.world)
    world = world.with_overrides(policy=getattr(args, "policy", None), duration=getattr(args, "duration", None),
                                 seed=getattr(args, "seed", None))
    return world, Path(args.world).read_text(encoding="utf-8")


def cmd_validate(args) -> int:
    from distrecon.feasibility import analyse, report

    world, _ = _load(args)
    feas = analyse(world)
    print(report(world, feas))
    if feas.ok or world.reconnection.accept_infeasible:
        return EXIT_OK
    return EXIT_FAIL


def cmd_run(args) -> int:
    from distrecon.feasibility import analyse
    from distrecon.runner import run, summary

    world, text = _load(args)
    feas = analyse(world)
    if not feas.ok:
        log.warning("%s: the prescribed-time guarantee does not hold (%s); running anyway",
                    world.source, "; ".join(feas.problems))
    out = Path(args.out or f"runs/{world.name}-{str(world.reconnection.policy).replace(':', '_')}")
    metrics = run(world, out, world_text=text, progress=not args.quiet and sys.stderr.isatty())
    print(summary(metrics))
    print(f"trace: {out / 'trace.msgpack'}\nmetrics: {out / 'metrics.json'}")
    if args.json:
        print(json.dumps(metrics, indent=2))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="distrecon", description=__doc__.split("\n")[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    p = sub.add_parser("validate", help="check a world file and print what it promises")
    p.add_argument("world", help="world file (TOML)")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("run", help="simulate a world in one process (kinematic robots)")
    p.add_argument("world", help="world file (TOML)")
    p.add_argument("--policy", type=_policy, help="adaptive_ptcbf, ptcbf:<Tp>, ftcbf, mccst or nominal")
    p.add_argument("--out", help="run directory (default runs/<world>-<policy>)")
    p.add_argument("--duration", type=float, help="seconds of simulation time")
    p.add_argument("--seed", type=int, help="seed (default from the world file)")
    p.add_argument("--json", action="store_true", help="also print metrics.json")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except (WorldError, UsageError) as exc:
        print(f"distrecon: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("distrecon: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
