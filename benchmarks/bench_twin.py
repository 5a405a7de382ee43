"""Speed of the twin: one 20 ms control period (send_action + get_observation), median.

Goals: at most 0.15 ms per period (issue 2), at least 150x real time with the mechanics of
issue 10 (hard stops, capstan friction updated every period and creep every fifth, computed
by the compiled kernels of ``fcra_sim/twin/kernels.py``; 2 ms physics step). Baselines in
the same process: the bare ``mj_step`` of the same model for the same number of substeps
(what the Arm layer costs), the same twin with a 2.5 ms step (what fewer steps would buy:
it lets hinges overrun their stops by more than 2 deg, see ``ArmConfig.timestep``), the
default with MuJoCo's ``implicitfast`` integrator (the twin's before Euler became the
default: as accurate here, and slower), and the default with every effect of a real arm's
drives and sensors on (per-motor drive gains, a command delay of one period and two steps,
motor backlash, joint-encoder offsets) for what they cost. The cases take turns, repeat by
repeat, so a machine whose speed drifts slows them alike. (The settings before issue 10, a
4 ms step with no hinge armature, are no longer built: their distal hinges' mode grows x1.75
per step once a joint slips, so ``SimArm`` refuses them; their last figure, 1.8x faster than
the default, is in the JSON of earlier commits.)

Run: ``.venv/bin/python benchmarks/bench_twin.py`` (writes benchmarks/results/twin.json).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import mujoco
import numpy as np

from fcra_sim import ArmConfig, SimArm
from fcra_sim.experiments.twin_report import probe_excitation
from fcra_sim.parallel import machine

REPEATS = 15
PERIODS = 500


def arm_period(arm: SimArm, u: np.ndarray) -> float:
    """Mean seconds per control period through the Arm API, from a reset."""
    arm.reset()
    t0 = time.perf_counter()
    for ut in u:
        arm.send_action(ut)
        arm.get_observation()
    return (time.perf_counter() - t0) / len(u)


def bare_period(arm: SimArm, u: np.ndarray) -> float:
    """The same motion with bare mj_step(nstep=substeps): the physics alone."""
    m, d = arm.model, arm.data
    arm.reset()
    t0 = time.perf_counter()
    for ut in u:
        d.ctrl[0::2] = ut
        d.ctrl[1::2] = ut
        mujoco.mj_step(m, d, nstep=arm.cfg.substeps)
    return (time.perf_counter() - t0) / len(u)


def main() -> None:
    results = {
        "machine": machine(),
        "load_average_1min_at_start": os.getloadavg()[0],  # a shared machine slows every case
        "periods": PERIODS,
    }
    effects = ArmConfig(
        drive_gain=tuple(np.linspace(0.9, 1.1, 9)),
        latency_steps=12,
        motor_backlash=0.003,
        joint_encoder_offset=0.005,
    )
    cases = {
        "default": ArmConfig(),
        "step_2.5ms": ArmConfig(timestep=0.0025, latency_steps=2),
        "implicitfast": ArmConfig(integrator="implicitfast"),
        "ideal": ArmConfig.ideal(),
        "effects": effects,
    }
    arms = {name: SimArm(cfg, payload=1.0, seed=0) for name, cfg in cases.items()}
    u = probe_excitation(ArmConfig(), duration=PERIODS * ArmConfig().control_dt)
    times: dict[str, dict[str, list[float]]] = {n: {"arm": [], "bare": []} for n in cases}
    for arm in arms.values():
        arm.connect()
    for _ in range(REPEATS):
        for name, arm in arms.items():
            times[name]["arm"].append(arm_period(arm, u))
            times[name]["bare"].append(bare_period(arm, u))
    for name, cfg in cases.items():
        arm_s, bare_s = (float(np.median(times[name][k])) for k in ("arm", "bare"))
        results[name] = {
            "period_ms_median": arm_s * 1e3,
            "bare_mj_step_ms_median": bare_s * 1e3,
            "arm_over_bare": arm_s / bare_s,
            "real_time_factor": cfg.control_dt / arm_s,
            "substeps": cfg.substeps,
        }
        print(
            f"{name:15s} period {arm_s * 1e3:.3f} ms (bare mj_step {bare_s * 1e3:.3f} ms, "
            f"x{arm_s / bare_s:.2f}), {cfg.control_dt / arm_s:.0f}x real time"
        )
    for base in ("step_2.5ms", "implicitfast", "effects"):
        ratio = results["default"]["period_ms_median"] / results[base]["period_ms_median"]
        results[f"default_over_{base}"] = ratio
        print(f"default / {base}: x{ratio:.2f}")
    out = Path(__file__).parent / "results" / "twin.json"
    out.write_text(json.dumps(results, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
