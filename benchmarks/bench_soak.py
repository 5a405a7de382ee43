"""Soak of the twin's mechanics: an hour (simulated) of bounded commands at random payloads.

Runs of ``--run-seconds`` each cycle through the kinds of :mod:`fcra_sim.twin.stress` (saturated
PRBS, sign chatter every period, sines up to 3 Hz, constant patterns held until the sliders hit
their ends), each at a payload drawn from [0, payload_max]. Goal (issue 10): zero divergences
and zero stop overruns > 2 deg. Writes benchmarks/results/soak.json and docs/soak.png.

Run: ``.venv/bin/python benchmarks/bench_soak.py [--minutes 60] [--jobs 2]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from fcra_sim import ArmConfig, SimArm
from fcra_sim.parallel import machine, map_jobs
from fcra_sim.twin.stress import (
    KINDS,
    SLIDER_TOLERANCE,
    STOP_TOLERANCE,
    bounded_commands,
    stress_run,
)

ROOT = Path(__file__).resolve().parent.parent


def soak_chunk(args: tuple[list[int], float, int]) -> tuple[list[dict], float]:
    """Runs with the given indices (run-seconds each, base seed): results and wall seconds."""
    indices, run_seconds, seed = args
    cfg = ArmConfig()
    out = []
    t0 = time.perf_counter()
    with SimArm(cfg, seed=seed) as arm:
        steps = round(run_seconds / arm.dt)
        for i in indices:
            rng = np.random.default_rng([seed, i])
            kind = KINDS[i % len(KINDS)]
            payload = float(rng.uniform(0.0, cfg.payload_max))
            u = bounded_commands(kind, steps, arm.u_max, arm.dt, rng)
            out.append({"run": i, **stress_run(arm, kind, payload, u).to_dict()})
    return out, time.perf_counter() - t0


def plot(runs: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for kind, marker in zip(KINDS, "osd^", strict=True):
        rs = [r for r in runs if r["kind"] == kind]
        p = [r["payload"] for r in rs]
        axes[0].plot(p, [r["stop_overrun_deg"] for r in rs], marker, ms=4, label=kind, alpha=0.7)
        axes[1].plot(p, [r["max_tension_n"] for r in rs], marker, ms=4, label=kind, alpha=0.7)
    axes[0].axhline(np.rad2deg(STOP_TOLERANCE), color="r", lw=1, label="allowed (2 deg)")
    axes[0].set(xlabel="payload [kg]", ylabel="deg", title="Largest hinge overrun past its stop")
    axes[1].set(xlabel="payload [kg]", ylabel="N", title="Largest cable tension")
    diverged = sum(r["diverged"] for r in runs)
    minutes = sum(r["periods"] for r in runs) * ArmConfig().control_dt / 60
    fig.suptitle(f"Soak: {len(runs)} runs, {minutes:.0f} min simulated, {diverged} diverged")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="simulated minutes in all")
    parser.add_argument("--run-seconds", type=float, default=30.0, help="length of one run, s")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/soak.json")
    parser.add_argument("--figure", type=Path, default=ROOT / "docs/soak.png")
    args = parser.parse_args()

    n_runs = max(1, round(args.minutes * 60 / args.run_seconds))
    chunks = [(list(range(j, n_runs, args.jobs)), args.run_seconds, args.seed)
              for j in range(args.jobs)]  # fmt: skip
    t0 = time.perf_counter()
    parts = map_jobs(soak_chunk, chunks, workers=args.jobs)
    wall = time.perf_counter() - t0
    runs = sorted((r for rs, _ in parts for r in rs), key=lambda r: r["run"])
    sim_s = sum(r["periods"] for r in runs) * ArmConfig().control_dt
    busy = sum(w for _, w in parts)
    summary = {
        "runs": len(runs),
        "simulated_s": sim_s,
        "wall_s": wall,
        "jobs": args.jobs,
        "real_time_factor_per_process": sim_s / busy,
        "diverged": sum(r["diverged"] for r in runs),
        "stop_overruns_over_2deg": sum(
            bool(r["stop_overrun_deg"] > np.rad2deg(STOP_TOLERANCE)) for r in runs
        ),
        "slider_overruns_over_1mm": sum(
            bool(r["slider_overrun_mm"] > SLIDER_TOLERANCE * 1e3) for r in runs
        ),
        "max_stop_overrun_deg": max(r["stop_overrun_deg"] for r in runs),
        "max_slider_overrun_mm": max(r["slider_overrun_mm"] for r in runs),
        "max_tension_n": max(r["max_tension_n"] for r in runs),
        "per_kind_max_stop_overrun_deg": {
            k: max(r["stop_overrun_deg"] for r in runs if r["kind"] == k)
            for k in KINDS
            if any(r["kind"] == k for r in runs)
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps({"machine": machine(), "summary": summary, "runs": runs}, indent=2)
    )
    plot(runs, args.figure)
    for key, value in summary.items():
        print(f"{key}: {value}")
    print(f"wrote {args.out} and {args.figure}")


if __name__ == "__main__":
    main()
