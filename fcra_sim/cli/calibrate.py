"""`fcra calibrate`: fit the twin to recordings of an arm; write a TOML arm file.

Replay the recorded motor commands of each recording (the `fcra collect` format, from any arm)
on the twin and fit it so its joint and motor angles match the recorded ones: the command delay
(physics steps), a drive gain per motor, the chosen physics, the joint-encoder offsets and noise
(scipy least_squares on parallel replays). Held out: --holdout-files whole; without them the
last recording of each payload with several, else the middle payload's recording, else the last
--holdout of each recording (said to be the same continuous replay). Reports the held-out error
per joint and payload, HAC standard errors, parameters at a bound or that the data cannot tell
apart, and structure left in the residual. Writes arm.toml (use it with --arm-config on any
command), calibration.json and calibration.png.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fcra_sim.cli import add_command, fail
from fcra_sim.config import add_arm_config_argument, arm_config_from_args
from fcra_sim.identification import fit
from fcra_sim.identification.recordings import Recording, load_recordings
from fcra_sim.parallel import ParallelError, add_backend_arguments, backend_options


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, __doc__, run)
    p.add_argument(
        "data", type=Path, nargs="+", metavar="PATH", help="dataset files or folders of them"
    )
    p.add_argument(
        "--params",
        default=",".join(fit.DEFAULT_PARAMETERS),
        help=f"comma-separated physics to fit (default {','.join(fit.DEFAULT_PARAMETERS)}; "
        f"fittable: {','.join(fit.FITTABLE)}; empty: none)",
    )
    p.add_argument(
        "--holdout-files",
        nargs="+",
        default=(),
        metavar="NAME",
        help="recordings held out whole (file paths, names or stems)",
    )
    p.add_argument(
        "--holdout",
        type=float,
        default=0.25,
        help="held-out end of each recording where none can be held out whole (0.25)",
    )
    p.add_argument("--no-gains", action="store_true", help="keep the drive gains as they are")
    p.add_argument("--no-delay", action="store_true", help="keep the command delay as it is")
    p.add_argument("--samples", type=int, default=None, help="use the first N of each recording")
    p.add_argument(
        "--iterations", type=int, default=fit.MAX_ITERATIONS,
        help=f"solver iterations at most ({fit.MAX_ITERATIONS})",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", type=Path, default=Path("out/calibrate"), help="output folder")
    add_arm_config_argument(p)
    add_backend_arguments(p)


def run(args: argparse.Namespace) -> int:
    params = [p.strip() for p in args.params.split(",") if p.strip()]
    try:
        recordings = load_recordings(args.data)
        if args.samples is not None:
            recordings = [Recording(r.name, r.data[: args.samples]) for r in recordings]
        cal = fit.calibrate(
            recordings,
            arm_config_from_args(args),
            params,
            holdout=args.holdout,
            holdout_files=args.holdout_files,
            fit_gains=not args.no_gains,
            fit_delay=not args.no_delay,
            max_iterations=args.iterations,
            parallel=backend_options(args),
            show_progress=not args.quiet,
        )
    except (ValueError, ParallelError) as err:
        return fail(args, err)
    files = fit.write_outputs(cal, args.out)
    print(f"{'parameter':<26} {'start':>12} {'fitted':>12} {'change':>9} {'std':>8}")
    for row in cal.table():
        if "std_pct" in row:
            flags = " AT BOUND" * row["at_bound"] + " UNDETERMINED" * row["undetermined"]
            print(
                f"{row['parameter']:<26} {row['start']:>12.5g} {row['fitted']:>12.5g} "
                f"{row['change_pct']:>8.1f}% {row['std_pct']:>7.2f}%{flags}"
            )
        else:
            print(
                f"{row['parameter']:<26} {row['start']:>12.5g} {row['fitted']:>12.5g} "
                f"{row['unit']:>9}"
            )
    print(f"held out: {cal.split_rule}")
    (fb, fa), (hb, ha) = cal.fit_rmse_deg, cal.holdout_rmse_deg
    print(f"replay RMSE, fitted part: {fb:.4f} -> {fa:.4f} deg")
    if hb is not None:
        print(f"replay RMSE, held out:    {hb:.4f} -> {ha:.4f} deg ({hb / max(ha, 1e-12):.1f}x)")
        for payload, v in sorted(cal.holdout_per_joint_deg.items()):
            joints = " ".join(
                f"{a:.3f}->{b:.3f}" for a, b in zip(v["start"], v["fitted"], strict=True)
            )
            print(f"  {payload:g} kg, per joint (deg): {joints}")
    for line in cal.warnings():
        print(f"WARNING: {line}")
    print(f"{cal.evaluations} replays in {cal.seconds:.0f} s")
    print(f"wrote {', '.join(str(f) for f in files.values())}")
    return 0
