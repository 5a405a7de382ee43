"""`fcra twin-report`: measure reach, holding, payload effect, hysteresis and coupling of the
twin.

The twin's plausibility numbers (JSON) and plots (PNG).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fcra_sim.cli import add_command, fail
from fcra_sim.config import add_arm_config_argument, arm_config_from_args
from fcra_sim.experiments.twin_report import run_report
from fcra_sim.identification.against import report
from fcra_sim.identification.recordings import RecordingError, load_recordings


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, __doc__, run)
    p.add_argument("--out", type=Path, default=Path("out/twin-report"), help="output folder")
    p.add_argument("--segments", type=int, default=None, help="number of segments (default 3)")
    p.add_argument(
        "--against", type=Path, nargs="+", default=None, metavar="DIR",
        help="instead: the twin side by side with recordings of an arm (dataset folders or "
        "files): replay error per joint and payload, step responses, quasi-static hysteresis, "
        "frequency response; OUT/against.json and figures",
    )  # fmt: skip
    add_arm_config_argument(p)


def run(args: argparse.Namespace) -> int:
    segments = {} if args.segments is None else {"n_segments": args.segments}
    try:
        cfg = arm_config_from_args(args, **segments)
    except ValueError as err:
        return fail(args, err)
    if args.against is not None:
        return _against(args, cfg)
    numbers = run_report(args.out, cfg)
    hold = numbers["holding"]
    print(
        f"reach: E_s residual {numbers['reach']['E_s']['residual_mm']:.4f} mm, "
        f"E_e residual {numbers['reach']['E_e']['residual_mm']:.4f} mm"
    )
    print("holding (payload kg: settle s, drift deg/s, min tension N):")
    for payload, n in hold.items():
        print(
            f"  {payload:>4}: {n['settle_time_s']:.2f} s, {n['drift_deg_s']:.4f} deg/s, "
            f"{n['min_tension_n']:.0f} N"
        )
    print(f"payload 0 vs 2.5 kg: {numbers['payload_effect']['rms_difference_deg']:.2f} deg RMS")
    print(
        f"hysteresis loop width: {numbers['hysteresis']['loop_width_deg']:.2f} deg "
        f"(ideal: {numbers['hysteresis_ideal']['loop_width_deg']:.4f} deg)"
    )
    f = numbers["friction_sweep"]
    print(
        "hysteresis width vs pretension "
        + ", ".join(
            f"{t:g} N: {w:.2f}"
            for t, w in zip(f["pretension_n"], f["width_by_pretension_deg"], strict=True)
        )
        + " deg; vs payload "
        + ", ".join(
            f"{p:g} kg: {w:.2f}"
            for p, w in zip(f["payload_kg"], f["width_by_payload_deg"], strict=True)
        )
        + " deg"
    )
    print(
        f"coupling, max change per joint [deg]: {numbers['coupling']['per_joint_max_change_deg']}"
    )
    c = numbers["creep"]
    print(
        f"creep, {c['duration_s']:g} s holding {c['payload_kg']:g} kg: tension loss "
        f"{min(c['tension_loss_n']):.1f} to {max(c['tension_loss_n']):.1f} N, sag change "
        f"{c['sag_change_deg']:.3f} deg"
    )
    print(f"wrote {args.out / 'twin_report.json'} and {args.out / 'twin_report.png'}")
    return 0


def _against(args: argparse.Namespace, cfg) -> int:
    """``--against``: the twin of ``cfg`` against the recordings; a table per payload."""
    twin = str(args.arm_config) if args.arm_config is not None else "ArmConfig()"
    try:
        numbers = report(load_recordings(args.against), cfg, args.out, twin)
    except RecordingError as err:
        return fail(args, err)
    print(f"the twin ({twin}) against {len(numbers['recordings'])} recording(s):")
    print("  payload kg: replay RMSE deg, all joints and per joint")
    for kg, p in numbers["by_payload"].items():
        per_joint = " ".join(f"{v:.3f}" for v in p["rmse_deg_per_joint"])
        print(f"  {kg:>10}: {p['rmse_deg']:.3f}  ({per_joint})")
    print("  recording: step final value arm/twin, loop width deg arm/twin (means over joints)")
    for r in numbers["recordings"]:
        arm, twin_ = r["arm"], r["twin"]
        print(
            f"  {r['name']}: {np.mean(arm['step_final']):.3f}/{np.mean(twin_['step_final']):.3f}, "
            f"{_mean(arm['hysteresis_width_deg']):.3f}/"
            f"{_mean(twin_['hysteresis_width_deg']):.3f}"
        )
    print(f"wrote {args.out / 'against.json'} and figures against*.png in {args.out}")
    return 0


def _mean(values: list) -> float:
    """Mean of the numbers of ``values`` (None where a joint had no loop)."""
    known = [v for v in values if v is not None]
    return sum(known) / len(known) if known else float("nan")
