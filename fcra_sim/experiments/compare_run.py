"""Running the comparison campaign's cells: one job (one controller on one task and seed, all
payloads) as a worker runs it, and one cell as a record of metrics.

Per cell, every metric of :func:`fcra_sim.control.metrics.run_metrics` (RMSE, MAE, max and
tool-point errors, settling per move, constraint figures, cable events, the step time
percentiles measured around ``Policy.act`` with the thread count), the solver steps that
failed, and a failure: ``diverged`` (the twin's integration blew up, or NaN), ``joint limit``
(a joint within 3 % of its stop), ``no stable gains`` (a PID whose tuning found none that
passes the stability check), ``error: ...`` (anything else the controller raised). A failure
is recorded in the cell, never raised. Load-change cells add the recovery time: seconds from
the change until the joint error (mean over joints, as in the MAE) stays below
:data:`~fcra_sim.experiments.compare_spec.RECOVERY_DEG` for the rest of the dwell (None if it
does not within the dwell's 2 s), and the error's time series.

Every cell is one result file (:func:`write_cell`, :func:`read_cell`:
:func:`fcra_sim.storage.save_result`, atomic and checksummed) with the fingerprint the
campaign (:mod:`fcra_sim.experiments.compare`) gives it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controllers.ddmpc_settings import DEFAULT_SETTINGS, DDMPCSettings
from fcra_sim import storage
from fcra_sim.arm import ArmError, Observation
from fcra_sim.config import ArmConfig
from fcra_sim.control import plugins
from fcra_sim.control.episode import episode
from fcra_sim.control.metrics import MeasuredPolicy, run_metrics, tension_source
from fcra_sim.control.policies import (
    PIDPolicy,
    fixed_mpc,
    load_pid,
    scheduled_pid_policy,
    selecting_mpc,
)
from fcra_sim.control.tasks import task_reference
from fcra_sim.datasets.dataset import Dataset
from fcra_sim.experiments.compare_spec import (
    CHANGE_TIME,
    DWELL,
    RECOVERY_DEG,
    Cell,
    Spec,
    single_name,
)
from fcra_sim.loop import Policy, RunResult
from fcra_sim.reference import Reference
from fcra_sim.twin.sim_arm import SimArm

JOINT_STOP = 0.97
"""Fraction of the joint range that counts as hitting the stop."""


@dataclass(frozen=True)
class Job:
    """The cells one worker runs with one controller built once."""

    controller: str
    cells: tuple[Cell, ...]


@dataclass(frozen=True)
class Shared:
    """What every job reads (sent once per worker)."""

    datasets: tuple[Dataset, ...]
    cfg: ArmConfig
    spec: Spec
    pid_files: dict[str, str]
    cells_dir: str
    fingerprints: dict[str, str]
    plugins: dict[str, plugins.ControllerFactory | str] = field(default_factory=dict)
    """Plug-in name -> its reference (loaded in the worker) or, run in this process only, the
    factory itself."""


# -- controllers ------------------------------------------------------------------------------
def _build_mpc(name: str, shared: Shared) -> Policy:
    """The DDMPC policy ``name`` from the builders of :mod:`fcra_sim.control.policies`."""
    cfg, spec, data = shared.cfg, shared.spec, list(shared.datasets)
    u_max = np.full(cfg.n_motors, cfg.motor_max_velocity)
    common = {
        "samples": spec.samples,
        "n_ini": spec.n_ini,
        "horizon": spec.horizon,
        "settings": DDMPCSettings.paper() if spec.paper else DEFAULT_SETTINGS,
    }
    if name == "ddmpc-online":
        criterion = {} if spec.criterion is None else {"criterion": spec.criterion}
        return selecting_mpc(data, u_max, cfg.control_dt, **common, **criterion)
    if name == "ddmpc-pooled":
        return fixed_mpc(data, u_max, cfg.control_dt, **common)
    (d,) = [d for d in data if single_name(d) == name]
    return fixed_mpc(d, u_max, cfg.control_dt, **common)


FRESH_PER_CELL = ("ddmpc-online",)
"""Controllers built anew for every cell: the online selection's choice and votes are state
that must not carry from one cell into the next (the others keep only solver warm starts)."""


def _pid_policy(name: str, arm: SimArm, shared: Shared) -> Policy:
    path = shared.pid_files[name]
    if name == "pid-scheduled":
        return scheduled_pid_policy(Path(path), arm)
    return PIDPolicy(load_pid(Path(path), arm.dt, arm.u_max), arm.dt)


# -- one cell ---------------------------------------------------------------------------------
class PayloadStepArm(SimArm):
    """The twin whose payload changes to ``new_payload`` (kg) at ``at`` seconds."""

    def __init__(self, cfg: ArmConfig, payload: float, seed: int, at: float, new_payload: float):
        super().__init__(cfg, payload=payload, seed=seed)
        self._at, self._new, self._initial = at, new_payload, payload

    def reset(self, payload=None, seed=None, settle=True) -> Observation:
        obs = super().reset(self._initial if payload is None else payload, seed, settle)
        self._pending = True
        return obs

    def _write(self, u: np.ndarray) -> None:
        if self._pending and self.data.time >= self._at - 0.5 * self.dt:
            self.set_payload(self._new)
            self._pending = False
        super()._write(u)


def recovery_time(result: RunResult, at: float, window: float = DWELL) -> float | None:
    """Seconds after ``at`` until the joint error (mean over joints) stays below
    :data:`RECOVERY_DEG` up to ``at + window``; None when it is above at the window's end."""
    t = result.time - result.time[0]
    inside = (t >= at - 1e-9) & (t < at + window - 1e-9)
    err = joint_error(result)[inside]
    above = np.flatnonzero(err >= RECOVERY_DEG)
    if len(above) == 0:
        return 0.0
    if above[-1] == len(err) - 1:
        return None
    return float(t[inside][above[-1] + 1] - at)


