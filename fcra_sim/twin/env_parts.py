r"""The parts an FCRA environment is composed of, and the versions as their compositions.

An :class:`~fcra_sim.twin.env.FCRAEnv` is one :class:`EnvVersion`: a :class:`Task` (goal,
payload, episode end), a control (what an action commands the motors: :class:`MotorVelocities`
or :class:`JointTargets`), an observation (:class:`MotorGoalObservation` or
:class:`JointGoalObservation`) and a reward (:class:`PenaltyReward` or :class:`ShapedReward`).
:data:`VERSIONS` holds the registered ones, ``FCRA-v0``, ``FCRA-v1`` and ``FCRA-v2``.

Each part is a dataclass of its settings; the environment binds its own copy to the arm
(:meth:`bind`), which derives the part's arrays once (the cable map, bounds, buffers), so
that a step does only the compiled arithmetic of :mod:`fcra_sim.twin.kernels`. n is the
number of segments: 2n joint angles, 3n motors.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, NamedTuple

import numpy as np
from gymnasium import spaces

from fcra_sim.arm import Observation
from fcra_sim.config import ArmConfig
from fcra_sim.twin.kernels import joint_goal_observation, joint_loop_command, motor_goal_observation
from fcra_sim.twin.model import motor_joint_map


@dataclass
class Task:
    """Reach and hold one goal vector of the 2n joint angles, under a payload.

    The goal is drawn per reset uniformly from ``[-goal_range, goal_range]^{2n}``, the payload
    is ``payload`` kg or drawn uniformly from ``payload_range`` (low, high) kg when that is
    given. "Reached" is every true joint angle within ``goal_tolerance`` of its goal for
    ``hold_steps`` consecutive control periods; "at the limit" is some
    ``|beta_i| >= joint_range - limit_margin``. The episode ends at the goal when
    ``terminate_on_goal``, at a limit when ``terminate_on_limit``, and always when the
    simulation diverges. Angles in rad.
    """

    payload: float = 0.0
    payload_range: tuple[float, float] | None = None
    goal_range: float = float(np.deg2rad(20.0))
    goal_tolerance: float = float(np.deg2rad(1.0))
    hold_steps: int = 25
    limit_margin: float = float(np.deg2rad(1.0))
    terminate_on_goal: bool = True
    terminate_on_limit: bool = True
    limit: float = field(init=False, default=0.0)
    """``joint_range - limit_margin``, rad: "at the limit" from here (set by :meth:`bind`)."""

    def bind(self, cfg: ArmConfig) -> None:
        """Check the settings against the arm ``cfg`` and derive :attr:`limit`."""
        self.limit = cfg.joint_range - self.limit_margin
        if not 0 < self.goal_range <= self.limit:
            raise ValueError(
                f"goal_range must be in (0, joint_range - limit_margin = {self.limit:.4f}] rad, "
                f"got {self.goal_range}"
            )
        if self.payload_range is not None and not (
            0 <= self.payload_range[0] <= self.payload_range[1] <= cfg.payload_max
        ):
            raise ValueError(
                f"payload_range must satisfy 0 <= low <= high <= {cfg.payload_max} kg, "
                f"got {self.payload_range}"
            )


def _check_repeat(action_repeat: int) -> None:
    """ValueError unless a control holds an action for ``action_repeat`` >= 1 periods."""
    if not action_repeat >= 1:
        raise ValueError(f"action_repeat must be >= 1, got {action_repeat}")


@dataclass
class MotorVelocities:
    r"""Normalized motor velocities: ``Box(-1, 1, (3n,), float32)``.

    Action ``a`` commands ``a * u_max`` rad/s (``u_max = cfg.motor_max_velocity``, 200 rad/s
    by default, about 0.064 m/s of slider travel), held for ``action_repeat`` control periods.

    | Num        | Action                                         | Min | Max | Unit  |
    |------------|------------------------------------------------|-----|-----|-------|
    | 3k .. 3k+2 | velocity of theta_3k+1 .. theta_3k+3 (joint k) | -1  | 1   | rad/s |

    (k = 0 .. n-1 counts joints from the base; entry i is motor theta_i+1.)
    """

    action_repeat: int = 1
    u_max: np.ndarray = field(init=False, default_factory=lambda: np.zeros(0))
    """[3n] motor velocity limits, rad/s (set by :meth:`bind`)."""

    def __post_init__(self) -> None:
        _check_repeat(self.action_repeat)

    def bind(self, cfg: ArmConfig, u_max: np.ndarray, task: Task) -> spaces.Box:
        """Take the arm's motor limits ``u_max`` [3n] rad/s; the action space."""
        self.u_max = u_max
        return spaces.Box(-1.0, 1.0, u_max.shape, np.float32)

    def setpoint(self, a: np.ndarray) -> np.ndarray:
        """[3n] motor velocities of the clipped action ``a``, rad/s."""
        return a * self.u_max

    def command(self, setpoint: np.ndarray, joints: np.ndarray) -> np.ndarray:
        """The motor velocities of a period: the setpoint itself."""
        return setpoint


