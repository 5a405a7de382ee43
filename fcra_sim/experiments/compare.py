"""The comparison campaign: DDMPC and PID over the whole payload range, on the twin.

A grid of *cells*: every controller on every (task, payload, seed), plus mid-task load changes
(a pick-up 0 -> 2 kg and a drop 2 -> 0 kg halfway through "five", at the start of its third
dwell, t = 10 s). The controllers (:data:`CONTROLLERS` and one per dataset):

* ``ddmpc-online``: DDMPC with the data selection running online during the task
  (:func:`fcra_sim.control.policies.selecting_mpc`);
* ``ddmpc-<kg>``: DDMPC on each single dataset; their best per payload is the *oracle* the
  online selection is measured against;
* ``ddmpc-pooled``: DDMPC on all datasets pooled into one predictor;
* ``pid-nominal``: PID tuned at the nominal load; ``pid-range``: tuned for the worst case over
  the range; ``pid-scheduled``: gains tuned at several loads, interpolated on the known
  payload (all from :mod:`fcra_sim.experiments.pid_tuning`, each validated for stability);
* plug-ins: any controller factory (:mod:`fcra_sim.control.plugins`), named in
  ``Spec.controllers`` by its reference (``module:factory``, ``file.py:factory``, an entry
  point) or given to :func:`compare` as ``controllers={"name": factory}``; built anew for
  every cell with the cell's :class:`~fcra_sim.control.plugins.ControllerContext`.

A task is a standard task, a shape or a trajectory file (:func:`fcra_sim.control.tasks.
task_reference`). Per cell, every metric of :func:`fcra_sim.control.metrics.run_metrics`
(RMSE, MAE, max and tool-point errors, settling per move, constraint figures, cable events,
the step time percentiles measured around ``Policy.act`` with the thread count), the solver
steps that failed, and a failure: ``diverged`` (the twin's integration blew up, or NaN), ``joint
limit`` (a joint within 3 % of its stop), ``no stable gains`` (a PID whose tuning found
none that passes the stability check), ``error: ...`` (anything else the controller raised).
A failure is recorded in the cell, never raised. Load-change cells add the recovery time:
seconds from the change until the joint error (mean over joints, as in the MAE) stays below
:data:`RECOVERY_DEG` for the rest of the dwell (None if it does not within the dwell's 2 s),
and the error's time series.

Resumable: every cell is one result file under ``out/cells``
(:func:`fcra_sim.storage.save_result`: atomic, checksummed) with a fingerprint of what it
depends on: the data, the settings, the PID gains, and the code (:func:`code_fingerprint`:
the first-party sources this module imports, transitively, the twin's MJCF files and the
versions of the libraries, derived by :func:`fcra_sim.provenance.fingerprint`). A rerun reuses
the cells whose fingerprint matches and runs the rest; a missing, partial or corrupt file is
run again. The jobs (one controller
on one task and seed, all payloads: the controller is built once per job) go through
:func:`fcra_sim.parallel.run_jobs` (all cores, or a Ray cluster).
"""

from __future__ import annotations

import hashlib
import json
import re
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from importlib.machinery import ModuleSpec
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from controllers.ddmpc_settings import DEFAULT_SETTINGS, DDMPCSettings
from fcra_sim import provenance, storage
from fcra_sim.arm import ArmError, Observation
from fcra_sim.config import ArmConfig
from fcra_sim.control import plugins
from fcra_sim.control.episode import episode
from fcra_sim.control.metrics import MeasuredPolicy, run_metrics, tension_source
from fcra_sim.control.policies import (
    PIDPolicy,
    load_pid,
    nearest,
    pooled_mpc,
    scheduled_pid_policy,
    selecting_mpc,
    single_mpc,
)
from fcra_sim.control.tasks import check_task, task_file, task_reference
from fcra_sim.datasets.dataset import Dataset
from fcra_sim.experiments import pid_tuning
from fcra_sim.loop import Policy, RunResult
from fcra_sim.parallel import map_jobs, run_jobs
from fcra_sim.reference import Reference
from fcra_sim.twin.model import ARM_XML, SCENE_XML
from fcra_sim.twin.sim_arm import SimArm

