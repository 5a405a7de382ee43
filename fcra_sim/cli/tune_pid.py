"""`fcra tune-pid`: tune the PID baseline on the twin (worst case over payloads and seeds,
stability-checked).

Saves the gains to --out and every candidate's gains and score beside it (.history.json);
--schedule tunes a gain schedule.
"""

from __future__ import annotations

import argparse
from functools import partial
from pathlib import Path

from fcra_sim import storage
from fcra_sim.cli import add_command, fail, no_datasets
from fcra_sim.config import ArmConfig, add_arm_config_argument, arm_config_from_args
from fcra_sim.control.policies import nearest
from fcra_sim.datasets import dataset as datasets
from fcra_sim.experiments.pid_tuning import TuningError, tune_pid, tune_schedule
from fcra_sim.parallel import add_backend_arguments, backend_options, map_jobs


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, __doc__, run)
    p.add_argument("--data", type=Path, default=Path("data/loads"), help="datasets folder")
    p.add_argument(
        "--payload",
        type=float,
        default=1.0,
        help="identify the joint-to-motor map on the dataset nearest this payload, kg; the "
        "tuning payload unless --payloads (default 1.0)",
    )
    p.add_argument(
        "--payloads",
        type=float,
        nargs="+",
        default=None,
        metavar="KG",
        help="take the worst case over these payloads (e.g. 0 1.25 2.5 for the whole range)",
    )
    p.add_argument(
        "--schedule",
        type=float,
        nargs="+",
        default=None,
        metavar="KG",
        help="tune a gain schedule at these loads instead (interpolated on the known payload)",
    )
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="noise seeds (default 0)")
    p.add_argument(
        "--margin",
        type=float,
        default=1.25,
        help="the gains times this must pass the stability check too (default 1.25)",
    )
    p.add_argument(
        "--samples",
        type=int,
        default=20000,
        help="samples used to identify the joint-to-motor map (default 20000)",
    )
    p.add_argument("--evaluations", type=int, default=60, help="candidates per tuning (default 60)")
    p.add_argument("--out", type=Path, default=Path("models/pid_gains.json"), help="gains file")
    add_backend_arguments(p)
    add_arm_config_argument(p)


def run(args: argparse.Namespace) -> int:
    try:
        data = datasets.load_all(args.data)
    except datasets.DatasetError as err:
        return fail(args, no_datasets(err, args.data))
    try:
        cfg = _tuning_config(args, data)
    except ValueError as err:
        return fail(args, err)
    ds = data[nearest(data, args.payload)][: args.samples]
    mapper = partial(map_jobs, **backend_options(args))
    try:
        if args.schedule:
            result = tune_schedule(
                [d[: args.samples] for d in data],
                args.schedule,
                cfg=cfg,
                max_evaluations=args.evaluations,
                seeds=args.seeds,
                margin=args.margin,
                mapper=mapper,
            )
        else:
            result = tune_pid(
                ds,
                cfg=cfg,
                max_evaluations=args.evaluations,
                payloads=args.payloads or (ds.payload,),
                seeds=args.seeds,
                margin=args.margin,
                mapper=mapper,
            )
    except TuningError as err:
        print(f"no gains saved: {err}")
        return 1
    result.save(args.out)
    parts = result.parts if args.schedule else (result,)
    for part in parts:
        g = part.gains
        print(
            f"PID at {', '.join(f'{p:g}' for p in part.payloads)} kg (seeds "
            f"{', '.join(map(str, part.seeds))}), {part.evaluations} candidates: kp {g.kp:.3g} "
            f"1/s, ki {g.ki:.3g} 1/s^2, kd {g.kd:.3g}; worst tracking error {part.score_deg:.3f} "
            f"deg (mean absolute); stable also at {part.margin:g} x the gains"
        )
    print(f"wrote {args.out}")
    history = [{"gains": h[0], "mae_deg": h[1]} for part in parts for h in part.history]
    storage.write_json(args.out.with_suffix(".history.json"), history)
    return 0


def _tuning_config(args: argparse.Namespace, data: list) -> ArmConfig | None:
    """The twin tuned on: ``--arm-config``, else None (the twin the datasets record, as they
    do when collected on it); recordings of another arm record none: then it is an error."""
    if args.arm_config is not None:
        return arm_config_from_args(args)
    if data[0].arm_config is None:
        raise ValueError(
            f"the datasets in {args.data} record no twin (meta arm_config): pass "
            "--arm-config FILE, e.g. from `fcra calibrate` on them"
        )
    return None
