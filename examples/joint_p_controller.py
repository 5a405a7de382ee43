"""A joint-space P controller as a plug-in: an example of bringing your own controller.

Run it (from the repository root) on the twin, or in the campaign beside the built-ins:

    fcra run --controller examples/joint_p_controller.py:make --task five
    fcra compare --controllers examples/joint_p_controller.py:make pid-range --quick

``make`` is the factory: it receives a :class:`fcra_sim.control.plugins.ControllerContext`
and returns an object with the :class:`fcra_sim.loop.Policy` methods (``horizon``, ``reset``,
``act``). The joint error is mapped to motor velocities through the joint-to-motor map M
[m, c] identified on the first dataset (:func:`controllers.identify_joint_to_motor_map`), or
the arm's geometric map where there are no datasets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers import identify_joint_to_motor_map
from fcra_sim.arm import Observation
from fcra_sim.control.plugins import ControllerContext
from fcra_sim.loop import StepInfo
from fcra_sim.twin.model import motor_joint_map

KP = 4.0
"""Proportional gain, 1/s: joint velocity commanded per radian of joint error."""


@dataclass
class JointP:
    """u = clip(M (kp (y_ref - y) + rate of y_ref)), rad/s.

    Attributes:
        joint_to_motor: [m, c] motor-angle change per joint-angle change.
        kp: gain, 1/s.
        dt: control period, s.
        u_max: [m] motor velocity limit, rad/s.
    """

    joint_to_motor: np.ndarray
    kp: float
    dt: float
    u_max: np.ndarray
    horizon: int = 1  # the loop hands act() this many future targets

    def reset(self, obs: Observation) -> None:
        self._last_ref = obs.joint_angles.copy()

    def act(
        self, obs: Observation, u_last: np.ndarray, y_ref: np.ndarray, y_ter: np.ndarray
    ) -> StepInfo:
        rate = (y_ref[0] - self._last_ref) / self.dt  # the reference's own velocity, rad/s
        self._last_ref = y_ref[0]
        joint_velocity = self.kp * (y_ref[0] - obs.joint_angles) + rate
        u = np.clip(self.joint_to_motor @ joint_velocity, -self.u_max, self.u_max)
        return StepInfo(u=u)


def make(ctx: ControllerContext) -> JointP:
    """The factory ``fcra`` calls once per episode (per cell in the campaign)."""
    if ctx.datasets:
        d = ctx.datasets[0]
        M = identify_joint_to_motor_map(d.y, d.motor_angles)
    else:
        M = motor_joint_map(ctx.cfg)
    return JointP(M, KP, ctx.dt, ctx.u_max)
