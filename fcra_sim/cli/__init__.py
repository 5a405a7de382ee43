"""The `fcra` command line: one sub-command per job, each defined in the module that does it.

A module joins the CLI by defining ``add_parser(subparsers)``, which adds its sub-command and
sets ``func`` (called with the parsed arguments, returns an exit code), most simply through
:func:`add_command` from the module's docstring. Listing the module in ``COMMAND_MODULES`` is
all the wiring there is.
"""

from __future__ import annotations

import argparse
import importlib
import re
from collections.abc import Callable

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


def add_command(
    subparsers: argparse._SubParsersAction,
    doc: str | None,
    run: Callable[[argparse.Namespace], int],
) -> argparse.ArgumentParser:
    """The sub-command a command module's docstring ``doc`` describes, calling ``run``.

    The docstring's first paragraph is ``"`fcra NAME`: HELP."``: the command's name and the
    line ``fcra --help`` lists for it; the paragraphs after it, if any, are its description
    (``fcra NAME --help``).

    Raises:
        ValueError: a docstring that does not start so (the message names the module).
    """
    summary, _, description = (doc or "").strip().partition("\n\n")
    found = re.fullmatch(r"`fcra ([\w-]+)`: (.+?)\.?", " ".join(summary.split()))
    if found is None:
        raise ValueError(
            f"{run.__module__}: the docstring does not start with '`fcra NAME`: HELP.' "
            f"(it starts {summary[:60]!r})"
        )
    parser = subparsers.add_parser(found[1], help=found[2], description=description or None)
    parser.set_defaults(func=run)
    return parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fcra",
        description="fcra-sim: the digital twin of a flexible cable-driven arm and its "
        "data-driven controllers.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    from fcra_sim.parallel import limit_blas_threads

    args = build_parser().parse_args(argv)
    # A command's own process runs small matrices and the 50 Hz loop: numpy's and scipy's
    # BLAS on one thread there, so no idle helper thread spins against the loop or a busy
    # core (benchmarks/bench_threads.py). Pools' workers set their own share of the cores.
    limit_blas_threads(1)
    return int(args.func(args) or 0)
