"""`fcra run`: run DDMPC (with the DSA), the tuned PID or your own controller on a task.

One controller (built in, or a plug-in ``module:factory``), one task (standard, a shape, or a
trajectory file), on the twin or the CAN arm; metrics as text and JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from fcra_sim.arm import ArmError
from fcra_sim.cli import add_command, fail, no_datasets
from fcra_sim.config import ArmConfig, add_arm_config_argument, arm_config_from_args
from fcra_sim.control import metrics, plugins, probe
from fcra_sim.control import task_space as ts
from fcra_sim.control.default_gains import DEFAULT_PID_GAINS, gains_arm_mismatch
from fcra_sim.control.episode import episode
from fcra_sim.control.policies import fixed_mpc, pid_policy, selecting_mpc
from fcra_sim.control.tasks import (
    REPEATABILITY_CYCLES,
    TASK_HELP,
    check_task,
    letters,
    repeatability_reference,
    task_reference,
)
from fcra_sim.control.trajectory_files import TrajectoryError
from fcra_sim.datasets import dataset as datasets
from fcra_sim.hardware import add_arm_arguments, arm_from_args, payload_known
from fcra_sim.telemetry.recording import Recorder, add_rerun_arguments, recorder_factory
from fcra_sim.twin.kinematics import Kinematics

BUILT_IN = ("ddmpc", "ddmpc-all", "pid")
"""The controllers ``fcra run`` builds itself; any other name is a plug-in reference."""
USER_GAINS = Path("models/pid_gains.json")
"""Where ``fcra tune-pid`` writes the gains ``fcra run --controller pid`` uses by default; the
gains shipped with the package stand in until it exists."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, __doc__, run)
    p.add_argument(
        "--controller",
        default="ddmpc",
        help="ddmpc: DSA-selected dataset; ddmpc-all: one G from all data; pid; or a plug-in: "
        "module:factory, path/to/file.py:factory, or an installed entry point "
        "(docs/tutorial_controller.md)",
    )
    p.add_argument("--task", default="es-ee", help=f"reference (default es-ee): {TASK_HELP}")
    p.add_argument(
        "--text", default="SMC",
        help="--task letters: what to write, capitals A-Z, digits and spaces (default SMC)",
    )  # fmt: skip
    p.add_argument(
        "--cycles", type=int, default=REPEATABILITY_CYCLES,
        help="--task repeatability: visits of P1..P5 (default and paper: 30)",
    )  # fmt: skip
    p.add_argument("--payload", type=float, default=1.0, help="twin payload, kg (default 1.0)")
    p.add_argument("--data", type=Path, default=Path("data/loads"), help="datasets folder")
    p.add_argument(
        "--models",
        type=Path,
        default=None,
        help="inverse MLPs from `fcra train` (default: affine fits on the data)",
    )
    p.add_argument(
        "--pid-gains",
        type=Path,
        default=None,
        help=f"tuned PID gains from `fcra tune-pid` (default {USER_GAINS}, else the gains "
        "shipped with the package)",
    )
    p.add_argument("--samples", type=int, default=None, help="use the first N samples per set")
    p.add_argument("--n-ini", type=int, default=2, help="DDMPC past window (paper: 2)")
    p.add_argument("--horizon", type=int, default=6, help="DDMPC horizon l (paper: 6)")
    add_arm_arguments(
        p,
        "the twin (default), the CAN arm, or your arm: factory(payload, seed) -> fcra_sim.Arm",
        "--arm can: read the sensors, leave the drives disabled, send no command",
    )
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed of the twin")
    add_arm_config_argument(p)
    p.add_argument("--rerun", type=Path, default=None, help="save a Rerun recording (.rrd)")
    add_rerun_arguments(p)
    p.add_argument("--out", type=Path, default=Path("out/run"), help="folder for run.json")


