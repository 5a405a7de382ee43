"""The comparison campaign: DDMPC and PID over the whole payload range, on the twin.

:func:`compare` runs (or resumes) the campaign of a :class:`~fcra_sim.experiments.
compare_spec.Spec`: the grid of cells (the controllers, payloads, tasks and load changes are
described in :mod:`fcra_sim.experiments.compare_spec`), each run by
:mod:`fcra_sim.experiments.compare_run` (the metrics and failures of a cell are described
there), the PID variants tuned first (:func:`tune_pids`). :mod:`fcra_sim.experiments.
compare_report` summarizes the :class:`Campaign`.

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
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from functools import partial
from importlib.machinery import ModuleSpec
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from fcra_sim import provenance, storage
from fcra_sim.config import ArmConfig
from fcra_sim.control import plugins
from fcra_sim.control.policies import nearest
from fcra_sim.control.tasks import check_task, task_file
from fcra_sim.datasets.dataset import Dataset
from fcra_sim.experiments import pid_tuning
from fcra_sim.experiments.compare_run import Job, Shared, read_cell, run_job
from fcra_sim.experiments.compare_spec import Cell, Spec, cells_of, controller_names
from fcra_sim.parallel import map_jobs, run_jobs
from fcra_sim.twin.model import ARM_XML, SCENE_XML

__all__ = [
    "CODE",
    "MODEL_FILES",
    "Campaign",
    "Spec",
    "code_fingerprint",
    "compare",
    "data_fingerprint",
    "tune_pids",
]


def _digest(obj: Any) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


CODE = (__name__,)
"""The modules whose first-party import closure a cell's result depends on: this module
imports all a cell runs (through :mod:`~fcra_sim.experiments.compare_run`: the twin, the
controllers, the loop, the tasks; and the PID tuning)."""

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
    return provenance.fingerprint([*CODE, *modules], files=[*MODEL_FILES, *files], data=code).digest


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
