"""Automatic tuning of the PID baseline on the twin: worst case over payloads and seeds, and
never a gain set that fails a stability check.

A strawman PID makes every comparison worthless, so its gains are searched, not guessed:

1. The joint-to-motor map ``M`` is identified from a dataset
   (:func:`controllers.pid.identify_joint_to_motor_map`).
2. Each candidate (kp, ki, kd) is run in closed loop on the twin along two tuning routes
   (quintic moves between the paper's points with dwells, the same kind of motion the MPC is
   scored on, then a :data:`HOLD` s hold), at every tuning payload and noise seed. Its score
   is the *worst* mean absolute tracking error over those runs, in degrees
   (``RunResult.metrics()["mae_deg"]``); a run that fails :func:`check_run` scores
   :data:`FAILED`.
3. A coarse log-spaced grid over (kp, ki/kp, kd) (and, when none of it passes, a gentler
   one of lower integral ratios, :data:`GENTLE_GRID`), then Nelder-Mead in log-gains from
   its best point.
4. Before anything is returned, the best gains are *validated*: they and the same gains times
   ``margin`` (a gain margin: the loop must stay stable when the plant's gain grows by that
   factor, e.g. with a heavier load or stiffer cables) must pass :func:`check_run` at every
   tuning payload and seed. The best-scoring candidate that passes is returned;
   :class:`TuningError` when none does. So a tuner never ships gains that are only marginally
   stable (the single-seed, single-payload tuner before this one did: its gains rang at
   >= 1.5 kg with sensor seed 5).

:func:`check_run` (the stability check) fails a run that diverges (MuJoCo), comes within 3 % of
a joint stop, or whose error on the final hold (a still target: any motion left there is the
loop's own) does one of: stays far off (largest joint error over the hold's second half above
:data:`SETTLED_DEG`); grows (the error's oscillation, what is left after a
:data:`SMOOTH_S` s moving average, has an RMS in the hold's second half above
:data:`GROWTH_FACTOR` times the first half's; a slow drift, such as cable creep under a held
load, is not instability); rings (a joint's error over the hold swings more than
:data:`RING_DEG` peak to peak and crosses its mean at least
:data:`RING_CROSSINGS` times: an oscillation of +-1 deg or more still alive a second
after the move, such as the stick-slip limit cycle, period about 1 s, that kp 18, ki 36 keep
up at 1 kg; the smaller hunting of an integral against the twin's dry friction, and a slow
one-sided convergence, are not ringing).

Three PIDs of the comparison come from here: tuned at the nominal load (one payload), tuned
for the whole range (the worst case over payloads spanning it), and gain-scheduled on the
known payload (:func:`tune_schedule`: gains tuned at several loads, interpolated by
:class:`controllers.pid.GainSchedule`, validated at the loads between them too). The gains are
the same for every joint (three numbers); the map ``M`` carries the coupling.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import minimize

from controllers.pid import PID, GainSchedule, PIDGains, identify_joint_to_motor_map
from fcra_sim import storage
from fcra_sim.arm import Arm, ArmError
from fcra_sim.config import ArmConfig
from fcra_sim.control.episode import episode
from fcra_sim.control.policies import PIDPolicy
from fcra_sim.control.tasks import FIVE_POINTS
from fcra_sim.datasets.dataset import Dataset
from fcra_sim.loop import RunResult
from fcra_sim.reference import Reference
from fcra_sim.twin.kinematics import Kinematics
from fcra_sim.twin.sim_arm import SimArm

FAILED = 1e3
"""Score (deg) of a candidate with a failed run."""
HOLD = 3.0
"""Seconds the tuning reference holds its last point (the stability check's window)."""
SETTLED_DEG = 5.0
"""Largest joint error (deg) allowed over the last half of the final hold."""
RING_DEG = 2.0
"""Peak-to-peak joint error (deg) over the hold that, oscillating, is ringing."""
RING_CROSSINGS = 4
"""Mean crossings of a joint's error over the hold (two periods) that make it oscillating."""
GROWTH_FACTOR = 1.5
GROWTH_TOL_DEG = 0.02
"""The oscillation's RMS (deg) over the hold's second half may reach GROWTH_FACTOR times the
first half's plus this (noise allowance) before it counts as growing."""
SMOOTH_S = 0.5
"""Moving-average window (s) whose output, taken from the error, leaves its oscillation."""
JOINT_STOP = 0.97
"""Fraction of the joint range that counts as hitting the stop."""
GRID = tuple(itertools.product([2.0, 6.0, 18.0], [0.5, 2.0], [0.01, 0.1]))
"""The coarse grid: (kp [1/s], ki / kp [1/s], kd [-])."""
GENTLE_GRID = tuple(itertools.product([1.0, 3.0, 6.0], [0.125, 0.25], [0.01, 0.1]))
"""Tried next when no point of :data:`GRID` passes and the budget allows: lower integral
ratios, for an arm whose command delay makes the grid's integral ring (an arm with one more
control period of delay than the twin: every point of GRID fails there)."""


class TuningError(RuntimeError):
    """No candidate passed the stability check at every tuning payload and seed."""


@dataclass(frozen=True)
class TuningResult:
    """Tuned gains, the map and how they were found.

    Attributes:
        gains: the validated gains.
        joint_to_motor: M [m, c].
        score_deg: worst mean absolute error over the tuning runs, deg.
        evaluations: candidates scored.
        history: (kp, ki, kd) and score of every candidate, in order.
        payloads, seeds: what the worst case was taken over (kg; noise seeds).
        margin: the gain factor the validation ran at as well.
    """

    gains: PIDGains
    joint_to_motor: np.ndarray
    score_deg: float
    evaluations: int
    history: list[tuple[list[float], float]]
    payloads: tuple[float, ...] = (1.0,)
    seeds: tuple[int, ...] = (0,)
    margin: float = 1.0

    def to_dict(self) -> dict:
        return self.gains.to_dict() | {
            "joint_to_motor": self.joint_to_motor.tolist(),
            "score_mae_deg": self.score_deg,
            "evaluations": self.evaluations,
            "payloads_kg": list(self.payloads),
            "seeds": list(self.seeds),
            "margin": self.margin,
        }

    def save(self, path: Path) -> None:
        """Gains and map as JSON (``PIDGains`` fields plus ``joint_to_motor`` and the score),
        written atomically."""
        storage.write_json(path, self.to_dict())


@dataclass(frozen=True)
class ScheduleResult:
    """Gains tuned at several loads, interpolated on the known payload.

    Attributes:
        schedule: the gain schedule.
        joint_to_motor: M [m, c] shared by all loads.
        parts: the :class:`TuningResult` of each load.
        validated_at: the payloads (kg) the interpolated gains were validated at.
    """

    schedule: GainSchedule
    joint_to_motor: np.ndarray
    parts: tuple[TuningResult, ...]
    validated_at: tuple[float, ...] = field(default=())

    def save(self, path: Path) -> None:
        """The schedule and map as JSON (``GainSchedule.to_dict`` plus ``joint_to_motor``),
        written atomically."""
        d = self.schedule.to_dict() | {
            "joint_to_motor": self.joint_to_motor.tolist(),
            "score_mae_deg": [p.score_deg for p in self.parts],
            "validated_at_kg": list(self.validated_at),
        }
        storage.write_json(path, d)


TUNING_ROUTES = ((1, 2, 0), (3, 4, 0))
"""Indices into FIVE_POINTS of the two tuning routes: P2 (E_s), P3 (E_e), P1; P4, P5, P1."""


def tuning_reference(
    cfg: ArmConfig,
    start: np.ndarray,
    route: tuple[int, ...] = TUNING_ROUTES[0],
    move_time: float = 2.0,
) -> Reference:
    """Quintic moves from ``start`` through the points of ``route``, with 1 s dwells, then the
    last point held for :data:`HOLD` s more."""
    kin = Kinematics(cfg)
    goals = [kin.inverse(FIVE_POINTS[i]).joint_angles for i in route]
    total = len(goals) * (move_time + 1.0) + HOLD
    return Reference.via_points(
        np.vstack([start, *goals]), move_time, cfg.control_dt, 1.0, total_time=total
    )


def check_run(result: RunResult, cfg: ArmConfig, hold: float = HOLD) -> str | None:
    """Why a tuning run fails the stability check, or None when it passes (module docstring).

    Args:
        result: a run whose reference ends with ``hold`` s on a still target.
        cfg: the arm (joint range).
        hold: length of the final hold, s.
    """
    if not np.all(np.isfinite(result.y)):
        return "diverged"
    if np.abs(result.y).max() > JOINT_STOP * cfg.joint_range:
        return "joint limit"
    n = round(hold / cfg.control_dt)
    err = np.rad2deg(result.y[-n:] - result.y_ref[-n:])
    second = err[n // 2 :]
    if np.abs(second).max() > SETTLED_DEG:
        return "not settled"
    w = max(round(SMOOTH_S / cfg.control_dt), 1)
    smooth = np.stack([np.convolve(e, np.ones(w) / w, mode="same") for e in err.T], axis=1)
    wiggle = (err - smooth)[w // 2 : n - w // 2]  # the ends of the average are biased
    half = len(wiggle) // 2
    rms_first, rms_second = (np.sqrt(np.mean(x**2)) for x in (wiggle[:half], wiggle[half:]))
    if rms_second > GROWTH_FACTOR * rms_first + GROWTH_TOL_DEG:
        return "growing"
    swing = np.ptp(err, axis=0)
    centred = np.sign(err - err.mean(axis=0))
    crossings = np.sum(centred[1:] * centred[:-1] < 0, axis=0)
    if np.any((swing > RING_DEG) & (crossings >= RING_CROSSINGS)):
        return "rings"
    return None


@dataclass(frozen=True)
class TrialJob:
    """One tuning run (picklable for a worker)."""

    gains: tuple[float, float, float]
    joint_to_motor: np.ndarray
    cfg: ArmConfig
    payload: float
    seed: int
    route: tuple[int, ...]


def trial(job: TrialJob) -> tuple[float, str | None]:
    """(mean absolute error in deg, failure reason or None) of one tuning run."""
    cfg = job.cfg

    def make_policy(arm: Arm) -> PIDPolicy:
        pid = PID(PIDGains(*job.gains), job.joint_to_motor, arm.dt, -arm.u_max, arm.u_max)
        return PIDPolicy(pid, arm.dt)

    try:
        result = episode(
            SimArm(cfg, payload=job.payload, seed=job.seed),
            make_policy,
            lambda start: tuning_reference(cfg, start, job.route),
        )
    except ArmError:
        return FAILED, "diverged"
    return result.metrics()["mae_deg"], check_run(result, cfg)


Mapper = Callable[[Callable[[Any], Any], Sequence[Any]], list[Any]]
"""``mapper(fn, jobs) -> [fn(job) for job in jobs]``, possibly in parallel."""


def _serial(fn: Callable[[Any], Any], jobs: Sequence[Any]) -> list[Any]:
    return [fn(j) for j in jobs]


def _jobs(
    gains: Sequence[float],
    M: np.ndarray,
    cfg: ArmConfig,
    payloads: Sequence[float],
    seeds: Sequence[int],
) -> list[TrialJob]:
    """Every (payload, seed, route) run of one candidate; route k of seed s runs with noise
    seed ``len(TUNING_ROUTES) * s + k`` (distinct for every pair)."""
    g = tuple(float(x) for x in gains)
    return [
        TrialJob(g, M, cfg, float(p), len(TUNING_ROUTES) * int(s) + k, route)
        for p in payloads
        for s in seeds
        for k, route in enumerate(TUNING_ROUTES)
    ]


def _score(results: Sequence[tuple[float, str | None]]) -> float:
    """Worst MAE over a candidate's runs; FAILED if any run failed."""
    if any(reason is not None for _, reason in results):
        return FAILED
    return max(mae for mae, _ in results)


def evaluate(
    gains: PIDGains,
    M: np.ndarray,
    cfg: ArmConfig,
    payloads: Sequence[float] = (1.0,),
    seeds: Sequence[int] = (0,),
    mapper: Mapper = _serial,
) -> float:
    """Worst mean absolute tracking error (deg) of the PID over the tuning routes, payloads
    and seeds; FAILED if any run fails the stability check."""
    g = [float(np.mean(gains.kp)), float(np.mean(gains.ki)), float(np.mean(gains.kd))]
    return _score(mapper(trial, _jobs(g, M, cfg, payloads, seeds)))


def _validate(
    candidates: Sequence[list[float]],
    M: np.ndarray,
    cfg: ArmConfig,
    payloads: Sequence[float],
    seeds: Sequence[int],
    margin: float,
    mapper: Mapper,
    scored: bool = True,
) -> int | None:
    """Index of the first candidate whose gains and gains * margin pass every check.

    ``scored``: the candidates' own runs at these payloads and seeds already passed (they
    were scored, deterministically, on the same runs), so only the margin runs are made.
    """
    for i, g in enumerate(candidates):
        jobs = [] if scored else _jobs(g, M, cfg, payloads, seeds)
        if margin != 1.0:
            jobs += _jobs([margin * x for x in g], M, cfg, payloads, seeds)
        if all(reason is None for _, reason in mapper(trial, jobs)):
            return i
    return None


def tune_pid(
    dataset: Dataset,
    cfg: ArmConfig | None = None,
    max_evaluations: int = 60,
    seed: int = 0,
    payloads: Sequence[float] | None = None,
    seeds: Sequence[int] | None = None,
    margin: float = 1.25,
    mapper: Mapper = _serial,
    joint_to_motor: np.ndarray | None = None,
) -> TuningResult:
    """Search PID gains (module docstring) for the worst case over ``payloads`` x ``seeds``.

    Args:
        dataset: gives the joint-to-motor map (unless ``joint_to_motor``) and the arm.
        cfg: the arm; the dataset's when None.
        max_evaluations: candidates scored (the 12-point grid, the gentle grid when none of
            it passes, then Nelder-Mead).
        seed: noise seed of the runs when ``seeds`` is None.
        payloads: tuning payloads, kg (default: the dataset's).
        seeds: noise seeds (each route adds its index).
        margin: gain factor the validation also runs at (1 skips that part).
        mapper: runs a list of jobs (e.g. in parallel); the default runs them here.
        joint_to_motor: M [m, c] to use instead of identifying it from ``dataset``.

    Raises:
        TuningError: no scored candidate passes the validation.
    """
    cfg = cfg or ArmConfig.from_dict(dataset.meta["arm_config"])
    M = (
        identify_joint_to_motor_map(dataset.y, dataset.motor_angles)
        if joint_to_motor is None
        else np.asarray(joint_to_motor, dtype=float)
    )
    payloads = tuple(float(p) for p in (payloads or (dataset.payload,)))
    seeds = tuple(int(s) for s in (seeds or (seed,)))
    if not margin >= 1.0:
        raise ValueError(f"tune_pid: margin must be >= 1, got {margin!r}")
    history: list[tuple[list[float], float]] = []

    def record(log_gains: Sequence[np.ndarray], results: list) -> list[float]:
        n = len(results) // len(log_gains)
        values = []
        for k, lg in enumerate(log_gains):
            value = _score(results[k * n : (k + 1) * n])
            history.append(([float(x) for x in np.exp(lg)], value))
            values.append(value)
        return values

    def score(log_gains: np.ndarray) -> float:
        return record(
            [log_gains], mapper(trial, _jobs(np.exp(log_gains), M, cfg, payloads, seeds))
        )[0]

    starts = [np.log([kp, kp * ratio, kd]) for kp, ratio, kd in GRID][:max_evaluations]
    grid_jobs = [j for lg in starts for j in _jobs(np.exp(lg), M, cfg, payloads, seeds)]
    grid_scores = record(starts, mapper(trial, grid_jobs))  # the grid runs all at once
    budget = max_evaluations - len(starts)
    if budget > 0 and min(grid_scores) >= FAILED:
        gentle = [np.log([kp, kp * ratio, kd]) for kp, ratio, kd in GENTLE_GRID][:budget]
        gentle_jobs = [j for lg in gentle for j in _jobs(np.exp(lg), M, cfg, payloads, seeds)]
        grid_scores += record(gentle, mapper(trial, gentle_jobs))
        starts += gentle
        budget -= len(gentle)
    if budget > 0:
        best = starts[int(np.argmin(grid_scores))]
        minimize(
            score,
            best,
            method="Nelder-Mead",
            options={"maxfev": budget, "xatol": 0.05, "fatol": 1e-3},
        )
    ranked = sorted((h for h in history if h[1] < FAILED), key=lambda h: h[1])
    chosen = _validate([g for g, _ in ranked], M, cfg, payloads, seeds, margin, mapper)
    if chosen is None:
        raise TuningError(
            f"no PID gains of {len(history)} candidates stay stable at payloads {payloads} kg, "
            f"seeds {seeds} with gain margin {margin}"
        )
    (kp, ki, kd), value = ranked[chosen]
    return TuningResult(
        PIDGains(kp, ki, kd), M, value, len(history), history, payloads, seeds, margin
    )


def tune_schedule(
    datasets: Sequence[Dataset],
    loads: Sequence[float],
    cfg: ArmConfig | None = None,
    max_evaluations: int = 40,
    seeds: Sequence[int] = (0,),
    margin: float = 1.25,
    mapper: Mapper = _serial,
    joint_to_motor: np.ndarray | None = None,
    refinements: int = 2,
) -> ScheduleResult:
    """Gain schedule: PID gains tuned at each of ``loads`` (kg), then validated, interpolated,
    at the midpoints between neighbouring loads (gains no tuning run saw). A midpoint whose
    interpolated gains fail is tuned itself and joins the schedule, for up to
    ``refinements`` rounds.

    The map ``M`` is one for all loads: ``joint_to_motor``, or identified on the dataset
    nearest the middle of ``loads``.

    Raises:
        TuningError: a load's tuning fails, or a midpoint still fails after the refinements.
    """
    loads = tuple(sorted(float(p) for p in loads))
    if not datasets:
        raise ValueError("tune_schedule: no datasets")
    middle = 0.5 * (loads[0] + loads[-1])
    ref = min(datasets, key=lambda d: abs(d.payload - middle))
    cfg = cfg or ArmConfig.from_dict(ref.meta["arm_config"])
    M = (
        identify_joint_to_motor_map(ref.y, ref.motor_angles)
        if joint_to_motor is None
        else np.asarray(joint_to_motor, dtype=float)
    )

    def tune_at(p: float) -> TuningResult:
        return tune_pid(ref, cfg, max_evaluations, payloads=(p,), seeds=seeds, margin=margin,
                        mapper=mapper, joint_to_motor=M)  # fmt: skip

    parts = {p: tune_at(p) for p in loads}
    checked: set[float] = set()
    for round_ in range(refinements + 1):
        schedule = GainSchedule(tuple(parts), tuple(r.gains for r in parts.values()))
        failing = []
        for a, b in itertools.pairwise(schedule.payloads):
            p = 0.5 * (a + b)
            g = schedule.at(p)
            gains = [float(np.mean(g.kp)), float(np.mean(g.ki)), float(np.mean(g.kd))]
            checked.add(p)
            if _validate([gains], M, cfg, (p,), seeds, margin, mapper, scored=False) is None:
                failing.append(p)
        if not failing:
            validated = tuple(sorted(set(parts) | checked))
            return ScheduleResult(schedule, M, tuple(parts.values()), validated)
        if round_ < refinements:
            parts = dict(sorted((parts | {p: tune_at(p) for p in failing}).items()))
    raise TuningError(
        f"the gain schedule's interpolated gains fail the check at {failing} kg after "
        f"{refinements} refinements"
    )
