"""Transfer: how well the twin predicts the closed loop on the arm it is a twin of.

The same controllers run the same tasks at the same payloads and noise seeds on every *side*:
``arm`` (the arm itself, ``--arm MODULE:FACTORY`` or any :class:`~fcra_sim.arm.Arm` factory:
what is measured), ``twin`` (the twin of an arm file, e.g. calibrated by ``fcra calibrate``:
what is predicted) and, for comparison, ``default`` (the default twin, ``ArmConfig()``). The
controllers are the ones a user has after collecting on the arm:

* ``ddmpc``: DDMPC with online data selection
  (:func:`~fcra_sim.control.policies.selecting_mpc`) built, on every side, from the *arm's*
  recordings, starting on the dataset nearest the payload (known on every side here);
* ``pid``: the PID of a gains file, tuned on the calibrated twin (``fcra tune-pid
  --arm-config``).

A run's numbers are its mean absolute and RMS joint error against the reference, deg
(:func:`run_metrics`). A run *fails* when the arm refuses a command or diverges, the
controller raises, or a joint comes within 3 % of its stop. A *cell* is one controller, task
and payload over the seeds; its figure is the median over the seeds. A cell is *stable* when
no seed fails on either side; a seed that fails on one side and not on the other makes the
cell a *failed prediction*. On a stable cell the prediction holds when
``|predicted - measured| <= max(REL_TOL measured, ABS_TOL_DEG)`` (:func:`within`). The
ranking of the controllers (by the cell figure) holds when it is the same on the arm and on
the twin at every task and payload.
"""

from __future__ import annotations

import copy
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.pid import PID
from fcra_sim.arm import Arm, ArmError
from fcra_sim.config import ArmConfig
from fcra_sim.control.episode import episode
from fcra_sim.control.policies import PIDPolicy, nearest, selecting_mpc
from fcra_sim.control.tasks import task_reference
from fcra_sim.datasets.dataset import Dataset
from fcra_sim.experiments.pid_tuning import JOINT_STOP
from fcra_sim.hardware.arms import make_factory_arm
from fcra_sim.loop import Policy, RunResult
from fcra_sim.parallel import Backend, run_jobs
from fcra_sim.twin.sim_arm import SimArm

CONTROLLERS = ("ddmpc", "pid")
"""Controllers :func:`transfer` runs (module docstring)."""
REL_TOL = 0.20
ABS_TOL_DEG = 0.02
"""A prediction holds within ``max(REL_TOL measured, ABS_TOL_DEG)`` deg of the measurement."""
MEASURED = "arm"
PREDICTED = "twin"
BASELINE = "default"


@dataclass(frozen=True)
class Side:
    """Where a run happens: an arm factory (``arm``: ``MODULE:FACTORY``) or a twin
    (``cfg``: its ``ArmConfig.to_dict()``)."""

    name: str
    arm: str | None = None
    cfg: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if (self.arm is None) == (self.cfg is None):
            raise ValueError(f"Side {self.name!r}: give an arm factory or a twin config, not both")

    def make(self, payload: float, seed: int) -> Arm:
        """The side's arm at ``payload`` kg with noise seed ``seed``, unconnected."""
        if self.arm is not None:
            return make_factory_arm(self.arm, payload, seed)
        return SimArm(ArmConfig.from_dict(self.cfg), payload=payload, seed=seed)


@dataclass(frozen=True)
class Job:
    """One run: ``controller`` on ``task`` at ``payload`` kg with noise ``seed`` on ``side``."""

    side: Side
    controller: str
    task: str
    payload: float
    seed: int


@dataclass(frozen=True)
class Shared:
    """What every run needs: the arm's recordings (the DDMPC's data), the PID, the geometry
    of the tasks (an ``ArmConfig``: the arm's nominal kinematics) and the DDMPC's settings."""

    datasets: tuple[Dataset, ...]
    pid: PID | None
    geometry: ArmConfig
    samples: int | None = None
    n_ini: int = 2
    horizon: int = 6


