"""The paper's experiments (Sec. V) on the twin, each beside the paper's number: `fcra reproduce`.

Every run has the twin's defaults (sensor noise, friction and hysteresis on) and fixed seeds.
The arm carries ``PAYLOAD`` (1.092 kg, the paper's second Table II run) in every closed-loop
experiment; before them the DSA picks a dataset from a 4 s excitation probe
(:func:`fcra_sim.control.probe.identify`: closed-loop windows do not discriminate loads on
the twin), and the DDMPC as shipped (velocity form, tension-free feed-forward ``u_tar``)
starts on that dataset and selects online; Table III runs the paper's DDMPC too.

Experiments (keys of ``results.json``):

* ``dsa_table``: Table II, ``||K_j||`` of excitation probes at 0.032, 1.092, 2.088 kg.
* ``solve_time_ms``: per-step solve time (median, p99) and tracking error of the E_s -> E_e
  task for DDMPC (condensed, the predictor G) and DeePC (K as decision variables), each with
  all data pooled and with the DSA-selected dataset.
* ``sweep``: Fig. 7 (:mod:`fcra_sim.experiments.sweep`).
* ``repeatability_mm``: Table III (:mod:`fcra_sim.control.task_space`).
* ``tracking_deg``: Table IV, five-point tracking, DDMPC against the tuned PID.
* ``letters``: "SMC" through IK and DDMPC, path errors in mm.

Beside them ``results.json`` holds how it was made: ``command``, ``machine``, ``scale``,
``seed``, ``payload_kg``, ``loads_kg``, ``probe`` and ``seconds`` (per experiment and total).

This module runs them; :mod:`fcra_sim.experiments.report` renders each one's markdown table
from the results beside the paper's numbers (:mod:`fcra_sim.experiments.paper`) and
``REPORT.md``, :mod:`fcra_sim.experiments.figures` draws the figures that are not the
sweep's or the task space's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from controllers.ddmpc_settings import DEFAULT_SETTINGS, DDMPCSettings
from controllers.deepc import DeePC
from fcra_sim import storage
from fcra_sim.config import ArmConfig
from fcra_sim.control import probe
from fcra_sim.control import task_space as ts
from fcra_sim.control.episode import episode
from fcra_sim.control.policies import (
    MPCPolicy,
    feedforward_inverse,
    fixed_mpc,
    io_pairs,
    nearest,
    paper_weights,
    pid_policy,
    selecting_mpc,
)
from fcra_sim.control.tasks import task_reference
from fcra_sim.datasets.collection import PAPER_PAYLOADS, collect_payloads, file_name
from fcra_sim.datasets.dataset import Dataset, load_all
from fcra_sim.experiments import dsa, figures, report
from fcra_sim.experiments.paper import PAPER
from fcra_sim.experiments.pid_tuning import tune_pid
from fcra_sim.experiments.sweep import (
    N_AT_N_INI,
    N_INI_AT_N,
    SweepPoint,
    plot_sweep,
    run_sweep,
    sweep_point,
)
from fcra_sim.loop import RunResult
from fcra_sim.parallel import Backend, JobOptions, machine
from fcra_sim.telemetry.recording import Recorder
from fcra_sim.twin.kinematics import Kinematics
from fcra_sim.twin.sim_arm import SimArm

PAYLOAD = 1.092
"""Payload of the closed-loop experiments, kg."""
SEED = 0


@dataclass(frozen=True)
class Scale:
    """How big the run is.

    Attributes:
        samples: samples per load dataset (the paper: 120000).
        cycles: repeatability cycles over the five points (the paper: 30).
        sweep_samples: N grid of Fig. 7 (a); sweep_n_ini: n_ini grid of (b);
            sweep_horizons: the l values.
        deepc_samples: samples per dataset for the DeePC form (its QP grows with N).
        dsa_seconds: length of each Table II probe, s.
        pid_evaluations: closed-loop runs of the PID tuning.
    """

    samples: int
    cycles: int
    sweep_samples: tuple[int, ...]
    sweep_n_ini: tuple[int, ...]
    sweep_horizons: tuple[int, ...] = (2, 4, 6)
    deepc_samples: int = 1000
    dsa_seconds: float = 20.0
    pid_evaluations: int = 60


FULL = Scale(
    samples=PAPER["samples_per_load"],
    cycles=PAPER["repeatability_cycles"],
    sweep_samples=(160, 200, 250, 300, 401, 500, 700, 1000, 2000, 4000, 8000),
    sweep_n_ini=(1, 2, 3, 4, 6, 8, 10, 12),
    deepc_samples=2000,
)
QUICK = Scale(
    samples=6000,
    cycles=3,
    sweep_samples=FULL.sweep_samples,
    sweep_n_ini=FULL.sweep_n_ini,
    deepc_samples=1000,
)
"""The quick run differs from the full one in the data size and the repeatability cycles
(the sweep's N above the data size are dropped)."""


@dataclass
class Context:
    """What every experiment shares: the data, the DSA's pick, where to write."""

    out: Path
    data_dir: Path
    data: list[Dataset]
    scale: Scale
    cfg: ArmConfig = field(default_factory=ArmConfig)
    parallel: JobOptions = field(default_factory=dict)
    """Where the parallel parts run (:func:`fcra_sim.parallel.run_jobs`'s options)."""
    recorder: Callable[..., Recorder] = Recorder
    """Makes the recordings (:func:`fcra_sim.telemetry.recording.recorder_factory`: file and
    live view)."""
    index: int = 0
    probe_scores: list[float] = field(default_factory=list)
    log: Callable[[str], None] = print

    @property
    def selected(self) -> Dataset:
        return self.data[self.index]


# -- closed-loop helpers ------------------------------------------------------------------
def closed_loop(ctx: Context, name: str, make_policy, make_reference) -> RunResult:
    """One run at ``PAYLOAD`` on a fresh twin, recorded to ``out/name.rrd``
    (:func:`fcra_sim.control.episode.episode`).

    Args:
        make_policy: arm -> policy.
        make_reference: start joint angles [c] (rad) -> Reference.
    """
    return episode(
        SimArm(ctx.cfg, payload=PAYLOAD, seed=SEED),
        make_policy,
        make_reference,
        recorder=ctx.recorder,
        recording=ctx.out / f"{name}.rrd",
        name=name,
    )


def dsa_policy(
    ctx: Context, samples: int | None = None, settings: DDMPCSettings = DEFAULT_SETTINGS
):
    """arm -> the DDMPC with DSA as shipped, starting on the probe's pick and selecting
    online (the first ``samples`` of each dataset; all when None); with
    :meth:`DDMPCSettings.paper` the paper's DDMPC (eq. 12, its weights, the inverse model as
    fitted) on the probe's pick for the whole run, as the paper uses the DSA."""
    return lambda arm: selecting_mpc(
        ctx.data,
        arm.u_max,
        arm.dt,
        samples=samples,
        initial_index=ctx.index,
        reselect_every=None if settings.eq12 else 1,
        settings=settings,
    )


def task(ctx: Context, name: str):
    """start -> the joint reference of a standard task
    (``fcra_sim.control.tasks.task_reference``)."""
    return lambda start: task_reference(name, ctx.cfg, start)


# -- experiments ----------------------------------------------------------------------------
def identify(ctx: Context) -> None:
    """The DSA's pick for ``PAYLOAD`` from a 4 s probe (sets ``ctx.index``)."""
    with SimArm(ctx.cfg, payload=PAYLOAD, seed=SEED) as arm:
        index, scores = probe.identify(
            arm, probe.selector_for(ctx.data), probe.guard_for(ctx.data[0]), seed=SEED
        )
    ctx.index, ctx.probe_scores = index, [float(s) for s in scores]


def record_probe(ctx: Context, seconds: float = 4.0) -> None:
    """``out/dsa_probe.rrd``: an excitation probe at ``PAYLOAD`` with the ``||K_j||`` of the
    window ending at each sample (stride 1) and its pick."""
    selector = probe.selector_for(ctx.data)
    with SimArm(ctx.cfg, payload=PAYLOAD, seed=SEED) as arm:
        u, y = probe.probe(arm, round(seconds / arm.dt), SEED, probe.guard_for(ctx.data[0]))
    scores = probe.window_scores(selector, u, y, stride=1)
    names = [f"{d.payload:g} kg" for d in ctx.data]
    with ctx.recorder(
        ctx.out / "dsa_probe.rrd", y.shape[1], u.shape[1], dataset_names=names
    ) as rec:
        for k, sc in enumerate(scores):
            t = k + selector.window - 1
            rec.log_step(
                t * ctx.cfg.control_dt, y[t], y[t], u[t], scores=sc, choice=int(sc.argmin())
            )


def dsa_table(ctx: Context) -> dict:
    """Table II on the twin (and a recording of a probe at ``PAYLOAD``)."""
    record_probe(ctx)

    table = dsa.dsa_table(ctx.data, seconds=ctx.scale.dsa_seconds, cfg=ctx.cfg)
    table["probe_seconds"] = ctx.scale.dsa_seconds
    figures.dsa_scores(table, ctx.out / "dsa_table.png")
    return table


def solve_time(ctx: Context) -> dict:
    """Solve time and tracking error of the E_s -> E_e task (``es-ee``) for DDMPC and DeePC,
    with all data pooled and with the DSA's dataset.

    DDMPC runs on all ``scale.samples`` per dataset and, like DeePC (whose QP grows with N),
    on the first ``scale.deepc_samples`` ("_small"), so the two forms compare on equal data.
    """
    n_d = min(ctx.scale.deepc_samples, ctx.scale.samples)
    weights = paper_weights()

    def deepc(used: list[Dataset]):
        def make(arm):
            ctl = DeePC(
                [io_pairs(d.u, d.y) for d in used],
                u_min=-arm.u_max,
                u_max=arm.u_max,
                **weights,
            )
            return MPCPolicy(ctl, arm.dt, arm.u_max, inverse=feedforward_inverse(used))

        return make

    n = ctx.scale.samples
    cases = {
        "ddmpc_pooled": (lambda arm: fixed_mpc(ctx.data, arm.u_max, arm.dt), n, 6),
        "ddmpc_dsa": (dsa_policy(ctx), n, 1),
        "ddmpc_pooled_small": (
            lambda arm: fixed_mpc(ctx.data, arm.u_max, arm.dt, samples=n_d),
            n_d,
            6,
        ),
        "ddmpc_dsa_small": (dsa_policy(ctx, samples=n_d), n_d, 1),
        "deepc_pooled_small": (deepc([d[:n_d] for d in ctx.data]), n_d, 6),
        "deepc_dsa_small": (deepc([ctx.selected[:n_d]]), n_d, 1),
    }
    out = {"task": "es-ee", "deepc_samples_per_dataset": n_d, "cases": {}}
    for name, (make, size, count) in cases.items():
        ctx.log(f"    {name}: {count} x {size} samples")
        res = closed_loop(ctx, f"solve_time_{name}", make, task(ctx, "es-ee"))
        out["cases"][name] = {"samples_per_dataset": size, "datasets": count} | res.metrics()
    c = out["cases"]
    out["dsa_over_pooled_median"] = {
        f"{form}{size}": c[f"{form}_dsa{size}"]["solve_ms_median"]
        / c[f"{form}_pooled{size}"]["solve_ms_median"]
        for form, size in (("ddmpc", ""), ("ddmpc", "_small"), ("deepc", "_small"))
    }
    figures.solve_times(c, ctx.out / "solve_time.png")
    return out


def sweep(ctx: Context) -> dict:
    """Fig. 7 on the twin, on the dataset nearest ``PAYLOAD``."""
    ds = ctx.data[nearest(ctx.data, PAYLOAD)]
    s = ctx.scale
    path = ctx.data_dir / file_name(ds.payload)
    result = run_sweep(
        path,
        s.sweep_samples,
        s.sweep_n_ini,
        s.sweep_horizons,
        PAYLOAD,
        seed=SEED,
        parallel=ctx.parallel,
    )
    plot_sweep(result, ctx.out / "sweep.png")
    l_max = max(s.sweep_horizons)
    shown = SweepPoint(str(path), N_AT_N_INI, N_INI_AT_N, l_max, PAYLOAD, SEED)
    # one run of the grid, to watch
    sweep_point(shown, recording=ctx.out / "sweep.rrd", make_recorder=ctx.recorder)
    return result


def repeatability(ctx: Context) -> dict:
    """Table III: P1..P5 visited ``cycles`` times on IK targets with the paper's DDMPC
    (``dsa_policy`` with :meth:`DDMPCSettings.paper`: the test compares the twin with the
    paper's arm, so it runs the paper's controller), positions from the forward kinematics of
    the measured joint angles as in the paper; ``"end_effector"``: the same run's statistics
    from the twin's end effector; ``"shipped"``: the run with the DDMPC as shipped (the
    statistics of :func:`~fcra_sim.control.task_space.repeatability` without the reached
    positions)."""
    kin = Kinematics(ctx.cfg)

    def reached(name: str, settings: DDMPCSettings) -> dict:
        ends: list[np.ndarray] = []

        def reference(start):
            ref, idx = ts.repeatability_reference(kin, start, ctx.scale.cycles, ctx.cfg.control_dt)
            ends.append(idx)
            return ref

        res = closed_loop(ctx, name, dsa_policy(ctx, settings=settings), reference)
        return ts.reached_positions(res, ends[0], ctx.cfg)  # each [cycles, 5, 3]

    def summary(table: dict) -> dict:
        return {k: table[k] for k in ("points", "average", "per_cycle_mm")}

    paper = reached("repeatability", DDMPCSettings.paper())
    table = ts.repeatability(paper["encoders"])
    table["end_effector"] = summary(ts.repeatability(paper["end_effector"]))
    table["shipped"] = summary(
        ts.repeatability(reached("repeatability_shipped", DEFAULT_SETTINGS)["encoders"])
    )
    ts.plot_repeatability(paper["encoders"], ctx.out / "repeatability.png")
    return table


def five_point_errors(res: RunResult, targets: int = 5) -> list[float]:
    """Mean |y - y_ref| over joints and steps of each target's segment (move + dwell), deg."""
    err = np.rad2deg(np.abs(res.y[1:] - res.y_ref[1:])).mean(axis=1)
    return [float(seg.mean()) for seg in np.array_split(err, targets)]


PID_VARIANTS = {"pid": None, "pid_grid": 12}
"""The PIDs of Table IV: the tuner's result (grid, then Nelder-Mead with
``scale.pid_evaluations`` runs) and its coarse grid stage alone (12 runs: Nelder-Mead adds
nothing then), whose gains are more conservative."""


def tracking(ctx: Context) -> dict:
    """Table IV: five-point tracking, DDMPC (DSA) against the PIDs tuned on the twin."""
    policies = {"ddmpc": dsa_policy(ctx)}
    out: dict = {}
    for name, evaluations in PID_VARIANTS.items():
        tuned = tune_pid(
            ctx.data[nearest(ctx.data, PAYLOAD)],
            ctx.cfg,
            max_evaluations=evaluations or ctx.scale.pid_evaluations,
        )
        gains_file = ctx.out / f"{name}_gains.json"
        tuned.save(gains_file)
        policies[name] = lambda arm, f=gains_file: pid_policy(f, arm.dt, arm.u_max)
        out[name] = {
            "gains": tuned.gains.to_dict(),
            "evaluations": tuned.evaluations,
            "tuning_score_deg": tuned.score_deg,
        }
    runs = {
        name: closed_loop(ctx, f"tracking_{name}", p, task(ctx, "five"))
        for name, p in policies.items()
    }
    for name, res in runs.items():
        per = five_point_errors(res)
        out[name] = out.get(name, {}) | {"per_target": per, "mean": float(np.mean(per))}
        out[name] |= res.metrics()
    figures.tracking(runs, ctx.out / "tracking.png")
    return out


def letters(ctx: Context) -> dict:
    """ "SMC" in a plane through IK and DDMPC: path errors on the strokes, mm."""
    parts: list = []

    def reference(start):
        ref, path, first = ts.letters_reference(ctx.cfg, start)
        parts.extend([path, first])
        return ref

    res = closed_loop(ctx, "letters", dsa_policy(ctx), reference)
    path, first = parts
    out = ts.letter_errors(res, path, first)
    out["joint"] = res.metrics()
    ts.plot_letters(res, path, first, ctx.out / "letters.png")
    return out


EXPERIMENTS = {
    "dsa_table": dsa_table,
    "solve_time_ms": solve_time,
    "sweep": sweep,
    "repeatability_mm": repeatability,
    "tracking_deg": tracking,
    "letters": letters,
}


def reproduce(
    out: Path,
    scale: Scale = QUICK,
    data_dir: Path | None = None,
    jobs: int | None = None,
    log: Callable[[str], None] = print,
    *,
    backend: Backend = "process",
    address: str | None = None,
    recorder: Callable[..., Recorder] = Recorder,
    cfg: ArmConfig | None = None,
    overwrite: bool = False,
    command: str | None = None,
) -> dict:
    """Run every experiment; write ``out/results.json``, ``out/REPORT.md``, tables, figures
    and recordings. Data are collected into ``out/data`` (resumable) unless ``data_dir``
    holds them (``fcra collect``; the first ``scale.samples`` of each are used).

    The collection and the sweep run ``jobs`` at a time on ``backend`` (``"process"`` or
    ``"ray"`` at ``address``, see :func:`fcra_sim.parallel.run_jobs`); the rest runs here.
    ``recorder`` makes every recording (:func:`fcra_sim.telemetry.recording.recorder_factory`, e.g.
    streaming to a live viewer too). ``cfg`` is the twin (``ArmConfig()`` when None, e.g. a
    calibrated one from ``--arm-config``): data are collected and every experiment runs on it.
    ``overwrite`` recollects files in ``out/data`` made with other settings or by another twin
    model (otherwise :class:`~fcra_sim.datasets.collection.CollectError`). ``command`` is
    the command line that made the run (``fcra reproduce`` passes its own), recorded in
    ``results.json`` with the machine (:func:`fcra_sim.parallel.machine`).

    Returns:
        The results (as in ``results.json``).
    """
    cfg = cfg or ArmConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    if data_dir is None:
        data_dir = out / "data"
        log(f"collecting {len(PAPER_PAYLOADS)} x {scale.samples} samples into {data_dir}")
        collect_payloads(
            PAPER_PAYLOADS, scale.samples, data_dir, seed=SEED, jobs=jobs, backend=backend,
            address=address, cfg=cfg, overwrite=overwrite, log=log,
        )  # fmt: skip
    data_dir = Path(data_dir)
    data = [d[: scale.samples] for d in load_all(data_dir)]
    parallel: JobOptions = {"backend": backend, "address": address, "workers": jobs}
    ctx = Context(
        out, data_dir, data, scale, cfg=cfg, parallel=parallel, recorder=recorder, log=log
    )
    identify(ctx)
    log(f"DSA probe at {PAYLOAD} kg picks dataset {ctx.index} ({ctx.selected.payload:g} kg)")
    results: dict = {
        "command": command,
        "machine": machine(),
        "scale": asdict(scale),
        "payload_kg": PAYLOAD,
        "seed": SEED,
        "loads_kg": [d.payload for d in data],
        "probe": {"selected": ctx.index, "scores": ctx.probe_scores},
        "seconds": {},
    }
    for key, experiment in EXPERIMENTS.items():
        log(f"{key} ...")
        t0 = time.perf_counter()
        results[key] = experiment(ctx)
        results["seconds"][key] = time.perf_counter() - t0
        log(f"{key}: {results['seconds'][key]:.1f} s")
    results["seconds"]["total"] = time.perf_counter() - t_all
    # NaN allowed: a diverged run's error must not cost the results of the whole run
    storage.write_json(out / "results.json", results, allow_nan=True)
    report.write_report(out, results)
    return results
