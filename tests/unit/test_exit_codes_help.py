"""`up --help` and `run --help` end with every exit code those verbs give (errors.py's constants)."""

import pytest

from distrecon.cli import build_parser
from distrecon.errors import EXIT_BROKEN_PROMISE, EXIT_FAIL, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE


@pytest.mark.parametrize("verb", ["up", "run"])
def test_the_help_of_a_verb_that_runs_a_world_lists_its_exit_codes(verb):
    sub = next(a for a in build_parser()._actions if a.dest == "verb")
    text = sub.choices[verb].format_help()
    codes = text[text.index("exit codes:"):].splitlines()[1:]
    listed = [int(line.split()[0]) for line in codes if line.strip() and line.split()[0].isdigit()]
    assert listed == [EXIT_OK, EXIT_BROKEN_PROMISE, EXIT_FAIL, EXIT_USAGE, EXIT_INTERRUPTED], text