def run_metrics(result: RunResult, cfg: ArmConfig) -> dict[str, Any]:
    """``mae_deg`` and ``rmse_deg`` (joint error against the reference over steps and joints),
    ``max_error_deg``, ``failed_solves``, and ``failure`` (None, "diverged" or "joint limit")."""
    if not np.all(np.isfinite(result.y)):
        return {"mae_deg": None, "rmse_deg": None, "failure": "diverged"}
    err = np.rad2deg(result.y - result.y_ref)
    m = result.metrics()
    failure = "joint limit" if np.abs(result.y).max() > JOINT_STOP * cfg.joint_range else None
    return {
        "mae_deg": m["mae_deg"],
        "rmse_deg": float(np.sqrt(np.mean(err**2))),
        "max_error_deg": m["max_error_deg"],
        "failed_solves": m["failed_solves"],
        "failure": failure,
    }


def _policy(job: Job, arm: Arm, shared: Shared) -> Policy:
    if job.controller == "ddmpc":
        data = list(shared.datasets)
        return selecting_mpc(
            data, arm.u_max, arm.dt, None, shared.samples, shared.n_ini, shared.horizon,
            initial_index=nearest(data, job.payload),
        )  # fmt: skip
    if job.controller == "pid":
        if shared.pid is None:
            raise ValueError("transfer: the pid controller needs a gains file")
        return PIDPolicy(copy.deepcopy(shared.pid), arm.dt)
    raise ValueError(f"transfer: unknown controller {job.controller!r}; expected {CONTROLLERS}")


def run_job(job: Job, shared: Shared) -> dict[str, Any]:
    """The numbers of one run (:func:`run_metrics`); what the run does is its result, never
    an exception (a refused command or a controller's error is its ``failure``)."""
    record: dict[str, Any] = {
        "side": job.side.name,
        "controller": job.controller,
        "task": job.task,
        "payload": job.payload,
        "seed": job.seed,
    }
    geometry = shared.geometry
    try:
        result = episode(
            job.side.make(job.payload, job.seed),
            lambda arm: _policy(job, arm, shared),
            lambda start: task_reference(job.task, geometry, start),
        )
    except ArmError as err:
        return record | {"mae_deg": None, "rmse_deg": None, "failure": "diverged",
                         "message": str(err)}  # fmt: skip
    except Exception as err:  # a controller's own error is a result of the run
        failure = f"error: {type(err).__name__}"
        return record | {"mae_deg": None, "rmse_deg": None, "failure": failure,
                         "message": str(err)}  # fmt: skip
    return record | run_metrics(result, geometry)


def within(predicted: float, measured: float) -> bool:
    """Whether a prediction (deg) holds: within ``max(REL_TOL measured, ABS_TOL_DEG)``."""
    return abs(predicted - measured) <= max(REL_TOL * abs(measured), ABS_TOL_DEG)


@dataclass
class TransferResult:
    """Every run and the summary (:func:`summarize`), JSON-ready."""

    runs: list[dict[str, Any]]
    summary: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"summary": self.summary, "runs": self.runs}


