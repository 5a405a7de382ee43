"""SimArm: the Arm contract, the MJCF generator, and the twin's bookkeeping."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from arm_contract import ArmContract
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim import ArmConfig, SimArm, build_model
from fcra_sim.twin.model import (
    default_model_path,
    guide_friction_torque,
    motor_joint_map,
    to_xml,
)


class TestSimArmContract(ArmContract):
    simulated = True

    def make_arm(self) -> SimArm:
        return SimArm(payload=0.5, seed=0)


class TestIdealSimArmContract(ArmContract):
    simulated = True

    def make_arm(self) -> SimArm:
        return SimArm(ArmConfig.ideal(n_segments=2), payload=0.0, seed=1)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_checked_in_model_matches_generator(n: int):
    path = default_model_path(n)
    assert path.read_text() == to_xml(ArmConfig(n_segments=n)), (
        f"{path} is stale: regenerate with `python -c "
        "'from fcra_sim.twin.model import write_default_models; write_default_models()'`"
    )


@pytest.mark.parametrize("n", [2, 3, 4])
def test_model_sizes(n: int):
    model = build_model(ArmConfig(n_segments=n))
    assert model.ntendon == 3 * n
    assert model.nu == 2 * 3 * n  # position loop + velocity loop per motor
    assert model.nq == 2 * n + 3 * n
    assert mujoco.MjModel.from_xml_path(str(default_model_path(n))).nq == model.nq


def test_motor_angle_integrates_the_velocity_command():
    cfg = ArmConfig.ideal()
    rate = np.deg2rad([8.0, -5.0, 4.0, 6.0, -7.0, 3.0])  # joint rates, rad/s
    u = motor_joint_map(cfg) @ rate  # tension-neutral motor velocities
    with SimArm(cfg, seed=0) as arm:
        for _ in range(50):
            arm.send_action(u)
        # encoders zeroed at home; a velocity drive integrates its command (small servo lag)
        np.testing.assert_allclose(arm.true_motor_angles(), u * 50 * arm.dt, atol=0.1, rtol=0.03)


def test_latency_delays_the_response():
    lag = ArmConfig(latency_steps=6)
    with SimArm(lag, seed=0) as slow, SimArm(lag.replace(latency_steps=0), seed=0) as fast:
        u = np.zeros(9)
        u[0] = 100.0
        slow.send_action(u)
        fast.send_action(u)
        moved_slow = slow.true_motor_angles()[0]
        moved_fast = fast.true_motor_angles()[0]
        assert moved_slow < 0.6 * moved_fast


def test_reset_restores_home_and_time():
    with SimArm(seed=3) as arm:
        obs0 = arm.reset()
        for _ in range(20):
            arm.send_action(np.full(9, 30.0))
        obs1 = arm.reset()
        assert obs1.time == 0.0
        np.testing.assert_allclose(obs1.joint_angles, obs0.joint_angles, atol=np.deg2rad(0.05))
        np.testing.assert_allclose(arm.true_motor_angles(), 0.0, atol=1e-9)


def test_noise_is_seeded_and_quantized():
    cfg = ArmConfig(joint_encoder_noise=np.deg2rad(0.05))
    res = 2 * np.pi / 2**cfg.joint_encoder_bits
    with SimArm(cfg, seed=7) as a, SimArm(cfg, seed=7) as b, SimArm(cfg, seed=8) as c:
        ya, yb, yc = (arm.get_observation().joint_angles for arm in (a, b, c))
    np.testing.assert_array_equal(ya, yb)
    assert not np.array_equal(ya, yc)
    np.testing.assert_allclose(ya / res, np.round(ya / res), atol=1e-9)


def test_payload_changes_in_place_and_sags_the_arm():
    with SimArm(ArmConfig.ideal(), payload=0.0) as arm:
        light = arm.true_joint_angles()
        arm.set_payload(2.5)
        assert arm.model.body("payload").id >= 0
        assert arm.model.body_mass[arm.model.body("payload").id] == 2.5
        for _ in range(100):
            arm.send_action(np.zeros(9))
        heavy = arm.true_joint_angles()
        # gravity (-z) bends the b hinges (about y) down: positive beta_b
        assert np.all(heavy[1::2] - light[1::2] > np.deg2rad(0.1))
        with pytest.raises(ValueError, match="payload"):
            arm.set_payload(3.0)


def test_cables_stay_tension_only():
    with SimArm(ArmConfig.ideal()) as arm:
        u = np.zeros(9)
        u[3:6] = -arm.u_max[3:6]  # release joint 2's cables fast: they go slack, never negative
        for _ in range(25):
            arm.send_action(u)
        tensions = arm.cable_tensions()
        assert np.all(tensions >= 0.0)
        assert np.any(tensions[3:6] == 0.0)


def test_motor_joint_map_moves_one_joint():
    cfg = ArmConfig.ideal()
    M = motor_joint_map(cfg)
    assert M.shape == (9, 6)
    with SimArm(cfg) as arm:
        beta0 = arm.true_joint_angles()
        rate = np.zeros(6)
        rate[2] = np.deg2rad(10.0)  # joint 2, hinge a
        for _ in range(50):
            arm.send_action(M @ rate)
        delta = np.rad2deg(arm.true_joint_angles() - beta0)
    assert delta[2] == pytest.approx(10.0, rel=0.1)
    assert np.all(np.abs(np.delete(delta, 2)) < 1.0)


@settings(max_examples=15, deadline=None)
@given(
    n=st.sampled_from([2, 3, 4]),
    payload=st.floats(0.0, 2.5),
    seed=st.integers(0, 2**16),
)
def test_hinge_friction_follows_the_capstan_law_of_the_current_state(
    n: int, payload: float, seed: int
):
    """Each period the hinges get guide_friction_torque of the tensions and bends at its start."""
    cfg = ArmConfig(n_segments=n)
    rng = np.random.default_rng(seed)
    with SimArm(cfg, payload=payload, seed=0) as arm:
        for _ in range(rng.integers(5, 40)):
            arm.send_action(rng.uniform(-0.3, 0.3, arm.n_motors) * arm.u_max)
        q = arm.true_joint_angles()
        bends = np.arccos(np.minimum(np.cos(q[0::2]) * np.cos(q[1::2]), 1.0))
        expected = guide_friction_torque(cfg, arm.cable_tensions(), bends)
        arm.send_action(np.zeros(arm.n_motors))
        hinge_dofs = [arm.model.joint(f"j{k}{c}").dofadr[0] for k in range(n) for c in "ab"]
        np.testing.assert_allclose(
            arm.model.dof_frictionloss[hinge_dofs], np.repeat(expected, 2), rtol=1e-12
        )


@pytest.mark.parametrize("joint_noise, motor_noise", [(1e-3, 0.0), (0.0, 2e-3), (1e-3, 2e-3)])
def test_encoder_noise_has_its_std_on_its_channels_only(joint_noise: float, motor_noise: float):
    cfg = ArmConfig.ideal().replace(
        joint_encoder_noise=joint_noise, motor_encoder_noise=motor_noise
    )
    with SimArm(cfg, seed=3) as arm:
        reads = [arm.get_observation() for _ in range(3000)]
        joints = np.array([r.joint_angles for r in reads]) - arm.true_joint_angles()
        motors = np.array([r.motor_angles for r in reads]) - arm.true_motor_angles()
    for error, std in ((joints, joint_noise), (motors, motor_noise)):
        if std == 0:
            np.testing.assert_array_equal(error, 0.0)
        else:
            np.testing.assert_allclose(error.std(axis=0), std, rtol=0.1)
            np.testing.assert_allclose(error.mean(axis=0), 0.0, atol=4 * std / np.sqrt(3000))
