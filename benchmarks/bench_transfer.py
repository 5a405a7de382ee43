"""Transfer benchmark: does the calibrated twin predict the closed loop on an arm of another
structure (the stand-in, ``fcra_sim.identification.standin``)?

What a user does, as command lines (``fcra_sim.cli.main``), in a work folder:

1. ``fcra collect --arm fcra_sim.identification.standin:make --payloads 0 1.5 --samples N``:
   the arm's recordings (the DDMPC's data, and the calibration's), at two loads;
2. the twin: ``fcra calibrate`` on them (``--twin calibrate``, the default), or the
   stand-in's true values (``--twin truth``: the best any fit could do), or an arm file;
3. ``fcra tune-pid --arm-config TWIN --payloads 0 1.5``: the PID tuned on that twin;
4. ``fcra transfer --arm ... --arm-config TWIN --tasks five es-ee --payloads 0 0.75 1.5 2.5
   --seeds 0 1 2``: DDMPC and the PID on the arm, the twin and the default twin, at the two
   recorded loads, one between them and the heaviest payload beyond them (2.5 kg: neither the
   calibration, nor the DDMPC's data, nor the PID tuning saw it).

Goals (issue 23): the twin's predicted MAE within max(20 %, 0.02 deg) on every stable cell,
closer than the default twin on average, the ranking of the controllers unchanged.

Run: ``.venv/bin/python benchmarks/bench_transfer.py [--twin calibrate|truth|FILE]
[--samples 6000] [--margin 1.25] [--jobs 2]`` (writes benchmarks/results/transfer.json; the
work folder, ``out/bench_transfer`` by default, keeps every command's output, and a rerun
reuses its recordings and tuned gains).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import time
from pathlib import Path

from fcra_sim import storage
from fcra_sim.cli import main as fcra
from fcra_sim.parallel import machine

ROOT = Path(__file__).resolve().parent.parent
ARM = "fcra_sim.identification.standin:make"
PAYLOADS = ("0", "1.5")
"""The recordings' loads, kg: the calibration, the DDMPC's data and the PID tuning."""
TRANSFER_PAYLOADS = ("0", "0.75", "1.5", "2.5")
"""The loads the controllers run at on the arm and the twins, kg."""


def run(argv: list[str], log: list[dict]) -> float:
    """Run one ``fcra`` command line; log it with its wall time (s); raise if it fails."""
    print("$ fcra " + shlex.join(argv), flush=True)
    t0 = time.perf_counter()
    code = fcra(argv)
    wall = time.perf_counter() - t0
    log.append({"command": "fcra " + shlex.join(argv), "exit": code, "wall_s": round(wall, 1)})
    if code != 0:
        raise SystemExit(f"fcra {argv[0]} failed with exit code {code}")
    return wall


def twin_file(choice: str, work: Path, args: argparse.Namespace, log: list[dict]) -> Path:
    """The arm file of the twin: calibrated on the recordings, the stand-in's truth, or given."""
    if choice == "truth":
        from fcra_sim.identification.standin import truth

        return truth().config.to_toml(work / "truth.toml", comment="the stand-in's true values")
    if choice == "calibrate":
        out = work / "calibrate"
        command = ["calibrate", str(work / "rec"), "--iterations", str(args.cal_iterations),
                   "--jobs", str(args.jobs), "--quiet", "--out", str(out)]  # fmt: skip
        if args.cal_samples is not None:
            command[2:2] = ["--samples", str(args.cal_samples)]
        if (out / "arm.toml").exists():  # calibrated by the same command before
            log.append({"command": "fcra " + shlex.join(command), "reused": True})
        else:
            run(command, log)
        return out / "arm.toml"
    return Path(choice)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--twin", default="calibrate", help="calibrate, truth or an arm file")
    parser.add_argument("--samples", type=int, default=6000, help="samples per recording")
    parser.add_argument("--evaluations", type=int, default=30, help="PID tuning candidates")
    parser.add_argument(
        "--margin", type=float, default=1.25, help="PID tuning gain margin (tune-pid's default)"
    )
    parser.add_argument("--cal-samples", type=int, default=None, help="calibrate --samples")
    parser.add_argument("--cal-iterations", type=int, default=12, help="calibrate --iterations")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--work", type=Path, default=Path("out/bench_transfer"))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/transfer.json"))
    args = parser.parse_args()
    os.chdir(ROOT)  # relative paths: the commands it records name no machine's folders

    work, log = args.work, []
    rec = work / "rec"
    if not rec.is_dir():
        run(["collect", "--arm", ARM, "--payloads", *PAYLOADS, "--samples", str(args.samples),
             "--quiet", "--out", str(rec)], log)  # fmt: skip
    twin = twin_file(args.twin, work, args, log)
    pid = work / f"pid_{twin.stem}_margin{args.margin:g}.json"
    tune = ["tune-pid", "--data", str(rec), "--arm-config", str(twin), "--payloads", *PAYLOADS,
            "--evaluations", str(args.evaluations), "--margin", f"{args.margin:g}",
            "--jobs", str(args.jobs), "--out", str(pid)]  # fmt: skip
    if pid.exists():  # tuned by the same command before (the work folder resumes)
        log.append({"command": "fcra " + shlex.join(tune), "reused": True})
    else:
        run(tune, log)
    out = work / f"transfer_{twin.stem}"
    run(["transfer", "--arm", ARM, "--data", str(rec), "--arm-config", str(twin),
         "--pid-gains", str(pid), "--tasks", "five", "es-ee", "--payloads", *TRANSFER_PAYLOADS,
         "--seeds", "0", "1", "2", "--jobs", str(args.jobs), "--quiet", "--out", str(out)],
        log)  # fmt: skip
    result = json.loads((out / "transfer.json").read_text())
    summary = result["summary"]
    twin_p, default_p = summary["predictors"]["twin"], summary["predictors"]["default"]
    goals = {
        "twin_within_on_every_stable_cell": twin_p["all_mae_within"],
        "twin_closer_than_default_on_average": twin_p["mean_abs_relative_mae_error"]
        < default_p["mean_abs_relative_mae_error"],
        "ranking_unchanged": summary["ranking"]["holds"]["twin"],
    }
    storage.write_json(
        args.out,
        {
            "arm": ARM,
            "twin": args.twin,
            "twin_file": str(twin),
            "samples_per_recording": args.samples,
            "pid_margin": args.margin,
            "goals": goals,
            "predictors": summary["predictors"],
            "ranking": summary["ranking"],
            "cells": summary["cells"],
            "table": (out / "transfer.md").read_text(),
            "commands": log,
            "machine": machine(),
            "python": platform.python_version(),
            "load_average": os.getloadavg(),
        },
    )
    print((out / "transfer.md").read_text())
    print(f"goals: {goals}; wrote {args.out}")


if __name__ == "__main__":
    main()
