"""Collect excitation datasets: one on any :class:`~fcra_sim.arm.Arm`, or the paper's set of
payloads on the twin in parallel.

:func:`collect_dataset` drives one arm with an excitation plus a range guard and returns a
:class:`~fcra_sim.datasets.Dataset` (the CAN arm reuses it). :func:`collect_payloads` runs one
twin per payload through :func:`fcra_sim.parallel.run_jobs` (local worker processes or Ray
tasks) and writes ``load_<kg>kg.npz`` files and a ``collect.json`` summary in this process,
so the output folder need not be shared with the workers; it is resumable: finished files
whose settings match are skipped, files with other settings are an error (or replaced with
``overwrite=True``).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from controllers.hankel import persistency_rank
from fcra_sim import __version__, storage
from fcra_sim.arm import Arm, ArmError
from fcra_sim.config import ArmConfig
from fcra_sim.datasets.dataset import Dataset, DatasetError, load, save
from fcra_sim.datasets.excitation import (
    PRBS,
    Excitation,
    GuardedExcitation,
    RangeGuard,
    excitation_from_dict,
)
from fcra_sim.loop import run
from fcra_sim.parallel import Backend, run_jobs
from fcra_sim.reference import Reference
from fcra_sim.twin.model import model_fingerprint
from fcra_sim.twin.sim_arm import SimArm

PAPER_PAYLOADS = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5)
"""The paper's M = 6 loads, kg (Sec. V-A)."""
PAPER_SAMPLES = 120_000
"""The paper's N, samples per load at dt = 0.02 s."""
PAPER_PE_ORDER = 2 + 6 + 15
"""n_ini + l + h of the paper (Sec. IV-B, V): the order of persistency each dataset needs."""
SUMMARY_NAME = "collect.json"
_PROGRESS_EVERY = 2000
_SETTINGS = (
    "source", "seed", "payload_seed", "n_samples", "excitation", "guard", "arm_config", "model",
)  # fmt: skip
"""Metadata keys that must match for a finished file to count as done on a rerun (``model``:
the twin's MJCF fingerprint, :func:`~fcra_sim.twin.model.model_fingerprint`)."""

_UNRECORDED_MODEL = (
    "model: the file does not record its twin's model (MJCF fingerprint), so it may come "
    "from an older twin whose physics differ"
)


def collect_dataset(
    arm: Arm,
    excitation: Excitation,
    n_samples: int,
    *,
    payload: float,
    rng: np.random.Generator,
    guard: RangeGuard | None = None,
    meta: dict[str, Any] | None = None,
    progress: Callable[[int], None] | None = None,
    pe_order: int = PAPER_PE_ORDER,
) -> Dataset:
    """Excite a connected arm for ``n_samples`` control periods and record the trajectory.

    The loop is :func:`fcra_sim.loop.run` with the excitation and its guard as the policy
    (:class:`~fcra_sim.datasets.excitation.GuardedExcitation`) and the home pose as the
    reference. Each period: observe (sample t: y, motor angles, time), add the guard's
    correction to the excitation, send it, record what ``send_action`` returned (after
    clipping) as ``u[t]``. So ``u[t]`` acts after ``y[t]`` is measured, as
    :mod:`fcra_sim.datasets` documents.

    Args:
        arm: a connected Arm, on its home pose.
        excitation: the open-loop signal.
        n_samples: N, control periods.
        payload: the payload on the arm, kg (recorded; the arm is not changed).
        rng: draws the excitation.
        guard: keeps the joints in range; when None, a fresh ``RangeGuard`` for the joint
            range of ``meta["arm_config"]``, else of the simulated arm's config
            (:meth:`~fcra_sim.arm.Arm.simulation`), else of ``ArmConfig()``.
        meta: extra metadata (``seed``, ``arm_config``, ``source``...), stored as given;
            ``excitation``, ``guard``, ``persistency``, ``n_samples``, ``created`` and
            ``version`` are added.
        progress: called with the number of new samples every few thousand samples.
        pe_order: L of the persistency check (paper Definition 1) recorded in
            ``meta["persistency"]``: rank of H_L(u), the rank needed (L m), and whether u is
            persistently exciting of order L.

    Returns:
        The dataset, N samples.
    """
    meta = dict(meta or {})
    if guard is None:
        sim = arm.simulation()
        cfg = None if sim is None else sim.cfg
        if "arm_config" in meta:
            cfg = ArmConfig.from_dict(meta["arm_config"])
        guard = RangeGuard((cfg or ArmConfig()).joint_range)
    policy = GuardedExcitation(excitation.generate(n_samples, arm.n_motors, arm.dt, rng), guard)
    home = Reference.path(np.zeros((n_samples + 1, arm.n_joints)), arm.dt)
    report = None if progress is None else _Batches(progress, _PROGRESS_EVERY)
    result = run(arm, policy, home, progress=report)
    # sample t is the observation before u[t]; the run's last observation has no command
    u, y, theta, t_obs = result.u, result.y[:-1], result.motor_angles[:-1], result.time[:-1]
    backwards = np.flatnonzero(np.diff(t_obs) <= 0)
    if backwards.size:
        raise ArmError(
            f"collect_dataset: the arm's clock went back at sample {backwards[0] + 1} "
            f"(t = {t_obs[backwards[0]]:.3f} s -> {t_obs[backwards[0] + 1]:.3f} s); "
            "a simulation that went unstable resets itself"
        )
    if report is not None:
        report.flush()
    meta.update(
        n_samples=n_samples,
        excitation=excitation.to_dict(),
        guard=guard.to_dict(),
        persistency=_persistency(u, pe_order),
        created=datetime.now(UTC).isoformat(timespec="seconds"),
        version=__version__,
    )
    return Dataset(u, y, theta, t_obs, payload, arm.dt, meta)


