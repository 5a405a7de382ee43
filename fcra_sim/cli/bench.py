"""`fcra bench`: run the benchmarks (twin step, controller step, DSA, MLP, collection).

The speed and memory benchmarks in benchmarks/, their results as JSON there.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from fcra_sim.cli import add_command, fail

BENCHMARKS = {
    "twin": "bench_twin.py",
    "controllers": "bench_controllers.py",
    "mlp": "bench_mlp.py",
    "collect": "bench_collect.py",
}
BENCH_DIR = Path(__file__).resolve().parents[2] / "benchmarks"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, __doc__, run)
    p.add_argument(
        "names",
        nargs="*",
        metavar="NAME",
        help=f"which ({', '.join(BENCHMARKS)}; default all)",
    )


def run(args: argparse.Namespace) -> int:
    if not BENCH_DIR.is_dir():
        return fail(args, f"{BENCH_DIR} not found: `fcra bench` runs from a source checkout")
    unknown = sorted(set(args.names) - set(BENCHMARKS))
    if unknown:
        return fail(args, f"unknown benchmark(s) {unknown}; choose from {list(BENCHMARKS)}")
    failed = []
    for name in args.names or list(BENCHMARKS):
        script = BENCH_DIR / BENCHMARKS[name]
        print(f"== {name}: {script}")
        if subprocess.run([sys.executable, str(script)], check=False).returncode != 0:
            failed.append(name)
    print(f"results in {BENCH_DIR / 'results'}" + (f"; failed: {failed}" if failed else ""))
    return 1 if failed else 0
