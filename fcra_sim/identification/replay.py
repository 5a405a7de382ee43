"""Open-loop replay of recorded commands on a candidate twin, and the residuals of a fit.

A candidate twin is an :class:`~fcra_sim.config.ArmConfig`: its physics, drive gains
(``drive_gain``), command delay (``latency_steps``) and joint-encoder offsets
(``joint_encoder_offset``). :func:`replay` drives it with a recording's commands and reads
its noise-free angles; :func:`joint_residuals` adds offsets (given, or solved as the mean
difference). A recording that starts at rest off the home pose (its first motor angles not
zero: the arm was moved before the recording started) is replayed after a prelude that brings
the twin from rest at home to those motor angles (:data:`PRELUDE_S`) and holds them
(:data:`HOLD_S`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from fcra_sim.arm import ArmError
from fcra_sim.config import ArmConfig
from fcra_sim.datasets.dataset import Dataset
from fcra_sim.identification.recordings import Segment
from fcra_sim.twin.sim_arm import SimArm

MOTOR_WEIGHT = 0.01
"""Weight of motor-angle residuals: about joint radians per motor radian (lead / (2 pi r))."""
PRELUDE_S = 1.0
"""Seconds a replay that starts off home takes to bring the motors to their first angles."""
HOLD_S = 1.0
"""Seconds it then holds them before the recorded commands start."""
OFF_HOME = 0.05
"""A segment whose first motor angles exceed this (rad) starts off home (gets a prelude)."""


def gains(cfg: ArmConfig) -> np.ndarray:
    """[3n] the drive gains of ``cfg`` (its ``drive_gain``, a scalar broadcast)."""
    return np.broadcast_to(np.asarray(cfg.drive_gain, dtype=float), (cfg.n_motors,)).copy()


def offsets(cfg: ArmConfig) -> np.ndarray:
    """[2n] the joint-encoder offsets of ``cfg``, rad (a scalar broadcast)."""
    value = np.asarray(cfg.joint_encoder_offset, dtype=float)
    return np.broadcast_to(value, (cfg.n_joints,)).copy()


def replay(cfg: ArmConfig, ds: Dataset, segment: Segment) -> tuple[np.ndarray, np.ndarray]:
    """Replay ``ds.u[:segment.stop]`` on the twin of ``cfg`` at ``ds.payload``, from rest (a
    replay always starts where the recording does).

    Returns:
        [segment.stop, 2n] joint angles and [segment.stop, 3n] motor angles (rad; noise-free,
        without the encoder offsets), each read before the command of the same index was
        sent, as the recording's were. A run that diverges keeps its last reading for the
        rest (a large residual, not an exception).
    """
    cfg = cfg.replace(payload=ds.payload)
    u = ds.u[: segment.stop]
    n = segment.stop
    y = np.empty((n, ds.n_joints))
    theta = np.empty((n, ds.n_motors))
    with SimArm(cfg, seed=0) as arm:
        t = 0
        try:
            for command in _prelude(ds.motor_angles[0], cfg):
                arm.send_action(command)
            for t in range(n):
                y[t] = arm.true_joint_angles()
                theta[t] = arm.true_motor_angles()
                arm.send_action(u[t])
        except ArmError:  # diverged: the last reading stands (zero if there is none)
            y[t:] = y[t - 1] if t else 0.0
            theta[t:] = theta[t - 1] if t else 0.0
    return y, theta


def _prelude(target: np.ndarray, cfg: ArmConfig) -> Iterator[np.ndarray]:
    """Commands (rad/s) that bring the motors from 0 to ``target`` (rad) in
    :data:`PRELUDE_S` (or longer, within half the motor limit) and hold them for
    :data:`HOLD_S` plus the command delay; none when the target is within :data:`OFF_HOME`
    of home."""
    if np.max(np.abs(target)) <= OFF_HOME:
        return
    dt = cfg.control_dt
    need = np.max(np.abs(target)) / (0.5 * cfg.motor_max_velocity)
    moving = max(1, round(max(PRELUDE_S, need) / dt))
    rate = target / (moving * dt) / gains(cfg)
    for _ in range(moving):
        yield rate
    for _ in range(round(HOLD_S / dt) + math.ceil(cfg.latency_steps / cfg.substeps)):
        yield np.zeros_like(target)


def joint_residuals(
    runs: list[np.ndarray], recorded: list[np.ndarray], offset: np.ndarray | None = None
) -> tuple[list[np.ndarray], np.ndarray]:
    """Joint residuals ``replayed + offset - recorded`` of several runs ([n_k, 2n] each).

    ``offset`` ([2n] rad) None: the one offset per joint that minimises their sum of squares
    over all runs (the mean difference), solved here; returns it with the residuals.
    """
    if offset is None:
        diff = np.concatenate([r - y for r, y in zip(runs, recorded, strict=True)])
        offset = -diff.mean(axis=0)
    return [r + offset - y for r, y in zip(runs, recorded, strict=True)], offset


def motor_residuals(theta: np.ndarray, recorded: np.ndarray) -> np.ndarray:
    """[n, 3n] motor-angle residuals weighted into joint radians (:data:`MOTOR_WEIGHT`)."""
    return (theta - recorded) * MOTOR_WEIGHT
