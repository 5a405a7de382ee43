"""`fcra import`: import CSV/Parquet recordings of an arm as datasets.

Turn tables recorded by another stack into datasets (data/README.md), one per file:
OUT/<name>.npz. Columns: time [s], u_1..u_m [rad/s] (commands as sent), theta_1..theta_m [rad]
(motor angles), y_1..y_c [rad] (joint angles), optional payload [kg]; a unit in brackets in a
column's name is converted (time [ms], y_1 [deg], u_1 [rpm], ...). Every file is checked before
any is written; each is written atomically. docs/identification.md states the format.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fcra_sim.cli import add_command, fail
from fcra_sim.config import add_arm_config_argument, arm_config_from_args
from fcra_sim.identification.recordings_import import RecordingImportError, import_tables


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, __doc__, run)
    p.add_argument("files", type=Path, nargs="+", metavar="FILE", help=".csv or .parquet files")
    p.add_argument("--out", type=Path, default=Path("data/imported"), help="dataset folder")
    p.add_argument(
        "--payload", type=float, default=None, metavar="KG",
        help="payload of the recordings, kg (unless they have a payload column)",
    )  # fmt: skip
    p.add_argument(
        "--dt", type=float, default=None, metavar="S",
        help="control period of the recordings, s (default: the arm file's, 0.02)",
    )  # fmt: skip
    p.add_argument(
        "--segments", type=int, default=None, metavar="N",
        help="segments of the arm: 3N motors, 2N joint angles (default: the arm file's, 3)",
    )  # fmt: skip
    p.add_argument("--overwrite", action="store_true", help="replace datasets that exist")
    add_arm_config_argument(p)


def run(args: argparse.Namespace) -> int:
    try:
        segments = {} if args.segments is None else {"n_segments": args.segments}
        cfg = arm_config_from_args(args, **segments)
        written = import_tables(
            args.files, args.out, args.payload, args.dt, cfg, overwrite=args.overwrite
        )
    except (RecordingImportError, ValueError) as err:
        return fail(args, err, 1)
    for source, path in zip(args.files, written, strict=True):
        print(f"{source} -> {path}")
    return 0
