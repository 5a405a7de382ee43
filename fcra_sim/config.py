"""Every physical parameter of the twin, in one dataclass with defaults that work.

The defaults describe a 3-segment arm of the paper's size (reach about 0.42 m straight along
+x, the paper's workspace points E_s = (340, 150, -40) mm and E_e = (360, 20, -90) mm inside
it) with 1 mm polymer-sheathed cables (EA 25 kN: a flexible arm that sags about 2 deg at joint 1
under 2.5 kg), 2 mm-lead leadscrews and small BLDC motors. All values SI.

An arm file is TOML with one ``[arm]`` table of these fields (any subset; the rest keep their
defaults): :meth:`ArmConfig.from_toml` reads it, :meth:`ArmConfig.to_toml` writes it, and
every command that builds a twin takes it as ``--arm-config FILE``
(:func:`add_arm_config_argument`, :func:`arm_config_from_args`). Fields of one value per motor
or joint (:data:`VECTOR_FIELDS`) take a list or one number for all. A config is checked whole
when it is made: every number finite and in its field's physical range (:data:`RANGES`), then
the rules between fields; errors name the field and the value (and the file, from a file).
Whether its twin can be integrated needs the compiled model: ``SimArm`` checks that when it
is built (:func:`fcra_sim.twin.sim_arm.check_integration`).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fcra_sim import storage

INTEGRATORS = ("auto", "Euler", "implicitfast", "implicit", "RK4")
"""``ArmConfig.integrator``'s choices: MuJoCo's integrators by their MJCF names, or ``auto``."""


VECTOR_FIELDS = {
    "drive_gain": "n_motors",
    "motor_backlash": "n_motors",
    "joint_encoder_offset": "n_joints",
}
"""Fields with one value per motor or per joint (name -> the length's attribute): a scalar
applies to every channel, a sequence names each (stored as a tuple, or as the scalar when its
values are all equal, so equal arms compare equal)."""

MAX_DELAY_PERIODS = 10
"""Longest command delay ``latency_steps`` may hold, control periods."""


@dataclass(frozen=True)
class Range:
    """The physical range of an :class:`ArmConfig` field: ``low <= x <= high`` (``<`` where
    ``open_low`` / ``open_high``), finite; ``integer`` fields take whole numbers."""

    low: float
    high: float
    unit: str = ""
    open_low: bool = False
    open_high: bool = False
    integer: bool = False

    def holds(self, x: float) -> bool:
        """Whether the finite number ``x`` lies in the range (NaN and infinities never do)."""
        above = x > self.low if self.open_low else x >= self.low
        below = x < self.high if self.open_high else x <= self.high
        return math.isfinite(x) and above and below

    def __str__(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        left, right = "(" if self.open_low else "[", ")" if self.open_high else "]"
        return f"{left}{self.low:g}, {self.high:g}{right}{unit}"


def _positive(high: float, unit: str = "") -> Range:
    return Range(0.0, high, unit, open_low=True)


def _count(low: int, high: int) -> Range:
    return Range(low, high, integer=True)


RANGES: dict[str, Range] = {
    "n_segments": _count(1, 8),
    "link_length": _positive(1.0, "m"),
    "tool_length": _positive(1.0, "m"),
    "link_radius": _positive(0.2, "m"),
    "link_mass": _positive(20.0, "kg"),
    "disc_radius": _positive(0.2, "m"),
    "disc_offset": _positive(0.5, "m"),
    "disc_outer_radius": _positive(0.25, "m"),
    "disc_thickness": _positive(0.05, "m"),
    "guide_hole_radius": _positive(0.01, "m"),
    "tool_radius": _positive(0.2, "m"),
    "cable_radius": _positive(0.005, "m"),
    "joint_range": Range(0.0, math.pi / 2, "rad", open_low=True, open_high=True),
    "base_length": _positive(2.0, "m"),
    "base_disc_thickness": _positive(0.05, "m"),
    "base_frame_width": _positive(1.0, "m"),
    "base_frame_thickness": _positive(0.1, "m"),
    "base_frame_drop": Range(0.0, 0.5, "m"),
    "cable_ea": _positive(1.0e6, "N"),
    "cable_damping": Range(0.0, 1.0e3, "N s/m"),
    "cable_pretension": Range(0.0, 1.0e3, "N"),
    "guide_friction": Range(0.0, 1.0),
    "guide_wrap": Range(0.0, math.pi, "rad"),
    "creep_recoverable": Range(0.0, 10.0),
    "creep_recoverable_time": _positive(1.0e7, "s"),
    "creep_permanent_rate": Range(0.0, 1.0, "1/s"),
    "creep_permanent_max": _positive(0.1),
    "joint_damping": Range(0.0, 10.0, "N m s/rad"),
    "joint_friction": Range(0.0, 10.0, "N m"),
    "joint_armature": Range(0.0, 1.0, "kg m^2"),
    "constraint_steps": _count(1, 1000),
    "constraint_dmin": Range(0.0, 1.0, open_low=True, open_high=True),
    "constraint_dmax": Range(0.0, 1.0, open_low=True, open_high=True),
    "constraint_width": _positive(1.0, "rad or m"),
    "leadscrew_lead": _positive(0.05, "m"),
    "drive_gain": Range(0.5, 2.0),
    "motor_backlash": Range(0.0, 0.5, "rad"),
    "motor_max_velocity": _positive(5.0e3, "rad/s"),
    "motor_max_torque": _positive(100.0, "N m"),
    "motor_inertia": _positive(1.0, "kg m^2"),
    "motor_kp": _positive(1.0e4, "N m/rad"),
    "motor_damping_ratio": _positive(10.0),
    "slider_range": _positive(0.5, "m"),
    "slider_mass": _positive(10.0, "kg"),
    "slider_length": _positive(0.2, "m"),
    "slider_width": _positive(0.2, "m"),
    "payload": Range(0.0, 50.0, "kg"),
    "payload_max": _positive(50.0, "kg"),
    "payload_radius": _positive(0.2, "m"),
    "joint_encoder_noise": Range(0.0, 0.1, "rad"),
    "joint_encoder_offset": Range(-0.2, 0.2, "rad"),
    "joint_encoder_bits": _count(0, 32),
    "motor_encoder_noise": Range(0.0, 1.0, "rad"),
    "motor_encoder_counts": _count(0, 2**24),
    "latency_steps": _count(0, MAX_DELAY_PERIODS * 10**5),  # finest step, longest period
    "timestep": Range(1.0e-5, 0.1, "s"),
    "control_dt": Range(1.0e-3, 1.0, "s"),
    "gravity": Range(0.0, 50.0, "m/s^2"),
}
"""Every numeric :class:`ArmConfig` field's physical range (a vector field's, for each value).
Wide enough for any arm of this kind, narrow enough that a typo (a unit off by 1000, a sign)
is refused; fields that depend on others are checked together after (payload within
payload_max, the timestep dividing control_dt, ...)."""


@dataclass(frozen=True)
class ArmConfig:
    """Geometry, mass, cable, drive, sensor and timing parameters of the twin.

    Geometry (base frame: x along the straight arm, z up, gravity -z):
        n_segments: number of universal joints / links (2, 3, 4, ... all build).
        link_length: distance between consecutive joint centres, m.
        tool_length: last joint centre to the end-effector site (the payload), m.
        link_radius: outer radius of a link tube, m (visual and inertia).
        link_mass: mass of one link with its guide discs and tool tube, kg.
        disc_radius: radius of the circle the cable guide holes lie on, m.
        disc_offset: distance of a guide disc from the joint centre it faces, m.
        disc_outer_radius: outer radius of a guide disc, m (drawn; more than disc_radius).
        disc_thickness: thickness of a link's guide disc, m (drawn; its mass is in link_mass).
        guide_hole_radius: radius of a guide hole, m (drawn as the cable's routing points).
        tool_radius: radius of the tool tube from the last disc to the end effector, m (drawn;
            its mass is in link_mass).
        cable_radius: cable radius, m (visual).
        joint_range: symmetric range of every hinge, rad.
        base_length: length of the cable run from the leadscrew slider to the base disc, m.
        base_disc_thickness: thickness of the base disc (fixed to the world), m (drawn).
        base_frame_width, base_frame_thickness: width (y) and thickness (z) of the base frame,
            the plate under the cable run that carries the leadscrews, m (drawn; fixed to the
            world, it runs the length of the cable run).
        base_frame_drop: how far the base frame's centre lies below the arm axis, m (drawn).

    Cables (one tension-only spring per cable, MuJoCo spatial tendon with a spring dead band:
    a slack cable transmits nothing until it is taken up again):
        cable_ea: axial stiffness EA, N; a cable of length L has stiffness EA / L.
        cable_damping: cable damping, N s/m.
        cable_pretension: tension of every cable on the home pose with no payload, N.
        guide_friction: capstan friction coefficient mu of a cable in the guide holes.
        guide_wrap: wrap angle of a cable through the two guide holes of a straight joint, rad
            (hole clearance and edge radius); the joint's bend angle adds to it. A cable of
            tension T crossing a joint bent by phi loses ``T (1 - exp(-mu (guide_wrap + phi)))``
            to friction there (capstan law, see :func:`fcra_sim.twin.model.guide_friction_torque`).

    Cable creep (viscoelastic lengthening of the unstretched cable under tension, strain
    relative to the unstretched length, driven by the elastic strain ``T / EA``; see
    :class:`fcra_sim.twin.sim_arm.CableCreep`):
        creep_recoverable: recoverable (delayed-elastic) creep strain at equilibrium, as a
            fraction of the elastic strain (Kelvin-Voigt element; 0 turns it off).
        creep_recoverable_time: its time constant, s (it also recovers with it when unloaded).
        creep_permanent_rate: permanent creep strain rate per unit elastic strain at zero
            permanent creep, 1/s (bedding-in of the strands and sheath; 0 turns it off).
        creep_permanent_max: permanent creep strain the cable settles to (the rate falls
            linearly to zero there).

    Joints:
        joint_damping: viscous damping of each hinge, N m s/rad.
        joint_friction: dry friction of each hinge pin, N m (cable friction comes on top).
        joint_armature: rotational inertia added to each hinge, kg m^2 (cross piece, bearings
            and guide discs of the universal joint; it also keeps the stiff, light mode of the
            distal links stable at the physics timestep).

    Hard stops and stiction (MuJoCo's soft constraints, made stiff):
        constraint_steps: time constant of every joint's limit (hinges and sliders) and of the
            hinges' dry friction, in physics timesteps (critically damped). Two timesteps make
            a stop hold and a loaded joint stick instead of creeping, as with MuJoCo's default
            softness a light distal link pressed by a cable sinks degrees into its stop.
        constraint_dmin, constraint_dmax, constraint_width: their impedance (MuJoCo
            ``solimp``): from dmin at no violation to dmax at a violation of width (rad on
            a hinge, m on a slider); 0 < dmin <= dmax < 1.

    Drives (motor -> leadscrew -> slider -> cable):
        leadscrew_lead: slider travel per motor revolution, m.
        motor_max_velocity: motor velocity limit, rad/s (commands are clipped to it).
        motor_max_torque: motor torque limit, N m.
        motor_inertia: rotor plus screw inertia, kg m^2 (reflected to the slider as armature).
        drive_gain: actual motor velocity per commanded velocity, one per motor (a scalar in
            the TOML or here applies to every motor): a drive's scale error (a wrong encoder
            resolution or gear ratio in its configuration), 1 when it turns as commanded.
            Commands are clipped to ``motor_max_velocity`` before the gain, as the drive sees
            them.
        motor_backlash: play between each motor's shaft (where its encoder sits) and its
            leadscrew, rad of motor angle (one per motor or a scalar; 0: none). The shaft turns
            through the play before the screw follows: the motor encoder sees the whole motion,
            the slider all but the play (a play operator on the travel of each control
            period; it starts centred at reset). Optional: a few mrad move the slider about
            a micrometre, too little for the joint angles to show.
        motor_kp: stiffness of the drive's position loop on the integrated velocity command,
            N m/rad (motor side).
        motor_damping_ratio: damping ratio of the drive's velocity loop on the rotor inertia
            and motor_kp: gain ``kv = 2 motor_damping_ratio sqrt(motor_kp motor_inertia)``,
            N m s/rad (motor side).
        slider_range: slider travel either side of home, m (covers the joint range, the
            pretension and load stretch and the creep, so a joint reaches its stop before
            its sliders reach their ends).
        slider_mass: mass of a leadscrew slider (nut and carriage), kg.
        slider_length, slider_width: its block along the cable and across (square section),
            m (drawn; with slider_mass they give the block's inertia).

    Payload:
        payload: end-effector payload, kg (0 to payload_max).
        payload_max: heaviest payload the arm is rated for, kg.
        payload_radius: radius of the payload, a solid sphere centred on the end effector, m
            (inertia ``2/5 payload payload_radius^2``; drawn at this radius).

    Sensors and timing:
        joint_encoder_noise: standard deviation of joint encoder noise, rad.
        joint_encoder_offset: zero error of each joint encoder, rad, one per joint (a scalar
            applies to every joint): a reading is ``true angle + offset``, then noise, then
            quantization.
        joint_encoder_bits: joint encoder resolution, bits per revolution (0: continuous).
        motor_encoder_noise: standard deviation of motor encoder noise, rad.
        motor_encoder_counts: motor encoder counts per revolution (0: continuous).
        latency_steps: command delay, physics timesteps from send_action to the drives acting
            on the command (0 to ``MAX_DELAY_PERIODS`` control periods; 2 steps, 4 ms, by
            default). A delay of ``q`` whole periods and ``r`` steps runs the command of ``q +
            1`` periods ago for the first ``r`` steps of a period, then the one of ``q`` periods
            ago. :attr:`latency` is it in seconds. Arm files and datasets written before it
            carry ``latency`` in seconds: :meth:`from_dict` converts it to ``round(latency /
            timestep)`` steps, what the twin always ran for it (a delay acts at a step
            boundary), so an old file builds the same twin.
        timestep: physics timestep, s (a divisor of control_dt). 2 ms: a hinge driven into
            its stop passes it by up to one step's travel before the limit acts, and a distal
            link flung by slack cables reaches 20 rad/s, so the step bounds the overrun (at
            most 1.7 deg in eight hour-long soaks at 2 ms; up to 2.0 and 2.35 at 2.5 ms,
            in six soaks with and without implicit joint damping). The twin's speed is set
            by the steps per period (``benchmarks/bench_twin.py``).
        integrator: MuJoCo's integrator, ``"Euler"`` (semi-implicit, every damping explicit:
            as accurate as ``"implicitfast"`` at 2 ms here, and cheaper) or ``"implicitfast"``,
            ``"implicit"``, ``"RK4"``; ``"auto"`` (the default) is Euler while the timestep is
            below Euler's stability limit and ``implicitfast`` above it
            (:attr:`mujoco_integrator`). Euler integrates the drives' loops explicitly, so it
            needs ``timestep < 2 (sqrt(1 + zeta^2) - zeta) / omega`` (``omega =
            sqrt(motor_kp / motor_inertia)``, ``zeta = motor_damping_ratio``: 5.2 ms by
            default, :attr:`euler_step_limit`); the implicit integrators take longer steps.
        control_dt: control period, s (50 Hz in the paper).
        gravity: m/s^2.
    """

    n_segments: int = 3
    link_length: float = 0.125
    tool_length: float = 0.045
    link_radius: float = 0.022
    link_mass: float = 0.30
    disc_radius: float = 0.032
    disc_offset: float = 0.012
    disc_outer_radius: float = 0.0416
    disc_thickness: float = 0.006
    guide_hole_radius: float = 0.002
    tool_radius: float = 0.011
    cable_radius: float = 0.0005
    joint_range: float = float(np.deg2rad(50.0))
    base_length: float = 0.30
    base_disc_thickness: float = 0.008
    base_frame_width: float = 0.12
    base_frame_thickness: float = 0.01
    base_frame_drop: float = 0.048

    cable_ea: float = 2.5e4
    cable_damping: float = 40.0
    cable_pretension: float = 120.0
    guide_friction: float = 0.15
    guide_wrap: float = 0.1

    creep_recoverable: float = 0.1
    creep_recoverable_time: float = 20.0
    creep_permanent_rate: float = 3.0e-5
    creep_permanent_max: float = 2.0e-3

    joint_damping: float = 0.05
    joint_friction: float = 0.05
    joint_armature: float = 1.0e-3

    constraint_steps: int = 2
    constraint_dmin: float = 0.99
    constraint_dmax: float = 0.999
    constraint_width: float = 0.001

    leadscrew_lead: float = 0.002
    drive_gain: float | tuple[float, ...] = 1.0
    motor_backlash: float | tuple[float, ...] = 0.0
    motor_max_velocity: float = 200.0
    motor_max_torque: float = 0.35
    motor_inertia: float = 2.0e-6
    motor_kp: float = 0.08
    motor_damping_ratio: float = 0.7
    slider_range: float = 0.035
    slider_mass: float = 0.05
    slider_length: float = 0.012
    slider_width: float = 0.008

    payload: float = 0.0
    payload_max: float = 2.5
    payload_radius: float = 0.03

    joint_encoder_noise: float = float(np.deg2rad(0.01))
    joint_encoder_offset: float | tuple[float, ...] = 0.0
    joint_encoder_bits: int = 16
    motor_encoder_noise: float = 0.0
    motor_encoder_counts: int = 4096
    latency_steps: int = 2

    timestep: float = 0.002
    integrator: str = "auto"
    control_dt: float = 0.02
    gravity: float = 9.81

    def __post_init__(self) -> None:
        problems = [problem for name in RANGES for problem in self._normalize(name)]
        if problems:  # the cross-field checks below need every field to be a number in range
            raise ValueError("ArmConfig: " + "; ".join(problems))
        if self.payload > self.payload_max:
            problems.append(f"payload must be in [0, {self.payload_max}] kg, got {self.payload}")
        if self.disc_offset * 2 >= self.link_length:
            problems.append("disc_offset must be less than half of link_length")
        if self.disc_outer_radius <= self.disc_radius:
            problems.append(
                f"disc_outer_radius ({self.disc_outer_radius}) must exceed disc_radius "
                f"({self.disc_radius}): the guide holes lie on the disc"
            )
        if self.constraint_dmin > self.constraint_dmax:
            problems.append(
                "constraint_dmin and constraint_dmax must satisfy 0 < dmin <= dmax < 1, got "
                f"{self.constraint_dmin}, {self.constraint_dmax}"
            )
        stall = self.screw_gear * self.motor_max_torque
        if self.cable_pretension >= stall:
            problems.append(
                f"cable_pretension ({self.cable_pretension} N) must be below the force that "
                f"stalls a motor, 2 pi motor_max_torque / leadscrew_lead = {stall:.4g} N"
            )
        ratio = self.control_dt / self.timestep
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
            problems.append(
                f"control_dt ({self.control_dt}) must be a whole number of timesteps "
                f"({self.timestep})"
            )
        elif self.latency_steps > MAX_DELAY_PERIODS * self.substeps:
            problems.append(
                f"latency_steps ({self.latency_steps}) must be at most {MAX_DELAY_PERIODS} "
                f"control periods ({MAX_DELAY_PERIODS * self.substeps} steps)"
            )
        if self.integrator not in INTEGRATORS:
            problems.append(f"integrator must be one of {INTEGRATORS}, got {self.integrator!r}")
        elif self.integrator == "Euler" and self.timestep >= self.euler_step_limit:
            problems.append(
                f"timestep ({self.timestep}) must be below {self.euler_step_limit:.4g} s with "
                "the Euler integrator, which integrates the drives' loops explicitly; use "
                "integrator='implicitfast' for longer steps"
            )
        if problems:
            raise ValueError("ArmConfig: " + "; ".join(problems))

    def _normalize(self, name: str) -> list[str]:
        """Check field ``name`` against :data:`RANGES` (every value of a vector field) and
        store a vector field in its canonical form; the problems found, as text."""
        value, bound = getattr(self, name), RANGES[name]
        integral = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
        if bound.integer and not integral:
            return [f"{name} must be an integer, got {value!r}"]
        try:
            values = None if isinstance(value, (bool, str)) else np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            values = None
        scalar_only = name not in VECTOR_FIELDS
        if values is None or values.ndim > 1 or (scalar_only and values.ndim) or not values.size:
            kind = "a number" if scalar_only else "a number or a sequence of numbers"
            return [f"{name} must be {kind}, got {value!r}"]
        outside = [float(x) for x in values.ravel() if not bound.holds(float(x))]
        if outside:
            shown = value if values.ndim == 0 else outside
            return [f"{name} = {shown} is outside {bound}"]
        if values.ndim and not self._normalize("n_segments"):
            length = VECTOR_FIELDS[name]
            if len(values) != getattr(self, length):
                return [
                    f"{name} must hold one value per {length[2:-1]} ({getattr(self, length)} "
                    f"for n_segments = {self.n_segments}) or one for all, got {len(values)}"
                ]
        if not scalar_only:
            canonical = float(values.flat[0]) if np.all(values == values.flat[0]) else None
            object.__setattr__(self, name, canonical if canonical is not None else
                               tuple(float(x) for x in values))  # fmt: skip
        return []

    @classmethod
    def ideal(cls, **overrides: Any) -> ArmConfig:
        """The same arm with no friction, creep, sensor noise, quantization or latency (drive
        gains, offsets and backlash at their defaults: none)."""
        values: dict[str, Any] = dict(
            guide_friction=0.0,
            joint_friction=0.0,
            creep_recoverable=0.0,
            creep_permanent_rate=0.0,
            joint_encoder_noise=0.0,
            joint_encoder_bits=0,
            motor_encoder_noise=0.0,
            motor_encoder_counts=0,
            latency_steps=0,
        )
        values.update(overrides)
        return cls(**values)

    def replace(self, **changes: Any) -> ArmConfig:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    # -- derived quantities ---------------------------------------------------------------
    @property
    def n_motors(self) -> int:
        return 3 * self.n_segments

    @property
    def n_joints(self) -> int:
        return 2 * self.n_segments

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return round(self.control_dt / self.timestep)

    @property
    def latency(self) -> float:
        """Command delay, s (``latency_steps`` timesteps)."""
        return self.latency_steps * self.timestep

    def per_channel(self, name: str) -> np.ndarray:
        """The vector field ``name`` (:data:`VECTOR_FIELDS`) as its [n_motors] or [n_joints]
        array, a scalar broadcast."""
        length = getattr(self, VECTOR_FIELDS[name])
        return np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (length,)).copy()

    @property
    def screw_gear(self) -> float:
        """Motor angle per slider travel, rad/m (2 pi / lead)."""
        return 2.0 * np.pi / self.leadscrew_lead

    @property
    def mujoco_integrator(self) -> str:
        """The MJCF name of the integrator the twin runs: ``integrator``, with ``"auto"``
        resolved to ``"Euler"`` below :attr:`euler_step_limit` and ``"implicitfast"`` from
        it on."""
        if self.integrator != "auto":
            return self.integrator
        return "Euler" if self.timestep < self.euler_step_limit else "implicitfast"

    @property
    def euler_step_limit(self) -> float:
        """Longest stable Euler timestep, s: semi-implicit Euler on a drive's loop (natural
        frequency ``omega = sqrt(motor_kp / motor_inertia)``, damping ratio ``zeta``, damping
        explicit) is stable while ``(h omega)^2 + 4 zeta h omega < 4``."""
        omega = math.sqrt(self.motor_kp / self.motor_inertia)
        zeta = self.motor_damping_ratio
        return 2.0 * (math.sqrt(1.0 + zeta**2) - zeta) / omega

    @property
    def reach(self) -> float:
        """Base to end effector on the straight home pose, m."""
        return self.n_segments * self.link_length + self.tool_length

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON dict of every field (for dataset metadata)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "ArmConfig") -> ArmConfig:
        """Inverse of :meth:`to_dict` (any subset of the fields; the rest keep their defaults).

        A vector field (:data:`VECTOR_FIELDS`) takes a number or a list of numbers. A
        ``latency`` in seconds (files written before ``latency_steps``) becomes
        ``round(latency / timestep)`` steps. Unknown keys and values of the wrong type are
        errors naming ``source``, the field and the value.
        """
        kinds = {f.name: f.type for f in dataclasses.fields(cls)}
        d = _latency_as_steps(d, source) if "latency" in d else dict(d)
        unknown = sorted(set(d) - set(kinds))
        if unknown:
            raise ValueError(f"{source}: unknown fields {unknown} (known: {sorted(kinds)})")
        for name, value in d.items():
            if kinds[name] == "str":
                if not isinstance(value, str):
                    raise ValueError(f"{source}: field {name!r} must be a string, got {value!r}")
                continue
            vector = name in VECTOR_FIELDS and isinstance(value, (list, tuple))
            if not all(_is_number(x, kinds[name] == "int") for x in (value if vector else [value])):
                expected = "an integer" if kinds[name] == "int" else "a number"
                if name in VECTOR_FIELDS:
                    expected += " or a list of numbers"
                raise ValueError(f"{source}: field {name!r} must be {expected}, got {value!r}")
            if vector:
                d[name] = tuple(value)
        try:
            return cls(**d)
        except ValueError as err:
            raise ValueError(f"{source}: {err}") from None

    def to_toml(self, path: Path | str, comment: str = "") -> Path:
        """Write every field as the ``[arm]`` table of a TOML arm file (``comment`` lines on
        top), atomically (an earlier file stays whole until the new one replaces it); returns
        the path."""
        import tomli_w

        head = "".join(f"# {line}\n" for line in comment.splitlines())
        return storage.write_text(path, head + tomli_w.dumps({"arm": self.to_dict()}))

    @classmethod
    def from_toml(cls, path: Path | str, **overrides: Any) -> ArmConfig:
        """Read the ``[arm]`` table of a TOML arm file (any subset of the fields), then apply
        ``overrides``. Errors name the file, the field and the value."""
        path = Path(path)
        doc = storage.read_document(path, "arm file")
        extra = sorted(set(doc) - {"arm"})
        if "arm" not in doc or not isinstance(doc["arm"], dict) or extra:
            raise ValueError(
                f"{path}: an arm file holds one [arm] table of ArmConfig fields "
                f"(found top-level keys {sorted(doc)})"
            )
        return cls.from_dict({**doc["arm"], **overrides}, source=f"{path} [arm]")


def _is_number(value: Any, integral: bool) -> bool:
    """Whether ``value`` is an integer (``integral``) or any real number; booleans are not."""
    if isinstance(value, bool):
        return False
    if integral:
        return isinstance(value, (int, np.integer))
    return isinstance(value, (int, float, np.integer, np.floating))


def _latency_as_steps(d: dict[str, Any], source: str) -> dict[str, Any]:
    """``d`` with its ``latency`` (s, as arm files and datasets held it before
    ``latency_steps``) replaced by ``latency_steps = round(latency / timestep)``: the twin
    always rounded it to whole steps, so the file builds the twin it built then."""
    d = dict(d)
    latency = d.pop("latency")
    timestep = d.get("timestep", ArmConfig.timestep)
    if not (_is_number(latency, False) and _is_number(timestep, False)) or not (
        math.isfinite(latency) and latency >= 0 and timestep > 0
    ):
        raise ValueError(
            f"{source}: field 'latency' must be a number of seconds >= 0 (with a positive "
            f"timestep), got latency = {latency!r}, timestep = {timestep!r}"
        )
    steps = round(latency / timestep)
    if d.setdefault("latency_steps", steps) != steps:
        raise ValueError(
            f"{source}: latency = {latency} s is {steps} steps of {timestep} s, but "
            f"latency_steps = {d['latency_steps']!r}: give one of them"
        )
    return d


def add_arm_config_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--arm-config FILE`` (a TOML arm file, e.g. from ``fcra calibrate``) to a command
    that builds a twin."""
    parser.add_argument(
        "--arm-config",
        type=Path,
        default=None,
        metavar="FILE",
        help="TOML arm file for the twin (e.g. from `fcra calibrate`; default: ArmConfig())",
    )


def arm_config_from_args(args: argparse.Namespace, **overrides: Any) -> ArmConfig:
    """The twin's :class:`ArmConfig` from ``args.arm_config`` (defaults when it is None),
    with ``overrides`` applied."""
    path = getattr(args, "arm_config", None)
    if path is None:
        return ArmConfig(**overrides)
    return ArmConfig.from_toml(path, **overrides)
