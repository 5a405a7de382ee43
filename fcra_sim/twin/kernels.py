"""The per-period arithmetic outside MuJoCo of the twin and its environments, compiled
with numba.

At 50 Hz these few dozen floating-point operations cost the Python interpreter tens of
microseconds as numpy calls or Python floats, a third of the physics step itself; compiled
they cost about a microsecond each, mostly the call. Each kernel writes into a preallocated
array (a view of MuJoCo's model or of the reading buffer) or returns a few floats, and
allocates nothing.

Compiled on first use and cached on disk beside this module (``cache=True``), so only the
first process on a machine pays the compilation (a few seconds); :func:`load` readies them
when a twin is built.
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np


@numba.njit(cache=True)
def capstan_friction(
    hinges: np.ndarray,
    ten_length: np.ndarray,
    rest: np.ndarray,
    stiffness: np.ndarray,
    crossing: np.ndarray,
    joint_friction: float,
    disc_radius: float,
    mu: float,
    wrap: float,
    out: np.ndarray,
) -> None:
    """Dry friction of every hinge from the capstan law, written to ``out`` [2n] (N m).

    :func:`fcra_sim.twin.model.guide_friction_torque` of the cable tensions and joint bends
    (to rounding in the sum of the tensions a joint carries): joint k's two hinges each get
    ``joint_friction + disc_radius * (1 - exp(-mu (wrap + bend_k))) * sum_i crossing[k, i] T_i``
    with ``T_i = stiffness_i * max(ten_length_i - rest_i, 0)`` and the bend
    ``acos(cos a_k cos b_k)`` of the hinge angles ``a_k, b_k``.

    Args:
        hinges: [2n] hinge angles, rad (joint k's at 2k, 2k + 1).
        ten_length, rest, stiffness: [3n] cable lengths and unstretched lengths (m), and
            stiffnesses (N/m).
        crossing: [n, 3n] 1 where cable i passes through joint k.
    """
    for k in range(crossing.shape[0]):
        carried = 0.0
        for i in range(crossing.shape[1]):
            stretch = ten_length[i] - rest[i]
            if stretch > 0.0:
                carried += crossing[k, i] * (stiffness[i] * stretch)
        bend = math.acos(min(math.cos(hinges[2 * k]) * math.cos(hinges[2 * k + 1]), 1.0))
        loss = 1.0 - math.exp(-mu * (wrap + bend))
        torque = joint_friction + disc_radius * (loss * carried)
        out[2 * k] = torque
        out[2 * k + 1] = torque


@numba.njit(cache=True)
def encoder_reading(
    qpos: np.ndarray,
    hinge_start: int,
    slider_start: int,
    slider_zero: np.ndarray,
    screw_gear: float,
    joint_offset: np.ndarray,
    motor_play: np.ndarray,
    noise: np.ndarray,
    noise_start: int,
    standard_normal: np.ndarray,
    resolution: np.ndarray,
    resolution_start: int,
    out: np.ndarray,
) -> None:
    """One reading of every encoder, written to ``out`` [2n + 3n]: the joints, then the motors.

    Joints ``qpos[hinge_start:][:2n] + joint_offset`` (rad), motors
    ``(qpos[slider_start:][:3n] - slider_zero) * screw_gear + motor_play`` (rad: the slider's
    travel as motor angle plus the shaft's position in its backlash); then Gaussian noise
    ``noise * standard_normal`` on the channels from ``noise_start`` (``noise``,
    ``standard_normal`` [k], std in rad), then quantization ``rint(x / resolution) *
    resolution`` on the channels from ``resolution_start`` (``resolution`` [k'], rad). Empty
    ``joint_offset`` [2n], ``motor_play`` [3n], ``noise`` or ``resolution`` skip that step.
    """
    n_motors = slider_zero.shape[0]
    n_joints = out.shape[0] - n_motors
    for j in range(n_joints):
        out[j] = qpos[hinge_start + j]
    for j in range(joint_offset.shape[0]):
        out[j] += joint_offset[j]
    for i in range(n_motors):
        out[n_joints + i] = (qpos[slider_start + i] - slider_zero[i]) * screw_gear
    for i in range(motor_play.shape[0]):
        out[n_joints + i] += motor_play[i]
    for c in range(noise.shape[0]):
        out[noise_start + c] += noise[c] * standard_normal[c]
    for c in range(resolution.shape[0]):
        x = out[resolution_start + c] / resolution[c]
        out[resolution_start + c] = np.rint(x) * resolution[c]


@numba.njit(cache=True)
def drive_command(
    command: np.ndarray,
    gain: np.ndarray,
    backlash: np.ndarray,
    play: np.ndarray,
    dt: float,
    out: np.ndarray,
) -> None:
    """The slider velocities (as motor rad/s) that a [3n] motor velocity ``command`` held for
    ``dt`` s makes, written to ``out`` [3n]: the shaft turns ``gain * command * dt``, of
    which it spends on its backlash what moves its position ``play`` [3n] (rad, kept in
    ``[-backlash / 2, backlash / 2]``, updated in place) and the slider follows with the
    rest, spread over the period (a play operator). ``backlash`` [3n] full play, rad; empty
    ``backlash`` and ``play`` mean none.
    """
    for i in range(command.shape[0]):
        out[i] = gain[i] * command[i]
    for i in range(backlash.shape[0]):
        half = 0.5 * backlash[i]
        shaft = out[i] * dt
        moved = min(max(play[i] + shaft, -half), half)
        out[i] = (shaft - (moved - play[i])) / dt
        play[i] = moved


@numba.njit(cache=True)
def creep_strains(
    tensions: np.ndarray,
    cable_ea: float,
    recoverable_ratio: float,
    recoverable_decay: float,
    permanent_rate_dt: float,
    permanent_max: float,
    recoverable: np.ndarray,
    permanent: np.ndarray,
) -> None:
    """Advance the [3n] creep strains ``recoverable`` and ``permanent`` in place over a step
    ``dt`` under the [3n] ``tensions`` (N) held over it (exact exponential solutions of
    :class:`fcra_sim.twin.sim_arm.CableCreep`'s laws).

    Args:
        recoverable_decay: ``exp(-dt / creep_recoverable_time)``.
        permanent_rate_dt: ``creep_permanent_rate * dt``.
    """
    for i in range(tensions.shape[0]):
        elastic = max(tensions[i], 0.0) / cable_ea
        target = recoverable_ratio * elastic
        recoverable[i] = target + (recoverable[i] - target) * recoverable_decay
        decay = math.exp(-permanent_rate_dt * elastic / permanent_max)
        permanent[i] = permanent_max - (permanent_max - permanent[i]) * decay


@numba.njit(cache=True)
def joint_loop_command(
    target: np.ndarray,
    joints: np.ndarray,
    gain: float,
    speed: float,
    joint_to_motor: np.ndarray,
    out: np.ndarray,
) -> None:
    """Motor velocities of a kinematic joint loop, written to ``out`` [3n] (rad/s):
    ``joint_to_motor @ clip(gain * (target - joints), -speed, speed)``.

    Args:
        target, joints: [2n] joint targets and measured joint angles, rad.
        gain: loop gain, 1/s; speed: joint velocity limit, rad/s.
        joint_to_motor: [3n, 2n] motor rad per joint rad.
    """
    out[:] = 0.0
    for j in range(joints.shape[0]):
        velocity = min(max(gain * (target[j] - joints[j]), -speed), speed)
        for i in range(out.shape[0]):
            out[i] += joint_to_motor[i, j] * velocity


@numba.njit(cache=True)
def goal_error(
    beta: np.ndarray, goal: np.ndarray, limit: float, band_start: float
) -> tuple[float, float, bool, float]:
    """Errors of the [2n] joint angles ``beta`` from ``goal`` (rad): the distance
    ``||beta - goal||_2``, the worst joint ``max |beta - goal|``, whether some
    ``|beta_i| >= limit``, and how far they are into the band before the limits,
    ``||max(|beta| - band_start, 0)||_2`` (all rad)."""
    distance = worst = overrun = 0.0
    at_limit = False
    for j in range(beta.shape[0]):
        error = abs(beta[j] - goal[j])
        distance += error * error
        worst = max(worst, error)
        bend = abs(beta[j])
        at_limit = at_limit or bend >= limit
        if bend > band_start:
            overrun += (bend - band_start) ** 2
    return math.sqrt(distance), worst, at_limit, math.sqrt(overrun)


@numba.njit(cache=True)
def unit_clip(action: np.ndarray, out: np.ndarray) -> bool:
    """An env action clipped to [-1, 1] into ``out`` (float64; infinities to the bounds);
    whether it holds no NaN."""
    valid = True
    for i in range(action.shape[0]):
        x = float(action[i])
        valid = valid and x == x
        out[i] = min(max(x, -1.0), 1.0)
    return valid


@numba.njit(cache=True)
def joint_goal_observation(
    joints: np.ndarray,
    previous: np.ndarray,
    goal: np.ndarray,
    action: np.ndarray,
    motors: np.ndarray,
    dt: float,
    motor_scale: float,
    low: np.ndarray,
    high: np.ndarray,
    out: np.ndarray,
) -> None:
    """The ``FCRA-v1`` observation, written to ``out`` [2n + 2n + 2n + 2n + 3n] and clipped
    to ``[low, high]``: ``joints``, ``(joints - previous) / dt``, ``goal - joints``,
    ``action`` and ``motors * motor_scale``.

    Args:
        joints, previous: [2n] measured joint angles at the end and the start of the period,
            rad; goal: [2n] rad; action: [2n]; motors: [3n] motor angles, rad.
    """
    n = joints.shape[0]
    for j in range(n):
        out[j] = joints[j]
        out[n + j] = (joints[j] - previous[j]) / dt
        out[2 * n + j] = goal[j] - joints[j]
        out[3 * n + j] = action[j]
    for i in range(motors.shape[0]):
        out[4 * n + i] = motors[i] * motor_scale
    for c in range(out.shape[0]):
        out[c] = min(max(out[c], low[c]), high[c])


@numba.njit(cache=True)
def motor_goal_observation(
    joints: np.ndarray,
    motors: np.ndarray,
    goal: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    out: np.ndarray,
) -> None:
    """The ``FCRA-v0`` observation, written to ``out`` [2n + 3n + 2n] and clipped to
    ``[low, high]``: ``joints`` and ``motors`` (the measured joint and motor angles, rad),
    then ``goal`` (rad)."""
    n, m = joints.shape[0], motors.shape[0]
    for j in range(n):
        out[j] = joints[j]
        out[n + m + j] = goal[j]
    for i in range(m):
        out[n + i] = motors[i]
    for c in range(out.shape[0]):
        out[c] = min(max(out[c], low[c]), high[c])


@functools.cache
def load() -> None:
    """Make every kernel ready for the types the twin calls it with, once per process.

    A numba function's first call in a process reads the cache (or compiles) and starts LLVM,
    about 0.6 s with the GIL held; :class:`~fcra_sim.twin.sim_arm.SimArm` calls this when it
    is built, so that cost never falls inside a control period (where it would stall, e.g.,
    the CANopen threads answering for a twin on the bus).
    """
    one, square = np.ones(1), np.ones((1, 1))
    capstan_friction(np.zeros(2), one, one, one, square, 0.0, 0.0, 0.0, 0.0, np.zeros(2))
    encoder_reading(one, 0, 0, one, 1.0, one, one, one, 0, one, one, 0, np.zeros(2))
    drive_command(one, one, one, np.zeros(1), 1.0, np.zeros(1))
    creep_strains(one, 1.0, 0.0, 1.0, 0.0, 1.0, np.zeros(1), np.zeros(1))
    joint_loop_command(one, one, 1.0, 1.0, square, np.zeros(1))
    goal_error(one, one, 1.0, 1.0)
    unit_clip(one, np.zeros(1))
    unit_clip(one.astype(np.float32), np.zeros(1))
    joint_goal_observation(one, one, one, one, one, 1.0, 1.0, one, one, np.zeros(5))
    motor_goal_observation(one, one, one, one, one, np.zeros(3))
