"""Speed of data collection on the twin: one control period, and the paper-size collection.

Run by hand (not by CI):

    .venv/bin/python benchmarks/bench_collect.py            # one payload, extrapolated
    .venv/bin/python benchmarks/bench_collect.py --full     # the real 6 x 120000 run

Prints medians and ratios and writes ``benchmarks/results/bench_collect.json``:

- per-period cost, ms (median of ``--repeats`` blocks of ``--periods`` periods each):
  ``SimArm.send_action`` alone (the simulation), and one sample of ``collect_dataset``
  (observe + excitation + range guard + send + record), with the real-time factor
  20 ms / cost;
- the paper-size collection (issue 2 section 6: 6 payloads x 120000 samples in at most
  3 minutes on this 2-core machine): by default one payload is timed through
  ``collect_payloads`` (worker process, saving included) and the total is extrapolated as
  ``ceil(6 / jobs) x`` that time (the payloads run ``jobs`` at a time); ``--full`` runs
  the real collection into a temporary folder and times it.

Other engineers share the machine, so the numbers vary with its load; run it a few times.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from fcra_sim import SimArm
from fcra_sim.datasets.collection import (
    PAPER_PAYLOADS,
    PAPER_SAMPLES,
    collect_dataset,
    collect_payloads,
)
from fcra_sim.datasets.excitation import PRBS
from fcra_sim.parallel import machine

RESULTS = Path(__file__).parent / "results" / "bench_collect.json"
TARGET_PERIOD_MS = 0.15
TARGET_TOTAL_S = 180.0


def period_costs_ms(periods: int, repeats: int) -> dict[str, float]:
    """Median per-period cost of the bare simulation and of one collected sample, ms."""
    u = PRBS().generate(periods, 9, 0.02, np.random.default_rng(0))
    sim, collect = np.empty(repeats), np.empty(repeats)
    with SimArm(payload=1.0, seed=0) as arm:
        for r in range(repeats):
            arm.reset()
            t0 = time.perf_counter()
            for k in range(periods):
                arm.send_action(u[k])
            sim[r] = (time.perf_counter() - t0) / periods * 1e3
            arm.reset()
            t0 = time.perf_counter()
            collect_dataset(arm, PRBS(), periods, payload=1.0, rng=np.random.default_rng(r))
            collect[r] = (time.perf_counter() - t0) / periods * 1e3
    return {
        "sim_period_ms_median": float(np.median(sim)),
        "sim_period_ms_all": sim.round(4).tolist(),
        "collect_sample_ms_median": float(np.median(collect)),
        "collect_sample_ms_all": collect.round(4).tolist(),
    }


def paper_collection_s(full: bool, jobs: int) -> dict[str, float | bool | int]:
    """Wall time of the paper's collection (measured with ``full``, else extrapolated)."""
    with tempfile.TemporaryDirectory() as folder:
        payloads = PAPER_PAYLOADS if full else PAPER_PAYLOADS[-1:]
        t0 = time.perf_counter()
        collect_payloads(
            payloads, PAPER_SAMPLES, folder, jobs=jobs, show_progress=full, log=lambda s: None
        )
        seconds = time.perf_counter() - t0
    if full:
        return {"measured": True, "jobs": jobs, "total_s": seconds}
    rounds = math.ceil(len(PAPER_PAYLOADS) / jobs)
    return {
        "measured": False,
        "jobs": jobs,
        "one_payload_s": seconds,
        "total_s": rounds * seconds,
        "extrapolation": f"ceil(6 / {jobs}) = {rounds} rounds x one payload",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="run the real 6 x 120000 collection")
    parser.add_argument("--periods", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()

    costs = period_costs_ms(args.periods, args.repeats)
    sim_ms, col_ms = costs["sim_period_ms_median"], costs["collect_sample_ms_median"]
    print(
        f"one 20 ms period, SimArm.send_action: {sim_ms:.4f} ms median "
        f"({20.0 / sim_ms:.0f}x real time; target <= {TARGET_PERIOD_MS} ms)"
    )
    print(
        f"one collected sample (observe, guard, send, record): {col_ms:.4f} ms median "
        f"({20.0 / col_ms:.0f}x real time; overhead {col_ms / sim_ms:.2f}x the simulation)"
    )

    paper = paper_collection_s(args.full, args.jobs)
    how = "measured" if paper["measured"] else f"extrapolated ({paper['extrapolation']})"
    print(
        f"paper-size collection, 6 x {PAPER_SAMPLES} samples, {args.jobs} job(s): "
        f"{paper['total_s']:.1f} s {how}; target <= {TARGET_TOTAL_S:.0f} s "
        f"(ratio {paper['total_s'] / TARGET_TOTAL_S:.2f})"
    )

    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "benchmark": "bench_collect",
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": machine(),
        "periods": args.periods,
        "repeats": args.repeats,
        **costs,
        "real_time_factor": 20.0 / sim_ms,
        "paper_collection": paper,
        "targets": {"sim_period_ms": TARGET_PERIOD_MS, "paper_collection_s": TARGET_TOTAL_S},
    }
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