MPC_CONTROLLERS = ("ddmpc-online", "ddmpc-pooled")
PID_CONTROLLERS = ("pid-nominal", "pid-range", "pid-scheduled")
CONTROLLERS = MPC_CONTROLLERS + PID_CONTROLLERS
"""The named controllers; ``ddmpc-<kg>`` (one per dataset, e.g. ``ddmpc-0.5kg``) join them."""
GRID_PAYLOADS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5)
"""The dataset loads 0..2.5 kg and the held-out ones between them, kg."""
HELD_OUT = (0.25, 0.75, 1.25, 1.75, 2.25)
LOAD_CHANGES = ((0.0, 2.0), (2.0, 0.0))
"""(before, after) payloads of the mid-task load changes, kg: a pick-up and a drop."""
CHANGE_TASK = "five"
CHANGE_TIME = 10.0
"""When the load changes, s: the end of the third move of "five" (its dwell lasts 2 s)."""
DWELL = 2.0
RECOVERY_DEG = 0.5
JOINT_STOP = 0.97
"""Fraction of the joint range that counts as hitting the stop."""


@dataclass(frozen=True)
class Spec:
    """What the campaign runs (every field is in the fingerprint of the cells it affects).

    Attributes:
        payloads: payloads of the grid, kg.
        seeds: sensor-noise seeds (one run per seed and cell).
        tasks: tasks of :func:`fcra_sim.control.tasks.task_reference`: standard ones, shapes
            (``circle:radius=40``) or trajectory files (whose content enters the fingerprint).
        load_changes: (before, after) payloads, kg, of load changes on :data:`CHANGE_TASK`.
        controllers: controller names (:data:`CONTROLLERS`, ``ddmpc-<kg>``, or
            ``ddmpc-single`` for one per dataset) and plug-in references
            (:func:`fcra_sim.control.plugins.resolve`).
        samples: samples per dataset the controllers use (None: all).
        n_ini, horizon: DDMPC past window and horizon.
        paper: the paper's DDMPC (:meth:`controllers.DDMPCSettings.paper`: eq. 12, its weights,
            its feed-forward) instead of the builders' default.
        criterion: the online selection's criterion (None: the builder's default).
        nominal_payload: the load the nominal PID is tuned at, kg.
        range_payloads: the loads the range PID takes its worst case over, kg.
        schedule_loads: the loads the scheduled PID is tuned at, kg.
        pid_evaluations: candidates per PID tuning (12: the coarse grid alone).
        tuning_seeds: noise seeds of the tuning runs (kept apart from ``seeds``).
    """

    payloads: tuple[float, ...] = GRID_PAYLOADS
    seeds: tuple[int, ...] = (0, 1, 2)
    tasks: tuple[str, ...] = ("es-ee", "five", "letters")
    load_changes: tuple[tuple[float, float], ...] = LOAD_CHANGES
    controllers: tuple[str, ...] = ("ddmpc-online", "ddmpc-single", "ddmpc-pooled")
    controllers_pid: tuple[str, ...] = PID_CONTROLLERS
    samples: int | None = None
    n_ini: int = 2
    horizon: int = 6
    paper: bool = False
    criterion: str | None = None
    nominal_payload: float = 1.0
    range_payloads: tuple[float, ...] = (0.0, 1.25, 2.5)
    schedule_loads: tuple[float, ...] = (0.0, 1.25, 2.5)
    pid_evaluations: int = 30
    tuning_seeds: tuple[int, ...] = (100,)

    @classmethod
    def quick(cls) -> Spec:
        """A few minutes on 2 cores: three payloads (one held out), one seed, "five", both
        load changes, every controller; PID tuning on its coarse grid only."""
        return cls(payloads=(0.0, 1.25, 2.5), seeds=(0,), tasks=("five",), pid_evaluations=12)