class _Batches:
    """Passes the steps counted by :func:`fcra_sim.loop.run` on to ``report`` in batches of
    at least ``every`` (a worker's progress crosses a process boundary)."""

    def __init__(self, report: Callable[[int], None], every: int):
        self.report, self.every, self.pending = report, every, 0

    def __call__(self, steps: int) -> None:
        self.pending += steps
        if self.pending >= self.every:
            self.flush()

    def flush(self) -> None:
        if self.pending:
            self.report(self.pending)
            self.pending = 0


def _persistency(u: np.ndarray, order: int) -> dict[str, Any]:
    """Rank of the depth-``order`` Hankel matrix of ``u`` [N, m] against the full rank."""
    needed = order * u.shape[1]
    rank = persistency_rank(u, order) if u.shape[0] >= order else 0
    return {"order": order, "rank": rank, "needed": needed, "persistently_exciting": rank == needed}


class CollectError(RuntimeError):
    """A collection could not start (conflicting files) or some payloads failed."""


@dataclass(frozen=True)
class _Task:
    """One payload's work, picklable for a spawned worker."""

    path: str
    payload: float
    settings: dict[str, Any]
    """The metadata the file will hold (see :func:`_expected_settings`)."""


def file_name(payload: float) -> str:
    """The file of one payload, e.g. ``load_1.50kg.npz``."""
    return f"load_{payload:.2f}kg.npz"


def payload_seed(seed: int, payload: float) -> int:
    """The seed of one payload's run, derived from the base seed and the payload (in grams),
    so a payload's data do not depend on which other payloads are collected."""
    ss = np.random.SeedSequence(seed, spawn_key=(round(payload * 1000),))
    return int(ss.generate_state(1)[0])


def _expected_settings(
    seed: int, payload: float, n_samples: int, excitation: Excitation, cfg: ArmConfig
) -> dict[str, Any]:
    """The metadata a file made with these settings holds (for the resume check)."""
    guard = RangeGuard(cfg.joint_range).to_dict()
    return {
        "source": "sim",
        "seed": seed,
        "payload_seed": payload_seed(seed, payload),
        "n_samples": n_samples,
        "excitation": excitation.to_dict(),
        "guard": _without_map(guard),
        "arm_config": cfg.replace(payload=payload).to_dict(),
        "model": model_fingerprint(cfg.replace(payload=payload)),
    }


def _without_map(guard: dict[str, Any]) -> dict[str, Any]:
    """Guard settings without the map J it identifies from the data."""
    return {k: v for k, v in guard.items() if k != "J"}


def _comparable_arm(arm: Any) -> Any:
    """An ``arm_config`` dict as the resume check compares it: fields added since it was
    written take their defaults, and the integrator is the one it resolves to (``"auto"`` is
    Euler at the default step, the same model); anything unreadable as it is."""
    if not isinstance(arm, dict):
        return arm
    try:
        cfg = ArmConfig.from_dict(arm)
    except ValueError:
        return arm
    return cfg.replace(integrator=cfg.mujoco_integrator).to_dict()


