"""The one interface every arm implements: the MuJoCo twin, the CANopen arm, the MLP plant.

A controller sees only this: read an :class:`Observation`, send motor velocities. The base
class owns the safety rules every implementation shares (shape and NaN checks, clipping to
the motor limits, stopping the motors when a command is refused), so an implementation only
writes the command and reads the sensors.

Conventions (docs/architecture.md): SI units, radians. Motors theta_1..theta_3n, motors 3k..3k+2
(0-based) drive joint k; joint angles beta_1..beta_2n, beta_2k and beta_2k+1 are the two
hinge angles of joint k.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Protocol

import numpy as np

from fcra_sim.config import ArmConfig


class ArmError(RuntimeError):
    """The arm refused a command or lost a device; the motors have been told to stop."""


@dataclass(frozen=True)
class Observation:
    """One sensor reading.

    Attributes:
        time: seconds since the arm was connected (or reset).
        motor_angles: [3n] motor shaft angles, rad, zero at connect/home.
        joint_angles: [2n] universal-joint hinge angles, rad, zero on the straight home pose.
    """

    time: float
    motor_angles: np.ndarray
    joint_angles: np.ndarray


class Simulation(Protocol):
    """What a simulated arm knows beyond its sensors (:meth:`Arm.simulation`).

    Attributes:
        cfg: the :class:`~fcra_sim.config.ArmConfig` it simulates.
        payload: the payload it carries now, kg (known exactly, unlike on a real arm).
        model, data: its ``mujoco.MjModel`` and live ``mujoco.MjData`` (the 3D view of a
            recording).
    """

    cfg: ArmConfig
    model: Any
    data: Any

    @property
    def payload(self) -> float: ...

    def end_effector_position(self) -> np.ndarray:
        """[3] the end effector's true position in the base frame, m."""
        ...


class Arm(ABC):
    """A cable-driven arm commanded by motor velocities at a fixed control period.

    Subclasses implement :meth:`_connect`, :meth:`_disconnect`, :meth:`_read` and
    :meth:`_write`; the public methods add the checks every arm shares.

    One optional hook: :meth:`simulation` gives a simulated arm's ground truth (its config,
    payload, end-effector position and MuJoCo state) to code that runs on any arm, such as
    the closed loop, which records the end effector and the 3D arm when it is there. It is
    None here (a real arm, or a plant without that state); the twin returns itself.

    Attributes:
        dt: control period, s.
        n_motors: 3n.
        n_joints: 2n (hinge angles).
        u_max: [3n] motor velocity limit, rad/s; commands are clipped to [-u_max, u_max].
            A read-only array: assign a new limit (scalar or [3n]) to change it.
    """

    dt: float
    n_motors: int
    n_joints: int

    def __init__(self, dt: float, n_motors: int, n_joints: int, u_max: np.ndarray | float):
        if dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.dt = float(dt)
        self.n_motors = int(n_motors)
        self.n_joints = int(n_joints)
        self.u_max = u_max
        self._connected = False
        self._last_command = np.zeros(self.n_motors)

    @property
    def u_max(self) -> np.ndarray:
        return self._u_max

    @u_max.setter
    def u_max(self, value: np.ndarray | float) -> None:
        limit = np.broadcast_to(np.asarray(value, dtype=float), (self.n_motors,)).copy()
        if not np.all(limit > 0):
            raise ValueError(f"u_max must be positive, got {limit}")
        limit.flags.writeable = False  # changed only through this setter, which keeps -u_max
        self._u_max, self._u_min = limit, -limit

    @property
    def last_command(self) -> np.ndarray:
        """[3n] the last velocity command sent (rad/s); zeros after :meth:`stop`."""
        return self._last_command.copy()

    # -- lifecycle -----------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        """Open the device (or the simulation) and hold the motors at zero velocity."""
        if not self._connected:
            self._connect()
            self._connected = True

    def disconnect(self) -> None:
        """Stop the motors and release the device. Safe to call twice."""
        if self._connected:
            try:
                self.stop()
            finally:
                self._disconnect()
                self._connected = False

    def __enter__(self) -> Arm:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.disconnect()

    # -- I/O -----------------------------------------------------------------------------
    def get_observation(self) -> Observation:
        """The latest sensor reading."""
        self._require_connected()
        return self._read()

    def send_action(self, u: np.ndarray) -> np.ndarray:
        """Command motor velocities for one control period.

        Args:
            u: [3n] motor angular velocities, rad/s.

        Returns:
            [3n] the command actually sent: clipped to [-u_max, u_max], then as the device
            receives it (:meth:`quantise`).

        Raises:
            ValueError: wrong shape or a non-finite value; the motors are stopped first.
        """
        self._require_connected()
        u = np.asarray(u, dtype=float)
        if u.shape != (self.n_motors,):
            self.stop()
            raise ValueError(
                f"send_action: u must have shape ({self.n_motors},), got {u.shape}; motors stopped"
            )
        # the sum is finite unless an entry is NaN or inf (or huge): one cheap test per period
        if not math.isfinite(sum(u.tolist())) and not np.isfinite(u).all():
            self.stop()
            bad = np.flatnonzero(~np.isfinite(u)).tolist()
            raise ValueError(f"send_action: non-finite command at motors {bad}; motors stopped")
        sent = self.quantise(np.minimum(np.maximum(u, self._u_min), self._u_max))
        self._write(sent)
        self._last_command = sent
        return sent

    def quantise(self, u: np.ndarray) -> np.ndarray:
        """[3n] the command ``u`` (rad/s, within the limits) as the device receives it, e.g.
        rounded to the drives' velocity unit; ``u`` itself here (the twin)."""
        return u

    def stop(self) -> None:
        """Command zero velocity to every motor now."""
        if self._connected:
            self._write_stop()
        self._last_command = np.zeros(self.n_motors)

    def simulation(self) -> Simulation | None:
        """The simulation behind this arm, or None (the default: the arm's true state is not
        known beyond its sensors). Code that runs on any arm asks this instead of checking
        the arm's type."""
        return None

    def _require_connected(self) -> None:
        if not self._connected:
            raise ArmError(f"{type(self).__name__} is not connected; call connect() or use `with`")

    # -- implementation hooks ------------------------------------------------------------
    @abstractmethod
    def _connect(self) -> None: ...

    @abstractmethod
    def _disconnect(self) -> None: ...

    @abstractmethod
    def _read(self) -> Observation: ...

    @abstractmethod
    def _write(self, u: np.ndarray) -> None:
        """Send a checked, clipped [3n] velocity command (rad/s) for one control period."""

    def _write_stop(self) -> None:
        """Zero velocity now. Defaults to a zero command; devices override to act at once."""
        self._write(np.zeros(self.n_motors))