def transfer(
    arm: str,
    twin: ArmConfig,
    datasets: Sequence[Dataset],
    pid: PID | None,
    *,
    tasks: Sequence[str] = ("five", "es-ee"),
    payloads: Sequence[float] = (0.0, 1.5),
    seeds: Sequence[int] = (0, 1, 2),
    controllers: Sequence[str] = CONTROLLERS,
    baseline: ArmConfig | None = None,
    samples: int | None = None,
    backend: Backend = "process",
    address: str | None = None,
    workers: int | None = None,
    progress: Callable[[Any], None] | None = None,
) -> TransferResult:
    """Run ``controllers`` x ``tasks`` x ``payloads`` x ``seeds`` on the arm, the twin and
    (unless None) the baseline twin, in parallel (:func:`fcra_sim.parallel.run_jobs`).

    Args:
        arm: the arm's factory, ``MODULE:FACTORY`` (:mod:`fcra_sim.hardware.arms`).
        twin: the twin that predicts it (e.g. the calibrated arm file).
        datasets: the arm's recordings, the DDMPC's data on every side.
        pid: the PID of ``pid`` runs (tuned on ``twin``), or None without ``pid``.
        baseline: a second twin predicting it too (the default twin), or None.
        samples: the first ``samples`` of each dataset the DDMPC uses (all when None).
        backend, address, workers: as :func:`fcra_sim.parallel.run_jobs`.
        progress: called with 1 after each run.

    Raises:
        ValueError: no datasets for ``ddmpc``, no PID for ``pid``, or an unknown controller.
    """
    unknown = sorted(set(controllers) - set(CONTROLLERS))
    if unknown:
        raise ValueError(f"transfer: unknown controllers {unknown}; expected {CONTROLLERS}")
    if "ddmpc" in controllers and not datasets:
        raise ValueError("transfer: ddmpc needs the arm's recordings (none given)")
    if "pid" in controllers and pid is None:
        raise ValueError("transfer: pid needs a gains file (from `fcra tune-pid --arm-config`)")
    make_factory_arm(arm).disconnect()  # a bad factory fails here, once, not in every run
    sides = [Side(MEASURED, arm=arm), Side(PREDICTED, cfg=twin.to_dict())]
    if baseline is not None:
        sides.append(Side(BASELINE, cfg=baseline.to_dict()))
    jobs = [
        Job(side, c, t, float(p), int(s))
        for side, c, t, p, s in itertools.product(sides, controllers, tasks, payloads, seeds)
    ]
    shared = Shared(tuple(datasets), pid, twin, samples)
    runs = []
    for _, record in run_jobs(run_job, jobs, backend=backend, address=address, workers=workers,
                              shared=shared):  # fmt: skip
        runs.append(record)
        if progress is not None:
            progress(1)
    key = [(r["side"], r["controller"], r["task"], r["payload"], r["seed"]) for r in runs]
    runs = [r for _, r in sorted(zip(key, runs, strict=True), key=lambda kr: kr[0])]
    return TransferResult(runs, summarize(runs, [s.name for s in sides]))


def _median(values: list[float]) -> float:
    return float(np.median(values))


def summarize(runs: Sequence[dict[str, Any]], sides: Sequence[str]) -> dict[str, Any]:
    """Cells (controller, task, payload) with every side's median MAE and RMSE over the seeds,
    the predictions against the measurement, the ranking per task and payload (module
    docstring)."""
    by: dict[tuple, dict[str, dict[int, dict]]] = {}
    for r in runs:
        cell = by.setdefault((r["controller"], r["task"], r["payload"]), {})
        cell.setdefault(r["side"], {})[r["seed"]] = r
    predictors = [s for s in sides if s != MEASURED]
    cells = []
    for (controller, task, payload), got in sorted(by.items()):
        seeds = sorted(got[MEASURED])
        row: dict[str, Any] = {"controller": controller, "task": task, "payload": payload,
                               "seeds": seeds}  # fmt: skip
        failed = {s: [k for k in seeds if got[s][k]["failure"] is not None] for s in sides}
        row["failed_seeds"] = failed
        for s in sides:
            ok = [got[s][k] for k in seeds if got[s][k]["failure"] is None]
            row[s] = {
                "mae_deg": _median([o["mae_deg"] for o in ok]) if ok else None,
                "rmse_deg": _median([o["rmse_deg"] for o in ok]) if ok else None,
            }
        for s in predictors:
            stable = not failed[MEASURED] and not failed[s]
            mismatch = failed[MEASURED] != failed[s]
            entry: dict[str, Any] = {"stable": stable, "failed_prediction": mismatch}
            if stable:
                for metric in ("mae_deg", "rmse_deg"):
                    p, m = row[s][metric], row[MEASURED][metric]
                    entry[f"{metric}_error"] = p - m
                    entry[f"{metric}_relative_error"] = (p - m) / m if m else math.inf
                    entry[f"{metric}_within"] = within(p, m)
            row[f"{s}_prediction"] = entry
        cells.append(row)
    return {
        "tolerance": {"relative": REL_TOL, "absolute_deg": ABS_TOL_DEG},
        "cells": cells,
        "predictors": {s: _predictor_summary(cells, s) for s in predictors},
        "ranking": _ranking(cells, sides),
    }


