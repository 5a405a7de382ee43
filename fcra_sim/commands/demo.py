"""`fcra demo`: the main job. DDMPC with data selection and the tuned PID, side by side on the
twin: collect load-varied data, tune the PID, identify the payload with the DSA, track the
paper's tasks with both controllers; print a table, write demo.json, demo.png and a Rerun
recording."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

COLUMNS = ("mae_deg", "max_error_deg", "final_error_deg", "error_eq16", "solve_ms_median")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help="DDMPC (with DSA) vs tuned PID on the twin")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.add_argument(
        "--samples", type=int, default=12000, help="samples per payload dataset (the paper: 120000)"
    )
    p.add_argument("--payload", type=float, default=1.092, help="payload of the runs, kg")
    p.add_argument("--seed", type=int, default=0, help="seed of data, noise and probe")
    p.add_argument("--tasks", nargs="+", default=["es-ee", "five"], help="tasks to run")
    p.add_argument("--n-ini", type=int, default=2, help="DDMPC past window (paper: 2)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fcra_sim import closed_loop, datasets
    from fcra_sim.collect import PAPER_PAYLOADS, collect_payloads
    from fcra_sim.config import ArmConfig
    from fcra_sim.experiments import dsa
    from fcra_sim.experiments.pid_tuning import tune_pid
    from fcra_sim.policies import nearest, pid_policy, selecting_mpc, task_reference
    from fcra_sim.recording import Recorder
    from fcra_sim.sim_arm import SimArm

    out: Path = args.out
    cfg = ArmConfig()
    print(
        f"1/4 collecting {len(PAPER_PAYLOADS)} datasets of {args.samples} samples "
        f"({', '.join(f'{p:g}' for p in PAPER_PAYLOADS)} kg) into {out / 'data'}"
    )
    collect_payloads(PAPER_PAYLOADS, args.samples, out / "data", seed=args.seed)
    data = datasets.load_all(out / "data")

    print(f"2/4 tuning the PID on the twin at {data[nearest(data, args.payload)].payload:g} kg")
    tuned = tune_pid(data[nearest(data, args.payload)], cfg)
    tuned.save(out / "pid_gains.json")
    print(
        f"    kp {tuned.gains.kp:.3g}, ki {tuned.gains.ki:.3g}, kd {tuned.gains.kd:.3g}: "
        f"{tuned.score_deg:.3f} deg on the tuning task"
    )

    print(f"3/4 DSA: probing the arm at {args.payload:g} kg")
    selector = dsa.selector_for(data)
    with SimArm(cfg, payload=args.payload, seed=args.seed) as arm:
        index, scores = dsa.identify(arm, selector, dsa.guard_for(data[0]), seed=args.seed)
    print(
        f"    ||K_j|| = {[round(float(s), 3) for s in scores]} -> dataset {index} "
        f"({data[index].payload:g} kg)"
    )

    print("4/4 tracking:", ", ".join(args.tasks))
    results: dict[str, dict[str, dict]] = {}
    series = {}
    for task in args.tasks:
        results[task] = {}
        for name in ("ddmpc", "pid"):
            with SimArm(cfg, payload=args.payload, seed=args.seed) as arm:
                if name == "ddmpc":
                    policy = selecting_mpc(
                        data, arm.u_max, arm.dt, n_ini=args.n_ini, initial_index=index
                    )
                else:
                    policy = pid_policy(out / "pid_gains.json", arm.dt, arm.u_max)
                ref = task_reference(task, cfg, arm.get_observation().joint_angles)
                with Recorder(
                    out / f"{name}_{task}.rrd",
                    arm.n_joints,
                    arm.n_motors,
                    arm_model=arm.model,
                    recording_name=f"{name} {task}",
                ) as rec:
                    result = closed_loop.run(arm, policy, ref, recorder=rec)
            results[task][name] = result.metrics()
            series[task, name] = result

    print()
    header = f"{'task':8s} {'controller':10s} " + " ".join(f"{c:>16s}" for c in COLUMNS)
    print(header)
    print("-" * len(header))
    for task, by_name in results.items():
        for name, metrics in by_name.items():
            print(f"{task:8s} {name:10s} " + " ".join(f"{metrics[c]:16.4g}" for c in COLUMNS))
    report = {
        "payload_kg": args.payload,
        "samples": args.samples,
        "dsa": {
            "selected": index,
            "selected_load_kg": data[index].payload,
            "scores": [float(s) for s in scores],
        },
        "pid_gains": tuned.gains.to_dict(),
        "results": results,
    }
    (out / "demo.json").write_text(json.dumps(report, indent=2))
    _plot(series, out / "demo.png")
    print(
        f"\nwrote {out / 'demo.json'}, {out / 'demo.png'} and Rerun recordings "
        f"{out}/*.rrd (open with `rerun FILE`)"
    )
    return 0


def _plot(series: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks = sorted({task for task, _ in series})
    fig, axes = plt.subplots(len(tasks), 2, figsize=(12, 3.6 * len(tasks)), squeeze=False)
    for row, task in enumerate(tasks):
        mpc, pid = series[task, "ddmpc"], series[task, "pid"]
        t = mpc.time - mpc.time[0]
        ax = axes[row, 0]
        for j in range(mpc.y.shape[1]):
            ax.plot(t, np.rad2deg(mpc.y_ref[:, j]), "k:", lw=1)
            ax.plot(t, np.rad2deg(mpc.y[:, j]), lw=1.2)
        ax.set(
            title=f"{task}: DDMPC joint angles (dotted: reference)", xlabel="t [s]", ylabel="deg"
        )
        ax = axes[row, 1]
        for name, res, colour in (("DDMPC", mpc, "tab:red"), ("PID", pid, "tab:blue")):
            err = np.rad2deg(np.abs(res.y - res.y_ref)).mean(axis=1)
            ax.plot(res.time - res.time[0], err, color=colour, lw=1, label=name)
        ax.set(title=f"{task}: mean |y - y_ref| over joints", xlabel="t [s]", ylabel="deg")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
