"""Hyperparameter sweep of the paper's Fig. 7 on the twin: tracking error eq. (16) over N and
over n_ini, for several prediction horizons l.

The paper ran it on the MLP forward model; here it runs on the twin itself (noise, friction
and hysteresis on). Each point is one closed-loop run of a DDMPC built on the first ``N``
samples of one stored dataset: the arm is brought to E_s along a quintic (4 s, then 2 s still;
not scored), then the reference steps to E_e and eq. (16), ``(1/c) sum_t ||y_t - y_ter||^2``
in deg^2, is summed over the next ``T_a = 1200`` steps. Points whose data are too short to be
persistently exciting, or whose run leaves the joint range, have no value (None) and say
which in ``status``.

Points run in parallel through :func:`fcra_sim.parallel.run_jobs` (local processes or a Ray
cluster); the dataset is sent to the workers once, so they need not see its file.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.hankel import paper_min_samples
from fcra_sim.arm import ArmError
from fcra_sim.control.episode import episode
from fcra_sim.control.policies import MPCPolicy, feedforward_inverse, io_pairs, make_mpc
from fcra_sim.datasets.dataset import Dataset, load
from fcra_sim.parallel import JobOptions, map_jobs
from fcra_sim.reference import Reference
from fcra_sim.telemetry.recording import Recorder
from fcra_sim.twin.kinematics import E_E, E_S, Kinematics
from fcra_sim.twin.sim_arm import SimArm

T_A = 1200
"""Scored steps after the step to E_e (24 s at 50 Hz)."""
H_STATES = 15
"""The paper's state count h in eq. (17)."""
N_INI_AT_N, N_AT_N_INI = 8, 401
"""Fig. 7: panel (a) sweeps N at n_ini = 8, panel (b) n_ini at N = 401."""


@dataclass(frozen=True)
class SweepPoint:
    """One run of the sweep: a DDMPC on the first ``samples`` samples of the dataset ``path``."""

    path: str
    samples: int
    n_ini: int
    horizon: int
    payload: float
    seed: int


def step_reference(
    start: np.ndarray, e_s: np.ndarray, e_e: np.ndarray, dt: float
) -> tuple[Reference, int]:
    """The sweep's reference and the index of its first scored sample.

    Quintic from ``start`` to ``e_s`` in 4 s, 2 s still, then a step to ``e_e`` held for
    ``T_A`` steps (joint angles [c], rad).
    """
    approach = Reference.via_points(np.stack([start, e_s]), 4.0, dt, dwell_time=2.0)
    hold = np.repeat(e_e[None], T_A, axis=0)
    y = np.vstack([approach.y, hold])
    ter = np.vstack([approach.terminal, hold])
    return Reference(y, ter, dt), len(approach.y)


def sweep_point(
    point: SweepPoint,
    recording: Path | None = None,
    dataset: Dataset | None = None,
    make_recorder: Callable[..., Recorder] | None = None,
) -> tuple[float | None, str]:
    """Eq. (16) in deg^2 of one sweep run and what happened: ``(value, "ok")``, or
    ``(None, "not PE")`` (too few samples), ``(None, "joint range")`` (the run left 97 % of
    the joint range or hit an ArmError). With ``recording``, the run is logged to that file
    (by ``make_recorder``, default :class:`~fcra_sim.telemetry.recording.Recorder`);
    ``dataset`` is the content of ``point.path`` when the caller has it (else it is read)."""
    ds = (load(point.path) if dataset is None else dataset)[: point.samples]
    cfg = ds.arm_config
    kin = Kinematics(cfg)
    u_max = np.full(cfg.n_motors, cfg.motor_max_velocity)
    try:
        mpc = make_mpc(*io_pairs(ds.u, ds.y), u_max, point.n_ini, point.horizon)
    except ValueError:
        return None, "not PE"
    policy = MPCPolicy(mpc, cfg.control_dt, u_max, feedforward_inverse(ds))
    e_s, e_e = kin.inverse(E_S).joint_angles, kin.inverse(E_E).joint_angles
    first = 0

    def reference(start: np.ndarray) -> Reference:
        nonlocal first
        ref, first = step_reference(start, e_s, e_e, cfg.control_dt)
        return ref

    try:
        result = episode(
            SimArm(cfg, payload=point.payload, seed=point.seed),
            lambda arm: policy,
            reference,
            recorder=None if recording is None else (make_recorder or Recorder),
            recording=recording,
        )
    except ArmError:
        return None, "joint range"
    if np.abs(result.y).max() > 0.97 * cfg.joint_range:
        return None, "joint range"
    err = np.rad2deg(result.y[first:] - result.y_ter[first:])
    return float(np.sum(err**2) / err.shape[1]), "ok"


