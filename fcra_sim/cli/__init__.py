"""The `fcra` command line: one sub-command per job, each defined in the module that does it.

A module joins the CLI by defining ``add_parser(subparsers)``, which adds its sub-command and
sets ``func`` (called with the parsed arguments, returns an exit code), most simply through
:func:`add_command` from the module's docstring. Listing the module in ``COMMAND_MODULES`` is
all the wiring there is.

``fcra`` imports only the module of the command it runs: ``fcra --help`` lists the commands
from their modules' docstrings, read from the source files without importing them, and
``fcra NAME ...`` imports that one module and builds its parser. So each command module
imports what it needs at its top, and ``fcra --help`` loads neither MuJoCo nor SciPy.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import re
import shlex
import sys
from collections.abc import Callable, Collection, Mapping
from pathlib import PurePath
from typing import NamedTuple

from fcra_sim.parallel import limit_blas_threads

COMMAND_MODULES: tuple[str, ...] = (
    "fcra_sim.cli.demo",
    "fcra_sim.cli.twin_report",
    "fcra_sim.cli.view",
    "fcra_sim.cli.run",
    "fcra_sim.cli.tune_pid",
    "fcra_sim.cli.bench",
    "fcra_sim.cli.train",
    "fcra_sim.cli.collect",
    "fcra_sim.cli.sim_can",
    "fcra_sim.cli.reproduce",
    "fcra_sim.cli.compare",
    "fcra_sim.cli.calibrate",
    "fcra_sim.cli.import_recordings",
    "fcra_sim.cli.transfer",
    "fcra_sim.cli.report",
)


class Summary(NamedTuple):
    """What a command module's docstring says of its sub-command."""

    name: str
    """The command's name: ``fcra NAME``."""
    help: str
    """The line ``fcra --help`` lists for it."""
    description: str | None
    """What ``fcra NAME --help`` prints above the arguments (None: nothing)."""


def summary(doc: str | None, module: str) -> Summary:
    """The sub-command the docstring ``doc`` of the command module ``module`` describes.

    The docstring's first paragraph is ``"`fcra NAME`: HELP."``; the paragraphs after it, if
    any, are the description.

    Raises:
        ValueError: a docstring that does not start so (the message names ``module``).
    """
    first, _, description = (doc or "").strip().partition("\n\n")
    found = re.fullmatch(r"`fcra ([\w-]+)`: (.+?)\.?", " ".join(first.split()))
    if found is None:
        raise ValueError(
            f"{module}: the docstring does not start with '`fcra NAME`: HELP.' "
            f"(it starts {first[:60]!r})"
        )
    return Summary(found[1], found[2], description or None)


def add_command(
    subparsers: argparse._SubParsersAction,
    doc: str | None,
    run: Callable[[argparse.Namespace], int],
) -> argparse.ArgumentParser:
    """The sub-command a command module's docstring ``doc`` describes (:func:`summary`),
    calling ``run``.

    Raises:
        ValueError: a docstring that does not start with ``"`fcra NAME`: HELP."`` (the
            message names the module of ``run``).
    """
    name, help_line, description = summary(doc, run.__module__)
    parser = subparsers.add_parser(name, help=help_line, description=description)
    parser.set_defaults(func=run, command_parser=parser)
    return parser


def fail(args: argparse.Namespace, message: object, code: int = 2) -> int:
    """Say ``fcra NAME: error: MESSAGE`` on stderr, as argparse says its own errors; returns
    the exit code ``code`` (2: a wrong option or input, as argparse's; 1: the run failed)."""
    print(f"{args.command_parser.prog}: error: {message}", file=sys.stderr)
    return code


def no_datasets(err: object, folder: object) -> str:
    """The error of a ``--data`` folder without datasets, with the command that makes them."""
    return f"{err}: make the datasets with `fcra collect --out {folder}` (or point --data at them)"


