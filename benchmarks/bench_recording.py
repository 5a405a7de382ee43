"""The cost of recording a closed-loop run to Rerun: ``Recorder.log_step`` per step and the
block ``flush`` (the wall-clock check that used to be a test; tests count the sends instead).

A synthetic run of ``STEPS`` steps with every field (6 joints, 9 motors, 6 DSA scores, a
5-point link chain), ``flush_every=500`` as the loop uses it, written to a ``.rrd`` file.
Measured: the time of each ``log_step`` call that did not flush (median, p99) against the
goal of ``GOAL_US``, and the time of the calls that flushed a block of 500 steps.

Run: ``.venv/bin/python benchmarks/bench_recording.py`` (writes
benchmarks/results/recording.json).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from fcra_sim.parallel import machine
from fcra_sim.telemetry.recording import Recorder

STEPS = 5000
BLOCK = 500
GOAL_US = 100.0
"""Per-step goal, us: well under the 20 ms control period, so logging never costs a period."""


def per_step_times(path: Path, seed: int = 0) -> np.ndarray:
    """[STEPS] wall-clock seconds of each ``log_step`` call of a synthetic run."""
    rng = np.random.default_rng(seed)
    t = np.arange(STEPS) * 0.02
    y_ref = 0.3 * np.sin(np.outer(t, np.arange(1, 7)))
    y = y_ref + 0.01 * rng.standard_normal((STEPS, 6))
    u = rng.uniform(-50.0, 50.0, (STEPS, 9))
    scores = rng.uniform(0.0, 10.0, (STEPS, 6))
    links = rng.uniform(-0.4, 0.4, (STEPS, 5, 3))
    times = np.empty(STEPS)
    with Recorder(path, 6, 9, flush_every=BLOCK) as rec:
        for k in range(STEPS):
            start = time.perf_counter()
            rec.log_step(
                t[k], y[k], y_ref[k], u[k], u_ref=u[k], solve_time=1e-3, scores=scores[k],
                choice=int(scores[k].argmin()), body_positions=links[k],
            )  # fmt: skip
            times[k] = time.perf_counter() - start
    return times


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        times = per_step_times(Path(tmp) / "bench.rrd")
    flushing = np.zeros(STEPS, dtype=bool)
    flushing[BLOCK - 1 :: BLOCK] = True
    buffered_us = times[~flushing] * 1e6
    results = {
        "machine": machine(),
        "load_average_1min": os.getloadavg()[0],
        "steps": STEPS,
        "flush_every": BLOCK,
        "log_step_us_median": float(np.median(buffered_us)),
        "log_step_us_p99": float(np.percentile(buffered_us, 99)),
        "flush_ms_median": float(np.median(times[flushing]) * 1e3),
        "goal_us": GOAL_US,
        "met": bool(np.median(buffered_us) < GOAL_US),
    }
    out = Path(__file__).parent / "results" / "recording.json"
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