@dataclass(frozen=True)
class Cell:
    """One run: ``controller`` on ``task`` at ``payload`` (or a load change) with ``seed``."""

    controller: str
    task: str
    payload: float
    seed: int
    change_to: float | None = None

    @property
    def load(self) -> str:
        """The load label: ``1.25`` or ``0->2`` (kg)."""
        if self.change_to is None:
            return f"{self.payload:g}"
        return f"{self.payload:g}->{self.change_to:g}"

    @property
    def key(self) -> str:
        """The cell's file name stem (characters other than letters, digits, ``._=-`` of a
        plug-in reference or a task file's path become ``-``)."""
        load = self.load.replace("->", "-to-")
        controller, task = (_safe(x) for x in (self.controller, self.task))
        return f"{controller}__{task}__{load}kg__s{self.seed}"


def _safe(name: str) -> str:
    return re.sub(r"[^\w.=-]+", "-", name).strip("-")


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
def single_name(d: Dataset) -> str:
    """Name of the DDMPC on dataset ``d`` alone, e.g. ``ddmpc-0.5kg``."""
    return f"ddmpc-{d.payload:g}kg"


def controller_names(
    spec: Spec, datasets: Sequence[Dataset], extra: Sequence[str] = ()
) -> tuple[str, ...]:
    """The spec's controllers with ``ddmpc-single`` expanded to one per dataset, then the
    ``extra`` names (plug-ins given as factories); plug-in references are kept as given.

    Raises:
        ValueError: a name that is neither built in nor a plug-in reference.
    """
    names: list[str] = []
    singles = [single_name(d) for d in datasets]
    for name in (*spec.controllers, *spec.controllers_pid):
        if name == "ddmpc-single":
            names += singles
        elif name in CONTROLLERS or name in singles or plugins.is_reference(name):
            names.append(name)
        else:
            raise ValueError(
                f"unknown controller {name!r}; choose from {CONTROLLERS}, ddmpc-single, "
                f"{singles}, or a plug-in module:factory / file.py:factory / entry point"
            )
    return tuple(dict.fromkeys([*names, *extra]))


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
        return pooled_mpc(data, u_max, cfg.control_dt, **common)
    (d,) = [d for d in data if single_name(d) == name]
    return single_mpc(d, u_max, cfg.control_dt, **common)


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


# -- the campaign -----------------------------------------------------------------------------
def cells_of(spec: Spec, names: Sequence[str]) -> list[Cell]:
    """Every cell of the spec, for the controller ``names``."""
    cells = [
        Cell(name, task, float(p), int(s))
        for name in names
        for task in spec.tasks
        for s in spec.seeds
        for p in spec.payloads
    ]
    cells += [
        Cell(name, CHANGE_TASK, float(a), int(s), float(b))
        for name in names
        for s in spec.seeds
        for a, b in spec.load_changes
    ]
    return cells


def _digest(obj: Any) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


CODE = (__name__,)
"""The modules whose first-party import closure a cell's result depends on: this module
imports all a cell runs (the twin, the controllers, the loop, the tasks, the PID tuning)."""

MODEL_FILES = (ARM_XML, SCENE_XML)
"""The twin's MJCF templates, read at run time (not imported, so named here)."""


def code_fingerprint(modules: Sequence[str] = CODE) -> str:
    """Digest of the code ``modules`` run (:func:`fcra_sim.provenance.fingerprint`: every
    first-party module they import, transitively, the versions of mujoco, numpy, scipy, osqp,
    numba and the other libraries imported, and :data:`MODEL_FILES`), so a cell made before
    a change to any of them, or before a library upgrade, is run again on resuming."""
    return provenance.fingerprint(modules, files=MODEL_FILES).digest


def data_fingerprint(datasets: Sequence[Dataset]) -> str:
    """Digest of the datasets' arrays (payload, shapes and contents)."""
    h = hashlib.sha1()
    for d in datasets:
        h.update(f"{d.payload}:{d.u.shape}".encode())
        for a in (d.u, d.y, d.motor_angles):
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


@dataclass
class Campaign:
    """The results: every cell record, the settings and where the files are."""

    spec: Spec
    controllers: tuple[str, ...]
    records: list[dict]
    pid: dict[str, Any]
    out: Path
    timing: dict[str, float] = field(default_factory=dict)


