"""The MuJoCo twin behind the :class:`~fcra_sim.arm.Arm` interface.

Each :meth:`SimArm.send_action` advances one control period (``cfg.control_dt``) with the
command delayed by ``cfg.latency_steps`` physics steps: ``q`` whole periods of it through a
queue of commands, the remaining ``r`` steps by leaving the previous command on the drives for
the period's first ``r`` steps (one ``mj_step`` call with ``nstep`` each, no Python per
physics step). A command reaching the drives turns each motor at ``drive_gain`` times it, and
the slider follows but for the motor's backlash (:func:`~fcra_sim.twin.kernels.drive_command`).
At the start of each period the hinges' guide-hole friction is recomputed from the cable
tensions and joint bends (capstan law, :func:`fcra_sim.twin.model.guide_friction_torque`); every
``CREEP_PERIODS`` periods the cables creep (:class:`CableCreep`), which lengthens their
unstretched lengths (the upper end of each tendon's spring dead band). Observations carry
the encoder models of the config: the joint encoders' offsets (and the motor shaft's place in
its backlash on the motor angles), Gaussian noise, then quantization to the encoder
resolution. The arithmetic of these per-period updates is compiled
(:mod:`fcra_sim.twin.kernels`): between two ``mj_step`` calls Python costs about twice its
own time, because it evicts MuJoCo's data from the caches.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections import deque

import mujoco
import numpy as np

from fcra_sim.arm import Arm, ArmError, Observation
from fcra_sim.config import ArmConfig
from fcra_sim.twin import kernels
from fcra_sim.twin.kernels import (
    capstan_friction,
    creep_strains,
    drive_command,
    encoder_reading,
)
from fcra_sim.twin.model import (
    build_model,
    cable_rest_lengths,
    cable_stiffness,
    crossing_matrix,
    set_payload,
)

SETTLE_TIME = 3.0
"""Seconds of zero command simulated by :meth:`SimArm.reset` before time restarts at 0."""


NOISE_BLOCK = 250
"""Encoder noise is drawn for this many readings at once (the same numbers as one draw per
reading: the generator fills the block in order)."""

CREEP_PERIODS = 5
"""The cables creep every this many control periods (0.1 s), on the tension at that instant:
creep time constants are tens of seconds and more, and updating less often keeps the twin
fast."""


def _channels(n_joints: int, n_motors: int, joint: float, motor: float) -> tuple[int, np.ndarray]:
    """The channels of a [joints, motors] reading with a nonzero value (noise std or
    resolution): the first one and their values (the joints, the motors or both, so they are
    contiguous; no values when both are 0)."""
    values = np.r_[np.full(n_joints, float(joint)), np.full(n_motors, float(motor))]
    start = 0 if joint else n_joints
    stop = len(values) if motor else (n_joints if joint else start)
    return start, values[start:stop]


def _as_slice(index: np.ndarray) -> slice:
    """``index`` (consecutive integers) as a slice, so array[...] is a view."""
    if not np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        raise ValueError(f"expected consecutive indices, got {index.tolist()}")
    return slice(int(index[0]), int(index[0]) + len(index))


STABILITY_FIELDS = (
    "timestep", "integrator", "cable_ea", "cable_damping", "joint_damping", "joint_armature",
    "motor_kp", "motor_inertia", "motor_damping_ratio", "link_mass", "slider_mass",
    "disc_radius", "leadscrew_lead",
)  # fmt: skip
"""The :class:`~fcra_sim.config.ArmConfig` fields :func:`check_integration` tries at their
defaults to name what makes an unstable twin unstable."""


@functools.lru_cache(maxsize=64)
def integration_growth(cfg: ArmConfig) -> float:
    """How much the twin's fastest mode grows per physics step: the spectral radius of one
    step of ``cfg``'s integrator linearized on the home pose (sliders at home, cables
    pretensioned), with no payload (the lightest arm has the fastest modes) and no
    constraints (stops and dry friction off: nonsmooth, and a stuck joint hides the mode it
    would have when it slips). Above 1 the twin diverges, or with its cables going slack
    rings at the joint limits; 1 is the drives' integrators (marginal by construction).
    """
    model = build_model(cfg.replace(payload=0.0))
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    rk4 = model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    if rk4:  # MuJoCo linearizes no RK4 step: take the dynamics from an Euler step
        model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    nv, size = model.nv, 2 * model.nv + model.na
    transition = np.zeros((size, size))
    mujoco.mjd_transitionFD(model, data, 1e-6, True, transition, None, None, None)
    if rk4:
        # Euler's velocity rows are [h dqacc/dq, I + h dqacc/dv, h dqacc/dact]; positions
        # integrate velocities and the drives' integrators their commands (no state)
        h = model.opt.timestep
        rate = np.zeros((size, size))
        rate[:nv, nv : 2 * nv] = np.eye(nv)
        rate[nv : 2 * nv] = (transition[nv : 2 * nv] - np.eye(size)[nv : 2 * nv]) / h
        step = h * rate  # RK4 on a linear system: the exponential's 4th-order Taylor series
        transition = np.eye(size) + step @ (
            np.eye(size) + step @ (np.eye(size) + step @ (np.eye(size) + step / 4) / 3) / 2
        )
    return float(np.abs(np.linalg.eigvals(transition)).max())


GROWTH_LIMIT = 1.0 + 1e-6
"""Largest :func:`integration_growth` a runnable twin has (1 and rounding)."""


def check_integration(cfg: ArmConfig) -> None:
    """Refuse a config whose twin cannot run: its linearized step grows
    (:func:`integration_growth` above :data:`GROWTH_LIMIT`). The error names the fields of
    :data:`STABILITY_FIELDS` that, each back at its default, would make it stable.

    Raises:
        ValueError: naming the growth, the integrator and step, and those fields.
    """
    growth = integration_growth(cfg)
    if growth <= GROWTH_LIMIT:
        return
    defaults = {f.name: f.default for f in dataclasses.fields(ArmConfig)}
    culprits = []
    for name in STABILITY_FIELDS:
        if getattr(cfg, name) == defaults[name]:
            continue
        try:
            fixed = cfg.replace(**{name: defaults[name]})
        except ValueError:
            continue
        if integration_growth(fixed) <= GROWTH_LIMIT:
            culprits.append(f"{name} = {getattr(cfg, name)!r} (default {defaults[name]!r})")
    blame = (
        "it runs with any one of these at its default: " + ", ".join(culprits)
        if culprits
        else "no single field back at its default makes it stable"
    )
    raise ValueError(
        f"ArmConfig: the twin cannot run: linearized on the home pose its fastest mode grows "
        f"x{growth:.3g} per {cfg.timestep} s step of {cfg.mujoco_integrator} (stable: at most "
        f"1), so it diverges; {blame} (a shorter timestep steadies any of them)"
    )


class CableCreep:
    """Viscoelastic creep of the cables: a recoverable and a permanent strain per cable.

    Both are driven by the cable's elastic strain ``e = T / EA`` (zero when slack) and
    lengthen its unstretched length by the factor ``1 + e_r + e_p``:

    * recoverable (Kelvin-Voigt element, delayed elasticity of the polymer sheath and the
      strand contacts): ``de_r/dt = (c_r e - e_r) / tau_r``, so under a steady tension it
      settles at ``c_r`` times the elastic strain and recovers with the same time constant
      when unloaded (``c_r = creep_recoverable``, ``tau_r = creep_recoverable_time``);
    * permanent (bedding-in of the strands, as in the constructional stretch of wire rope):
      ``de_p/dt = k_p e (1 - e_p / e_max)``, never recovered, fastest on a new cable and
      settling at ``e_max`` (``k_p = creep_permanent_rate``, ``e_max = creep_permanent_max``).

    Default reasoning: 1 mm polymer-sheathed cable at 120 N has ``e = 0.5 %``; 10 % of it as
    delayed elasticity over 20 s and a permanent stretch of 0.2 % (a quarter of the 0.5-1 %
    constructional stretch quoted for new wire rope, the cables being pre-stretched at
    assembly) reached over hours make a pretensioned cable lose roughly 10 N in the first ten
    minutes, the slow slackening the paper blames for its repeatability error. Both update
    exactly for a tension held over the step (exponential solutions), every
    ``CREEP_PERIODS`` control periods.

    Attributes:
        recoverable, permanent: [3n] strains (dimensionless).
    """

    def __init__(self, cfg: ArmConfig):
        self.cfg = cfg
        self.recoverable = np.zeros(3 * cfg.n_segments)
        self.permanent = np.zeros(3 * cfg.n_segments)

    @property
    def active(self) -> bool:
        return self.cfg.creep_recoverable > 0 or self.cfg.creep_permanent_rate > 0

    @property
    def strain(self) -> np.ndarray:
        """[3n] total creep strain."""
        return self.recoverable + self.permanent

    def reset(self) -> None:
        """New cables: no creep."""
        self.recoverable[:] = 0.0
        self.permanent[:] = 0.0

    def step(self, tensions: np.ndarray, dt: float) -> None:
        """Advance by ``dt`` s under the [3n] ``tensions`` (N), held over the step."""
        cfg = self.cfg
        creep_strains(
            np.asarray(tensions, dtype=float),
            cfg.cable_ea,
            cfg.creep_recoverable,
            math.exp(-dt / cfg.creep_recoverable_time),
            cfg.creep_permanent_rate * dt,
            cfg.creep_permanent_max,
            self.recoverable,
            self.permanent,
        )


class SimArm(Arm):
    """The twin: the MJCF arm of ``cfg`` with payload and seeded sensor noise.

    Args:
        cfg: the arm; ``ArmConfig()`` when None. One that cannot run is refused
            (:func:`check_integration`, a ValueError naming the fields).
        payload: end-effector payload, kg; ``cfg.payload`` when None.
        seed: seed of the sensor-noise generator.

    Attributes:
        cfg: the config. model, data: the ``mujoco.MjModel`` / ``MjData`` (live, not copies).
    """

    def __init__(
        self, cfg: ArmConfig | None = None, payload: float | None = None, seed: int | None = None
    ):
        self.cfg = cfg or ArmConfig()
        super().__init__(
            self.cfg.control_dt, self.cfg.n_motors, self.cfg.n_joints, self.cfg.motor_max_velocity
        )
        kernels.load()
        check_integration(self.cfg)
        self.model = build_model(self.cfg)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._hinge_adr = np.array(
            [m.joint(f"j{k}{c}").qposadr[0] for k in range(self.cfg.n_segments) for c in "ab"]
        )
        self._hinge_dof = np.array(
            [m.joint(f"j{k}{c}").dofadr[0] for k in range(self.cfg.n_segments) for c in "ab"]
        )
        self._slider_adr = np.array([m.joint(f"s{i}").qposadr[0] for i in range(self.n_motors)])
        self._ee_site = m.site("ee").id
        # view of ctrl: [motor, (position loop, velocity loop)]
        self._ctrl = self.data.ctrl.reshape(self.n_motors, 2)
        self._rest0 = cable_rest_lengths(self.cfg)
        self._rest = self._rest0.copy()
        self._stiffness = cable_stiffness(self.cfg)
        self._crossing = np.ascontiguousarray(crossing_matrix(self.cfg), dtype=float)
        self._capstan = self.cfg.guide_friction > 0
        self._friction0 = m.dof_frictionloss[self._hinge_dof].copy()
        # contiguous blocks of qpos and dof arrays as slices (views: cheap per period)
        self._hinge_q = _as_slice(self._hinge_adr)
        self._slider_q = _as_slice(self._slider_adr)
        self._frictionloss = m.dof_frictionloss[_as_slice(self._hinge_dof)]
        self._badqacc = self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC]  # live view
        self._periods = 0
        self.creep = CableCreep(self.cfg)
        self._creep = self.creep.active
        cfg = self.cfg
        self._noise = _channels(
            self.n_joints, self.n_motors, cfg.joint_encoder_noise, cfg.motor_encoder_noise
        )
        joint_res = 2 * np.pi / 2**cfg.joint_encoder_bits if cfg.joint_encoder_bits else 0
        motor_res = 2 * np.pi / cfg.motor_encoder_counts if cfg.motor_encoder_counts else 0
        self._resolution = _channels(self.n_joints, self.n_motors, joint_res, motor_res)
        self._lead_steps = cfg.latency_steps % cfg.substeps
        self._rest_steps = cfg.substeps - self._lead_steps
        # the commands on their way, oldest first: whole periods of delay
        self._queued = cfg.latency_steps // cfg.substeps
        self._commands: deque[np.ndarray] = deque()
        self._clear_commands()
        self._gain = cfg.per_channel("drive_gain")
        backlash = cfg.per_channel("motor_backlash")
        self._backlash = backlash if backlash.any() else np.empty(0)  # empty: none
        self._play = np.zeros(len(self._backlash))  # the shafts' places in their play, rad
        self._drive = np.zeros(self.n_motors)  # the slider velocities of the acting command
        self._drive_effects = bool(len(self._backlash) or np.any(self._gain != 1.0))
        offset = cfg.per_channel("joint_encoder_offset")
        self._joint_offset = offset if offset.any() else np.empty(0)
        self._settled: dict[float, np.ndarray] = {}
        self._slider_zero = np.zeros(self.n_motors)
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._payload = 0.0
        self._seed = seed
        self._reseed(seed)
        self.set_payload(self.cfg.payload if payload is None else payload)

    # -- Arm hooks ---------------------------------------------------------------------------
    def _connect(self) -> None:
        self.reset(seed=self._seed)

    def _disconnect(self) -> None:
        pass

    def _read(self) -> Observation:
        # joints and motors in one buffer [2n + 3n] (the observation's arrays are views of it)
        nj = self.n_joints
        reading = np.empty(nj + self.n_motors)
        noise_start, noise = self._noise
        resolution_start, resolution = self._resolution
        encoder_reading(
            self.data.qpos,
            self._hinge_q.start,
            self._slider_q.start,
            self._slider_zero,
            self.cfg.screw_gear,
            self._joint_offset,
            self._play,
            noise,
            noise_start,
            self._next_normals(),
            resolution,
            resolution_start,
            reading,
        )
        return Observation(
            time=float(self.data.time), motor_angles=reading[nj:], joint_angles=reading[:nj]
        )

    def _reseed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)
        self._normals = np.empty((0, len(self._noise[1])))
        self._normal_row = 0

    def _next_normals(self) -> np.ndarray:
        """[k] standard normal draws for the noisy channels of one reading."""
        if self._normal_row == len(self._normals):
            self._normals = self._rng.standard_normal((NOISE_BLOCK, len(self._noise[1])))
            self._normal_row = 0
        self._normal_row += 1
        return self._normals[self._normal_row - 1]

    def _write(self, u: np.ndarray) -> None:
        m, d = self.model, self.data
        start = d.time
        if self._capstan:
            self._update_friction()
        if self._lead_steps:
            mujoco.mj_step(m, d, nstep=self._lead_steps)
        # a command that waits whole periods is copied: the caller holds the array returned
        self._commands.append(u.copy() if self._queued else u)
        acting = self._commands.popleft()
        if self._drive_effects:
            drive_command(
                acting, self._gain, self._backlash, self._play, self.cfg.control_dt, self._drive
            )
            acting = self._drive
        self._ctrl[:] = acting[:, None]
        mujoco.mj_step(m, d, nstep=self._rest_steps)
        if self._badqacc.number:
            self._ctrl[:] = 0.0
            raise ArmError(
                f"simulation diverged in the period starting at t = {start:.3f} s (MuJoCo: "
                "bad acceleration, state reset by MuJoCo); reset() the arm"
            )
        if self._creep:
            self._periods += 1
            if self._periods % CREEP_PERIODS == 0:
                self.creep.step(self.cable_tensions(), CREEP_PERIODS * self.cfg.control_dt)
                self._lengthen_cables()

    def _update_friction(self) -> None:
        """Capstan guide-hole friction of the hinges from the current tensions and bends
        (:func:`~fcra_sim.twin.model.guide_friction_torque`, compiled)."""
        cfg, d = self.cfg, self.data
        capstan_friction(
            d.qpos[self._hinge_q],
            d.ten_length,
            self._rest,
            self._stiffness,
            self._crossing,
            cfg.joint_friction,
            cfg.disc_radius,
            cfg.guide_friction,
            cfg.guide_wrap,
            self._frictionloss,
        )

    def _lengthen_cables(self) -> None:
        """Unstretched cable lengths (the upper end of each spring's dead band) from the creep."""
        np.multiply(self._rest0, 1.0 + self.creep.strain, out=self._rest)
        self.model.tendon_lengthspring[:, 1] = self._rest

    def _write_stop(self) -> None:
        """Stop the drives now, dropping the commands still on their way."""
        self._ctrl[:] = 0.0
        self._clear_commands()

    def _clear_commands(self) -> None:
        """No command on its way: the drives receive zeros for the whole periods of delay."""
        self._commands.clear()
        self._commands.extend(np.zeros(self.n_motors) for _ in range(self._queued))

    def simulation(self) -> SimArm:
        """The twin is its own :class:`~fcra_sim.arm.Simulation` (config, payload, end
        effector, MuJoCo model and data)."""
        return self

    # -- twin-only API -----------------------------------------------------------------------
    @property
    def payload(self) -> float:
        """End-effector payload, kg."""
        return self._payload

    def set_payload(self, mass: float) -> None:
        """Change the payload (kg) in place; the arm keeps its state and responds from now on."""
        if not 0.0 <= mass <= self.cfg.payload_max:
            raise ValueError(f"payload must be in [0, {self.cfg.payload_max}] kg, got {mass}")
        set_payload(self.model, mass, self.cfg.payload_radius)
        self._payload = float(mass)

    def reset(
        self, payload: float | None = None, seed: int | None = None, settle: bool = True
    ) -> Observation:
        """Straight home pose with the sliders at zero, settled under gravity; time restarts at 0.

        The cables are re-tensioned: their creep is cleared, as when a real arm's cables are
        tensioned before an experiment. No command is on its way, and each motor shaft sits in
        the middle of its backlash.

        Args:
            payload: new payload, kg (the current one when None).
            seed: reseeds the sensor noise when given.
            settle: start from the state reached after ``SETTLE_TIME`` s at zero command
                (cached per payload); False starts exactly straight and at rest, unsettled.
        """
        if payload is not None:
            self.set_payload(payload)
        if seed is not None:
            self._reseed(seed)
        m, d = self.model, self.data
        self.creep.reset()
        self._lengthen_cables()
        self._frictionloss[:] = self._friction0
        self._periods = 0
        self._clear_commands()
        self._play[:] = 0.0
        mujoco.mj_resetData(m, d)  # also clears MuJoCo's warning counters
        if settle:
            state = self._settled.get(self._payload)
            if state is None:
                mujoco.mj_step(m, d, nstep=round(SETTLE_TIME / m.opt.timestep))
                state = np.empty(mujoco.mj_stateSize(m, self._state_spec))
                mujoco.mj_getState(m, d, state, self._state_spec)
                self._settled[self._payload] = state
            mujoco.mj_setState(m, d, state, self._state_spec)
        d.time = 0.0
        self._ctrl[:] = 0.0
        self._slider_zero = d.qpos[self._slider_adr].copy()
        mujoco.mj_forward(m, d)
        self._last_command = np.zeros(self.n_motors)
        return self._read()

    def true_joint_angles(self) -> np.ndarray:
        """[2n] hinge angles without sensor noise or quantization, rad."""
        return self.data.qpos[self._hinge_q].copy()

    def true_motor_angles(self) -> np.ndarray:
        """[3n] motor shaft angles without encoder effects, rad; zero on the settled home pose
        (the slider's travel as motor angle, plus the shaft's place in its backlash).

        The encoders are zeroed at reset, after the pretensioned cables have settled, as a
        real arm's are zeroed after tensioning.
        """
        angles = (self.data.qpos[self._slider_q] - self._slider_zero) * self.cfg.screw_gear
        if len(self._play):
            angles += self._play
        return angles

    def slider_positions(self) -> np.ndarray:
        """[3n] leadscrew slider positions from the middle of their travel, m (the travel is
        ``+-cfg.slider_range``; home is near, not at, zero once the cables have settled)."""
        return self.data.qpos[self._slider_q].copy()

    def joint_velocities(self) -> np.ndarray:
        """[2n] hinge angular velocities, rad/s."""
        return self.data.qvel[self._hinge_adr].copy()

    def end_effector_position(self) -> np.ndarray:
        """[3] end-effector site position in the base frame, m."""
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self._ee_site].copy()

    def cable_tensions(self) -> np.ndarray:
        """[3n] elastic tension of each cable, N (zero when slack)."""
        stretch = self.data.ten_length - self._rest
        return self._stiffness * np.maximum(stretch, 0.0)
