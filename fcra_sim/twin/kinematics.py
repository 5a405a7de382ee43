"""Forward and inverse kinematics of the arm, from the MJCF model itself.

Joint angles beta [2n] (rad) map to the end-effector site ``ee`` position (m, base frame).
Inverse kinematics is damped least squares with a pull toward the straight pose in the
Jacobian's null space (the arm is redundant: 2n joints for a 3-D point), joint limits
enforced at every iterate. Reports use millimetres; the code uses metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from fcra_sim.config import ArmConfig
from fcra_sim.twin.model import build_model

E_S = np.array([0.340, 0.150, -0.040])
"""The paper's start point E_s, m (base frame)."""
E_E = np.array([0.360, 0.020, -0.090])
"""The paper's end point E_e, m (base frame)."""
BENDS = ((1, 1), (-1, -1), (1, -1), (-1, 1))
"""Signs of the IK's starting bend on the two hinges of every universal joint, tried in turn."""


class OutOfReachError(ValueError):
    """The target cannot be reached within the joint limits."""


@dataclass(frozen=True)
class IKResult:
    """Joint angles [2n] rad, residual distance m, iterations used."""

    joint_angles: np.ndarray
    error: float
    iterations: int


class Kinematics:
    """Kinematics of the arm described by ``cfg`` (its own MjModel; payload irrelevant).

    Args:
        cfg: the arm.
        limit_margin: fraction of the joint range IK may use (keeps targets off the stops).
    """

    def __init__(self, cfg: ArmConfig | None = None, limit_margin: float = 0.9):
        self.cfg = cfg or ArmConfig()
        self.model = build_model(self.cfg.replace(payload=0.0))
        self.data = mujoco.MjData(self.model)
        m = self.model
        n = self.cfg.n_segments
        self._qadr = np.array([m.joint(f"j{k}{c}").qposadr[0] for k in range(n) for c in "ab"])
        self._dadr = np.array([m.joint(f"j{k}{c}").dofadr[0] for k in range(n) for c in "ab"])
        self._site = m.site("ee").id
        self._jac = np.zeros((3, m.nv))
        self.limit = limit_margin * self.cfg.joint_range
        self.n_joints = 2 * n

    def _set(self, beta: np.ndarray) -> None:
        self.data.qpos[:] = 0.0
        self.data.qpos[self._qadr] = beta
        mujoco.mj_kinematics(self.model, self.data)

    def forward(self, beta: np.ndarray) -> np.ndarray:
        """End-effector position, m.

        Args:
            beta: [2n] or [T, 2n] joint angles, rad.

        Returns:
            [3] or [T, 3] positions in the base frame, m.
        """
        beta = np.asarray(beta, dtype=float)
        if beta.shape[-1] != self.n_joints:
            raise ValueError(f"forward: joint angles must end in {self.n_joints}, got {beta.shape}")
        flat = beta.reshape(-1, self.n_joints)
        out = np.empty((len(flat), 3))
        for i, b in enumerate(flat):
            self._set(b)
            out[i] = self.data.site_xpos[self._site]
        return out.reshape((*beta.shape[:-1], 3))

    def jacobian(self, beta: np.ndarray) -> np.ndarray:
        """[3, 2n] d(position)/d(beta) at ``beta``, m/rad."""
        self._set(np.asarray(beta, dtype=float))
        mujoco.mj_comPos(self.model, self.data)  # cdof, which the Jacobian needs
        mujoco.mj_jacSite(self.model, self.data, self._jac, None, self._site)
        return self._jac[:, self._dadr].copy()

    def inverse(
        self,
        target: np.ndarray,
        beta0: np.ndarray | None = None,
        tol: float = 1e-5,
        max_iter: int = 1000,
        damping: float = 3e-4,
        posture_gain: float = 0.05,
    ) -> IKResult:
        """Joint angles placing the end effector at ``target``.

        Args:
            target: [3] position, m (base frame).
            beta0: [2n] start, rad; None starts from a slight even bend (0.05 rad on every
                hinge), off the straight pose where the Jacobian has no x row. Where the
                solve from there stalls (a local minimum against the joint limits), it is
                restarted from the slight bend toward each of the four quadrants in turn.
            tol: accepted residual, m.
            max_iter: iteration limit.
            damping: damped-least-squares lambda, m.
            posture_gain: null-space pull toward the straight pose per iteration.

        Raises:
            OutOfReachError: the residual stays above ``tol`` (the message gives the residual
                in mm and the closest point).
        """
        target = np.asarray(target, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ValueError(f"inverse: target must be a finite [3] position in m, got {target}")
        starts = [np.array(beta0, dtype=float)] if beta0 is not None else []
        starts += [np.tile(np.array(signs) * 0.05, self.n_joints // 2) for signs in BENDS]
        best = None
        for beta in starts:
            result = self._descend(target, beta, tol, max_iter, damping, posture_gain)
            if result.error < tol:
                return result
            best = result if best is None or result.error < best.error else best
        closest = self.forward(best.joint_angles)
        raise OutOfReachError(
            f"target {np.round(target * 1e3, 1)} mm is out of reach: closest point "
            f"{np.round(closest * 1e3, 1)} mm, {best.error * 1e3:.2f} mm away within joint "
            f"limits +-{np.rad2deg(self.limit):.1f} deg"
        )

    def _descend(
        self,
        target: np.ndarray,
        beta: np.ndarray,
        tol: float,
        max_iter: int,
        damping: float,
        posture_gain: float,
    ) -> IKResult:
        """Damped least squares from ``beta`` [2n] (rad) until the residual is below ``tol``
        (m) or ``max_iter``; the last iterate either way."""
        eye = np.eye(self.n_joints)
        err = np.inf
        for it in range(1, max_iter + 1):
            J = self.jacobian(beta)
            e = target - self.data.site_xpos[self._site]
            err = float(np.linalg.norm(e))
            if err < tol:
                return IKResult(beta, err, it)
            J_pinv = J.T @ np.linalg.inv(J @ J.T + damping**2 * np.eye(3))
            step = J_pinv @ e - posture_gain * (eye - J_pinv @ J) @ beta
            beta = np.clip(beta + step, -self.limit, self.limit)
        return IKResult(beta, err, max_iter)

    def inverse_path(self, targets: np.ndarray, tol: float = 1e-5) -> np.ndarray:
        """[T, 2n] joint angles for a [T, 3] task-space path (each solve warm-started)."""
        targets = np.asarray(targets, dtype=float)
        out = np.empty((len(targets), self.n_joints))
        beta = None
        for i, p in enumerate(targets):
            beta = self.inverse(p, beta0=beta, tol=tol).joint_angles
            out[i] = beta
        return out
