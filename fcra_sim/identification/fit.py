"""Calibrate the twin to recordings of an arm: physics, drive gains, delay, encoder offsets.

The twin of a candidate :class:`~fcra_sim.config.ArmConfig` replays each recording's commands
open loop (:func:`fcra_sim.identification.replay.replay`); the residuals are its joint angles
plus the encoder offsets minus the recorded ones (rad) and its motor angles minus the
recorded ones (rad, weighted into joint radians), on every ``stride``-th sample of the
fitted segments (:func:`fcra_sim.identification.recordings.split`). :func:`calibrate` fits:

1. **the command delay** (``latency_steps``, whole physics steps): first estimated from the
   recordings alone, as the lag of the impulse response from commands to motor-angle
   increments against the same response of the starting twin's replay (least-squares FIR
   per motor; it also gives a first drive gain per motor, the ratio of their sums); then a
   grid search of replays around it on the motor residuals, and again around the fitted
   delay on all residuals once the physics is fitted;
2. **the drive gains** (``drive_gain``, one per motor) and **the physics** (``parameters``,
   positive scalars): ``scipy.optimize.least_squares`` (trust-region reflective) on their
   logarithms, physics within a factor :data:`BOUND` of the start, gains within
   :data:`GAIN_BOUND`, forward-difference Jacobians of parallel replays
   (:func:`fcra_sim.parallel.run_jobs`) and a progress bar;
3. **the joint-encoder offsets** (``joint_encoder_offset``, signed, one per joint): solved
   linearly inside every residual evaluation (the mean difference over all fitted samples),
   so the solver never sees them;
4. **the joint-encoder noise** (``joint_encoder_noise``): from the sample-to-sample
   differences of the fitted residuals (the replay is noise-free, the model error smooth),
   less the quantization the twin adds itself.

Held-out error: the replay RMSE (deg) on the held-out segments, per joint and payload, of
the starting twin and the fitted one. Uncertainty (:mod:`fcra_sim.identification.uncertainty`):
HAC sandwich standard errors from the solver's Jacobian, parameters at a bound, pairs the data
cannot tell apart, parameters the data do not determine, and the residual's structure.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from tqdm import tqdm

from fcra_sim import storage
from fcra_sim.config import ArmConfig
from fcra_sim.identification import uncertainty
from fcra_sim.identification.recordings import (
    Recording,
    RecordingError,
    Segment,
    check_recording,
    split,
)
from fcra_sim.identification.replay import (
    gains,
    joint_residuals,
    motor_residuals,
    offsets,
    replay,
)
from fcra_sim.parallel import run_jobs

DEFAULT_PARAMETERS = (
    "cable_ea",
    "cable_pretension",
    "cable_damping",
    "guide_friction",
    "joint_damping",
    "motor_kp",
)
"""Physics fitted when none are named: the cable, friction, damping and drive parameters a
replay of excitation data identifies."""
FITTABLE = (
    *DEFAULT_PARAMETERS,
    "joint_friction",
    "guide_wrap",
    "joint_armature",
    "link_mass",
    "creep_recoverable",
    "creep_permanent_rate",
    "motor_damping_ratio",
)
"""Every physical parameter :func:`calibrate` can fit (positive reals)."""
BOUND = 4.0
"""A fitted physical parameter stays within [start / BOUND, start * BOUND]."""
GAIN_BOUND = 1.5
"""A fitted drive gain stays within [start / GAIN_BOUND, start * GAIN_BOUND]."""
DIFF_STEP = 0.02
"""Forward-difference step on the log of a physical parameter (2 %): large enough to see
through the stick-slip of dry friction, small against the parameters' uncertainty."""
GAIN_STEP = 0.005
"""Forward-difference step on the log of a drive gain (0.5 %): replays are nearly linear in
it, and it must be found to 2 %."""
MAX_ITERATIONS = 20
"""Jacobian evaluations of a least-squares solve at most, by default: the stand-in arm's fit
(``benchmarks/bench_calibrate.py``) converges in 13."""
TOLERANCE = 1e-6
"""The solver stops when the cost or the log-parameters change by less than this (relative):
far below what the data determine, and it saves iterations that change nothing."""
MAX_DELAY_PERIODS = 3
"""The delay search covers 0 to this many control periods."""
FIR_PERIODS = MAX_DELAY_PERIODS + 3
"""Taps of the command -> motor-increment impulse response that estimates the delay."""
GRID_HALF_WIDTH = 2
"""The grid search tries this many physics steps either side of the estimate."""
GRID_SAMPLES = 2000
"""Samples of each fitted segment the first delay grid search replays."""


