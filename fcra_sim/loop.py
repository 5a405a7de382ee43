"""The one loop on any Arm: observe, ask a policy for a command, send it, record.

Collection (an excitation with its range guard is a policy,
:class:`fcra_sim.datasets.excitation.GuardedExcitation`) and control (the MPC and PID
policies of :mod:`fcra_sim.control.policies`) both run through :func:`run`. A *policy* is a
controller plus the bookkeeping it needs on the arm (past-window buffers, the reference it
derives for motor velocities); it sees plain arrays only, so the same policy drives the twin,
the CAN arm or the MLP plant. The loop asks :meth:`fcra_sim.arm.Arm.simulation` for ground
truth (the end effector, the 3D arm of a recording) instead of checking the arm's type.

Alignment (docs/architecture.md): ``y[t]`` is measured before ``u[t]`` is sent and ``u[t]``
first shows in ``y[t + 1]``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from controllers.mpc_base import USABLE_STATUSES
from fcra_sim.arm import Arm, Observation
from fcra_sim.reference import Reference

OK = "ok"
"""The status of a step whose policy solves no optimisation problem (PID, excitation)."""


@dataclass
class StepInfo:
    """What a policy decided in one period (units: rad/s, s)."""

    u: np.ndarray
    u_ref: np.ndarray | None = None
    solve_time: float = 0.0
    status: str = OK
    choice: int | None = None
    scores: np.ndarray | None = None


class Policy(Protocol):
    """A controller with its on-arm bookkeeping: what :func:`run` drives an arm with.

    Any object with these three members is a policy (a structural protocol: no base class to
    inherit). A controller of your own enters every command as a factory returning one
    (:mod:`fcra_sim.control.plugins`).

    Attributes:
        horizon: how many future targets ``act`` receives as ``y_ref`` each period (>= 1): an
            MPC's prediction horizon, 1 for a controller that looks one period ahead (a PID).
            Read once per step by the loop; a plain class attribute (``horizon = 1``) will do.
    """

    horizon: int

    def reset(self, obs: Observation) -> None:
        """Start from ``obs`` with the arm at rest."""

    def act(
        self, obs: Observation, u_last: np.ndarray, y_ref: np.ndarray, y_ter: np.ndarray
    ) -> StepInfo:
        """Command for this period.

        Args:
            obs: the observation just taken (after ``u_last`` acted).
            u_last: [m] the command actually sent last period, rad/s.
            y_ref: [horizon, c] targets of the next ``horizon`` observations, rad.
            y_ter: [c] terminal target, rad.
        """


class StepRecorder(Protocol):
    """Where the loop logs each step (:class:`fcra_sim.telemetry.recording.Recorder`)."""

    def log_step(
        self, t: float, y: np.ndarray, y_ref: np.ndarray, u: np.ndarray, **fields: Any
    ) -> None:
        """One step: time (s), measured and reference joint angles [c] (rad), the command
        sent [m] (rad/s); ``fields``: ``u_ref``, ``solve_time``, ``scores``, ``choice`` and
        the simulation's ``data`` (None on an arm without one)."""


@dataclass
class RunResult:
    """Arrays of one run of the loop (T steps; index 0 of y is the start).

    Attributes:
        time: [T + 1] observation times, s.
        y: [T + 1, c] measured joint angles, rad.
        motor_angles: [T + 1, m] measured motor angles, rad.
        y_ref: [T + 1, c] reference, rad.
        y_ter: [T + 1, c] terminal target in force, rad.
        u: [T, m] commands sent, rad/s.
        u_ref: [T, m] u_tar of the first horizon step (NaN where the policy has none), rad/s.
        solve_time: [T] controller time per step, s.
        status: [T] solver status per step.
        choice: [T] selected dataset per step (-1 without selection).
        scores: [T, M] DSA scores, or None.
        ee: [T + 1, 3] end-effector position, m (on a simulated arm, else None).
    """

    time: np.ndarray
    y: np.ndarray
    motor_angles: np.ndarray
    y_ref: np.ndarray
    y_ter: np.ndarray
    u: np.ndarray
    u_ref: np.ndarray
    solve_time: np.ndarray
    status: list[str]
    choice: np.ndarray
    scores: np.ndarray | None
    ee: np.ndarray | None

    def metrics(self, settle_steps: int = 0) -> dict[str, float]:
        """The paper's numbers of the run.

        ``error_eq16``: (1/c) sum_t ||y_t - y_ter||^2 over the run (paper eq. 16), in deg^2;
        ``mae_deg``: mean |y - y_ref| over steps and joints, deg (after ``settle_steps``);
        ``max_error_deg``, ``final_error_deg`` (largest joint error at the end, vs y_ter);
        solve time median and p99, ms; ``failed_solves``: steps whose solver did not solve
        (:data:`controllers.mpc_base.USABLE_STATUSES`; :data:`OK` for a policy without one).
        """
        c = self.y.shape[1]
        err_ter = np.rad2deg(self.y - self.y_ter)
        err_ref = np.rad2deg(self.y - self.y_ref)[settle_steps:]
        ok = USABLE_STATUSES | {OK}
        return {
            "error_eq16": float(np.sum(err_ter**2) / c),
            "mae_deg": float(np.mean(np.abs(err_ref))),
            "max_error_deg": float(np.max(np.abs(err_ref))),
            "final_error_deg": float(np.max(np.abs(err_ter[-1]))),
            "solve_ms_median": float(np.median(self.solve_time) * 1e3),
            "solve_ms_p99": float(np.percentile(self.solve_time, 99) * 1e3),
            "failed_solves": int(sum(s not in ok for s in self.status)),
        }


