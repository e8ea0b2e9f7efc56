"""The `distrecon` command line: argparse only. Each verb parses, calls one function of the
layer below, and turns the outcome into an exit code; an error distrecon raises on purpose prints
one line and exits with its class's code (`distrecon.errors`: 2 for the user's input, a bad world
file or flag value; 1 for a run that could not be carried out).

    args.py         argument types, flag groups, loading a world from the arguments
    experiments.py  validate, run, compare, sweep, tune, report, snapshot
    launch.py       up, deploy
    processes.py    world, agent, coordinator, channel, recorder, router, bridge, fake-ros2-robot
    bench.py        bench
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import time

from distrecon.cli import bench, experiments, launch, processes
from distrecon.errors import DistreconError, exit_code


class _Version(argparse.Action):
    """--version: distrecon's version and those of what shapes its numbers, then exit 0
    (computed only when asked: it may run git)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from distrecon.protocol.provenance import version_line

        print(version_line())
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="distrecon", description="Spatio-temporal reconnection of multi-robot "
                                     "networks with adaptive prescribed-time CBFs: simulate, run, deploy, report.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--version", action=_Version, help="print the versions of distrecon and its libraries")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    for group in (experiments, launch, processes, bench):
        group.add(sub)
    for verb in sub.choices.values():  # every verb answers --version too
        verb.add_argument("--version", action=_Version, help="print the versions and exit")
    return parser


def main(argv: list[str] | None = None) -> int:
    from distrecon.launch.supervision import follow_supervisor

    follow_supervisor()  # a process `up` started dies with it
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verb in processes.VERBS:  # a run's process logs to a file: when, in UTC as Zenoh's lines (hosts agree)
        logging.Formatter.converter = time.gmtime
        logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, datefmt="%Y-%m-%dT%H:%M:%S",
                            format="%(asctime)s.%(msecs)03dZ %(levelname)s %(name)s: %(message)s")
    else:
        logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                            format="%(levelname)s %(name)s: %(message)s")
    as_json = getattr(args, "json", False)
    try:
        # with --json the verb's readable output goes to stderr, its JSON result alone to stdout
        with contextlib.redirect_stdout(sys.stderr) if as_json else contextlib.nullcontext():
            code = args.func(args)
        if as_json and hasattr(args, "json_result"):
            from distrecon.cli.args import plain

            print(json.dumps(plain(args.json_result), indent=2, allow_nan=False))
        return code
    except KeyboardInterrupt as exc:
        print("distrecon: interrupted", file=sys.stderr)
        return exit_code(exc)
    except OSError as exc:  # the system refused a file we write (a full or read-only disk; TraceWriteError too)
        logging.getLogger("distrecon").debug("the refusal", exc_info=True)
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"distrecon: {where}{exc.strerror or exc}", file=sys.stderr)
        return exit_code(exc)
    except DistreconError as exc:  # the code is the class's (errors.py): UsageError 2, RunFailure 1, ...
        logging.getLogger("distrecon").debug("the error", exc_info=True)
        print(f"distrecon: {exc}", file=sys.stderr)
        return exit_code(exc)


if __name__ == "__main__":
    sys.exit(main())