@dataclass
class Calibration:
    """What :func:`calibrate` found.

    Attributes:
        start, fitted: the starting and the fitted configs.
        parameters: the fitted physics, by name (the drive gains are ``drive_gain[i]``).
        log_std: [p] HAC standard error of each fitted log-parameter (physics, then gains):
            relative standard errors.
        correlation: [p, p] their correlations.
        at_bound: names of the parameters that ended at a bound.
        correlated: pairs with ``|correlation| > 0.95``.
        undetermined: names with a standard error over 25 %.
        structure: the residual's structure (:class:`~.uncertainty.Structure`).
        delay_costs: ``{steps: cost}`` of the last delay grid search.
        converged: whether the last least-squares solve met its tolerance (False: it
            stopped at ``max_iterations``; the standard errors assume a converged fit).
        fit_rmse_deg, holdout_rmse_deg: (start, fitted) joint RMS replay error, deg (the
            held-out one None when nothing is held out).
        holdout_per_joint_deg: ``{payload: {"start": [2n], "fitted": [2n]}}``, deg.
        split_rule: which samples were held out, in words.
        names: the recordings' names.
        evaluations: replays run; seconds: wall time.
        series: a held-out replay (time, recorded, start, fitted), for the figure.
    """

    start: ArmConfig
    fitted: ArmConfig
    parameters: tuple[str, ...]
    log_std: np.ndarray
    correlation: np.ndarray
    at_bound: list[str]
    correlated: list[dict]
    undetermined: list[str]
    structure: list[uncertainty.Structure]
    delay_costs: dict[int, float]
    converged: bool
    fit_rmse_deg: tuple[float, float]
    holdout_rmse_deg: tuple[float | None, float | None]
    holdout_per_joint_deg: dict[float, dict[str, list[float]]]
    split_rule: str
    names: list[str]
    evaluations: int
    seconds: float
    series: dict = field(default_factory=dict, repr=False)

    @property
    def labels(self) -> list[str]:
        """The fitted log-parameters' names: the physics, then ``drive_gain[i]``."""
        return [*self.parameters, *(f"drive_gain[{i}]" for i in range(self.start.n_motors))]

    def table(self) -> list[dict]:
        """One row per fitted parameter (physics, gains, delay, offsets, noise): start ->
        fitted, change and standard error (%), flags."""
        values = [(p, getattr(self.start, p), getattr(self.fitted, p)) for p in self.parameters]
        values += [
            (f"drive_gain[{i}]", a, b)
            for i, (a, b) in enumerate(zip(gains(self.start), gains(self.fitted), strict=True))
        ]
        rows = []
        for (name, a, b), sd in zip(values, self.log_std, strict=True):
            rows.append(
                {
                    "parameter": name,
                    "start": float(a),
                    "fitted": float(b),
                    "change_pct": 100.0 * (b / a - 1.0),
                    "std_pct": 100.0 * float(sd),
                    "at_bound": name in self.at_bound,
                    "undetermined": name in self.undetermined,
                }
            )
        rows.append(
            {
                "parameter": "latency_steps",
                "start": self.start.latency_steps,
                "fitted": self.fitted.latency_steps,
                "unit": "physics steps",
            }
        )
        for j, (a, b) in enumerate(zip(offsets(self.start), offsets(self.fitted), strict=True)):
            rows.append(
                {
                    "parameter": f"joint_encoder_offset[{j}]",
                    "start": float(a),
                    "fitted": float(b),
                    "unit": "rad",
                }
            )
        rows.append(
            {
                "parameter": "joint_encoder_noise",
                "start": self.start.joint_encoder_noise,
                "fitted": self.fitted.joint_encoder_noise,
                "unit": "rad",
            }
        )
        return rows

    def warnings(self) -> list[str]:
        """Plain sentences on what not to trust."""
        out = (
            []
            if self.converged
            else [
                "the solver stopped at its iteration limit before converging: the parameters and "
                "their standard errors may not be final (raise --iterations)"
            ]
        )
        out += [f"{p} ended at its bound: the fit wanted it further" for p in self.at_bound]
        out += [
            f"{c['a']} and {c['b']} cannot be told apart (correlation {c['correlation']:+.3f})"
            for c in self.correlated
        ]
        out += [
            f"{p} is not determined by these data (standard error over "
            f"{uncertainty.UNDETERMINED:.0%})"
            for p in self.undetermined
        ]
        out += [s.sentence() for s in self.structure if s.structured]
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "recordings": self.names,
            "split": self.split_rule,
            "parameters": self.table(),
            "correlation": {"labels": self.labels, "matrix": self.correlation.tolist()},
            "at_bound": self.at_bound,
            "correlated_pairs": self.correlated,
            "undetermined": self.undetermined,
            "residual_structure": [s.__dict__ for s in self.structure],
            "warnings": self.warnings(),
            "converged": self.converged,
            "delay_grid_cost": {str(k): v for k, v in sorted(self.delay_costs.items())},
            "fit_rmse_deg": {"start": self.fit_rmse_deg[0], "fitted": self.fit_rmse_deg[1]},
            "holdout_rmse_deg": {
                "start": self.holdout_rmse_deg[0],
                "fitted": self.holdout_rmse_deg[1],
            },
            "holdout_per_payload_joint_deg": {
                f"{p:g}": v for p, v in sorted(self.holdout_per_joint_deg.items())
            },
            "evaluations": self.evaluations,
            "seconds": self.seconds,
        }