def run_sweep(
    path: Path,
    samples: tuple[int, ...],
    n_inis: tuple[int, ...],
    horizons: tuple[int, ...],
    payload: float,
    seed: int = 0,
    n_ini_at_n: int = N_INI_AT_N,
    n_at_n_ini: int = N_AT_N_INI,
    parallel: JobOptions | None = None,
) -> dict:
    """Both panels of Fig. 7, the points in parallel.

    Args:
        path: dataset file (``fcra collect``); N values above its length are dropped.
        samples: N grid of panel (a), at ``n_ini = n_ini_at_n``.
        n_inis: n_ini grid of panel (b), at ``N = n_at_n_ini``.
        horizons: prediction horizons l.
        payload: payload of the runs, kg.
        seed: seed of every run's noise.
        parallel: where and how many points run at a time (``backend``, ``address``,
            ``workers``; :func:`fcra_sim.parallel.run_jobs`; default: local processes, one per
            CPU).

    Returns:
        ``{"over_N": {"n_ini", "N": [...], "error_eq16": {l: [...]}, "status": {l: [...]},
        "bound_eq17": {l: N}}, "over_n_ini": {"N", "n_ini": [...], "error_eq16", "status"},
        ...}``, errors in deg^2 (None where the status is not "ok", see :func:`sweep_point`).
    """
    ds = load(path)
    m, c = ds.u.shape[1], ds.y.shape[1]
    samples = tuple(n for n in samples if n <= len(ds.u))
    grid_a = [
        SweepPoint(str(path), n, n_ini_at_n, l, payload, seed) for l in horizons for n in samples
    ]
    grid_b = [
        SweepPoint(str(path), n_at_n_ini, k, l, payload, seed) for l in horizons for k in n_inis
    ]
    done = map_jobs(_sweep_job, grid_a + grid_b, **(parallel or {}), shared=ds)
    values, status = [v for v, _ in done], [st for _, st in done]

    def per_l(items: list, grid_len: int, offset: int = 0) -> dict[str, list]:
        return {
            str(l): items[offset + i * grid_len : offset + (i + 1) * grid_len]
            for i, l in enumerate(horizons)
        }

    return {
        "plant": "twin (SimArm, noise and friction on)",
        "dataset_load_kg": ds.payload,
        "payload_kg": payload,
        "T_a": T_A,
        "h": H_STATES,
        "over_N": {
            "n_ini": n_ini_at_n,
            "N": list(samples),
            "error_eq16": per_l(values, len(samples)),
            "status": per_l(status, len(samples)),
            "bound_eq17": {
                str(l): paper_min_samples(m, c, n_ini_at_n, l, H_STATES) for l in horizons
            },
        },
        "over_n_ini": {
            "N": n_at_n_ini,
            "n_ini": list(n_inis),
            "error_eq16": per_l(values, len(n_inis), len(grid_a)),
            "status": per_l(status, len(n_inis), len(grid_a)),
        },
    }


def _sweep_job(point: SweepPoint, shared: Dataset) -> tuple[float | None, str]:
    """:func:`sweep_point` as a :func:`~fcra_sim.parallel.run_jobs` job (the dataset shared)."""
    return sweep_point(point, dataset=shared)


def plot_sweep(sweep: dict, path: Path) -> None:
    """Fig. 7: (a) eq. (16) over N with the eq. (17) bounds, (b) over n_ini; log scales."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_a, ax_b) = plt.subplots(1, 2, figsize=(11, 4))
    a, b = sweep["over_N"], sweep["over_n_ini"]
    for i, (l, errs) in enumerate(a["error_eq16"].items()):
        colour = f"C{i}"
        ax_a.plot(a["N"], _nan(errs), "o-", color=colour, label=f"l = {l}")
        ax_a.axvline(a["bound_eq17"][l], color=colour, ls=":", lw=1)
    for i, (l, errs) in enumerate(b["error_eq16"].items()):
        ax_b.plot(b["n_ini"], _nan(errs), "o-", color=f"C{i}", label=f"l = {l}")
    ax_a.set(
        xscale="log",
        yscale="log",
        xlabel="N (samples)",
        ylabel="eq. (16) [deg$^2$]",
        title=f"(a) n_ini = {a['n_ini']} (dotted: eq. 17 bound)",
    )
    ax_a.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax_a.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax_b.set(yscale="log", xlabel="n_ini", ylabel="eq. (16) [deg$^2$]", title=f"(b) N = {b['N']}")
    for ax in (ax_a, ax_b):
        ax.legend()
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _nan(values: list) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)
