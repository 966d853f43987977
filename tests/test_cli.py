"""The command line is consistent: every verb has --help with an example; bad input -> one line, exit 2."""

from __future__ import annotations

import argparse

import pytest

from triaxds import cli


def _verbs(parser, prefix=""):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                verb = f"{prefix} {name}".strip()
                yield verb, sub
                yield from _verbs(sub, verb)


VERBS = dict(_verbs(cli.build_parser()))


def test_all_capabilities_have_verbs():
    for verb in (
        "validate",
        "info",
        "import table",
        "import ags4",
        "import gdslab",
        "critical-state",
        "fit-csl",
        "simulate",
        "compare",
        "calibrate",
        "report",
        "dem run",
        "dem campaign",
        "reproduce",
    ):
        assert verb in VERBS


@pytest.mark.parametrize("verb", sorted(VERBS))
def test_help_has_an_example(verb, capsys):
    with pytest.raises(SystemExit) as ex:
        cli.main(verb.split() + ["--help"])
    assert ex.value.code == 0
    out = capsys.readouterr().out
    assert "example:" in out and f"triaxds {verb}" in out


@pytest.mark.parametrize("verb", ["validate", "info", "critical-state", "fit-csl", "compare", "report"])
def test_missing_archive_is_one_line_exit_2(verb, capsys, tmp_path):
    code = cli.main([verb, str(tmp_path / "missing.nc")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "missing.nc" in err and "Traceback" not in err


def test_bad_arguments_are_one_line_exit_2(capsys):
    with pytest.raises(SystemExit) as ex:
        cli.main(["simulate", "--model", "model-xx"])
    assert ex.value.code == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_output_options_share_names():
    # every verb that writes a file names it -o/--output (reproduce writes a folder: --out)
    for verb, sub in VERBS.items():
        opts = {s for a in sub._actions for s in a.option_strings}
        if "-o" in opts:
            assert "--output" in opts, verb