def _difference(key: str, found: Any, wanted: Any) -> list[str]:
    """``key``'s difference between a file and the settings, field by field for tables."""
    found, wanted = json.loads(json.dumps(found)), json.loads(json.dumps(wanted))
    if found == wanted:
        return []
    if key == "model" and found is None:
        return [_UNRECORDED_MODEL]
    if isinstance(found, dict) and isinstance(wanted, dict):
        return [
            f"{key}.{field}: file has {json.dumps(found.get(field))}, wanted "
            f"{json.dumps(wanted.get(field))}"
            for field in sorted(found.keys() | wanted.keys())
            if found.get(field) != wanted.get(field)
        ]
    return [f"{key}: file has {json.dumps(found)}, wanted {json.dumps(wanted)}"]


def _differences(ds: Dataset, expected: dict[str, Any], payload: float) -> list[str]:
    """What differs between an existing dataset and the settings (empty when it is done)."""
    found = {k: ds.meta.get(k) for k in _SETTINGS}
    if isinstance(found["guard"], dict):
        found["guard"] = _without_map(found["guard"])
    found["arm_config"] = _comparable_arm(found["arm_config"])
    wanted = {**expected, "arm_config": _comparable_arm(expected["arm_config"])}
    diffs = [line for key in _SETTINGS for line in _difference(key, found[key], wanted[key])]
    if ds.payload != payload:
        diffs.append(f"payload: file has {ds.payload} kg, wanted {payload} kg")
    if ds.n_samples != expected["n_samples"] and not diffs:
        diffs.append(f"file holds {ds.n_samples} samples, wanted {expected['n_samples']}")
    return diffs


def _file_summary(ds: Dataset, path: Path, status: str, seconds: float | None) -> dict[str, Any]:
    cfg = ds.arm_config or ArmConfig()
    return {
        "file": path.name,
        "payload": ds.payload,
        "payload_seed": ds.meta.get("payload_seed"),
        "status": status,
        "created": ds.meta.get("created"),
        "n_samples": ds.n_samples,
        "seconds": None if seconds is None else round(seconds, 3),
        "persistently_exciting": ds.meta.get("persistency", {}).get("persistently_exciting"),
        "max_joint_range_fraction": float(np.max(np.abs(ds.y)) / cfg.joint_range),
        "joint_std_deg": np.rad2deg(ds.y.std(axis=0)).round(3).tolist(),
    }


def _run_task(task: _Task, progress: Callable[[int], None] | None = None) -> tuple[Dataset, float]:
    """Collect one payload on a fresh twin (in a worker); returns the dataset and the seconds
    it took. ``progress`` gets the number of new samples every few thousand."""
    start = time.perf_counter()
    settings = task.settings
    seed = settings["payload_seed"]
    with SimArm(ArmConfig.from_dict(settings["arm_config"]), task.payload, seed) as arm:
        ds = collect_dataset(
            arm,
            excitation_from_dict(settings["excitation"]),
            settings["n_samples"],
            payload=task.payload,
            rng=np.random.default_rng([seed, 1]),
            meta={k: v for k, v in settings.items() if k not in ("guard", "n_samples")},
            progress=progress,
        )
    return ds, time.perf_counter() - start


def _plan(
    payloads: Sequence[float],
    n_samples: int,
    out: Path,
    seed: int,
    excitation: Excitation,
    cfg: ArmConfig,
    overwrite: bool,
) -> tuple[list[_Task], list[dict[str, Any]]]:
    """Split the payloads into work to do and finished files; refuse conflicting files."""
    names = [file_name(p) for p in payloads]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise CollectError(f"payloads give the same file name twice: {dupes}")
    for p in payloads:
        if not 0.0 <= p <= cfg.payload_max:
            raise CollectError(f"payload {p} kg is outside [0, {cfg.payload_max}] kg")
    if n_samples < 1:
        raise CollectError(f"--samples must be >= 1, got {n_samples}")
    todo, done, conflicts = [], [], []
    for p, name in zip(payloads, names, strict=True):
        path = out / name
        expected = _expected_settings(seed, p, n_samples, excitation, cfg)
        if path.exists() and not overwrite:
            try:
                ds = load(path)
            except DatasetError as exc:
                conflicts.append(f"{path}: unreadable ({exc})")
                continue
            diffs = _differences(ds, expected, p)
            if diffs:
                conflicts.append(f"{path} was made with other settings: " + "; ".join(diffs))
            else:
                done.append(_file_summary(ds, path, "skipped", None))
            continue
        todo.append(_Task(str(path), p, expected))
    if conflicts:
        raise CollectError(
            "\n".join(conflicts) + "\nUse other --out, the same settings, or --overwrite."
        )
    return todo, done


