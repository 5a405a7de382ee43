"""`fcra reproduce`: the paper's Sec. V experiments on the twin.

Each experiment beside the paper's number; writes REPORT.md, results.json, markdown tables,
figures and Rerun recordings.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fcra_sim import cli
from fcra_sim.cli import add_command, add_recollect_argument, fail
from fcra_sim.config import add_arm_config_argument, arm_config_from_args
from fcra_sim.datasets.collection import CollectError
from fcra_sim.experiments.reproduce import FULL, QUICK, reproduce
from fcra_sim.parallel import add_backend_arguments, backend_options
from fcra_sim.telemetry.recording import add_rerun_arguments, recorder_factory


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, __doc__, run)
    p.add_argument("--out", type=Path, default=Path("out/reproduce"), help="output folder")
    p.add_argument(
        "--quick",
        action="store_true",
        help="6000 samples per load, 3 repeatability cycles, DeePC on 1000 (minutes); "
        "default: the paper's 120000 samples and 30 cycles",
    )
    p.add_argument(
        "--data",
        type=Path,
        default=None,
        help="folder of the six load datasets (`fcra collect`); default: collect into OUT/data",
    )
    add_recollect_argument(p)
    add_backend_arguments(p)
    add_arm_config_argument(p)
    add_rerun_arguments(p)


def command_line(args: argparse.Namespace) -> str:
    """The command line that reproduces this run's results (for ``results.json``): every
    option given but ``--overwrite`` and the live viewer's (:func:`fcra_sim.cli.command_line`)."""
    return cli.command_line(args, skip=("overwrite", "rerun_spawn", "rerun_connect"))


def run(args: argparse.Namespace) -> int:
    parallel = backend_options(args)
    try:
        results = reproduce(
            args.out,
            QUICK if args.quick else FULL,
            args.data,
            parallel["workers"],
            backend=parallel["backend"],
            address=parallel["address"],
            recorder=recorder_factory(args),
            cfg=arm_config_from_args(args),
            overwrite=args.overwrite,
            command=command_line(args),
        )
    except CollectError as exc:
        return fail(args, exc, 1)
    print(f"\n{(args.out / 'REPORT.md').read_text()}")
    print(
        f"wrote {args.out / 'REPORT.md'}, {args.out / 'results.json'}, tables, figures and "
        f"Rerun recordings in {args.out} ({results['seconds']['total']:.0f} s)"
    )
    return 0
