"""`fcra tune-pid`: search the PID baseline's gains on the twin and save them."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "tune-pid", help="tune the PID baseline on the twin (grid + Nelder-Mead on the error)"
    )
    p.add_argument("--data", type=Path, default=Path("data/loads"), help="datasets folder")
    p.add_argument(
        "--payload",
        type=float,
        default=1.0,
        help="tune at the dataset nearest this payload, kg (default 1.0)",
    )
    p.add_argument(
        "--samples",
        type=int,
        default=20000,
        help="samples used to identify the joint-to-motor map (default 20000)",
    )
    p.add_argument("--evaluations", type=int, default=60, help="closed-loop runs (default 60)")
    p.add_argument("--out", type=Path, default=Path("models/pid_gains.json"), help="gains file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fcra_sim import datasets
    from fcra_sim.experiments.pid_tuning import tune_pid
    from fcra_sim.policies import nearest

    data = datasets.load_all(args.data)
    if not data:
        print(f"no datasets in {args.data}: make them with `fcra collect --out {args.data}`")
        return 2
    ds = data[nearest(data, args.payload)][: args.samples]
    result = tune_pid(ds, max_evaluations=args.evaluations)
    result.save(args.out)
    g = result.gains
    print(
        f"PID tuned on the {ds.payload:g} kg dataset in {result.evaluations} closed-loop runs: "
        f"kp {g.kp:.3g} 1/s, ki {g.ki:.3g} 1/s^2, kd {g.kd:.3g}; "
        f"tracking error {result.score_deg:.3f} deg (mean absolute)"
    )
    print(f"wrote {args.out}")
    summary = args.out.with_suffix(".history.json")
    summary.write_text(json.dumps([{"gains": h[0], "mae_deg": h[1]} for h in result.history]))
    return 0