def tune_pids(
    spec: Spec,
    datasets: Sequence[Dataset],
    cfg: ArmConfig,
    out: Path,
    names: Sequence[str],
    mapper,
    tune: bool = True,
) -> dict[str, Any]:
    """Tune the PID variants of ``names`` into ``out`` (reused when their file exists with
    the same settings; with ``tune`` False only reused).

    Returns:
        name -> {"file": path or None, "error": message or None}; each tuning's outcome
        is a result file ``<name>.tuning.json`` (:func:`fcra_sim.storage.save_result`, the
        gains file's digest inside) fingerprinted with the settings, data and code.
    """
    nominal = datasets[nearest(list(datasets), spec.nominal_payload)]
    M = pid_tuning.identify_joint_to_motor_map(nominal.y, nominal.motor_angles)
    common = {
        "cfg": cfg,
        "max_evaluations": spec.pid_evaluations,
        "seeds": spec.tuning_seeds,
        "mapper": mapper,
        "joint_to_motor": M,
    }
    recipes = {
        "pid-nominal": lambda: pid_tuning.tune_pid(
            nominal, payloads=(spec.nominal_payload,), **common
        ),
        "pid-range": lambda: pid_tuning.tune_pid(nominal, payloads=spec.range_payloads, **common),
        "pid-scheduled": lambda: pid_tuning.tune_schedule(
            list(datasets), spec.schedule_loads, **common
        ),
    }
    settings = _digest(
        [asdict(spec)[k] for k in _PID_FIELDS]
        + [data_fingerprint([nominal]), code_fingerprint(), cfg.to_dict()]
    )
    result: dict[str, Any] = {}
    for name in names:
        if name not in recipes:
            continue
        path, record = out / f"{name}.json", out / f"{name}.tuning.json"
        done = storage.fresh_result(record, settings)
        if done is not None and (done["error"] is not None or _sha256(path) == done["gains"]):
            # a tuning that found no stable gains is a result too
            result[name] = {"file": None if done["error"] else str(path), "error": done["error"]}
            continue
        if not tune:
            result[name] = {"file": None, "error": "not tuned"}
            continue
        path.unlink(missing_ok=True)
        try:
            recipes[name]().save(path)
            result[name] = {"file": str(path), "error": None}
        except pid_tuning.TuningError as err:
            result[name] = {"file": None, "error": str(err)}
        gains = _sha256(path) if result[name]["file"] else None
        storage.save_result(record, {"gains": gains, "error": result[name]["error"]}, settings)
    return result


def _sha256(path: Path) -> str | None:
    """SHA-256 of a file's bytes, None if it does not exist."""
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except FileNotFoundError:
        return None


_PID_FIELDS = (
    "nominal_payload",
    "range_payloads",
    "schedule_loads",
    "pid_evaluations",
    "tuning_seeds",
)
_MPC_FIELDS = ("samples", "n_ini", "horizon", "paper", "criterion")