def _predictor_summary(cells: list[dict[str, Any]], side: str) -> dict[str, Any]:
    entries = [c[f"{side}_prediction"] for c in cells]
    stable = [e for e in entries if e["stable"]]
    rel = [abs(e["mae_deg_relative_error"]) for e in stable]
    return {
        "cells": len(entries),
        "stable_cells": len(stable),
        "failed_predictions": sum(e["failed_prediction"] for e in entries),
        "mae_within": sum(e["mae_deg_within"] for e in stable),
        "rmse_within": sum(e["rmse_deg_within"] for e in stable),
        "all_mae_within": bool(stable) and all(e["mae_deg_within"] for e in stable)
        and not any(e["failed_prediction"] for e in entries),
        "mean_abs_relative_mae_error": float(np.mean(rel)) if rel else None,
        "median_abs_relative_mae_error": float(np.median(rel)) if rel else None,
        "mean_abs_mae_error_deg": float(np.mean([abs(e["mae_deg_error"]) for e in stable]))
        if stable else None,
    }  # fmt: skip


def _ranking(cells: list[dict[str, Any]], sides: Sequence[str]) -> dict[str, Any]:
    """Controllers ordered by the cell figure (median MAE; a failed cell last) per task and
    payload on every side, and whether each predictor's order is the arm's everywhere."""
    groups: dict[tuple, list[dict]] = {}
    for c in cells:
        groups.setdefault((c["task"], c["payload"]), []).append(c)
    rows, holds = [], {s: True for s in sides if s != MEASURED}
    for (task, payload), group in sorted(groups.items()):
        order = {}
        for s in sides:

            def figure(c: dict, s: str = s) -> float:
                value = c[s]["mae_deg"]
                return math.inf if value is None or c["failed_seeds"][s] else value

            order[s] = [c["controller"] for c in sorted(group, key=figure)]
        for s in holds:
            holds[s] = holds[s] and order[s] == order[MEASURED]
        rows.append({"task": task, "payload": payload, "order": order})
    return {"groups": rows, "holds": holds}


def markdown(summary: dict[str, Any]) -> str:
    """The cells as a markdown table: measured and predicted median MAE (deg), the relative
    error of each prediction, whether it holds; then the ranking and each predictor's totals."""
    cells = summary["cells"]
    predictors = list(summary["predictors"])
    head = ["controller", "task", "kg", "arm MAE", "arm RMSE"]
    for s in predictors:
        head += [f"{s} MAE", f"{s} err", f"{s} ok"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def deg(v: float | None) -> str:
        return "failed" if v is None else f"{v:.4f}"

    for c in cells:
        row = [c["controller"], c["task"], f"{c['payload']:g}", deg(c[MEASURED]["mae_deg"]),
               deg(c[MEASURED]["rmse_deg"])]  # fmt: skip
        for s in predictors:
            e = c[f"{s}_prediction"]
            if e["stable"]:
                ok = "yes" if e["mae_deg_within"] else "no"
                err = f"{100 * e['mae_deg_relative_error']:+.1f} %"
            else:
                ok = "FAILED PREDICTION" if e["failed_prediction"] else "both fail"
                err = "-"
            row += [deg(c[s]["mae_deg"]), err, ok]
        lines.append("| " + " | ".join(row) + " |")
    tol = summary["tolerance"]
    lines += [
        "",
        f"A prediction holds within max({100 * tol['relative']:.0f} %, {tol['absolute_deg']} "
        "deg) of the measured median MAE over the seeds.",
        "",
    ]
    for s, p in summary["predictors"].items():
        mean = p["mean_abs_relative_mae_error"]
        lines.append(
            f"- {s}: {p['mae_within']} of {p['stable_cells']} stable cells within, "
            f"{p['failed_predictions']} failed predictions, mean |relative MAE error| "
            + ("-" if mean is None else f"{100 * mean:.1f} %")
            + f"; ranking {'holds' if summary['ranking']['holds'][s] else 'DOES NOT hold'}"
        )
    return "\n".join(lines) + "\n"
