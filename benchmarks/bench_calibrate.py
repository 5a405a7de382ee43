"""Calibration benchmark: the twin fitted to a stand-in arm of another structure.

The arm is :class:`fcra_sim.identification.standin.StandInArm` (default magnitudes, or
``--gain-error``, ``--extra-delay``, ``--backlash``, ``--offset-deg`` and ``--noise-deg``):
per-motor drive gains, extra command delay, motor backlash, joint-encoder offsets and extra
encoder noise implemented by its own code around a twin of changed physics. It is recorded at
three payloads (0, 1.25, 2.5 kg) for ``--samples`` each (PRBS, ``fcra collect``'s excitation)
and once more per payload for ``--holdout-samples`` (another seed: separate recordings, held
out whole). ``fcra calibrate``'s fit (:func:`fcra_sim.identification.fit.calibrate`, its
defaults) starts from ``ArmConfig()``.

Goals (issue 23): the calibrated twin's held-out replay RMSE within 1.5x of the twin of the
stand-in's true values (``StandInTruth.config``: the best any fit could do) and >= 5x lower
than the default twin's; fitted drive gains within 2 %, the delay right to the physics step;
3 x 6000 samples in <= 10 minutes on 2 cores.

Run: ``.venv/bin/python benchmarks/bench_calibrate.py [--samples 6000] [--jobs 2]``
(writes benchmarks/results/calibrate.json and docs/calibration.png).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fcra_sim import storage
from fcra_sim.config import ArmConfig
from fcra_sim.datasets.collection import collect_dataset
from fcra_sim.datasets.excitation import make_excitation
from fcra_sim.identification.fit import (
    MAX_ITERATIONS,
    Replayer,
    calibrate,
    held_out_errors,
    write_outputs,
)
from fcra_sim.identification.recordings import Recording, split
from fcra_sim.identification.replay import gains, offsets
from fcra_sim.identification.standin import StandInArm, StandInSpec
from fcra_sim.parallel import machine, map_jobs

ROOT = Path(__file__).resolve().parent.parent
PAYLOADS = (0.0, 1.25, 2.5)


def record(job: tuple[StandInSpec, float, int, int]) -> Recording:
    """One PRBS recording of the stand-in of ``spec`` at ``payload``, ``n`` samples, seeded."""
    spec, payload, n, seed = job
    with StandInArm(payload, seed, spec) as arm:
        ds = collect_dataset(
            arm, make_excitation("prbs"), n, payload=payload, rng=np.random.default_rng(seed)
        )
    return Recording(f"standin_{payload:g}kg_seed{seed}", ds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=6000, help="fitted samples per payload")
    parser.add_argument(
        "--holdout-samples",
        type=int,
        default=3000,
        help="samples of the held-out recording of each payload",
    )
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--iterations", type=int, default=MAX_ITERATIONS)
    parser.add_argument("--gain-error", type=float, default=StandInSpec.gain_error)
    parser.add_argument(
        "--extra-delay",
        type=int,
        default=StandInSpec.extra_delay_steps,
        help="physics steps of delay beyond the twin's",
    )
    parser.add_argument("--backlash", type=float, default=StandInSpec.backlash, help="rad")
    parser.add_argument("--offset-deg", type=float, default=np.rad2deg(StandInSpec.joint_offset))
    parser.add_argument("--noise-deg", type=float, default=np.rad2deg(StandInSpec.joint_noise))
    parser.add_argument("--arm-seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/calibrate.json")
    parser.add_argument("--figure", type=Path, default=ROOT / "docs/calibration.png")
    args = parser.parse_args()

    spec = StandInSpec(
        gain_error=args.gain_error,
        extra_delay_steps=args.extra_delay,
        backlash=args.backlash,
        joint_offset=float(np.deg2rad(args.offset_deg)),
        joint_noise=float(np.deg2rad(args.noise_deg)),
        arm_seed=args.arm_seed,
    )
    truth = StandInArm(spec=spec).truth
    jobs = [(spec, p, args.samples, 1 + k) for k, p in enumerate(PAYLOADS)]
    jobs += [(spec, p, args.holdout_samples, 101 + k) for k, p in enumerate(PAYLOADS)]
    t0 = time.perf_counter()
    recordings = map_jobs(record, jobs, workers=args.jobs)
    collect_s = time.perf_counter() - t0
    held_names = [r.name for r in recordings[len(PAYLOADS) :]]
    cal = calibrate(
        recordings,
        ArmConfig(),
        holdout_files=held_names,
        max_iterations=args.iterations,
        parallel={"workers": args.jobs},
    )
    _, held, _ = split(recordings, holdout_files=held_names)
    best = held_out_errors(
        [truth.config],
        recordings,
        held,
        Replayer(recordings, {"workers": args.jobs}, tqdm(disable=True)),
    )
    with tempfile.TemporaryDirectory() as tmp:
        files = write_outputs(cal, Path(tmp))
        storage.write_bytes(args.figure, files["figure"].read_bytes())
    default, fitted = cal.holdout_rmse_deg
    true_rmse = best["pooled"][0]
    gain_error = 100 * (gains(cal.fitted) / truth.drive_gain - 1)
    offset_error = np.rad2deg(offsets(cal.fitted) - truth.joint_offset)
    physics = [
        {
            **row,
            "true": getattr(truth.config, row["parameter"]),
            "error_pct": 100 * (row["fitted"] / getattr(truth.config, row["parameter"]) - 1),
        }
        for row in cal.table()
        if row["parameter"] in cal.parameters
    ]
    result = {
        "machine": machine(),
        "arm": "fcra_sim.identification.standin.StandInArm",
        "spec": {**spec.__dict__, "physics": dict(spec.physics)},
        "samples_per_payload": args.samples,
        "holdout_samples_per_payload": args.holdout_samples,
        "payloads": list(PAYLOADS),
        "jobs": args.jobs,
        "holdout_rmse_deg": {"default": default, "fitted": fitted, "true_parameters": true_rmse},
        "fitted_over_true": fitted / true_rmse,
        "default_over_fitted": default / fitted,
        "holdout_per_payload_joint_deg": {
            f"{p:g}": {**v, "true_parameters": best["per_payload"][p][0]}
            for p, v in cal.holdout_per_joint_deg.items()
        },
        "delay_steps": {"true": truth.delay_steps, "fitted": cal.fitted.latency_steps},
        "drive_gain": {
            "true": truth.drive_gain.tolist(),
            "fitted": gains(cal.fitted).tolist(),
            "error_pct": gain_error.tolist(),
            "max_abs_error_pct": float(np.abs(gain_error).max()),
        },
        "joint_offset_deg": {
            "true": np.rad2deg(truth.joint_offset).tolist(),
            "fitted": np.rad2deg(offsets(cal.fitted)).tolist(),
            "max_abs_error_deg": float(np.abs(offset_error).max()),
        },
        "joint_noise_deg": {
            "true": float(np.rad2deg(truth.joint_noise)),
            "fitted": float(np.rad2deg(cal.fitted.joint_encoder_noise)),
        },
        "physics": physics,
        "calibration": cal.to_dict(),
        "replays": cal.evaluations,
        "calibrate_s": cal.seconds,
        "collect_s": collect_s,
    }
    storage.write_json(args.out, result)
    print(
        f"held-out replay RMSE: default {default:.4f}, fitted {fitted:.4f}, true parameters "
        f"{true_rmse:.4f} deg (fitted/true {fitted / true_rmse:.2f}, default/fitted "
        f"{default / fitted:.1f})"
    )
    print(
        f"delay {cal.fitted.latency_steps} steps (true {truth.delay_steps}); drive gains "
        f"within {np.abs(gain_error).max():.2f} %; offsets within "
        f"{np.abs(offset_error).max():.4f} deg"
    )
    for row in physics:
        print(
            f"  {row['parameter']:<18} fitted {row['fitted']:.4g} true {row['true']:.4g} "
            f"({row['error_pct']:+.1f} %, std {row['std_pct']:.1f} %)"
        )
    for line in cal.warnings():
        print(f"WARNING: {line}")
    print(
        f"calibration {cal.seconds:.0f} s ({cal.evaluations} replays, {args.jobs} jobs); "
        f"collection {collect_s:.0f} s"
    )
    print(f"wrote {args.out} and {args.figure}")


if __name__ == "__main__":
    main()