# -- replays in parallel --------------------------------------------------------------------
def _replay_job(job: tuple[ArmConfig, Segment], shared: list) -> tuple[np.ndarray, np.ndarray]:
    cfg, segment = job
    return replay(cfg, shared[segment.index], segment)


class Replayer:
    """Replays of configs on segments through the project's pool, counted on a progress bar.

    Args:
        recordings: what the segments index.
        options: :func:`~fcra_sim.parallel.run_jobs` keywords (``backend``, ``workers``...).
        bar: the progress bar (one tick per replay).
    """

    def __init__(self, recordings: Sequence[Recording], options: dict[str, Any], bar: tqdm):
        self.data = [r.data for r in recordings]
        self.options = options
        self.bar = bar

    def __call__(
        self, configs: Sequence[ArmConfig], segments: Sequence[Segment]
    ) -> list[list[tuple[np.ndarray, np.ndarray]]]:
        """``out[k][s]``: config ``k`` replayed on segment ``s``."""
        jobs = [(c, s) for c in configs for s in segments]
        results: dict[int, Any] = {}
        index = {id(j): i for i, j in enumerate(jobs)}
        for job, result in run_jobs(_replay_job, jobs, shared=self.data, **self.options):
            results[index[id(job)]] = result
            self.bar.update(1)
        n = len(segments)
        return [[results[k * n + s] for s in range(n)] for k in range(len(configs))]


# -- residuals ------------------------------------------------------------------------------
@dataclass
class Residuals:
    """The stacked residual vector of a set of replays and what it was made of.

    Attributes:
        vector: [n] joint (rad) and weighted motor residuals, sample by sample.
        rows: per segment ``(samples, channels)`` (:func:`~.uncertainty.hac_covariance`).
        offset: [2n] the joint-encoder offsets used, rad.
        joints: per segment [n_k, 2n] joint residuals on the scored samples, rad.
    """

    vector: np.ndarray
    rows: list[tuple[int, int]]
    offset: np.ndarray
    joints: list[np.ndarray]