def run(
    arm: Arm,
    policy: Policy,
    reference: Reference,
    steps: int | None = None,
    recorder: StepRecorder | None = None,
    progress: Callable[[int], None] | None = None,
) -> RunResult:
    """Drive a connected ``arm`` with ``policy`` along ``reference`` for ``steps`` periods.

    Args:
        arm: connected, on the reference's start.
        policy: the controller (or an excitation).
        reference: targets; ``steps`` defaults to ``reference.steps``.
        recorder: a :class:`fcra_sim.telemetry.recording.Recorder` to log every step to, or None.
        progress: called with 1 after every step (e.g. a tqdm bar's ``update``), or None.

    The motors are stopped when the run ends, also on an exception.
    """
    steps = reference.steps if steps is None else steps
    m, c = arm.n_motors, arm.n_joints
    time_ = np.empty(steps + 1)
    y = np.empty((steps + 1, c))
    theta = np.empty((steps + 1, m))
    u = np.empty((steps, m))
    u_ref = np.full((steps, m), np.nan)
    solve = np.empty(steps)
    status: list[str] = []
    choice = np.full(steps, -1)
    scores: list[np.ndarray] = []
    sim = arm.simulation()
    ee = np.empty((steps + 1, 3)) if sim is not None else None

    obs = arm.get_observation()
    policy.reset(obs)
    time_[0], y[0], theta[0] = obs.time, obs.joint_angles, obs.motor_angles
    if sim is not None:
        ee[0] = sim.end_effector_position()
    u_last = np.zeros(m)
    try:
        for t in range(steps):
            info = policy.act(
                obs,
                u_last,
                reference.window(t, policy.horizon),
                reference.terminal[min(t + 1, len(reference.y) - 1)],
            )
            u_last = arm.send_action(info.u)
            if recorder is not None:
                recorder.log_step(
                    obs.time,
                    obs.joint_angles,
                    reference.y[min(t, len(reference.y) - 1)],
                    u_last,
                    u_ref=info.u_ref,
                    solve_time=info.solve_time,
                    scores=info.scores,
                    choice=info.choice,
                    data=None if sim is None else sim.data,
                )
            obs = arm.get_observation()
            time_[t + 1], y[t + 1], theta[t + 1] = obs.time, obs.joint_angles, obs.motor_angles
            u[t] = u_last
            solve[t] = info.solve_time
            status.append(info.status)
            if info.u_ref is not None:
                u_ref[t] = info.u_ref
            if info.choice is not None:
                choice[t] = info.choice
            if info.scores is not None:
                scores.append(info.scores)
            if sim is not None:
                ee[t + 1] = sim.end_effector_position()
            if progress is not None:
                progress(1)
    finally:
        arm.stop()
    idx = np.minimum(np.arange(steps + 1), len(reference.y) - 1)
    return RunResult(
        time=time_,
        y=y,
        motor_angles=theta,
        y_ref=reference.y[idx],
        y_ter=reference.terminal[idx],
        u=u,
        u_ref=u_ref,
        solve_time=solve,
        status=status,
        choice=choice,
        scores=np.array(scores) if len(scores) == steps else None,
        ee=ee,
    )
