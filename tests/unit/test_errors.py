"""One error base: every error distrecon raises on purpose derives from DistreconError, keeps its
older second base, and the command line exits with the code its class states (errors.py, once)."""

import ast
import importlib
from pathlib import Path

import pytest

from distrecon import cli, errors
from distrecon.errors import DistreconError, RunFailure, UsageError

PACKAGE = Path(errors.__file__).resolve().parent
_NAMES = ("Error", "Exception", "Failure", "Unavailable", "Rejected")


def _error_classes() -> list[type]:
    """Every class defined in distrecon/ whose name or a base's name reads as an error, imported."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        names = [node.name for node in tree.body if isinstance(node, ast.ClassDef)
                 and any(n.endswith(_NAMES) for n in [node.name] + [ast.unparse(b) for b in node.bases])]
        if names:
            module = importlib.import_module(".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts))
            found += [getattr(module, n) for n in names if isinstance(getattr(module, n), type)
                      and issubclass(getattr(module, n), BaseException)]
    return found


ERRORS = _error_classes()
# the exit code of each, and the base it kept from before it had DistreconError's (`except ValueError` sites)
KNOWN = {"WorldError": (2, ValueError), "SessionConfigError": (2, ValueError), "PolicyError": (2, ValueError),
         "AnimationError": (2, ValueError), "Ros2Unavailable": (2, RuntimeError), "UsageError": (2, Exception),
         "RunFailure": (1, Exception), "SessionOpenError": (1, Exception), "QPError": (1, RuntimeError),
         "TraceError": (1, ValueError), "TraceWriteError": (1, OSError), "Rejected": (1, ValueError),
         "DistreconError": (1, Exception)}


def test_every_error_class_found_is_known_and_derives_from_the_base():
    names = sorted(c.__name__ for c in ERRORS)
    assert names == sorted(KNOWN)  # a new error class: give it a place in errors.py's table and here
    for cls in ERRORS:
        code, second = KNOWN[cls.__name__]
        assert issubclass(cls, DistreconError) and issubclass(cls, second), cls
        assert cls.exit_code == code and errors.exit_code(cls.__new__(cls)) == code, cls
        assert issubclass(cls, UsageError) == (code == errors.EXIT_USAGE), cls


def test_exit_code_of_what_is_no_distrecon_error():
    assert errors.exit_code(KeyboardInterrupt()) == 130
    assert errors.exit_code(OSError(28, "No space left on device")) == 1


def _raising(exc: BaseException):
    def build_parser():
        parser = cli.argparse.ArgumentParser(prog="distrecon")
        parser.set_defaults(verbose=False)
        sub = parser.add_subparsers(dest="verb", required=True)

        def fail(args):
            raise exc

        sub.add_parser("boom").set_defaults(func=fail)
        return parser

    return build_parser


@pytest.mark.parametrize("cls", ERRORS, ids=lambda c: c.__name__)
def test_the_cli_exits_with_the_class_code_and_one_line(monkeypatch, capsys, cls):
    exc = cls.__new__(cls)
    exc.args = ("the one line",)
    monkeypatch.setattr(cli, "build_parser", _raising(exc))
    monkeypatch.setattr(cli.logging, "basicConfig", lambda **kw: None)
    assert cli.main(["boom"]) == cls.exit_code == KNOWN[cls.__name__][0]
    err = capsys.readouterr().err
    assert err == "distrecon: the one line\n" and "Traceback" not in err


def test_the_cli_keeps_an_oserror_named_by_its_file(monkeypatch, capsys):
    monkeypatch.setattr(cli, "build_parser", _raising(OSError(30, "Read-only file system", "/x/trace.mcap")))
    monkeypatch.setattr(cli.logging, "basicConfig", lambda **kw: None)
    assert cli.main(["boom"]) == 1
    assert capsys.readouterr().err == "distrecon: /x/trace.mcap: Read-only file system\n"
    from distrecon.protocol.trace import TraceWriteError

    monkeypatch.setattr(cli, "build_parser", _raising(TraceWriteError(5, "/x/trace.mcap: disk full")))
    assert cli.main(["boom"]) == 1
    assert capsys.readouterr().err == "distrecon: /x/trace.mcap: disk full\n"


def test_the_bases_are_the_documented_tree():
    assert UsageError.__bases__ == RunFailure.__bases__ == (DistreconError,)
    doc = errors.__doc__
    for name in KNOWN:
        assert name in doc, name
