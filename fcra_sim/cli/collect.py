"""`fcra collect`: collect excitation datasets on the twin, one file per payload.

Excite the twin with motor-velocity signals (a range guard keeps the joints in range) and write
one dataset per payload, load_<kg>kg.npz, plus collect.json. Rerunning the same command skips
finished files. The format is described in data/README.md. These are the paper's load-varied
datasets (Sec. V-A).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fcra_sim.arm import ArmError
from fcra_sim.cli import add_command, fail
from fcra_sim.config import add_arm_config_argument, arm_config_from_args
from fcra_sim.datasets.collection import (
    PAPER_PAYLOADS,
    PAPER_SAMPLES,
    CollectError,
    collect_dataset,
    collect_payloads,
    file_name,
    payload_seed,
)
from fcra_sim.datasets.dataset import save
from fcra_sim.datasets.excitation import EXCITATIONS, make_excitation
from fcra_sim.hardware import add_arm_arguments, arm_from_args
from fcra_sim.parallel import ParallelError, add_backend_arguments, backend_options


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, __doc__, run)
    p.add_argument(
        "--payloads", type=float, nargs="+", default=list(PAPER_PAYLOADS), metavar="KG",
        help="payloads, kg (default: the paper's 0 0.5 1 1.5 2 2.5)",
    )  # fmt: skip
    p.add_argument(
        "--samples", type=int, default=PAPER_SAMPLES, metavar="N",
        help=f"samples per payload at dt = 0.02 s (default {PAPER_SAMPLES})",
    )  # fmt: skip
    p.add_argument(
        "--out", default="data/loads", metavar="DIR", help="output folder (default data/loads)"
    )
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument(
        "--excitation", choices=sorted(EXCITATIONS), default="prbs",
        help="excitation signal (default prbs)",
    )  # fmt: skip
    p.add_argument(
        "--amplitude", type=float, default=None, metavar="RAD_S",
        help="excitation peak motor velocity, rad/s (default: the signal's default)",
    )  # fmt: skip
    p.add_argument(
        "--overwrite", action="store_true", help="replace files made with other settings"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_arm_arguments(
        p,
        "sim: the twin, one process per payload (default); can: the arm on the CAN bus of "
        "--config, one dataset labelled with the single --payloads value; MODULE:FACTORY: your "
        "arm, factory(payload, seed) -> fcra_sim.Arm, one dataset per payload in turn",
        "--arm can: read the sensors for --samples periods with the drives left disabled; "
        "report the ranges, write no dataset",
    )
    add_backend_arguments(p)
    add_arm_config_argument(p)


def run(args: argparse.Namespace) -> int:
    params = {} if args.amplitude is None else {"amplitude": args.amplitude}
    try:
        excitation = make_excitation(args.excitation, **params)
        parallel = backend_options(args)
        if args.arm != "sim":
            return _collect_on_arm(args, excitation)
        summary = collect_payloads(
            args.payloads, args.samples, args.out, seed=args.seed, jobs=parallel["workers"],
            backend=parallel["backend"], address=parallel["address"], excitation=excitation,
            cfg=arm_config_from_args(args), overwrite=args.overwrite, show_progress=not args.quiet,
        )  # fmt: skip
    except (CollectError, ValueError, ArmError, ParallelError) as exc:
        return fail(args, exc, 1)
    except KeyboardInterrupt:
        print(
            f"fcra collect: interrupted; the finished files in {args.out} are complete, "
            "the same command resumes",
            file=sys.stderr,
        )
        return 130
    print(
        f"{len(summary['files'])} dataset(s) in {args.out} "
        f"({summary['wall_seconds']:.1f} s); summary in {args.out}/collect.json"
    )
    return 0


def _collect_on_arm(args: argparse.Namespace, excitation) -> int:
    """Datasets, same format, from the arm on the CAN bus (or the twin on `virtual`): one, at
    the payload hanging on it; or from a factory's arm: one per payload, in turn."""
    if args.arm == "can" and len(args.payloads) != 1:
        raise ValueError(
            "with --arm can give exactly one --payloads value: the payload hanging on the arm"
        )
    if args.dry_run and args.arm != "can":
        raise ValueError("--dry-run is for --arm can")
    cfg = None if args.arm_config is None else arm_config_from_args(args)
    for payload in args.payloads:
        path = Path(args.out) / file_name(payload)
        if path.exists() and not args.overwrite and not args.dry_run:
            raise ValueError(f"{path} exists; pass --overwrite to replace it")
        seed = payload_seed(args.seed, payload)
        arm = arm_from_args(args, payload, args.seed, cfg)
        meta = {"source": args.arm, "seed": args.seed, "payload_seed": seed,
                "hw_config": None if args.config is None else str(args.config)}  # fmt: skip
        with arm, tqdm(total=args.samples, unit="sample", disable=args.quiet) as bar:
            ds = collect_dataset(
                arm, excitation, args.samples, payload=payload, rng=np.random.default_rng(seed),
                meta=meta, progress=bar.update,
            )  # fmt: skip
        if args.dry_run:
            low, high = np.rad2deg(ds.y.min(axis=0)), np.rad2deg(ds.y.max(axis=0))
            spans = [f"beta_{k + 1} {low[k]:+.2f}..{high[k]:+.2f}" for k in range(len(low))]
            print(f"dry run: {ds.n_samples} samples read, drives left disabled, nothing "
                  f"written; joint angles (deg) {', '.join(spans)}")  # fmt: skip
            return 0
        save(ds, path)
        print(f"wrote {path} ({ds.n_samples} samples from --arm {args.arm})")
    return 0