def command_line(
    args: argparse.Namespace,
    shown: Mapping[str, object] | None = None,
    skip: Collection[str] = (),
) -> str:
    """The command line that runs ``args`` again (for a results file): ``fcra NAME`` and
    every option whose value is not its default, as ``--dest-with-dashes VALUE`` (a set
    flag alone, a list as its values), shell-quoted. ``shown`` gives options a value to
    show whatever it is (e.g. a folder as the reader should type it); ``skip`` names the
    options that change nothing in the results (progress, live views).

    ``args`` come from a parser :func:`add_command` made (it knows its defaults) of a
    command whose arguments are all options named after their destinations (``--n-ini`` for
    ``n_ini``), as compare's and reproduce's are."""
    parser: argparse.ArgumentParser = args.command_parser
    shown = shown or {}
    words = parser.prog.split()
    for dest, value in vars(args).items():
        if dest in ("func", "command", "command_parser") or dest in skip:
            continue
        if dest in shown:
            value = shown[dest]
        elif value == parser.get_default(dest) or value is None or value is False:
            continue
        words.append("--" + dest.replace("_", "-"))
        if value is not True:
            words += [_word(v) for v in (value if isinstance(value, list) else [value])]
    return shlex.join(words)


def _word(value: object) -> str:
    """A value as typed: floats without a needless ``.0``, paths with forward slashes."""
    if isinstance(value, float) and float(f"{value:g}") == value:
        return f"{value:g}"
    if isinstance(value, PurePath):
        return value.as_posix()
    return str(value)


def add_recollect_argument(parser: argparse.ArgumentParser) -> None:
    """``--overwrite`` of a command that collects its datasets into OUT/data (demo,
    reproduce): recollect the files there made with other settings or by another twin."""
    parser.add_argument(
        "--overwrite", action="store_true",
        help="recollect the datasets in OUT/data that were made with other settings or by "
        "another twin model (default: such files are an error)",
    )  # fmt: skip


def add_campaign_tasks_argument(parser: argparse.ArgumentParser, default: list[str] | None,
                                shown: str) -> None:  # fmt: skip
    """``--tasks`` of a campaign (compare, demo): default ``default``, said as ``shown``."""
    parser.add_argument(
        "--tasks", nargs="+", default=default, metavar="TASK",
        help=f"tasks (default {shown}): es-ee, five, letters; a shape such as "
        "circle:radius=40,period=8, line, figure8; or a trajectory file .csv/.json "
        "(docs/tutorial_trajectory.md)",
    )  # fmt: skip


def command_summaries() -> dict[str, Summary]:
    """Each command module of ``COMMAND_MODULES`` by name, with the :func:`summary` of its
    docstring, read from its source file (the module is not imported), in listing order.

    Raises:
        ValueError: a module without source, or whose docstring does not name its command.
    """
    found = {}
    for module in COMMAND_MODULES:
        spec = importlib.util.find_spec(module)
        source = None if spec is None or spec.loader is None else spec.loader.get_source(module)
        if source is None:
            raise ValueError(f"{module}: no source file to read the command's docstring from")
        found[module] = summary(ast.get_docstring(ast.parse(source), clean=False), module)
    return found


def build_parser(commands: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The ``fcra`` parser: every command listed with its help line; the arguments of those
    named in ``commands`` (command names; others are ignored, argparse reports them when
    parsed), or of every command when None. Only the modules of those commands are imported.
    """
    parser = argparse.ArgumentParser(
        prog="fcra",
        description="fcra-sim: the digital twin of a flexible cable-driven arm and its "
        "data-driven controllers.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module, command in command_summaries().items():
        if commands is None or command.name in commands:
            importlib.import_module(module).add_parser(subparsers)
        else:
            subparsers.add_parser(command.name, help=command.help)
    return parser


def main(argv: list[str] | None = None) -> int:
    """``fcra ARGV``: parse the command line and run its command; the command's exit code."""
    argv = sys.argv[1:] if argv is None else argv
    # the command is the first word: the top level takes no option but --help
    args = build_parser(argv[:1]).parse_args(argv)
    # A command's own process runs small matrices and the 50 Hz loop: numpy's and scipy's
    # BLAS on one thread there, so no idle helper thread spins against the loop or a busy
    # core (benchmarks/bench_threads.py). Pools' workers set their own share of the cores.
    limit_blas_threads(1)
    return int(args.func(args) or 0)
