"""`add_command`: a command module's docstring is its sub-command's name, help line and
description, and a docstring that does not name its command is an error naming the module."""

from __future__ import annotations

import argparse

import pytest

from fcra_sim.cli import add_command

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