def compare(
    spec: Spec,
    datasets: Sequence[Dataset],
    out: Path,
    cfg: ArmConfig | None = None,
    backend: dict[str, Any] | None = None,
    progress: bool = True,
    run_cells: bool = True,
    controllers: Mapping[str, plugins.ControllerFactory | str] | None = None,
) -> Campaign:
    """Run (or resume) the campaign of ``spec`` into ``out``; see the module docstring.

    Args:
        spec: what to run.
        datasets: the stored datasets (one per load), sorted by payload.
        out: output folder (``cells/``, ``pid/``;
            :func:`fcra_sim.experiments.compare_report.write_outputs` adds the reports).
        cfg: the twin; ``ArmConfig()`` when None.
        backend: :func:`fcra_sim.parallel.run_jobs` keywords (backend, address, workers).
        progress: a tqdm bar over the cells.
        run_cells: False tunes and runs nothing: the campaign of the cells already on disk,
            e.g. to report a campaign cut short, *whatever their fingerprint* (the report
            counts those made with other code or settings: ``timing["cells_stale"]``); cells
            on disk of controllers the spec does not name (e.g. plug-ins) join it, those of
            a plug-in that cannot be loaded here counted in ``timing["cells_unverified"]``.
        controllers: more controllers, name -> factory ``factory(ctx) -> Policy``
            (:mod:`fcra_sim.control.plugins`) or a reference to one. A factory importable by
            its module and name runs on ``backend``; others (a lambda, a closure, one defined
            in the ``__main__`` script) run in this process.

    Raises:
        ValueError: no datasets, an unknown controller or task, or a plug-in that cannot be
            loaded (:class:`~fcra_sim.control.plugins.PluginError`).
    """
    if not datasets:
        raise ValueError("compare: no datasets")
    if run_cells:
        for task in spec.tasks:
            check_task(task, 2 * (cfg or ArmConfig()).n_segments)
    cfg = cfg or ArmConfig()
    backend = backend or {}
    out = Path(out)
    given = dict(controllers or {})
    names = controller_names(spec, datasets, tuple(given))
    cells_dir = out / "cells"
    on_disk = () if run_cells else tuple(_controllers_on_disk(spec, names, cells_dir))
    names = (*names, *on_disk)
    factories = _plugin_factories(names, {**dict.fromkeys(on_disk, ""), **given}, run_cells)
    cells = cells_of(spec, names)
    data_id = data_fingerprint(datasets)
    done: dict[str, dict] = {}
    timing: dict[str, float] = {
        "cells_s": 0.0,
        "cells_run": 0,
        "cells_expected": len(cells),
        "cells_stale": 0,
        "cells_unverified": 0,
    }
    bar = tqdm(total=len(cells), disable=not progress, desc="compare", unit="cell")

    def phase(
        group: list[str],
        fingerprints: dict[str, str | None],
        pid_files: dict[str, str],
        plugin_refs: Mapping[str, plugins.ControllerFactory | str] | None = None,
        in_process: bool = False,
    ):
        """Run (or reuse) the cells of the controllers ``group`` (plug-ins: ``plugin_refs``;
        ``in_process``: here, not on the backend)."""
        mine = [c for c in cells if c.controller in group]
        for cell in mine:
            path = cells_dir / f"{cell.key}.json"
            record = read_cell(path)
            if record is None:
                continue
            expected = fingerprints[cell.controller]
            fresh = record.get("fingerprint") == expected
            if fresh or not run_cells:
                done[cell.key] = record
                timing["cells_stale"] += not fresh and expected is not None
                timing["cells_unverified"] += expected is None
                bar.update(1)
        todo = [c for c in mine if c.key not in done] if run_cells else []
        groups: dict[tuple, list[Cell]] = {}
        for c in todo:
            groups.setdefault((c.controller, c.task, c.seed, c.change_to is None), []).append(c)
        jobs = [Job(k[0], tuple(v)) for k, v in groups.items()]
        # Seed by seed, so a campaign cut short has every controller on the same cells;
        # within a seed the long task first, so the pool's last jobs are short.
        jobs.sort(key=lambda j: (j.cells[0].seed, j.cells[0].change_to is not None,
                                 j.cells[0].task != "letters"))  # fmt: skip
        shared = Shared(
            tuple(datasets), cfg, spec, pid_files, str(cells_dir), fingerprints,
            dict(plugin_refs or {}),
        )  # fmt: skip
        where = {"workers": 1} if in_process else backend
        start = time.perf_counter()
        for _, records in run_jobs(run_job, jobs, shared=shared, progress=bar.update, **where):
            for r in records:
                done[r["key"]] = r
        timing["cells_s"] += time.perf_counter() - start
        timing["cells_run"] += len(todo)

    with _workers_skip_main_script():
        mpc_names = [n for n in names if not n.startswith("pid-") and n not in factories]
        pid_names = [n for n in names if n.startswith("pid-")]
        mpc_code = code_fingerprint()
        tasks_id = _digest([_task_digest(t) for t in spec.tasks])
        try:
            # The DDMPCs first (the main result), the plug-ins, then the PID tunings and the
            # PIDs' cells.
            settings = [asdict(spec)[k] for k in _MPC_FIELDS]
            phase(mpc_names, {
                n: _digest([n, data_id, mpc_code, cfg.to_dict(), settings, tasks_id])
                for n in mpc_names
            }, {})  # fmt: skip
            common = [data_id, cfg.to_dict(), tasks_id]
            codes = {n: _plugin_digest(f) for n, f in factories.items()}
            plugin_prints = {
                n: None if d is None else _digest([n, *common, d]) for n, d in codes.items()
            }
            nameable = {n: r for n, r in factories.items() if plugins.reference_of(r) is not None}
            here = {n: f for n, f in factories.items() if n not in nameable}
            phase(
                list(nameable),
                plugin_prints,
                {},
                {n: plugins.reference_of(r) for n, r in nameable.items()},
            )
            phase(list(here), plugin_prints, {}, here, in_process=True)
            start = time.perf_counter()
            pid = tune_pids(
                spec, datasets, cfg, out / "pid", pid_names, partial(map_jobs, **backend), run_cells
            )
            timing["pid_tuning_s"] = time.perf_counter() - start
            files = {k: v["file"] for k, v in pid.items() if v["file"]}
            pid_code = code_fingerprint()
            phase(pid_names, {
                n: _digest([n, data_id, pid_code, cfg.to_dict(), tasks_id,
                            Path(files[n]).read_text() if n in files else pid[n]["error"]])
                for n in pid_names
            }, files)  # fmt: skip
        finally:
            bar.close()
    records = [done[c.key] for c in cells if c.key in done]
    timing["cells_cpu_s"] = float(sum(r.get("cpu_s", 0.0) for r in records))
    return Campaign(spec, names, records, pid, out, timing)