def run(args: argparse.Namespace) -> int:
    plugin = args.controller not in BUILT_IN
    if plugin:
        try:
            args.factory = plugins.resolve(args.controller)
        except plugins.PluginError as exc:
            return fail(args, f"--controller: {exc}")
    if args.task == "letters":
        try:
            letters(args.text)
        except ValueError as exc:
            return fail(args, f"--text: {exc}")
    if args.task == "repeatability" and args.cycles < 2:
        return fail(args, f"--cycles must be >= 2 (a spread needs two visits), got {args.cycles}")
    try:
        check_task(args.task, 2 * arm_config_from_args(args).n_segments)
    except TrajectoryError as exc:
        return fail(args, f"--task: {exc}")
    data: list = []
    if args.controller != "pid":
        try:
            data = datasets.load_all(args.data)
        except datasets.DatasetError as exc:
            if not plugin:
                return fail(args, no_datasets(exc, args.data))
            print(f"note: {exc}; the plug-in gets no datasets")
    if args.controller == "pid":
        if args.pid_gains is None:
            args.pid_gains = USER_GAINS if USER_GAINS.exists() else DEFAULT_PID_GAINS
            if args.pid_gains == DEFAULT_PID_GAINS:
                print(
                    "PID gains: the package's defaults; tune your own with `fcra tune-pid` "
                    f"(writes {USER_GAINS})"
                )
        if not args.pid_gains.exists():
            return fail(args, f"{args.pid_gains} not found: tune the PID with `fcra tune-pid`")
        mismatch = gains_arm_mismatch(args.pid_gains, arm_config_from_args(args))
        if mismatch:
            print(f"warning: {mismatch}")

    try:
        cfg = None if args.arm_config is None else arm_config_from_args(args)
        arm = arm_from_args(args, args.payload, args.seed, cfg)
    except ValueError as exc:
        return fail(args, exc)
    # the payload is known on the twin and a factory's arm; on the real arm it is what hangs on it
    payload = args.payload if payload_known(args.arm, args.config) else None
    try:
        result, info = _run_on(arm, args, data, payload)
    except ArmError as exc:  # the arm has stopped and disconnected: drives at zero, holding
        return fail(args, f"{exc}; the drives were stopped (zero velocity, holding)", 1)
    except (TrajectoryError, plugins.PluginError) as exc:
        return fail(args, exc)
    metrics = info.pop("metrics")
    drawn = info.pop("letters", None)
    if drawn is not None:
        info["letters"] = _letter_report(result, **drawn)
    visits = info.pop("repeatability", None)
    if visits is not None:
        info["repeatability_mm"] = _repeatability_report(result, **visits, out=args.out)
    report = {
        "controller": args.controller,
        "task": args.task,
        "payload_kg": payload,
        "arm": args.arm,
        "dry_run": args.dry_run,
        "steps": len(result.u),
        **info,
        "metrics": metrics,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "run.json").write_text(json.dumps(report, indent=2))
    where = f"at {payload:g} kg" if payload is not None else "on the CAN arm"
    print(f"{args.controller} on {args.task} {where}, {len(result.u)} steps:")
    for key, value in metrics.items():
        if key == "threads":
            value = ", ".join(f"{n} {api}" for api, n in value.items())
        elif key == "settling_per_move":
            continue
        print(f"  {key:22s} {_text(value)}")
    if drawn is not None:
        let = info["letters"]
        print(f"  path error on the strokes of {let['text']!r} ({let['ee_from']}), mm:")
        for e in [let, *let["per_letter"]]:
            name = f"letter {e['letter']}" if "letter" in e else "all"
            print(f"    {name:10s} RMS {e['path_rms_mm']:7.3f}  max {e['path_max_mm']:7.3f}")
    if visits is not None:
        _print_repeatability(info["repeatability_mm"])
    print(f"wrote {args.out / 'run.json'}" + (f" and {args.rerun}" if args.rerun else ""))
    return 0


def _text(value: object) -> str:
    """A metric as text: numbers to 4 significant digits, None as n/a."""
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _repeatability_report(result, ends, cfg, out: Path) -> dict:
    """Table III of ``fcra run --task repeatability`` (mm): from the forward kinematics of the
    measured joint angles (the paper's way, any arm) and, on the twin, from its end effector;
    the figure of the reached positions to ``out/repeatability.png``."""
    reached = ts.reached_positions(result, ends, cfg)
    out.mkdir(parents=True, exist_ok=True)
    ts.plot_repeatability(reached["encoders"], out / "repeatability.png")
    return {source: ts.repeatability(positions) for source, positions in reached.items()}