def stack_residuals(
    runs: Sequence[tuple[np.ndarray, np.ndarray]],
    recordings: Sequence[Recording],
    segments: Sequence[Segment],
    stride: int,
    offset: np.ndarray | None = None,
    motors_only: bool = False,
) -> Residuals:
    """Residuals of ``runs`` (one per segment) on every ``stride``-th scored sample;
    ``offset`` None solves the joint offsets (:func:`~.replay.joint_residuals`)."""
    picks = [slice(s.scored_from, s.stop, stride) for s in segments]
    recorded = [recordings[s.index].data for s in segments]
    y_rec = [ds.y[p] for ds, p in zip(recorded, picks, strict=True)]
    joints, offset = joint_residuals(
        [y[p] for (y, _), p in zip(runs, picks, strict=True)], y_rec, offset
    )
    blocks, rows = [], []
    for (_, theta), ds, p, dy in zip(runs, recorded, picks, joints, strict=True):
        dm = motor_residuals(theta[p], ds.motor_angles[p])
        block = dm if motors_only else np.hstack([dy, dm])
        blocks.append(block.ravel())
        rows.append(block.shape)
    return Residuals(np.concatenate(blocks), rows, offset, joints)


# -- the delay ------------------------------------------------------------------------------
def impulse_response(u: np.ndarray, theta: np.ndarray, dt: float, taps: int) -> np.ndarray:
    """[taps, 3n] least-squares FIR from commands ``u`` [N, 3n] (rad/s) to motor-angle
    increments ``theta[t+1] - theta[t]`` (rad), per motor, in units of ``dt`` s of command:
    ``h[l, i]`` is the share of ``u[t - l, i] dt`` that shows in the increment after ``t``."""
    du = np.diff(theta, axis=0)
    n = len(du)
    h = np.empty((taps, u.shape[1]))
    for i in range(u.shape[1]):
        x = np.stack([np.r_[np.zeros(lag), u[: n - lag, i]] * dt for lag in range(taps)], axis=1)
        h[:, i], *_ = np.linalg.lstsq(x[taps:], du[taps:, i], rcond=None)
    return h