@contextmanager
def _workers_skip_main_script() -> Iterator[None]:
    """While the campaign runs, spawned workers do not re-run the ``__main__`` script.

    multiprocessing's spawn start re-runs the parent's main script in every worker ("safe
    importing of the main module"), so a script that calls :func:`compare` without an
    ``if __name__ == "__main__":`` guard would start the campaign again in each worker and
    crash. The workers need nothing of it (factories defined there run in this process), so
    the main module is named ``__main__`` meanwhile, which multiprocessing leaves alone."""
    main = sys.modules.get("__main__")
    if main is None or not getattr(main, "__file__", None):
        yield
        return
    spec = main.__spec__
    main.__spec__ = ModuleSpec("__main__", None)
    try:
        yield
    finally:
        main.__spec__ = spec


def _plugin_factories(
    names: Sequence[str], given: Mapping[str, plugins.ControllerFactory | str], resolve: bool
) -> dict[str, plugins.ControllerFactory | str]:
    """Plug-in name -> factory (or its reference), loaded here so a bad one fails before any
    cell runs; with ``resolve`` False (nothing runs) references are kept unloaded."""
    found: dict[str, plugins.ControllerFactory | str] = {}
    for name in names:
        ref = given.get(name) or name
        if name in given or plugins.is_reference(name):
            found[name] = plugins.resolve(ref) if resolve and isinstance(ref, str) else ref
    return found


def _plugin_digest(factory: plugins.ControllerFactory | str) -> str | None:
    """:func:`code_fingerprint` with the plug-in's module (or file) added
    (:func:`fcra_sim.control.plugins.sources`), or None where it cannot be loaded (a report
    of cells whose plug-in is not at hand: ``timing["cells_unverified"]``)."""
    try:
        modules, files, code = plugins.sources(factory)
    except plugins.PluginError:
        return None
    return provenance.fingerprint(
        [*CODE, *modules], files=[*MODEL_FILES, *files], data=code
    ).digest


def _task_digest(task: str) -> str:
    """The task's name, and a trajectory file's content."""
    file = task_file(task)
    if file is None or not file.is_file():
        return task
    return task + ":" + hashlib.sha1(file.read_bytes()).hexdigest()[:16]


def _controllers_on_disk(spec: Spec, names: Sequence[str], cells_dir: Path) -> list[str]:
    """Controllers not in ``names`` with cells of this spec's grid in ``cells_dir``."""
    grid = {(c.task, c.load, c.seed) for c in cells_of(spec, ["_"])}
    found: list[str] = []
    for path in sorted(cells_dir.glob("*.json")):
        record = read_cell(path)
        name = record.get("controller") if record is not None else None
        if not isinstance(name, str) or name in names or name in found:
            continue
        if (record.get("task"), record.get("load"), record.get("seed")) in grid:
            found.append(name)
    return found


def with_options(spec: Spec, **changes: Any) -> Spec:
    """``spec`` with the given (not None) fields replaced."""
    return replace(spec, **{k: v for k, v in changes.items() if v is not None})
