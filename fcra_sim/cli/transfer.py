"""`fcra transfer`: run the same controllers on the twin and on an arm: predicted vs measured
errors.

Run DDMPC (built from the arm's recordings, --data) and the PID of --pid-gains (tuned on the
twin: `fcra tune-pid --arm-config`) over tasks x payloads x seeds on the arm (--arm
MODULE:FACTORY), on the twin of --arm-config and on the default twin; write OUT/transfer.json
and OUT/transfer.md (docs/identification.md): how well the twin predicts the arm's
closed-loop errors, cell by cell, and whether the ranking of the controllers holds.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from fcra_sim import storage
from fcra_sim.cli import add_command, fail
from fcra_sim.config import ArmConfig, add_arm_config_argument, arm_config_from_args
from fcra_sim.control.policies import load_pid
from fcra_sim.control.tasks import TASKS
from fcra_sim.datasets import dataset as datasets
from fcra_sim.identification.transfer import CONTROLLERS, markdown, transfer
from fcra_sim.parallel import ParallelError, add_backend_arguments, backend_options


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, __doc__, run)
    p.add_argument(
        "--arm", required=True, metavar="MODULE:FACTORY",
        help="the arm: factory(payload, seed) -> fcra_sim.Arm (e.g. "
        "fcra_sim.identification.standin:make)",
    )  # fmt: skip
    p.add_argument("--data", type=Path, required=True, help="the arm's recordings (datasets)")
    p.add_argument(
        "--pid-gains", type=Path, default=None,
        help="PID gains tuned on the twin (`fcra tune-pid --arm-config`); without: DDMPC only",
    )  # fmt: skip
    p.add_argument(
        "--tasks", nargs="+", default=["five", "es-ee"], metavar="TASK",
        help="standard tasks: es-ee, five, letters, repeatability (default five es-ee)",
    )  # fmt: skip
    p.add_argument(
        "--payloads", type=float, nargs="+", default=[0.0, 1.5], metavar="KG",
        help="payloads, kg (default 0 1.5)",
    )  # fmt: skip
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="noise seeds (>= 3)")
    p.add_argument("--no-baseline", action="store_true", help="do not run the default twin beside")
    p.add_argument("--samples", type=int, default=None, help="first N samples of each dataset")
    p.add_argument("--out", type=Path, default=Path("out/transfer"), help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_arm_config_argument(p)
    add_backend_arguments(p)


def run(args: argparse.Namespace) -> int:
    unknown = [t for t in args.tasks if t not in TASKS]
    if unknown:
        return fail(args, f"unknown --tasks {unknown}; choose from {TASKS}")
    if len(args.seeds) < 3:
        return fail(args, f"give at least 3 --seeds, got {args.seeds}")
    try:
        twin = arm_config_from_args(args)
        data = datasets.load_all(args.data)
        pid = None
        if args.pid_gains is not None:
            pid = load_pid(args.pid_gains, twin.control_dt, twin.motor_max_velocity)
        controllers = CONTROLLERS if pid is not None else ("ddmpc",)
        runs = len(controllers) * len(args.tasks) * len(args.payloads) * len(args.seeds)
        runs *= 2 if args.no_baseline else 3
        with tqdm(total=runs, unit="run", disable=args.quiet) as bar:
            result = transfer(
                args.arm, twin, data, pid, tasks=args.tasks, payloads=args.payloads,
                seeds=args.seeds, controllers=controllers,
                baseline=None if args.no_baseline else ArmConfig(), samples=args.samples,
                progress=bar.update, **backend_options(args),
            )  # fmt: skip
    except (ValueError, ParallelError) as err:
        return fail(args, err)
    table = markdown(result.summary)
    storage.write_json(args.out / "transfer.json", result.to_dict())
    storage.write_text(args.out / "transfer.md", table)
    print(table, end="")
    print(f"wrote {args.out / 'transfer.json'} and {args.out / 'transfer.md'}")
    return 0
