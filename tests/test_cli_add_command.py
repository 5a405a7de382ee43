"""`add_command`: a command module's docstring is its sub-command's name, help line and
description, and a docstring that does not name its command is an error naming the module."""

from __future__ import annotations

import argparse
import shlex

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim.cli import add_command, build_parser, command_line
from fcra_sim.cli.reproduce import command_line as reproduce_command_line

DOC = """`fcra hold`: hold the arm where it is, for
a while.

Reads the joints once per period and commands zero motor velocity, rad/s.

Stops at Ctrl-C.
"""


def run(args: argparse.Namespace) -> int:
    return 0


def test_the_docstring_names_the_command_and_its_help():
    parser = argparse.ArgumentParser(prog="fcra")
    subparsers = parser.add_subparsers(dest="command")
    sub = add_command(subparsers, DOC, run)
    listed = {a.dest: a.help for a in subparsers._choices_actions}
    assert listed == {"hold": "hold the arm where it is, for a while"}
    assert sub.description == (
        "Reads the joints once per period and commands zero motor velocity, rad/s.\n\n"
        "Stops at Ctrl-C."
    )
    assert parser.parse_args(["hold"]).func is run


@pytest.mark.parametrize("doc", [None, "Hold the arm.", "`hold`: hold the arm."])
def test_a_docstring_without_its_command_is_named(doc):
    subparsers = argparse.ArgumentParser().add_subparsers()
    with pytest.raises(ValueError, match=rf"^{__name__}: the docstring does not start with"):
        add_command(subparsers, doc, run)


_COMPARE_OPTIONS = {
    "--quick": [[]],
    "--payloads": [["0", "1.25"], ["2.5"]],
    "--seeds": [["0", "3"]],
    "--tasks": [["five"], ["es-ee", "circle:radius=40"]],
    "--controllers": [["ddmpc-online", "pid-range"]],
    "--no-load-changes": [[]],
    "--samples": [["6000"]],
    "--n-ini": [["3"]],
    "--paper": [[]],
    "--criterion": [["objective"]],
    "--pid-evaluations": [["12"]],
    "--arm-config": [["calibrated arm.toml"]],
    "--backend": [["ray"]],
    "--jobs": [["2"]],
    "--data": [["data/other loads"]],
}
_REPRODUCE_OPTIONS = {
    "--quick": [[]],
    "--data": [["data/loads"]],
    "--jobs": [["1"], ["64"]],
    "--arm-config": [["arm.toml"]],
    "--backend": [["ray"]],
}


@st.composite
def _argv(draw, command: str, options: dict[str, list[list[str]]]) -> list[str]:
    argv = [command, "--out", draw(st.sampled_from(["out/x", "out/with space"]))]
    for flag in draw(st.lists(st.sampled_from(sorted(options)), unique=True)):
        argv += [flag, *draw(st.sampled_from(options[flag]))]
    if "--address" not in argv and "ray" in argv and draw(st.booleans()):
        argv += ["--address", "auto"]
    return argv


@settings(max_examples=60, deadline=None)
@given(
    argv=_argv("compare", _COMPARE_OPTIONS) | _argv("reproduce", _REPRODUCE_OPTIONS),
    quiet=st.booleans(),
)
def test_the_recorded_command_line_parses_back_to_the_same_run(argv, quiet):
    """Every option that makes a campaign's results (the twin's --arm-config too) comes back
    from the command line recorded with them; progress and live-view options are left out."""
    skip = {
        "compare": ("quiet", "readme", "report_only"),
        "reproduce": ("overwrite", "rerun_spawn", "rerun_connect"),
    }
    command = argv[0]
    if quiet and command == "compare":
        argv = [*argv, "--quiet"]
    parser = build_parser([command])
    args = parser.parse_args(argv)
    line = command_line(args, skip=skip[command])
    if command == "reproduce":  # what `fcra reproduce` records
        assert reproduce_command_line(args) == line
    assert line.startswith(f"fcra {command} ") and "--quiet" not in line
    again = parser.parse_args(shlex.split(line)[1:])
    same = {k for k in vars(args) if k not in ("command_parser", *skip[command])}
    assert {k: getattr(again, k) for k in same} == {k: getattr(args, k) for k in same}


def test_a_shown_value_stands_for_the_given_one():
    args = build_parser(["compare"]).parse_args(["compare", "--data", "/abs/loads"])
    assert command_line(args, {"data": "data/loads"}) == "fcra compare --data data/loads"