def _print_repeatability(tables: dict) -> None:
    enc = tables["encoders"]
    cycles = enc["per_cycle_mm"]
    print(
        f"  repeatability over {enc['cycles']} cycles (forward kinematics of the joint "
        "encoders, as the paper), mm:"
    )
    for row in [*enc["points"], {"point": "average", **enc["average"]}]:
        print(
            f"    {row['point']:8s} mean {row['mean']:7.3f}  std {row['std']:7.3f}  "
            f"3-sigma {row['three_sigma']:7.3f}"
        )
    if len(cycles) >= 10:
        print(
            "    mean distance over the first / last 5 cycles: "
            f"{sum(cycles[:5]) / 5:.3f} / {sum(cycles[-5:]) / 5:.3f}"
        )
    else:
        print("    mean distance per cycle: " + ", ".join(f"{c:.3f}" for c in cycles))
    if "end_effector" in tables:
        true = tables["end_effector"]["average"]
        print(
            f"    the twin's end effector: mean {true['mean']:.3f}  std {true['std']:.3f}  "
            f"3-sigma {true['three_sigma']:.3f}"
        )


def _letter_report(result, path, first: int, cfg) -> dict:
    """Path errors of ``fcra run --task letters``, over the text and per letter (mm), from
    the twin's end effector, else from the measured joint angles through the kinematics."""
    ee_from = "twin end effector"
    if result.ee is None:
        result = dataclasses.replace(result, ee=Kinematics(cfg).forward(result.y))
        ee_from = "forward kinematics of y"
    return {**ts.letter_errors(result, path, first), "ee_from": ee_from}


def _run_on(arm, args: argparse.Namespace, data: list, payload: float | None) -> tuple:
    """The closed loop of ``args`` on ``arm`` (connected here); the result and its info: the
    metrics (:func:`fcra_sim.control.metrics.run_metrics`), the DSA's choice, the task's."""
    info: dict = {}
    # task geometry: the twin's own config, else the arm the datasets were recorded on (if
    # they record one: recordings of another arm do not), else the default arm
    sim = arm.simulation()
    cfg = sim.cfg if sim is not None else (data[0].arm_config if data else None) or ArmConfig()

    def make_policy(arm):
        info["policy"] = metrics.MeasuredPolicy(build_policy(arm), metrics.tension_source(arm))
        return info["policy"]

    def build_policy(arm):
        if args.controller not in BUILT_IN:
            return args.factory(plugins.ControllerContext.of(arm, cfg, data, payload, args.seed))
        if args.controller == "ddmpc":
            selector = probe.selector_for(data)
            index, scores = probe.identify(arm, selector, probe.guard_for(data[0]), seed=args.seed)
            info.update(
                selected=index, selected_load_kg=data[index].payload, dsa_scores=scores.tolist()
            )
            print(
                f"DSA probe: selected dataset {index} ({data[index].payload:g} kg); "
                f"||K_j|| = [{', '.join(f'{s:.3f}' for s in scores)}]"
            )
            return selecting_mpc(
                data,
                arm.u_max,
                arm.dt,
                args.models,
                args.samples,
                args.n_ini,
                args.horizon,
                initial_index=index,
            )
        if args.controller == "ddmpc-all":
            return fixed_mpc(data, arm.u_max, arm.dt, args.samples, args.n_ini, args.horizon)
        return pid_policy(args.pid_gains, arm.dt, arm.u_max)

    def make_reference(start):
        info["reference"] = task_reference_of(start)
        return info["reference"]

    def task_reference_of(start):
        if args.task == "letters":
            ref, path, first = ts.letters_reference(cfg, start, args.text)
            info["letters"] = {"path": path, "first": first, "cfg": cfg}
            return ref
        if args.task == "repeatability":
            ref, ends = repeatability_reference(Kinematics(cfg), start, args.cycles, cfg.control_dt)
            info["repeatability"] = {"ends": ends, "cfg": cfg}
            return ref
        return task_reference(args.task, cfg, start, text=args.text)

    make_recorder = recorder_factory(args)
    record = args.rerun is not None or make_recorder is not Recorder
    result = episode(
        arm,
        make_policy,
        make_reference,
        recorder=make_recorder if record else None,
        recording=args.rerun,
        name=f"{args.controller} {args.task}",
        progress=True,
    )
    policy, reference = info.pop("policy"), info.pop("reference")
    tensions = np.array(policy.tensions) if policy.tensions else None
    info["metrics"] = metrics.run_metrics(result, reference, cfg, arm.u_max, tensions)
    return result, info