def joint_error(result: RunResult) -> np.ndarray:
    """[T + 1] mean over joints of |y - y_ref|, deg."""
    return np.rad2deg(np.abs(result.y - result.y_ref)).mean(axis=1)


def _metrics(
    result: RunResult, reference: Reference, cfg: ArmConfig, tensions: list[np.ndarray]
) -> dict[str, Any]:
    u_max = np.full(cfg.n_motors, cfg.motor_max_velocity)
    out = run_metrics(result, reference, cfg, u_max, np.array(tensions) if tensions else None)
    if result.choice.max() >= 0:
        picks = result.choice[result.choice >= 0]
        out["choices"] = np.bincount(picks, minlength=0).tolist()
        out["switches"] = int(np.sum(picks[1:] != picks[:-1]))
    if not np.all(np.isfinite(result.y)):
        out["failure"] = "diverged"
    elif np.abs(result.y).max() > JOINT_STOP * cfg.joint_range:
        out["failure"] = "joint limit"
    return out


def _plugin_policy(cell: Cell, arm: SimArm, shared: Shared) -> Policy:
    """The plug-in ``cell.controller`` built on ``arm`` for this cell."""
    ref = shared.plugins[cell.controller]
    factory = plugins.resolve(ref) if isinstance(ref, str) else ref
    ctx = plugins.ControllerContext.of(
        arm, shared.cfg, shared.datasets, payload=cell.payload, seed=cell.seed
    )
    return factory(ctx)


def run_cell(cell: Cell, policy: Policy | None, shared: Shared) -> dict[str, Any]:
    """Metrics of one cell (never raises for what the run does: see the module docstring).

    ``policy``: the built DDMPC, or None for a PID (built here from its gains file) or a
    plug-in (built here from its factory)."""
    cfg = shared.cfg
    record: dict[str, Any] = asdict(cell) | {"key": cell.key, "load": cell.load}
    record["fingerprint"] = shared.fingerprints[cell.controller]
    arm = (
        SimArm(cfg, payload=cell.payload, seed=cell.seed)
        if cell.change_to is None
        else PayloadStepArm(cfg, cell.payload, cell.seed, CHANGE_TIME, cell.change_to)
    )
    started, cpu = time.perf_counter(), time.process_time()
    plugin = cell.controller in shared.plugins
    if policy is None and not plugin and cell.controller not in shared.pid_files:
        return record | {"failure": "no stable gains", "wall_s": 0.0}
    measured: dict[str, Any] = {}

    def make_policy(arm: SimArm) -> Policy:
        if plugin:
            inner = _plugin_policy(cell, arm, shared)
        else:
            inner = _pid_policy(cell.controller, arm, shared) if policy is None else policy
        measured["policy"] = MeasuredPolicy(inner, tension_source(arm))
        return measured["policy"]

    def make_reference(start: np.ndarray) -> Reference:
        measured["reference"] = task_reference(cell.task, cfg, start)
        return measured["reference"]

    try:
        result = episode(arm, make_policy, make_reference)
    except ArmError as err:
        record |= {"failure": "diverged", "message": str(err)}
    except Exception as err:  # a controller's own error is a result of the cell
        stage = "build" if "policy" not in measured else type(err).__name__
        record |= {"failure": f"error: {stage}", "message": f"{type(err).__name__}: {err}"}
    else:
        record |= _metrics(result, measured["reference"], cfg, measured["policy"].tensions)
        if cell.change_to is not None:
            record["recovery_s"] = recovery_time(result, CHANGE_TIME)
            record["error_series_deg"] = np.round(joint_error(result), 4).tolist()
            record["dt"] = cfg.control_dt
    record.setdefault("failure", None)
    record["wall_s"] = time.perf_counter() - started
    record["cpu_s"] = time.process_time() - cpu
    return record


def read_cell(path: Path) -> dict[str, Any] | None:
    """The record of the cell file ``path`` (its ``fingerprint`` included), or None when
    there is none to trust: missing, partial, corrupt (:func:`fcra_sim.storage.load_result`)."""
    stored = storage.load_result(path)
    if stored is None or not isinstance(stored.value, dict):
        return None
    return stored.value | {"fingerprint": stored.fingerprint}


def write_cell(path: Path, record: dict[str, Any]) -> None:
    """Store a cell's record (with its ``fingerprint``) at ``path``, atomically."""
    storage.save_result(path, record, record["fingerprint"])


def run_job(job: Job, shared: Shared, progress: Callable[[int], None] | None = None) -> list:
    """Build ``job.controller`` (once, or per cell for :data:`FRESH_PER_CELL`), run its cells,
    write each cell file as it finishes."""
    policy: Policy | None = None
    build_error: str | None = None
    records = []
    builtin_mpc = not job.controller.startswith("pid-") and job.controller not in shared.plugins
    for cell in job.cells:
        if builtin_mpc and (policy is None or job.controller in FRESH_PER_CELL):
            try:
                policy = _build_mpc(job.controller, shared)
            except Exception as err:
                build_error = f"{type(err).__name__}: {err}"
        if build_error is None:
            record = run_cell(cell, policy, shared)
        else:
            record = asdict(cell) | {
                "key": cell.key,
                "load": cell.load,
                "fingerprint": shared.fingerprints[cell.controller],
                "failure": "error: build",
                "message": build_error,
            }
        write_cell(Path(shared.cells_dir) / f"{cell.key}.json", record)
        records.append(record)
        if progress is not None:
            progress(1)
    return records
