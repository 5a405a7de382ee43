"""The metrics controllers are compared by, from one run of the loop (:class:`RunResult`).

Tracking (deg, and mm at the tool point through the forward kinematics of both the measured
and the reference joint angles, so on any arm); settling per move where the reference dwells;
constraint figures (time at the motor velocity limit, closest approach to the joint stops);
cable slack and over-tension where the arm reports tensions (the twin); controller step time.
Across runs: the failure rate and the conditional value at risk (:func:`cvar`).

A value that is not defined for a run is None (e.g. settling on a continuous path, cable
events on an arm without tension sensing): "n/a" in the reports.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from threadpoolctl import threadpool_info

from fcra_sim.arm import Arm, Observation
from fcra_sim.config import ArmConfig
from fcra_sim.loop import Policy, RunResult, StepInfo
from fcra_sim.reference import Reference
from fcra_sim.twin.kinematics import Kinematics

SETTLE_BAND = 0.05
"""Settled: the joint error stays within this fraction of the step (largest joint), and ..."""
SETTLE_FLOOR_DEG = 0.1
"""... never needs to come closer than this, deg (sensor noise on a small step)."""
MIN_DWELL_S = 0.5
"""A move is scored for settling when its reference rests at least this long after it, s."""
STEADY_WINDOW_S = 0.5
"""Steady-state error: the mean joint error over the last this many seconds of a dwell, s."""
VELOCITY_LIMIT_FRACTION = 0.999
"""A motor is at its velocity limit when |u| >= this fraction of u_max."""
SLACK_N = 1.0
"""A cable below this tension is slack, N."""
CVAR_ALPHA = 0.10
CVAR_MIN_RUNS = 3
"""The CVaR is given over at least this many runs (seeds), else None."""


def tracking(result: RunResult, kin: Kinematics) -> dict[str, float]:
    """Joint errors over steps and joints (RMSE, MAE, max, deg) and tool-point errors (RMSE,
    MAE, max, mm) between the forward kinematics of ``y`` and of ``y_ref``."""
    err = np.rad2deg(result.y - result.y_ref)
    tool = np.linalg.norm(kin.forward(result.y) - kin.forward(result.y_ref), axis=1) * 1e3
    return {
        "rmse_deg": float(np.sqrt(np.mean(err**2))),
        "mae_deg": float(np.mean(np.abs(err))),
        "max_error_deg": float(np.max(np.abs(err))),
        "tool_rmse_mm": float(np.sqrt(np.mean(tool**2))),
        "tool_mae_mm": float(np.mean(tool)),
        "tool_max_mm": float(np.max(tool)),
    }


def moves(reference: Reference) -> list[tuple[int, int, int]]:
    """The moves of ``reference`` that end in a dwell of at least :data:`MIN_DWELL_S`:
    ``(start, dwell_start, end)`` sample indices (the move runs ``start .. dwell_start``, the
    reference then rests on its terminal target until ``end``, exclusive)."""
    ter, y = reference.terminal, reference.y
    change = np.flatnonzero(np.any(ter[1:] != ter[:-1], axis=1)) + 1
    bounds = [0, *change.tolist(), len(y)]
    found = []
    for a, b in itertools.pairwise(bounds):
        at_rest = np.all(y[a:b] == ter[a:b], axis=1)
        moving = np.flatnonzero(~at_rest)
        dwell = a if len(moving) == 0 else a + moving[-1] + 1
        if (b - dwell) * reference.dt >= MIN_DWELL_S - 1e-9:
            found.append((a, dwell, b))
    return found


def settling(result: RunResult, reference: Reference) -> dict[str, Any] | None:
    """Settling time and steady-state error of every move that ends in a dwell, or None when
    the reference has none (a continuous path).

    Per move (``per_move``): ``step_deg`` (largest joint change of the target from the
    previous one, or from the start), ``settling_s`` (from the move's start until the largest
    joint error stays within ``max(SETTLE_BAND * step, SETTLE_FLOOR_DEG)`` to the dwell's end;
    None when it is outside at the end), ``steady_state_deg`` (mean over joints and the last
    :data:`STEADY_WINDOW_S` of the dwell of |y - target|). Summary: the largest settling time
    (None when a move did not settle), the mean steady-state error, the moves not settled.
    """
    found = moves(reference)
    if not found:
        return None
    dt, n = reference.dt, len(result.y)
    per_move = []
    for a, dwell, b in found:
        b = min(b, n)
        if b - dwell < 1:
            continue
        target = reference.terminal[a]
        before = reference.terminal[a - 1] if a > 0 else result.y[0]
        step = float(np.rad2deg(np.max(np.abs(target - before))))
        err = np.rad2deg(np.max(np.abs(result.y[a:b] - target), axis=1))
        band = max(SETTLE_BAND * step, SETTLE_FLOOR_DEG)
        outside = np.flatnonzero(err > band)
        if len(outside) == 0:
            settle: float | None = 0.0
        elif outside[-1] == len(err) - 1:
            settle = None
        else:
            settle = float((outside[-1] + 1) * dt)
        last = max(b - round(STEADY_WINDOW_S / dt), dwell)
        steady = float(np.rad2deg(np.mean(np.abs(result.y[last:b] - target))))
        per_move.append({"step_deg": step, "settling_s": settle, "steady_state_deg": steady})
    if not per_move:
        return None
    times = [m["settling_s"] for m in per_move]
    return {
        "settling_s_max": None if None in times else max(times),
        "steady_state_deg": float(np.mean([m["steady_state_deg"] for m in per_move])),
        "unsettled_moves": sum(t is None for t in times),
        "per_move": per_move,
    }


def constraints(result: RunResult, u_max: np.ndarray, joint_range: float) -> dict[str, float]:
    """``velocity_limit_share``: share of the steps with any motor at its velocity limit;
    ``joint_limit_margin_deg``: the closest approach of any joint to its stop over the run,
    deg (negative past it)."""
    at_limit = np.abs(result.u) >= VELOCITY_LIMIT_FRACTION * np.asarray(u_max)
    margin = joint_range - np.abs(result.y)
    return {
        "velocity_limit_share": float(np.mean(np.any(at_limit, axis=1))) if len(result.u) else 0.0,
        "joint_limit_margin_deg": float(np.rad2deg(np.min(margin))),
    }


def over_tension_limit(cfg: ArmConfig) -> float:
    """The largest cable pull a drive can hold, N: its torque limit through the leadscrew
    (``2 pi motor_max_torque / leadscrew_lead``)."""
    return 2 * np.pi * cfg.motor_max_torque / cfg.leadscrew_lead


def cable_events(tensions: np.ndarray | None, over_n: float) -> dict[str, Any] | None:
    """Cable slack and over-tension from the tensions [T, 3n] (N) sampled every period, or
    None without them. Events are onsets (a cable entering the state); shares are of the
    samples with any cable in it; ``tension_min_n``, ``tension_max_n`` over the run."""
    if tensions is None or len(tensions) == 0:
        return None
    tensions = np.asarray(tensions, dtype=float)

    def onsets(state: np.ndarray) -> int:
        return int(np.sum(state[0]) + np.sum(state[1:] & ~state[:-1]))

    slack, over = tensions < SLACK_N, tensions > over_n
    return {
        "slack_events": onsets(slack),
        "slack_share": float(np.mean(np.any(slack, axis=1))),
        "over_tension_events": onsets(over),
        "over_tension_share": float(np.mean(np.any(over, axis=1))),
        "tension_min_n": float(tensions.min()),
        "tension_max_n": float(tensions.max()),
    }


def step_times(solve_time: np.ndarray) -> dict[str, float]:
    """Controller step time percentiles p50, p90, p99 and the max, ms (of [T] s)."""
    ms = np.asarray(solve_time, dtype=float) * 1e3
    p50, p90, p99 = np.percentile(ms, [50, 90, 99])
    return {
        "step_ms_p50": float(p50),
        "step_ms_p90": float(p90),
        "step_ms_p99": float(p99),
        "step_ms_max": float(ms.max()),
    }


def cvar(values: list[float], alpha: float = CVAR_ALPHA) -> float | None:
    """Mean of the worst ``alpha`` share of ``values`` (at least one value: with 3 to 10 runs,
    the worst), or None with fewer than :data:`CVAR_MIN_RUNS` values."""
    if len(values) < CVAR_MIN_RUNS:
        return None
    worst = np.sort(np.asarray(values, dtype=float))[::-1]
    return float(np.mean(worst[: max(1, int(np.ceil(alpha * len(worst))))]))


def thread_counts() -> dict[str, int]:
    """Threads each native thread pool of this process may use (threadpoolctl's ``user_api``:
    ``blas``, ``openmp``), as the step times were measured with."""
    counts: dict[str, int] = {}
    for lib in threadpool_info():
        counts[lib["user_api"]] = max(counts.get(lib["user_api"], 0), int(lib["num_threads"]))
    return counts


@dataclass
class MeasuredPolicy:
    """``policy`` with its step timed and the arm's cable tensions sampled.

    ``StepInfo.solve_time`` becomes the wall time of the whole ``act`` (s, what the
    controller spends: selection, solve, bookkeeping); ``tensions`` collects the [3n] cable
    tensions (N) read before every step from ``tension_source`` (None: none are read).

    It also fills in what a hand-written controller may leave out: no ``horizon`` is a
    horizon of 1, no ``reset`` is nothing to reset, and an ``act`` that returns the bare [m]
    command (rad/s) instead of a :class:`~fcra_sim.loop.StepInfo` is wrapped in one.
    """

    policy: Policy
    tension_source: Callable[[], np.ndarray] | None = None
    tensions: list[np.ndarray] = field(default_factory=list)

    @property
    def horizon(self) -> int:
        return int(getattr(self.policy, "horizon", 1))

    def reset(self, obs: Observation) -> None:
        self.tensions.clear()
        reset = getattr(self.policy, "reset", None)
        if reset is not None:
            reset(obs)

    def act(
        self, obs: Observation, u_last: np.ndarray, y_ref: np.ndarray, y_ter: np.ndarray
    ) -> StepInfo:
        if self.tension_source is not None:
            self.tensions.append(np.array(self.tension_source(), dtype=float))
        start = time.perf_counter()
        info = self.policy.act(obs, u_last, y_ref, y_ter)
        elapsed = time.perf_counter() - start
        if not isinstance(info, StepInfo):
            info = StepInfo(u=np.asarray(info, dtype=float))
        info.solve_time = elapsed
        return info


def tension_source(arm: Arm) -> Callable[[], np.ndarray] | None:
    """The arm's cable tensions reader (N; the twin's ``cable_tensions``), or None where it has
    none (the CAN arm measures none)."""
    sim = arm.simulation()
    read = getattr(sim, "cable_tensions", None)
    return read if callable(read) else None


def run_metrics(
    result: RunResult,
    reference: Reference,
    cfg: ArmConfig,
    u_max: np.ndarray,
    tensions: np.ndarray | None = None,
    kin: Kinematics | None = None,
) -> dict[str, Any]:
    """Every metric of one run, flat: :func:`tracking`, the final error and eq. (16) of
    :meth:`RunResult.metrics`, :func:`settling`'s summary (``settling_s_max``,
    ``steady_state_deg``, ``unsettled_moves``: None on a continuous path), :func:`constraints`,
    :func:`cable_events` (None without tensions), :func:`step_times` and the threads."""
    paper = result.metrics()
    out: dict[str, Any] = tracking(result, kin or Kinematics(cfg))
    out |= {k: paper[k] for k in ("final_error_deg", "error_eq16", "failed_solves")}
    settle = settling(result, reference)
    for key in ("settling_s_max", "steady_state_deg", "unsettled_moves"):
        out[key] = None if settle is None else settle[key]
    out["settling_per_move"] = None if settle is None else settle["per_move"]
    out |= constraints(result, u_max, cfg.joint_range)
    events = cable_events(tensions, over_tension_limit(cfg))
    for key in CABLE_KEYS:
        out[key] = None if events is None else events[key]
    out |= step_times(result.solve_time)
    out["threads"] = thread_counts()
    return out


CABLE_KEYS = (
    "slack_events",
    "slack_share",
    "over_tension_events",
    "over_tension_share",
    "tension_min_n",
    "tension_max_n",
)
