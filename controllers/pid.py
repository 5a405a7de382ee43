"""Joint-space PID baseline that commands motor velocities through an identified map.

Per control step (period ``dt``), with joint angles y [c] (rad), reference r [c] (rad) and an
optional reference velocity rd [c] (rad/s, feed-forward)::

    e = r - y
    v = rd + kp e + I + kd d           joint velocity command [c], rad/s
    u = clip(M v, u_min, u_max)        motor velocities [m], rad/s

* ``M`` [m, c] maps joint velocities to motor velocities: identified from recorded joint and
  motor angles by :func:`identify_joint_to_motor_map`.
* Derivative on the measurement (no kick on reference steps), low-pass filtered with time
  constant ``derivative_tau``: ``d_k = a d_{k-1} - (1 - a) (y_k - y_{k-1}) / dt``,
  ``a = tau / (tau + dt)``.
* Integral ``I`` (already multiplied by ki) with anti-windup:
  ``"back-calculation"`` (default): ``I += dt (ki e + M^+ (u - M v) / t_track)``, the motor
  saturation excess mapped back to joint space bleeds the integrator with time constant
  ``t_track`` (default ``sqrt(Ti Td)`` = ``sqrt(kd / ki)`` if kd > 0, else ``kp / ki``);
  ``"clamping"``: the integrator holds while any motor saturates; ``"none"`` for comparison.

Gains are per joint (scalar or [c]): kp [1/s], ki [1/s^2], kd [-]; :class:`PIDGains` saves
and loads them as JSON. :class:`GainSchedule` interpolates gains tuned at several payloads;
:meth:`PID.set_gains` switches gains during a run without a bump (the integral state is stored
already multiplied by ki, so a new ki does not rescale it).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["PID", "GainSchedule", "PIDGains", "identify_joint_to_motor_map"]

_ANTI_WINDUP = ("back-calculation", "clamping", "none")


def _per_joint(value, c: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    arr = np.full(c, float(arr)) if arr.ndim == 0 else arr
    if arr.shape != (c,):
        raise ValueError(f"{name} must be a scalar or [{c}], got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be finite and >= 0, got {arr}")
    return arr


@dataclass(frozen=True)
class PIDGains:
    """Per-joint PID gains: kp [1/s], ki [1/s^2], kd [-]; each a scalar or a list of c."""

    kp: float | list[float]
    ki: float | list[float]
    kd: float | list[float]

    def to_dict(self) -> dict:
        return {k: np.asarray(getattr(self, k), dtype=float).tolist() for k in ("kp", "ki", "kd")}

    def save(self, path: str | Path) -> None:
        """Write the gains as JSON ``{"kp": ..., "ki": ..., "kd": ...}``."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> PIDGains:
        """Read gains written by :meth:`save`."""
        try:
            data = json.loads(Path(path).read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: not valid JSON ({err})") from None
        missing = (
            [k for k in ("kp", "ki", "kd") if k not in data]
            if isinstance(data, dict)
            else ["kp", "ki", "kd"]
        )
        if missing:
            raise ValueError(f"{path}: PID gains file lacks {', '.join(missing)}")
        return cls(kp=data["kp"], ki=data["ki"], kd=data["kd"])


@dataclass(frozen=True)
class GainSchedule:
    """PID gains tuned at several payloads, linearly interpolated on the known payload.

    Attributes:
        payloads: [K] strictly increasing payloads the gains were tuned at, kg.
        gains: K :class:`PIDGains`, one per payload.

    Outside the tuned range the end gains hold (no extrapolation).
    """

    payloads: tuple[float, ...]
    gains: tuple[PIDGains, ...]

    def __post_init__(self) -> None:
        p = np.asarray(self.payloads, dtype=float)
        if p.ndim != 1 or len(p) == 0 or len(self.gains) != len(p):
            raise ValueError(
                f"GainSchedule: need K >= 1 payloads and K gains, got {len(p)} payloads and "
                f"{len(self.gains)} gains"
            )
        if not np.all(np.isfinite(p)) or np.any(np.diff(p) <= 0):
            raise ValueError(f"GainSchedule: payloads must be finite and increasing, got {p}")

    def at(self, payload: float) -> PIDGains:
        """Gains at ``payload`` (kg), interpolated per gain and joint."""
        if not np.isfinite(payload):
            raise ValueError(f"GainSchedule.at: payload must be finite, got {payload!r}")
        p = np.asarray(self.payloads, dtype=float)
        out = {}
        for k in ("kp", "ki", "kd"):
            per = [np.atleast_1d(np.asarray(getattr(g, k), dtype=float)) for g in self.gains]
            width = max(len(v) for v in per)
            cols = np.array([np.broadcast_to(v, (width,)) for v in per])  # [K, 1 or c]
            interp = [float(np.interp(payload, p, cols[:, j])) for j in range(width)]
            scalar = all(np.ndim(getattr(g, k)) == 0 for g in self.gains)
            out[k] = interp[0] if scalar else interp
        return PIDGains(**out)

    def to_dict(self) -> dict:
        return {
            "schedule": [
                {"payload": float(p)} | g.to_dict()
                for p, g in zip(self.payloads, self.gains, strict=True)
            ]
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = "gain schedule") -> GainSchedule:
        """Inverse of :meth:`to_dict`; ``source`` names the file in errors."""
        rows = data.get("schedule") if isinstance(data, dict) else None
        if not isinstance(rows, list) or not rows:
            raise ValueError(f"{source}: no 'schedule' list of {{payload, kp, ki, kd}}")
        for i, row in enumerate(rows):
            missing = [k for k in ("payload", "kp", "ki", "kd") if k not in row]
            if missing:
                raise ValueError(f"{source}: schedule[{i}] lacks {', '.join(missing)}")
        return cls(
            tuple(float(r["payload"]) for r in rows),
            tuple(PIDGains(r["kp"], r["ki"], r["kd"]) for r in rows),
        )


def identify_joint_to_motor_map(joint_angles: np.ndarray, motor_angles: np.ndarray) -> np.ndarray:
    """Least-squares map M [m, c] with ``d(motor) ~= M d(joint)`` from recorded angles.

    Fits the increments between consecutive samples, ``motor[t+1] - motor[t] ~= M (joint[t+1] -
    joint[t])``: increments drop the encoders' zero offsets and slow drifts, and the fit is the
    average local map over the recorded motion (cable stretch and hysteresis average out).

    Args:
        joint_angles: [N, c] joint angles, rad.
        motor_angles: [N, m] motor angles, rad, sampled with them.
    """
    beta = np.asarray(joint_angles, dtype=float)
    theta = np.asarray(motor_angles, dtype=float)
    if beta.ndim != 2 or theta.ndim != 2 or beta.shape[0] != theta.shape[0]:
        raise ValueError(
            f"joint_angles [N, c] and motor_angles [N, m] need the same N, got {beta.shape}, "
            f"{theta.shape}"
        )
    if not (np.all(np.isfinite(beta)) and np.all(np.isfinite(theta))):
        raise ValueError("joint_angles or motor_angles contain NaN or inf")
    d_beta, d_theta = np.diff(beta, axis=0), np.diff(theta, axis=0)
    c = beta.shape[1]
    rank = np.linalg.matrix_rank(d_beta) if len(d_beta) else 0
    if rank < c:
        raise ValueError(
            f"joint increments span {rank} of {c} joint directions ({len(d_beta)} increments): "
            "record motion that moves every joint"
        )
    return np.linalg.lstsq(d_beta, d_theta, rcond=None)[0].T


class PID:
    """Joint-space PID producing motor velocities (see the module docstring).

    Args:
        gains: :class:`PIDGains`.
        joint_to_motor: M [m, c], from :func:`identify_joint_to_motor_map`.
        dt: control period [s].
        u_min, u_max: motor velocity limits [m] or scalar, rad/s (required, finite).
        derivative_tau: derivative filter time constant [s] (default 2 dt).
        anti_windup: "back-calculation", "clamping" or "none".
        tracking_time: back-calculation time constant [s] (default from the gains).
    """

    def __init__(
        self,
        gains: PIDGains,
        joint_to_motor: np.ndarray,
        dt: float,
        u_min,
        u_max,
        *,
        derivative_tau: float | None = None,
        anti_windup: str = "back-calculation",
        tracking_time: float | None = None,
    ) -> None:
        M = np.asarray(joint_to_motor, dtype=float)
        if M.ndim != 2 or not np.all(np.isfinite(M)):
            raise ValueError(f"joint_to_motor must be a finite [m, c] matrix, got {M.shape}")
        m, c = M.shape
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        if anti_windup not in _ANTI_WINDUP:
            raise ValueError(f"anti_windup must be one of {_ANTI_WINDUP}, got {anti_windup!r}")
        self.kp = _per_joint(gains.kp, c, "kp")
        self.ki = _per_joint(gains.ki, c, "ki")
        self.kd = _per_joint(gains.kd, c, "kd")
        self.u_min = np.broadcast_to(np.asarray(u_min, dtype=float), (m,)).copy()
        self.u_max = np.broadcast_to(np.asarray(u_max, dtype=float), (m,)).copy()
        if not (np.all(np.isfinite(self.u_min)) and np.all(np.isfinite(self.u_max))) or np.any(
            self.u_min > self.u_max
        ):
            raise ValueError(f"need finite motor limits u_min <= u_max, got {u_min}, {u_max}")
        self.M, self.M_pinv = M, np.linalg.pinv(M)
        self.m, self.c, self.dt = m, c, float(dt)
        tau = 2.0 * dt if derivative_tau is None else float(derivative_tau)
        if not tau >= 0:
            raise ValueError(f"derivative_tau must be >= 0, got {derivative_tau!r}")
        self._alpha = tau / (tau + dt)
        self.anti_windup = anti_windup
        self._tracking_time_fixed = tracking_time
        self._t_track = self._tracking_time(tracking_time)
        self.reset()

    def _tracking_time(self, tracking_time: float | None) -> np.ndarray:
        if tracking_time is not None:
            if not tracking_time > 0:
                raise ValueError(f"tracking_time must be > 0, got {tracking_time!r}")
            return np.full(self.c, float(tracking_time))
        ki = np.where(self.ki > 0, self.ki, 1.0)
        with np.errstate(over="ignore"):  # a tiny ki gives an endless (harmless) time
            t = np.where(self.kd > 0, np.sqrt(self.kd / ki), self.kp / ki)
        return np.maximum(t, self.dt)

    @property
    def gains(self) -> PIDGains:
        return PIDGains(self.kp.tolist(), self.ki.tolist(), self.kd.tolist())

    def set_gains(self, gains: PIDGains) -> None:
        """New gains from the next step on, keeping the integral, the derivative filter and
        the last measurement (bumpless: the integral is stored multiplied by ki)."""
        self.kp = _per_joint(gains.kp, self.c, "kp")
        self.ki = _per_joint(gains.ki, self.c, "ki")
        self.kd = _per_joint(gains.kd, self.c, "kd")
        self._t_track = self._tracking_time(self._tracking_time_fixed)

    def reset(self) -> None:
        """Clear the integrator, the derivative filter and the last measurement."""
        self.integral = np.zeros(self.c)
        self._d = np.zeros(self.c)
        self._y_prev: np.ndarray | None = None

    def step(
        self, y: np.ndarray, y_ref: np.ndarray, y_ref_rate: np.ndarray | None = None
    ) -> np.ndarray:
        """Motor velocities [m] (rad/s, within the limits) for joint angles y [c] and
        reference y_ref [c] (rad), with optional reference velocity y_ref_rate [c] (rad/s)."""
        y = self._vector(y, "y")
        e = self._vector(y_ref, "y_ref") - y
        if self._y_prev is not None:
            rate = (y - self._y_prev) / self.dt
            self._d = self._alpha * self._d - (1.0 - self._alpha) * rate
        self._y_prev = y
        v = self.kp * e + self.integral + self.kd * self._d
        if y_ref_rate is not None:
            v = v + self._vector(y_ref_rate, "y_ref_rate")
        u_raw = self.M @ v
        u = np.clip(u_raw, self.u_min, self.u_max)
        saturated = bool(np.any(u != u_raw))
        growth = self.dt * self.ki * e
        if self.anti_windup == "back-calculation":
            bleed = self.dt * (self.M_pinv @ (u - u_raw)) / self._t_track
            growth = growth + np.where(self.ki > 0, bleed, 0.0)
        elif self.anti_windup == "clamping" and saturated:
            growth = 0.0
        self.integral = self.integral + growth
        return u

    def _vector(self, x, name: str) -> np.ndarray:
        arr = np.asarray(x, dtype=float)
        if arr.shape != (self.c,):
            raise ValueError(f"{name} must be shaped [{self.c}], got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or inf: {arr}")
        return arr