def collect_payloads(
    payloads: Sequence[float] = PAPER_PAYLOADS,
    n_samples: int = PAPER_SAMPLES,
    out: str | os.PathLike[str] = "data/loads",
    *,
    seed: int = 0,
    jobs: int | None = None,
    backend: Backend = "process",
    address: str | None = None,
    excitation: Excitation | None = None,
    cfg: ArmConfig | None = None,
    overwrite: bool = False,
    show_progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Collect one twin dataset per payload into ``out`` (resumable), payloads in parallel.

    Files are ``out/load_<kg>kg.npz`` (:func:`file_name`), each written atomically; a file
    already there with the same settings is skipped, one with other settings (or unreadable)
    stops the run before any work with a list of the differences, unless ``overwrite``.
    A failed payload does not stop the others; its error is raised at the end as
    :class:`CollectError`, after the summary is written.

    Args:
        payloads: kg, one dataset each.
        n_samples: samples per dataset.
        out: folder (created).
        seed: base seed; payload p uses :func:`payload_seed` (seed, p).
        jobs: payloads collected at a time (default: the CPU count, of the Ray cluster with
            ``backend="ray"``); 1 with the process backend runs in this process.
        backend, address: where the payloads run, see :func:`fcra_sim.parallel.run_jobs`;
            the files are written here as each payload arrives.
        excitation: the signal (default :class:`~fcra_sim.datasets.excitation.PRBS`).
        cfg: the arm (default ``ArmConfig()``); its payload field is replaced per file.
        overwrite: replace files made with other settings.
        show_progress: a tqdm bar over all samples of all payloads.
        log: where one-line messages go.

    Returns:
        The summary also written to ``out/collect.json``.
    """
    from tqdm import tqdm

    out = Path(out)
    excitation = excitation or PRBS()
    cfg = cfg or ArmConfig()
    payloads = [float(p) for p in payloads]
    todo, done = _plan(payloads, n_samples, out, seed, excitation, cfg, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    stale = storage.remove_temporaries(out, "load_*.npz")
    if stale:
        log(f"removed {len(stale)} unfinished temporary file(s) of an earlier run: {stale}")
    for entry in done:
        log(f"skip {out / entry['file']}: already collected with these settings")
    _carry_over_seconds(out / SUMMARY_NAME, done)
    start = time.perf_counter()
    results: list[dict[str, Any]] = []
    errors: list[str] = []
    with tqdm(
        total=len(todo) * n_samples,
        unit="sample",
        unit_scale=True,
        disable=not show_progress,
        desc=f"collect {len(todo)} payload(s) ({backend})",
    ) as bar:
        for task, outcome in run_jobs(
            _run_task, todo, backend=backend, address=address, workers=jobs,
            progress=bar.update, return_exceptions=True,
        ):  # fmt: skip
            if isinstance(outcome, BaseException):
                errors.append(f"{task.path}: {type(outcome).__name__}: {outcome}")
                continue
            ds, seconds = outcome
            path = save(ds, task.path)
            results.append(_file_summary(ds, path, "collected", seconds))
            log(f"wrote {path} ({ds.n_samples} samples, {seconds:.1f} s)")
    summary = {
        "settings": {
            "payloads": payloads,
            "n_samples": n_samples,
            "seed": seed,
            "jobs": jobs,
            "backend": backend,
            "excitation": excitation.to_dict(),
            "arm_config": cfg.to_dict(),
        },
        "files": sorted(done + results, key=lambda e: e["payload"]),
        "failed": errors,
        "wall_seconds": round(time.perf_counter() - start, 3),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    storage.write_json(out / SUMMARY_NAME, summary)
    if errors:
        raise CollectError(
            f"{len(errors)} of {len(payloads)} payload(s) failed (finished files are kept; "
            "rerun the same command to finish):\n" + "\n".join(errors)
        )
    return summary


def _carry_over_seconds(summary_path: Path, done: list[dict[str, Any]]) -> None:
    """Give skipped files the collection time an earlier summary recorded for them."""
    try:
        earlier = json.loads(summary_path.read_text())
        by_name = {e["file"]: e for e in earlier["files"]}
    except (OSError, ValueError, KeyError, TypeError):
        return
    for entry in done:
        old = by_name.get(entry["file"], {})
        if old.get("created") == entry["created"]:
            entry["seconds"] = old.get("seconds")
