"""MLPArm: the forward model as a quasi-static plant behind the Arm interface."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from arm_contract import ArmContract
from test_mlp import linear_model, random_model

from fcra_sim import MLPArm


def cable_map(n: int = 3) -> np.ndarray:
    """[2n, 3n] joint angles per motor angle of an ideal arm: motor i of joint k pulls at
    120 i degrees, 1 motor rad ~ 5 mrad of hinge (2 mm lead screw, 32 mm disc radius)."""
    a = np.zeros((2 * n, 3 * n))
    phi = 2 * np.pi * np.arange(3) / 3
    for k in range(n):
        a[2 * k, 3 * k : 3 * k + 3] = np.cos(phi) * 5e-3
        a[2 * k + 1, 3 * k : 3 * k + 3] = np.sin(phi) * 5e-3
    return a


A = cable_map()
FORWARD = linear_model(A, np.zeros(6), "forward", dtype=np.float64)


class TestMLPArmContract(ArmContract):
    def make_arm(self) -> MLPArm:
        return MLPArm(FORWARD, joint_noise=1e-5, seed=0)


class TestTwoSegmentMLPArmContract(ArmContract):
    def make_arm(self) -> MLPArm:
        a = cable_map(2)
        return MLPArm(linear_model(a, np.zeros(4), "forward"), dt=0.01, u_max=50.0)


def test_joint_angles_follow_the_forward_model_of_the_integrated_motors():
    model = random_model("forward", n=3, dtype=np.float64)
    rng = np.random.default_rng(0)
    with MLPArm(model, dt=0.02, u_max=100.0) as arm:
        theta = np.zeros(9)
        for _ in range(20):
            u = rng.uniform(-150, 150, 9)
            sent = arm.send_action(u)
            theta += np.clip(u, -100, 100) * 0.02
            np.testing.assert_array_equal(sent, np.clip(u, -100, 100))
            obs = arm.get_observation()
            np.testing.assert_allclose(obs.motor_angles, theta, rtol=0, atol=1e-12)
            np.testing.assert_allclose(obs.joint_angles, model(theta), rtol=0, atol=1e-12)
        assert obs.time == pytest.approx(20 * 0.02)
        arm.stop()
        assert arm.get_observation().time == pytest.approx(20 * 0.02)  # stop takes no time


def test_pulling_one_cable_bends_its_joint_as_the_model_says():
    with MLPArm(FORWARD) as arm:
        u = np.zeros(9)
        u[3] = 50.0  # first motor of joint 1
        for _ in range(10):
            arm.send_action(u)
        beta = arm.get_observation().joint_angles
    np.testing.assert_allclose(beta, A[:, 3] * 50.0 * 0.2, atol=1e-12)
    assert beta[2] == pytest.approx(5e-3 * 10.0) and np.all(beta[[0, 1, 4, 5]] == 0)


def test_noise_is_seeded_and_has_the_given_std():
    def readings(seed: int) -> np.ndarray:
        with MLPArm(FORWARD, joint_noise=1e-3, seed=seed) as arm:
            return np.array([arm.get_observation().joint_angles for _ in range(2000)])

    a, b, c = readings(1), readings(1), readings(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.std() == pytest.approx(1e-3, rel=0.05) and abs(a.mean()) < 1e-4


def test_motors_are_held_inside_the_training_range():
    model = linear_model(A, np.zeros(6), "forward", x_min=np.full(9, -2.0), x_max=np.full(9, 3.0))
    u = np.full(9, 100.0)
    with MLPArm(model) as arm:
        for _ in range(5):
            arm.send_action(u)
        np.testing.assert_array_equal(arm.get_observation().motor_angles, np.full(9, 3.0))
    with MLPArm(model, clip_to_data=False) as arm:
        for _ in range(5):
            arm.send_action(u)
        np.testing.assert_allclose(arm.get_observation().motor_angles, np.full(9, 10.0))


def test_reconnect_starts_again_from_the_initial_motor_angles():
    theta0 = np.linspace(-1, 1, 9)
    arm = MLPArm(FORWARD, initial_motor_angles=theta0)
    with arm:
        arm.send_action(np.full(9, 10.0))
    with arm:
        obs = arm.get_observation()
    np.testing.assert_array_equal(obs.motor_angles, theta0)
    assert obs.time == 0.0


def test_loads_a_model_file(tmp_path: Path):
    path = FORWARD.save(tmp_path / "f.npz")
    with MLPArm(path) as arm:
        assert (arm.n_motors, arm.n_joints, arm.payload) == (9, 6, 0.5)


def test_bad_arguments(tmp_path: Path):
    with pytest.raises(ValueError, match="needs a forward model"):
        MLPArm(linear_model(A.T, np.zeros(9), "inverse"))
    with pytest.raises(FileNotFoundError, match="missing"):
        MLPArm(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match=r"initial_motor_angles must be 9 finite values"):
        MLPArm(FORWARD, initial_motor_angles=np.zeros(6))
    with pytest.raises(ValueError, match="joint_noise must be >= 0"):
        MLPArm(FORWARD, joint_noise=-1.0)
