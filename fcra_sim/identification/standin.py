"""A stand-in for a user's arm: an :class:`~fcra_sim.arm.Arm` of another structure than the twin.

Tests and benchmarks need an arm whose recordings the twin cannot reproduce by changing its
physical parameters alone, as a real arm's. :class:`StandInArm` is written against the public
:class:`~fcra_sim.arm.Arm` interface around a :class:`~fcra_sim.twin.sim_arm.SimArm` of changed
physics (cable stiffness, pretension and damping, friction, joint damping, drive stiffness,
a payload heavier than the one named), and adds by its own code what the twin's model of the
drives and sensors does not hold:

* a drive gain per motor: the motor turns at ``gain[i] u[i]`` for a command ``u[i]``;
* command delay: whole control periods in a queue of commands, the remaining physics steps
  as the inner twin's latency;
* motor backlash: a play of ``2 backlash`` rad between the motor shaft (where the motor
  encoder sits) and the leadscrew; the shaft takes up the play before the screw turns;
* joint-encoder offsets (a constant added to each reading) and extra Gaussian encoder noise.

Its :attr:`StandInArm.truth` (:class:`StandInTruth`) says what it really is, for "the best a fit
could do". The factory :func:`make` is what ``--arm fcra_sim.identification.standin:make``
names: ``make(payload, seed) -> Arm``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from fcra_sim.arm import Arm, Observation
from fcra_sim.config import ArmConfig
from fcra_sim.twin.sim_arm import SimArm

PHYSICS_FACTORS: dict[str, float] = {
    "cable_ea": 0.8,
    "cable_pretension": 0.9,
    "cable_damping": 1.3,
    "guide_friction": 1.3,
    "joint_damping": 1.5,
    "motor_kp": 0.85,
}
"""The stand-in's physics: these :class:`~fcra_sim.config.ArmConfig` fields of the default
twin multiplied by these factors."""


@dataclass(frozen=True)
class StandInSpec:
    """Magnitudes of the stand-in's differences from the default twin.

    Attributes:
        physics: factors on :class:`~fcra_sim.config.ArmConfig` fields (name -> factor).
        gain_error: per-motor drive gains are drawn uniformly in ``1 +- gain_error``.
        extra_delay_steps: command delay beyond the default twin's latency, physics steps
            (the default, 10, is one 20 ms control period of 2 ms steps).
        backlash: half the motor play, rad (the shaft moves ``2 backlash`` between stops).
        joint_offset: joint-encoder offsets are drawn uniformly in ``+- joint_offset``, rad.
        joint_noise: extra joint-encoder noise (Gaussian), standard deviation, rad.
        payload_offset: the payload carried beyond the one named to :func:`make`, kg.
        arm_seed: seed of the per-motor and per-joint draws (fixed per arm: every recording
            of the same stand-in has the same gains and offsets).
    """

    physics: dict[str, float] = field(default_factory=lambda: dict(PHYSICS_FACTORS))
    gain_error: float = 0.10
    extra_delay_steps: int = 10
    backlash: float = 0.003
    joint_offset: float = float(np.deg2rad(0.3))
    joint_noise: float = float(np.deg2rad(0.02))
    payload_offset: float = 0.0
    arm_seed: int = 0

    def __post_init__(self) -> None:
        base = ArmConfig()
        problems = [
            f"physics: unknown ArmConfig field {k!r}" for k in self.physics if not hasattr(base, k)
        ]
        problems += [
            f"physics[{k!r}] must be a positive factor, got {v}"
            for k, v in self.physics.items()
            if not v > 0
        ]
        for name in ("gain_error", "backlash", "joint_offset", "joint_noise", "payload_offset"):
            if not getattr(self, name) >= 0:
                problems.append(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.gain_error >= 1:
            problems.append(f"gain_error must be below 1, got {self.gain_error}")
        if self.extra_delay_steps < -base.latency_steps:
            problems.append(
                f"extra_delay_steps must be >= {-base.latency_steps} (no negative delay), got "
                f"{self.extra_delay_steps}"
            )
        if problems:
            raise ValueError("StandInSpec: " + "; ".join(problems))


@dataclass(frozen=True)
class StandInTruth:
    """What a stand-in arm really is.

    Attributes:
        physics: the config of the twin inside it (its ``latency_steps`` only the part of
            the delay within one period, the whole periods queued by the stand-in).
        config: the twin of its true values where a config can hold them (physics, drive
            gains, the whole delay, backlash, offsets, noise; not the payload offset): what
            the best fit would find.
        drive_gain: [3n] motor velocity per commanded velocity.
        delay_steps: command delay, physics steps (from the command to the drive acting).
        backlash: half the motor play, rad.
        joint_offset: [2n] added to each joint reading, rad.
        joint_noise: total joint-encoder noise, standard deviation, rad (the inner twin's and
            the extra combined).
        payload_offset: kg carried beyond the named payload.
    """

    physics: ArmConfig
    config: ArmConfig
    drive_gain: np.ndarray
    delay_steps: int
    backlash: float
    joint_offset: np.ndarray
    joint_noise: float
    payload_offset: float


def truth(spec: StandInSpec | None = None) -> StandInTruth:
    """The true parameters of the stand-in of ``spec`` (default :class:`StandInSpec`)."""
    spec = spec or StandInSpec()
    base = ArmConfig()
    rng = np.random.default_rng(spec.arm_seed)
    gain = 1.0 + spec.gain_error * rng.uniform(-1.0, 1.0, base.n_motors)
    offset = spec.joint_offset * rng.uniform(-1.0, 1.0, base.n_joints)
    delay = base.latency_steps + spec.extra_delay_steps
    physics = base.replace(
        **{k: getattr(base, k) * f for k, f in spec.physics.items()},
        latency_steps=delay % base.substeps,
    )
    noise = float(np.hypot(base.joint_encoder_noise, spec.joint_noise))
    return StandInTruth(
        physics=physics,
        config=physics.replace(
            drive_gain=tuple(gain),
            latency_steps=delay,
            motor_backlash=2 * spec.backlash,  # ArmConfig holds the full play
            joint_encoder_offset=tuple(offset),
            joint_encoder_noise=noise,
        ),
        drive_gain=gain,
        delay_steps=delay,
        backlash=spec.backlash,
        joint_offset=offset,
        joint_noise=noise,
        payload_offset=spec.payload_offset,
    )


class StandInArm(Arm):
    """An arm of another structure than the twin (module docstring), at a named payload.

    Args:
        payload: the payload named for this recording, kg (the arm carries
            ``payload + spec.payload_offset``).
        seed: seed of its sensor noise (the inner twin's and the extra).
        spec: its magnitudes (default :class:`StandInSpec`).

    Attributes:
        truth: its true parameters (:class:`StandInTruth`).
        payload: the named payload, kg.
    """

    def __init__(self, payload: float = 0.0, seed: int = 0, spec: StandInSpec | None = None):
        self.spec = spec or StandInSpec()
        self.truth = truth(self.spec)
        cfg = self.truth.physics
        super().__init__(cfg.control_dt, cfg.n_motors, cfg.n_joints, cfg.motor_max_velocity)
        self.payload = float(payload)
        self._inner = SimArm(cfg, payload=payload + self.spec.payload_offset, seed=seed)
        # the drive gains may turn a motor faster than the limit its commands are clipped to
        self._inner.u_max = cfg.motor_max_velocity * float(np.max(self.truth.drive_gain))
        self._periods = self.truth.delay_steps // cfg.substeps
        self._queue: deque[np.ndarray] = deque()
        self._play = np.zeros(self.n_motors)
        self._seed = seed
        self._rng = np.random.default_rng(seed)

    def _connect(self) -> None:
        self._inner.connect()
        self._queue = deque(np.zeros(self.n_motors) for _ in range(self._periods))
        self._play = np.zeros(self.n_motors)
        self._rng = np.random.default_rng([self._seed, 1])

    def _disconnect(self) -> None:
        self._inner.disconnect()

    def _read(self) -> Observation:
        obs = self._inner.get_observation()
        noise = self.spec.joint_noise * self._rng.standard_normal(self.n_joints)
        return Observation(
            time=obs.time,
            motor_angles=obs.motor_angles + self._play,
            joint_angles=obs.joint_angles + self.truth.joint_offset + noise,
        )

    def _write(self, u: np.ndarray) -> None:
        self._queue.append(np.asarray(u, dtype=float).copy())
        acting = self._queue.popleft()
        shaft = self.truth.drive_gain * acting * self.dt  # motor shaft travel this period, rad
        play = np.clip(self._play + shaft, -self.truth.backlash, self.truth.backlash)
        screw = shaft - (play - self._play)  # what is left after taking up the play
        self._play = play
        self._inner.send_action(screw / self.dt)

    def screw_angles(self) -> np.ndarray:
        """[3n] the leadscrews' angles, rad, noise-free: the motor shafts' less the play
        (ground truth of the stand-in, not a sensor)."""
        return self._inner.true_motor_angles()

    def _write_stop(self) -> None:
        self._queue = deque(np.zeros(self.n_motors) for _ in range(self._periods))
        self._inner.stop()


def make(payload: float = 0.0, seed: int = 0) -> Arm:
    """The default stand-in (:class:`StandInSpec`) at ``payload`` kg, its noise seeded by
    ``seed``: the factory ``--arm fcra_sim.identification.standin:make`` names."""
    return StandInArm(payload, seed)