@dataclass
class JointTargets:
    r"""Normalized joint targets of a low-level joint loop: ``Box(-1, 1, (2n,), float32)``.

    Action ``a`` sets the target ``beta_tgt = a * target_range`` (rad; ``target_range =
    joint_range - limit_margin`` = 49 deg) of a joint loop that runs in every 20 ms period:
    the joint velocity ``v = clip(loop_gain * (beta_tgt - beta), -joint_speed, joint_speed)``
    (rad/s, from the measured joint angles ``beta``; ``loop_gain`` 4 /s, ``joint_speed``
    0.5 rad/s) turned into motor velocities ``u = M v`` by the geometric cable map ``M``
    (:func:`fcra_sim.twin.model.motor_joint_map`, [3n, 2n]), clipped to the motor limit by
    the twin and held for the period. A target is held for ``action_repeat`` periods.

    | Num       | Action                                      | Min | Max | Unit |
    |-----------|---------------------------------------------|-----|-----|------|
    | 2k, 2k+1  | target of joint k about z, then about y     | -1  | 1   | 1    |

    Why: 3n motor velocities (:class:`MotorVelocities`) have an n-dimensional null space
    (pulling a joint's three cables together changes only its pretension, and done hard it
    buckles the arm), distal cables run through every proximal joint (one motor moves
    several joints), one full action moved a joint several degrees per step, and a motor
    that keeps turning after its joint stopped (at a limit, or against a stretched cable)
    winds up cable stretch that later takes many steps to unwind. Here ``M`` undoes the
    routing coupling and keeps every cable's tension on the straight pose, the targets stay
    inside the joint range so the loop never winds up against a limit, and a = 0 holds the
    home pose. The loop is gentle (time constant 0.25 s; 6 /s with 1 rad/s already
    oscillates at 2.5 kg, from the latency and the cable lag) and kinematic: it ignores
    cable stretch, friction and the payload's sag, so the constant target
    ``a = goal / target_range`` is 0.5-2.5 deg off after 1 s and 0.1-0.3 deg after 5 s
    (twin, 0 and 2.5 kg). What is left to learn is to find the goal's target from the
    observation, and to lead it so the arm gets there sooner and holds it under each payload.

    Deciding every 5 periods (``FCRA-v2``) rather than every period (``FCRA-v1``): at 50 Hz
    one target moves a joint by at most ``joint_speed * dt`` = 0.01 rad before the next one
    replaces it, against tracking costs of order 0.3 rad per step, so the return depends on
    one action by about 1 % and a critic (TD3, SAC) has to learn that small slope of Q in a
    out of its noise; with the loop's 0.25 s time constant, 50 Hz is also far faster than
    anything the task asks for. Holding a target for 100 ms makes each action's effect five
    times larger and the horizon five times shorter (50 decisions per episode, gamma 0.95
    looks about 2 s ahead), while the same physics, sensors and 5 s episodes are kept.
    """

    loop_gain: float = 4.0
    joint_speed: float = 0.5
    action_repeat: int = 1
    target_range: float = field(init=False, default=0.0)
    """rad per unit of action (set by :meth:`bind`)."""
    joint_to_motor: np.ndarray = field(init=False, default_factory=lambda: np.zeros((0, 0)))
    """[3n, 2n] motor rad per joint rad (set by :meth:`bind`)."""
    _command: np.ndarray = field(init=False, repr=False, default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        for name in ("loop_gain", "joint_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        _check_repeat(self.action_repeat)

    def bind(self, cfg: ArmConfig, u_max: np.ndarray, task: Task) -> spaces.Box:
        """Derive the cable map of ``cfg`` and the target range from the ``task``'s limit;
        the action space."""
        self.target_range = task.limit
        self.joint_to_motor = np.ascontiguousarray(motor_joint_map(cfg))
        self._command = np.empty(self.joint_to_motor.shape[0])
        return spaces.Box(-1.0, 1.0, (self.joint_to_motor.shape[1],), np.float32)

    def setpoint(self, a: np.ndarray) -> np.ndarray:
        """[2n] joint targets of the clipped action ``a``, rad."""
        return a * self.target_range

    def command(self, setpoint: np.ndarray, joints: np.ndarray) -> np.ndarray:
        """[3n] motor velocities (rad/s) of the loop toward the targets ``setpoint`` from the
        measured ``joints`` [2n] rad (a buffer, rewritten by the next call)."""
        joint_loop_command(
            setpoint, joints, self.loop_gain, self.joint_speed, self.joint_to_motor, self._command
        )
        return self._command


@dataclass
class MotorGoalObservation:
    r"""``Box((7n,), float64)``, in this order (n = 3: 6 + 9 + 6 = 21 elements):

    | Num        | Observation                               | Min          | Max         | Unit |
    |------------|-------------------------------------------|--------------|-------------|------|
    | 0 .. 2n-1  | measured joint angles beta_1 .. beta_2n   | -pi          | pi          | rad  |
    | 2n .. 5n-1 | measured motor angles theta_1 .. theta_3n | -3 s_max g   | 3 s_max g   | rad  |
    | 5n .. 7n-1 | goal joint angles beta*_1 .. beta*_2n     | -range       | range       | rad  |

    ``range`` is ``cfg.joint_range`` (50 deg); motor angles are zero on the settled home pose
    and bounded by the slider travel ``s_max = cfg.slider_range`` times the screw gear
    ``g = 2 pi / lead`` (a slider moves at most 2 s_max from home). Joints stay within a few
    degrees of ``range`` unless the twin buckles (all cables pulled hard), which can overrun
    the limits; the observation is clipped to the bounds. Joint and motor angles carry the
    twin's encoder noise and quantization; joint velocities are not observed (stack frames
    if a policy needs them). Entries 2k and 2k+1 (0-based) are the two hinges of joint k,
    about z and then about y.
    """

    space: spaces.Box = field(init=False, repr=False)

    def bind(self, cfg: ArmConfig, dt: float) -> spaces.Box:
        """The observation space of the arm ``cfg``."""
        nj, nm = 2 * cfg.n_segments, 3 * cfg.n_segments
        motor_bound = 3.0 * cfg.slider_range * cfg.screw_gear
        high = np.concatenate(
            [np.full(nj, np.pi), np.full(nm, motor_bound), np.full(nj, cfg.joint_range)]
        )
        self.space = spaces.Box(-high, high, dtype=np.float64)
        return self.space

    def vector(
        self, reading: Observation, previous: np.ndarray, goal: np.ndarray, action: np.ndarray
    ) -> np.ndarray:
        """The observation of ``reading`` and the ``goal`` [2n] rad (``previous`` and
        ``action`` are not observed)."""
        vector = np.empty(self.space.shape)
        motor_goal_observation(
            reading.joint_angles,
            reading.motor_angles,
            goal,
            self.space.low,
            self.space.high,
            vector,
        )
        return vector


@dataclass
class JointGoalObservation:
    r"""``Box((11n,), float64)``, in this order (n = 3: 6 + 6 + 6 + 6 + 9 = 33 elements):

    | Num         | Observation                                     | Min  | Max | Unit  |
    |-------------|-------------------------------------------------|------|-----|-------|
    | 0 .. 2n-1   | measured joint angles beta                      | -pi  | pi  | rad   |
    | 2n .. 4n-1  | joint velocity estimate (beta_t - beta_t-1)/dt  | -10  | 10  | rad/s |
    | 4n .. 6n-1  | goal error beta* - beta                         | -2pi | 2pi | rad   |
    | 6n .. 8n-1  | previous action a_t-1 (the one just applied)    | -1   | 1   | 1     |
    | 8n .. 11n-1 | slider positions theta / (s_max g)              | -3   | 3   | 1     |

    All from the twin's sensors (encoder noise and quantization), read after the last of a
    step's periods: the velocity is the finite difference of two measured joint readings over
    that last period (0 on the first observation; encoder noise gives it about 0.01 rad/s
    rms), the error uses the measured joint angles, the previous action is the target just
    held (zero after a reset). The slider positions are the motor angles ``theta`` over the
    slider travel ``s_max = cfg.slider_range`` times the screw gear ``g = 2 pi / lead``, so
    every element is of order one; they show the cable state (stretch and slack move the
    sliders away from ``M beta``). Entries 2k and 2k+1 (0-based) of each joint block are the
    two hinges of joint k, about z and then about y.
    """

    space: spaces.Box = field(init=False, repr=False)
    dt: float = field(init=False, default=0.0)
    slider_scale: float = field(init=False, default=0.0)

    def bind(self, cfg: ArmConfig, dt: float) -> spaces.Box:
        """The observation space of the arm ``cfg`` read every ``dt`` s."""
        nj, nm = 2 * cfg.n_segments, 3 * cfg.n_segments
        self.dt = dt
        self.slider_scale = 1.0 / (cfg.slider_range * cfg.screw_gear)
        high = np.concatenate(
            [
                np.full(nj, np.pi),
                np.full(nj, 10.0),
                np.full(nj, 2 * np.pi),
                np.ones(nj),
                np.full(nm, 3.0),
            ]
        )
        self.space = spaces.Box(-high, high, dtype=np.float64)
        return self.space

    def vector(
        self, reading: Observation, previous: np.ndarray, goal: np.ndarray, action: np.ndarray
    ) -> np.ndarray:
        """The observation of ``reading``, whose period started at the measured joint angles
        ``previous`` [2n] rad, with the ``goal`` [2n] rad and the last ``action``."""
        vector = np.empty(self.space.shape)
        joint_goal_observation(
            reading.joint_angles,
            previous,
            goal,
            action,
            reading.motor_angles,
            self.dt,
            self.slider_scale,
            self.space.low,
            self.space.high,
            vector,
        )
        return vector


class StepTotals(NamedTuple):
    """What a step's control periods add up to, for its reward terms."""

    tracking: float
    """Sum of the periods' distances ``||beta - beta*||_2`` (rad), the diverged one counted
    with the last valid state's."""
    limit: float
    """Sum of the periods' :meth:`limit_cost` values."""
    at_limit: bool
    """Some period ended with a joint at its limit."""
    periods: int
    """Periods counted in ``tracking`` (those run, and the diverged one)."""
    ran: bool
    """A period ran, so the action acted."""
    diverged: bool
    action: np.ndarray
    """[m] the clipped normalized action."""
    previous_action: np.ndarray
    """[m] the previous step's (zero after a reset)."""


@dataclass
class PenaltyReward:
    r"""``reward = reward_tracking + reward_action + reward_limit`` with

    - ``reward_tracking = -tracking_weight * ||beta - beta*||_2``, the Euclidean joint error
      in rad of the true (noise-free) joint angles after the step;
    - ``reward_action = -action_weight * mean(a^2)`` on the clipped normalized action;
    - ``reward_limit = -limit_penalty`` on the step a joint reaches its limit or the
      simulation diverges (else 0). The default (500) is more than the tracking cost of a
      whole 500-step episode spent at a typical goal distance (about 0.5 rad), so crashing
      into a limit never pays.
    """

    TERMS: ClassVar[tuple[str, ...]] = ("reward_tracking", "reward_action", "reward_limit")
    """Names of the reward terms in ``info``; the reward is their sum."""
    tracking_weight: float = 1.0
    action_weight: float = 0.01
    limit_penalty: float = 500.0
    band_start: float = field(init=False, default=0.0)
    """rad: :meth:`limit_cost` counts from here (the task's limit; set by :meth:`bind`)."""

    def bind(self, cfg: ArmConfig, task: Task) -> None:
        """Take the ``task``'s limit."""
        self.band_start = task.limit

    def limit_cost(self, over: float) -> float:
        """A period's limit cost: none (the penalty is paid on :attr:`StepTotals.at_limit`)."""
        return 0.0

    def terms(self, step: StepTotals) -> dict[str, float]:
        """The reward terms of a ``step``."""
        a = step.action
        return {
            "reward_tracking": -self.tracking_weight * step.tracking / step.periods,
            "reward_action": -self.action_weight * float(a @ a) / a.size if step.ran else 0.0,
            "reward_limit": -self.limit_penalty if step.at_limit or step.diverged else 0.0,
        }


@dataclass
class ShapedReward:
    r"""``reward = reward_tracking + reward_smoothness + reward_limit + reward_diverged``
    with

    - ``reward_tracking = -tracking_weight * ||beta - beta*||_2``, the Euclidean joint error in
      rad of the true (noise-free) joint angles after each period, averaged over the step's
      periods: a gradient everywhere, of the same size near and far from the goal, so the
      last degree pays as much as the first;
    - ``reward_smoothness = -smoothness_weight * mean((a - a_prev)^2)``, once per step (the
      target changes once), against chattering targets;
    - ``reward_limit = -limit_weight * sum_i (max(0, |beta_i| - (joint_range - limit_band))
      / limit_band)^2``, averaged over the step's periods: zero more than ``limit_band``
      (10 deg) from a joint limit, then growing smoothly to ``limit_weight`` per joint at the
      limit, instead of :class:`PenaltyReward`'s -500 step;
    - ``reward_diverged = -diverged_penalty`` on the step the simulation diverged (else 0).
      The default (1000) is more than 250 steps at a 4 rad joint error, so a diverged
      episode never pays.

    Every term is <= 0; all are 0 at the goal with a steady target. There is no term on the
    size of the action: a target is not an effort, and such a term would pull the held pose
    off the goal.
    """

    TERMS: ClassVar[tuple[str, ...]] = (
        "reward_tracking",
        "reward_smoothness",
        "reward_limit",
        "reward_diverged",
    )
    """Names of the reward terms in ``info``; the reward is their sum."""
    tracking_weight: float = 1.0
    smoothness_weight: float = 0.01
    limit_weight: float = 1.0
    limit_band: float = float(np.deg2rad(10.0))
    diverged_penalty: float = 1000.0
    band_start: float = field(init=False, default=0.0)
    """rad: ``joint_range - limit_band``, where :meth:`limit_cost` starts (set by
    :meth:`bind`)."""

    def bind(self, cfg: ArmConfig, task: Task) -> None:
        """Check ``limit_band`` against the arm ``cfg``; derive :attr:`band_start`."""
        if not 0 < self.limit_band < cfg.joint_range:
            raise ValueError(
                f"limit_band must be in (0, joint_range = {cfg.joint_range:.4f}) rad, "
                f"got {self.limit_band}"
            )
        self.band_start = cfg.joint_range - self.limit_band

    def limit_cost(self, over: float) -> float:
        """A period's limit cost of the joints ``over`` rad into the band (the 2-norm)."""
        return (over / self.limit_band) ** 2

    def terms(self, step: StepTotals) -> dict[str, float]:
        """The reward terms of a ``step``."""
        change = step.action - step.previous_action
        change_sq = math.hypot(*change.tolist()) ** 2 if step.ran else 0.0
        return {
            "reward_tracking": -self.tracking_weight * step.tracking / step.periods,
            "reward_smoothness": -self.smoothness_weight * change_sq / step.action.size,
            "reward_limit": -self.limit_weight * step.limit / step.periods,
            "reward_diverged": -self.diverged_penalty if step.diverged else 0.0,
        }


Control = MotorVelocities | JointTargets
ObservationPart = MotorGoalObservation | JointGoalObservation
Reward = PenaltyReward | ShapedReward


@dataclass(frozen=True)
class EnvVersion:
    """One environment version: its id and its parts (templates: an environment binds a
    copy of each, :meth:`configured`)."""

    name: str
    task: Task
    control: Control
    observation: ObservationPart
    reward: Reward

    def configured(self, **settings: Any) -> EnvVersion:
        """Fresh copies of the parts with ``settings`` (a field name of one of the parts ->
        value, e.g. ``payload=2.5``, ``joint_speed=0.4``) replaced."""
        parts = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)[1:]}
        fields = {
            f.name: role for role, part in parts.items() for f in dataclasses.fields(part) if f.init
        }
        unknown = sorted(set(settings) - set(fields))
        if unknown:
            raise TypeError(
                f"{self.name} has no setting {', '.join(unknown)}; its settings are "
                f"{', '.join(sorted(fields))}"
            )
        changes = {role: {k: v for k, v in settings.items() if fields[k] == role} for role in parts}
        copies = {role: dataclasses.replace(part, **changes[role]) for role, part in parts.items()}
        return EnvVersion(self.name, **copies)


VERSIONS: dict[str, EnvVersion] = {
    "FCRA-v0": EnvVersion(
        "FCRA-v0", Task(), MotorVelocities(), MotorGoalObservation(), PenaltyReward()
    ),
    "FCRA-v1": EnvVersion(
        "FCRA-v1",
        Task(terminate_on_goal=False, terminate_on_limit=False),
        JointTargets(),
        JointGoalObservation(),
        ShapedReward(),
    ),
    "FCRA-v2": EnvVersion(
        "FCRA-v2",
        Task(terminate_on_goal=False, terminate_on_limit=False),
        JointTargets(action_repeat=5),
        JointGoalObservation(),
        ShapedReward(),
    ),
}
"""The registered versions by id. FCRA-v0: motor velocities, the goal in the observation,
a -500 penalty at a limit, ends at the goal or a limit, 500 steps. FCRA-v1: joint targets,
joint velocity estimates, the goal error, the previous action and normalized slider
positions observed, smooth limit and target-change terms, no termination at the goal or at a
limit, 250 steps. FCRA-v2: FCRA-v1 deciding every 5 periods (10 Hz), 50 steps. The time
limits are the registration's (``fcra_sim/__init__.py``)."""
