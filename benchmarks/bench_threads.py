"""`fcra run --controller ddmpc` with the other cores busy against an idle machine.

Run by hand (not by CI):

    .venv/bin/python benchmarks/bench_threads.py --data data/loads
    .venv/bin/python benchmarks/bench_threads.py --data data/loads --tree /tmp/old   # + before

Each repeat times the whole command (start, loading the datasets, building the DDMPCs and the
data selector, the task on the twin) once on an idle machine and once while
``cores - 1`` busy-looping processes hold the other cores, alternating, and reports the
medians and their ratio (goal: busy within 1.5x of idle; before the BLAS thread limits the
selector's QR took 24-33 s instead of about 3 s). ``--tree DIR`` times the same command on
another source tree (e.g. ``git archive`` of an older commit) for a before/after in the same
session (``--tree-repeats`` times: a slow tree's busy run can take minutes). Writes
``benchmarks/results/threads.json`` after each tree.

Other engineers share the machine, so "idle" means "nothing of this benchmark running";
the load average at the start is recorded beside the times.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

from fcra_sim import storage
from fcra_sim.parallel import available_cpus, machine

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "threads.json"
GOAL_RATIO = 1.5
HOG = "while True: pass"


def time_run(tree: Path, data: Path, task: str, out: Path) -> float:
    """Wall seconds of one ``fcra run --controller ddmpc`` from source ``tree``."""
    argv = [sys.executable, "-m", "fcra_sim.cli", "run", "--controller", "ddmpc"]
    argv += ["--task", task, "--data", str(data), "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    subprocess.run(argv, cwd=tree, env=env, check=True, capture_output=True, timeout=900)
    return time.perf_counter() - start


def measure(tree: Path, data: Path, task: str, repeats: int) -> dict[str, object]:
    """Idle and busy wall times of ``repeats`` runs each, alternating, s."""
    idle, busy = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats):
            idle.append(time_run(tree, data, task, Path(tmp) / f"idle{r}"))
            hogs = [
                subprocess.Popen([sys.executable, "-c", HOG])
                for _ in range(max(1, available_cpus() - 1))
            ]
            try:
                busy.append(time_run(tree, data, task, Path(tmp) / f"busy{r}"))
            finally:
                for hog in hogs:
                    hog.kill()
                    hog.wait()
    idle_s, busy_s = statistics.median(idle), statistics.median(busy)
    return {
        "idle_s_median": idle_s,
        "busy_s_median": busy_s,
        "ratio": busy_s / idle_s,
        "idle_s_all": [round(t, 2) for t in idle],
        "busy_s_all": [round(t, 2) for t in busy],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="datasets (fcra collect)")
    parser.add_argument("--task", default="es-ee")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tree", type=Path, default=None, help="also time this source tree")
    parser.add_argument("--tree-repeats", type=int, default=1, help="repeats of --tree")
    args = parser.parse_args()
    load = os.getloadavg()[0]
    trees = {"this tree": (ROOT, args.repeats)}
    if args.tree:
        trees["--tree"] = (args.tree.resolve(), args.tree_repeats)
    runs: dict[str, dict] = {}
    for label, (tree, repeats) in trees.items():
        runs[label] = measure(tree, args.data.resolve(), args.task, repeats) | {
            "tree": str(tree),
            "repeats": repeats,
            "load_average_1min_after": round(os.getloadavg()[0], 2),
        }
        r = runs[label]
        print(
            f"{label}: idle {r['idle_s_median']:.1f} s, busy {r['busy_s_median']:.1f} s "
            f"(median of {repeats}), ratio {r['ratio']:.2f} (goal <= {GOAL_RATIO})",
            flush=True,
        )
        write(args, load, runs)


def write(args: argparse.Namespace, load: float, runs: dict[str, dict]) -> None:
    """The results so far, to :data:`RESULTS`."""
    result = {
        "benchmark": "bench_threads",
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": machine(),
        "load_average_1min_at_start": round(load, 2),
        "command": f"fcra run --controller ddmpc --task {args.task} --data {args.data}",
        "busy_processes": max(1, available_cpus() - 1),
        "runs": runs,
        "goal_ratio": GOAL_RATIO,
    }
    storage.write_json(RESULTS, result)
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