def delay_and_gain_estimate(
    recorded: Sequence[tuple[np.ndarray, np.ndarray]],
    replayed: Sequence[tuple[np.ndarray, np.ndarray]],
    cfg: ArmConfig,
) -> tuple[int, np.ndarray]:
    """The delay (physics steps) and drive gains [3n] the recordings show, from the lag and
    sum of their command -> motor impulse responses against the twin of ``cfg``'s.

    Args:
        recorded, replayed: per segment (commands [N, 3n], motor angles [N, 3n]) of the arm
            and of the twin's replay of the same commands.
    """

    def response(pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        u = np.concatenate([a for a, _ in pairs])
        th = np.concatenate([b for _, b in pairs])
        return impulse_response(u, th, cfg.control_dt, FIR_PERIODS)

    h_arm, h_twin = response(recorded), response(replayed)
    lags = np.arange(FIR_PERIODS)[:, None]
    lag_arm = (lags * h_arm).sum(axis=0) / h_arm.sum(axis=0)
    lag_twin = (lags * h_twin).sum(axis=0) / h_twin.sum(axis=0)
    steps = cfg.latency_steps + float(np.median(lag_arm - lag_twin)) * cfg.substeps
    gain = gains(cfg) * h_arm.sum(axis=0) / h_twin.sum(axis=0)
    return int(np.clip(round(steps), 0, MAX_DELAY_PERIODS * cfg.substeps)), gain


# -- the fit --------------------------------------------------------------------------------
def calibrate(
    recordings: Sequence[Recording],
    start: ArmConfig | None = None,
    parameters: Sequence[str] = DEFAULT_PARAMETERS,
    *,
    holdout: float = 0.25,
    holdout_files: Sequence[str] = (),
    fit_gains: bool = True,
    fit_delay: bool = True,
    stride: int = 2,
    max_iterations: int = MAX_ITERATIONS,
    parallel: dict[str, Any] | None = None,
    show_progress: bool = True,
) -> Calibration:
    """Fit the twin to ``recordings`` (module docstring).

    Args:
        recordings: of one arm, any payloads (checked: :func:`~.recordings.check_recording`).
        start: the config to start from (default ``ArmConfig()``); fields not fitted stay.
        parameters: physics names from :data:`FITTABLE`.
        holdout, holdout_files: what is held out (:func:`~.recordings.split`).
        fit_gains, fit_delay: fit the drive gains and the delay (both by default).
        stride: residuals on every ``stride``-th sample (the replay runs every one).
        max_iterations: Jacobian evaluations of each least-squares solve at most.
        parallel: :func:`~fcra_sim.parallel.run_jobs` keywords (``backend``, ``address``,
            ``workers``; default: local processes on every core).
        show_progress: a tqdm bar of replays.

    Raises:
        RecordingError: a recording the twin cannot replay (named), or a bad split.
        ValueError: an unknown parameter or a start value that is not positive.
    """
    start = start or ArmConfig()
    recordings = list(recordings)
    parameters = tuple(parameters)
    _check_request(recordings, start, parameters)
    fitted_segments, held_segments, rule = split(recordings, holdout, holdout_files)
    names = [*parameters, *(f"drive_gain[{i}]" for i in range(start.n_motors))]
    t0 = time.perf_counter()
    bar = tqdm(desc="calibrate: replays", unit="replay", disable=not show_progress)
    replays = Replayer(recordings, parallel or {}, bar)
    gain0 = gains(start)
    n_phys = len(parameters)
    x_start = np.log([*(getattr(start, p) for p in parameters), *gain0])
    lower = np.r_[x_start[:n_phys] - math.log(BOUND), x_start[n_phys:] - math.log(GAIN_BOUND)]
    upper = np.r_[x_start[:n_phys] + math.log(BOUND), x_start[n_phys:] + math.log(GAIN_BOUND)]
    steps = np.r_[np.full(n_phys, DIFF_STEP), np.full(start.n_motors, GAIN_STEP)]
    free = np.r_[np.ones(n_phys, dtype=bool), np.full(start.n_motors, fit_gains)]

    def config(x: np.ndarray, delay: int, offset: np.ndarray | None = None) -> ArmConfig:
        values = np.exp(x)
        changes: dict[str, Any] = {p: float(v) for p, v in zip(parameters, values, strict=False)}
        changes["drive_gain"] = tuple(float(g) for g in values[n_phys:])
        changes["latency_steps"] = int(delay)
        if offset is not None:
            changes["joint_encoder_offset"] = tuple(float(o) for o in offset)
        return start.replace(**changes)

    # 1. the delay (and first gains) from the impulse responses, then a grid of replays
    start_runs = replays([start], fitted_segments)[0]
    delay, x = start.latency_steps, x_start.copy()
    delay_costs: dict[int, float] = {}
    if fit_delay or fit_gains:
        pairs = [
            (recordings[s.index].data.u[: s.stop], recordings[s.index].data.motor_angles[: s.stop])
            for s in fitted_segments
        ]
        replayed = [(u, th) for (u, _), (_, th) in zip(pairs, start_runs, strict=True)]
        delay_est, gain_est = delay_and_gain_estimate(pairs, replayed, start)
        if fit_gains:
            x[n_phys:] = np.clip(np.log(gain_est), lower[n_phys:], upper[n_phys:])
        if fit_delay:
            short = [Segment(s.index, min(s.stop, GRID_SAMPLES), 0) for s in fitted_segments]
            delay, delay_costs = _grid(
                partial(config, x), delay_est, short, replays, recordings, stride, True
            )

    # 2. gains and physics by least squares on the free log-parameters z = x[free], the
    # delay searched again around the fit
    fixed = x.copy()

    def expand(z: np.ndarray) -> np.ndarray:
        full = fixed.copy()
        full[free] = z
        return full

    def config_free(z: np.ndarray, delay: int, offset: np.ndarray | None = None) -> ArmConfig:
        return config(expand(z), delay, offset)

    solve = _Solver(
        config_free, fitted_segments, replays, recordings, stride, steps[free], upper[free]
    )
    z = x[free]
    converged = True
    for attempt in range(2):
        if z.size:
            result = least_squares(
                solve.residuals,
                z,
                jac=solve.jacobian,
                args=(delay,),
                bounds=(lower[free], upper[free]),
                method="trf",
                x_scale=1.0,
                ftol=TOLERANCE,
                xtol=TOLERANCE,
                max_nfev=max_iterations if attempt == 0 else max(2, max_iterations // 2),
            )
            z, converged = result.x, result.status > 0  # status 0: stopped at max_nfev
        if not fit_delay:
            break
        new_delay, delay_costs = _grid(
            partial(config_free, z), delay, fitted_segments, replays, recordings, stride, False
        )
        if new_delay == delay:
            break
        delay = new_delay
    x = expand(z)

    # 3. offsets, noise, uncertainty, held-out errors
    best = solve.residuals_of(z, delay)
    fitted = config(x, delay, np.clip(best.offset, -0.2, 0.2))
    fitted = fitted.replace(joint_encoder_noise=_noise(best.joints, start))
    cov = np.zeros((len(x), len(x)))
    if z.size:
        jac = solve.jacobian(z, delay)
        cov[np.ix_(free, free)] = uncertainty.hac_covariance(jac, best.vector, best.rows)
    fitted_runs = replays([fitted], fitted_segments)[0]
    velocities = [
        np.gradient(y[s.scored_from : s.stop : stride], stride * start.control_dt, axis=0)
        for (y, _), s in zip(fitted_runs, fitted_segments, strict=True)
    ]
    structure = uncertainty.residual_structure(
        best.joints, velocities, [recordings[s.index].data.payload for s in fitted_segments]
    )
    fit_rmse = (
        _rmse_deg(stack_residuals(start_runs, recordings, fitted_segments, 1, offsets(start))),
        _rmse_deg(stack_residuals(fitted_runs, recordings, fitted_segments, 1, offsets(fitted))),
    )
    if held_segments:
        held = held_out_errors([start, fitted], recordings, held_segments, replays)
    else:
        held = {"pooled": [None, None], "per_payload": {}, "series": {}}
    bar.close()
    series = held.pop("series")
    return Calibration(
        start=start,
        fitted=fitted,
        parameters=parameters,
        **uncertainty.spread(names, x, lower, upper, free, cov),
        structure=structure,
        delay_costs=delay_costs,
        converged=converged,
        fit_rmse_deg=fit_rmse,
        holdout_rmse_deg=(held["pooled"][0], held["pooled"][1]),
        holdout_per_joint_deg={
            p: {"start": v[0], "fitted": v[1]} for p, v in held["per_payload"].items()
        },
        split_rule=rule,
        names=[r.name for r in recordings],
        evaluations=bar.n,
        seconds=time.perf_counter() - t0,
        series=series,
    )


class _Solver:
    """The residual function and its parallel forward-difference Jacobian, cached by point."""

    def __init__(
        self,
        config: Callable[[np.ndarray, int], ArmConfig],
        segments: Sequence[Segment],
        replays: Replayer,
        recordings: Sequence[Recording],
        stride: int,
        steps: np.ndarray,
        upper: np.ndarray,
    ):
        self.config, self.segments, self.replays = config, segments, replays
        self.recordings, self.stride, self.steps, self.upper = recordings, stride, steps, upper
        self.cache: dict[bytes, Residuals] = {}

    def residuals_of(self, x: np.ndarray, delay: int) -> Residuals:
        key = x.tobytes() + delay.to_bytes(4, "little")
        if key not in self.cache:
            runs = self.replays([self.config(x, delay)], self.segments)[0]
            self.cache[key] = stack_residuals(runs, self.recordings, self.segments, self.stride)
            self.replays.bar.set_postfix(cost=f"{0.5 * np.sum(self.cache[key].vector ** 2):.4g}")
        return self.cache[key]

    def residuals(self, x: np.ndarray, delay: int) -> np.ndarray:
        return self.residuals_of(x, delay).vector

    def jacobian(self, x: np.ndarray, delay: int) -> np.ndarray:
        f0 = self.residuals(x, delay)
        h = np.where(x + self.steps <= self.upper, self.steps, -self.steps)
        shifted = [x + np.eye(len(x))[k] * h[k] for k in range(len(x))]
        runs = self.replays([self.config(xk, delay) for xk in shifted], self.segments)
        cols = [
            stack_residuals(r, self.recordings, self.segments, self.stride).vector for r in runs
        ]
        return np.stack([(c - f0) / hk for c, hk in zip(cols, h, strict=True)], axis=1)


def _grid(
    config_of: Callable[[int], ArmConfig],
    centre: int,
    segments: Sequence[Segment],
    replays: Replayer,
    recordings: Sequence[Recording],
    stride: int,
    motors_only: bool,
) -> tuple[int, dict[int, float]]:
    """The delay (physics steps) of least cost within ``GRID_HALF_WIDTH`` of ``centre``,
    walking on while the best is at an edge; the costs tried."""
    costs: dict[int, float] = {}
    limit = MAX_DELAY_PERIODS * config_of(0).substeps
    best = centre
    while True:
        todo = [
            d
            for d in range(best - GRID_HALF_WIDTH, best + GRID_HALF_WIDTH + 1)
            if 0 <= d <= limit and d not in costs
        ]
        if not todo:
            return best, costs
        runs = replays([config_of(d) for d in todo], segments)
        for d, r in zip(todo, runs, strict=True):
            res = stack_residuals(r, recordings, segments, stride, motors_only=motors_only)
            costs[d] = 0.5 * float(np.sum(res.vector**2))
        best = min(costs, key=costs.get)


def _noise(joints: Sequence[np.ndarray], cfg: ArmConfig) -> float:
    """Joint-encoder noise, rad: the white part of the fitted joint residuals (half the
    variance of their sample-to-sample differences; the residuals are taken every ``stride``
    samples, but the noise is independent across samples either way), less the twin's own
    quantization variance ``q^2 / 12``, median over joints."""
    d = np.concatenate([np.diff(r, axis=0) for r in joints])
    var = np.median(np.var(d, axis=0) / 2.0)
    q = 2 * np.pi / 2**cfg.joint_encoder_bits if cfg.joint_encoder_bits else 0.0
    return float(np.sqrt(max(var - q**2 / 12.0, 0.0)))


def _rmse_deg(res: Residuals) -> float:
    return float(np.rad2deg(np.sqrt(np.mean(np.concatenate(res.joints) ** 2))))


def held_out_errors(
    configs: Sequence[ArmConfig],
    recordings: Sequence[Recording],
    segments: Sequence[Segment],
    replays: Replayer,
) -> dict[str, Any]:
    """Held-out joint replay RMSE of each config (its own offsets), deg.

    Returns:
        ``pooled``: [len(configs)] over every held-out sample; ``per_payload``: ``{payload:
        [per config: [2n] per joint]}``; ``series``: the first segment's time, recorded and
        replayed joint angles (one per config), for a figure.
    """
    runs = replays(list(configs), segments)
    per_config = [
        stack_residuals(r, recordings, segments, 1, offsets(c))
        for r, c in zip(runs, configs, strict=True)
    ]
    payloads = [recordings[s.index].data.payload for s in segments]
    per_payload: dict[float, list[list[float]]] = {}
    for p in sorted(set(payloads)):
        picks = [k for k, q in enumerate(payloads) if q == p]
        per_payload[p] = [
            np.rad2deg(
                np.sqrt(np.mean(np.concatenate([res.joints[k] for k in picks]) ** 2, axis=0))
            ).tolist()
            for res in per_config
        ]
    s0 = segments[0]
    ds0 = recordings[s0.index].data
    series = {
        "time": ds0.time[: s0.stop],
        "recorded": ds0.y[: s0.stop],
        "replayed": [r[0][0] + offsets(c) for r, c in zip(runs, configs, strict=True)],
        "scored_from": s0.scored_from,
        "name": recordings[s0.index].name,
    }
    return {
        "pooled": [_rmse_deg(r) for r in per_config],
        "per_payload": per_payload,
        "series": series,
    }


def _check_request(recordings: list[Recording], start: ArmConfig, parameters: tuple[str, ...]):
    if not recordings:
        raise RecordingError("calibrate: no recordings")
    unknown = [p for p in parameters if p not in FITTABLE]
    if unknown:
        raise ValueError(f"calibrate: cannot fit {unknown}; fittable: {FITTABLE}")
    for p in parameters:
        if not getattr(start, p) > 0:
            raise ValueError(f"calibrate: start value of {p} must be > 0, got {getattr(start, p)}")
    for rec in recordings:
        check_recording(rec, start)


# -- outputs --------------------------------------------------------------------------------
def write_outputs(cal: Calibration, out: Path) -> dict[str, Path]:
    """``arm.toml`` (the fitted config), ``calibration.json`` (everything in
    :meth:`Calibration.to_dict`) and ``calibration.png`` (a held-out replay, held-out errors
    per payload and joint) in ``out``, each written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    comment = (
        "fcra calibrate: " + ", ".join(cal.parameters) + ", drive_gain, latency_steps, "
        "joint_encoder_offset, joint_encoder_noise fitted by replay of\n"
        + "\n".join(f"  {s}" for s in cal.names)
    )
    toml = cal.fitted.replace(payload=0.0).to_toml(out / "arm.toml", comment)
    report = storage.write_json(out / "calibration.json", cal.to_dict())
    if not cal.series:
        return {"arm": toml, "report": report}
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5))
    s = cal.series
    hinge = int(np.argmax(np.ptp(s["recorded"], axis=0)))
    ax = axes[0]
    ax.plot(s["time"], np.rad2deg(s["recorded"][:, hinge]), "k-", lw=0.9, label="recorded")
    for run, (label, style) in zip(
        s["replayed"], (("start", "C3--"), ("fitted", "C0-")), strict=True
    ):
        ax.plot(s["time"], np.rad2deg(run[:, hinge]), style, lw=0.9, label=label)
    if s["scored_from"]:
        ax.axvline(s["time"][s["scored_from"]], color="grey", lw=1)
    ax.set(
        title=f"Held-out replay of {Path(s['name']).name}, hinge {hinge + 1}",
        xlabel="t [s]",
        ylabel="deg",
    )
    ax.legend(fontsize=8)
    ax = axes[1]
    payloads = sorted(cal.holdout_per_joint_deg)
    width = 0.8 / (2 * len(payloads))
    joints = np.arange(cal.start.n_joints)
    for k, p in enumerate(payloads):
        v = cal.holdout_per_joint_deg[p]
        for j, (which, color) in enumerate((("start", "C3"), ("fitted", "C0"))):
            ax.bar(
                joints + (2 * k + j) * width - 0.4,
                v[which],
                width,
                color=color,
                alpha=0.4 + 0.6 * k / max(1, len(payloads)),
                label=f"{which}, {p:g} kg",
            )
    ax.set(
        title="Held-out joint RMS replay error",
        xlabel="joint",
        ylabel="deg",
        xticks=joints,
        yscale="log",
    )
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    figure = storage.save_figure(fig, out / "calibration.png", dpi=100)
    plt.close(fig)
    return {"arm": toml, "report": report, "figure": figure}
