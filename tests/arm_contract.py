"""Checks every :class:`fcra_sim.arm.Arm` must pass: the twin, the CAN arm, the MLP plant.

Use it by subclassing with a factory::

    class TestMyArm(ArmContract):
        def make_arm(self) -> Arm:
            return MyArm(...)

``make_arm`` returns an unconnected arm; each test connects it with ``with``. The checks use
only the public interface, so they hold for hardware too.
"""

from __future__ import annotations

import numpy as np
import pytest

from fcra_sim.arm import Arm, ArmError, Observation
from fcra_sim.config import ArmConfig


class ArmContract:
    """The contract; subclasses provide :meth:`make_arm`."""

    response_steps: int = 25
    """Control periods a motor is driven in the response checks."""
    simulated: bool = False
    """Whether the arm is a simulation (:meth:`Arm.simulation` gives its ground truth)."""

    def make_arm(self) -> Arm:
        raise NotImplementedError

    @pytest.fixture
    def arm(self):
        arm = self.make_arm()
        with arm:
            yield arm
        assert not arm.connected

    def test_sizes_and_limits(self, arm: Arm):
        assert arm.dt > 0
        assert arm.n_motors % 3 == 0
        assert arm.n_joints == 2 * arm.n_motors // 3
        assert arm.u_max.shape == (arm.n_motors,)
        assert np.all(arm.u_max > 0)

    def test_simulation_hook(self, arm: Arm):
        """None by default (the true state is unknown); a simulation gives its config, known
        payload, true end effector and MuJoCo model and data."""
        sim = arm.simulation()
        assert (sim is not None) == self.simulated
        if self.simulated:
            assert isinstance(sim.cfg, ArmConfig)
            assert (sim.cfg.n_motors, sim.cfg.n_joints) == (arm.n_motors, arm.n_joints)
            assert 0.0 <= sim.payload <= sim.cfg.payload_max
            ee = sim.end_effector_position()
            assert ee.shape == (3,) and np.all(np.isfinite(ee))
            assert sim.model is not None and sim.data is not None

    def test_observation_shapes_units(self, arm: Arm):
        obs = arm.get_observation()
        assert isinstance(obs, Observation)
        assert obs.motor_angles.shape == (arm.n_motors,)
        assert obs.joint_angles.shape == (arm.n_joints,)
        assert np.all(np.isfinite(obs.motor_angles))
        assert np.all(np.isfinite(obs.joint_angles))
        # radians near home, not degrees or encoder counts
        assert np.all(np.abs(obs.joint_angles) < np.deg2rad(20))
        assert np.all(np.abs(obs.motor_angles) < 2 * np.pi)

    def test_time_advances_one_period_per_action(self, arm: Arm):
        t0 = arm.get_observation().time
        for _ in range(10):
            arm.send_action(np.zeros(arm.n_motors))
        t1 = arm.get_observation().time
        assert t1 - t0 == pytest.approx(10 * arm.dt, rel=0.2)

    def test_send_action_clips_to_limits(self, arm: Arm):
        u = np.tile([10.0, -10.0, 0.5], arm.n_motors // 3) * arm.u_max
        sent = arm.send_action(u)
        expected = arm.quantise(np.clip(u, -arm.u_max, arm.u_max))
        np.testing.assert_array_equal(sent, expected)
        assert np.all(np.abs(sent) <= arm.u_max)
        np.testing.assert_array_equal(arm.last_command, expected)

    def test_huge_finite_command_is_clipped_not_refused(self, arm: Arm):
        u = np.tile([1e200, -1e300, 1e308], arm.n_motors // 3)
        sent = arm.send_action(u)
        np.testing.assert_array_equal(sent, arm.quantise(np.sign(u) * arm.u_max))

    def test_limits_are_read_only_and_changed_by_assignment(self, arm: Arm):
        with pytest.raises(ValueError, match="read-only"):
            arm.u_max[0] = 1e9
        full = arm.u_max.copy()
        arm.u_max = 0.5 * full
        sent = arm.send_action(np.tile([10.0, -10.0, 0.25], arm.n_motors // 3) * full)
        expected = np.tile([0.5, -0.5, 0.25], arm.n_motors // 3) * full
        np.testing.assert_array_equal(sent, arm.quantise(expected))
        with pytest.raises(ValueError, match="u_max must be positive"):
            arm.u_max = 0.0

    @pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
    def test_non_finite_command_refused_and_motors_stopped(self, arm: Arm, bad: float):
        arm.send_action(np.full(arm.n_motors, 0.1) * arm.u_max)
        u = np.zeros(arm.n_motors)
        u[1] = bad
        with pytest.raises(ValueError, match="non-finite"):
            arm.send_action(u)
        np.testing.assert_array_equal(arm.last_command, np.zeros(arm.n_motors))

    @pytest.mark.parametrize("shape", [(), (1,), (5,), (2, 9)])
    def test_wrong_shape_refused(self, arm: Arm, shape: tuple[int, ...]):
        with pytest.raises(ValueError, match="shape"):
            arm.send_action(np.zeros(shape))
        np.testing.assert_array_equal(arm.last_command, np.zeros(arm.n_motors))

    def test_positive_velocity_turns_motor_forward(self, arm: Arm):
        theta0 = arm.get_observation().motor_angles
        u = np.zeros(arm.n_motors)
        u[0] = 0.1 * arm.u_max[0]
        for _ in range(self.response_steps):
            arm.send_action(u)
        theta1 = arm.get_observation().motor_angles
        expected = u[0] * arm.dt * self.response_steps
        assert theta1[0] - theta0[0] == pytest.approx(expected, rel=0.25)
        others = np.delete(theta1 - theta0, 0)
        assert np.all(np.abs(others) < 0.2 * expected)

    def test_pulling_a_cable_moves_its_joint(self, arm: Arm):
        beta0 = arm.get_observation().joint_angles
        u = np.zeros(arm.n_motors)
        u[0] = 0.1 * arm.u_max[0]
        u[1:3] = -0.05 * arm.u_max[1:3]  # release the joint's other two cables
        for _ in range(self.response_steps):
            arm.send_action(u)
        beta1 = arm.get_observation().joint_angles
        assert np.max(np.abs(beta1[:2] - beta0[:2])) > np.deg2rad(0.5)

    def test_stop_holds_position(self, arm: Arm):
        u = np.zeros(arm.n_motors)
        u[0] = 0.1 * arm.u_max[0]
        for _ in range(5):
            arm.send_action(u)
        arm.stop()
        np.testing.assert_array_equal(arm.last_command, np.zeros(arm.n_motors))
        theta0 = arm.get_observation().motor_angles
        for _ in range(10):
            arm.send_action(np.zeros(arm.n_motors))
        theta1 = arm.get_observation().motor_angles
        assert np.max(np.abs(theta1 - theta0)) < 0.05 * u[0] * arm.dt * 10 + 0.01

    def test_lifecycle(self):
        arm = self.make_arm()
        with pytest.raises(ArmError, match="not connected"):
            arm.get_observation()
        with arm as same:
            assert same is arm and arm.connected
            arm.send_action(np.zeros(arm.n_motors))
        assert not arm.connected
        with pytest.raises(ArmError, match="not connected"):
            arm.send_action(np.zeros(arm.n_motors))
        arm.disconnect()  # twice is fine

    def test_exception_in_with_block_disconnects(self):
        arm = self.make_arm()
        with pytest.raises(KeyError), arm:
            arm.send_action(np.full(arm.n_motors, 0.1) * arm.u_max)
            raise KeyError("user code failed")
        assert not arm.connected
        np.testing.assert_array_equal(arm.last_command, np.zeros(arm.n_motors))
