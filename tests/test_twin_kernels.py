"""The twin's compiled per-period arithmetic (fcra_sim/twin/kernels.py): known answers and
invariants of the creep law, encoder noise that is the generator's own stream, and the
environments' kernels against their numpy definitions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim import ArmConfig, SimArm
from fcra_sim.twin.kernels import (
    goal_error,
    joint_goal_observation,
    joint_loop_command,
    motor_goal_observation,
)
from fcra_sim.twin.model import motor_joint_map
from fcra_sim.twin.sim_arm import NOISE_BLOCK, CableCreep

CFG = ArmConfig(creep_recoverable=0.1, creep_recoverable_time=20.0,
                creep_permanent_rate=3e-3, creep_permanent_max=4e-3)  # fmt: skip


@settings(max_examples=40, deadline=None)
@given(
    tensions=st.lists(st.floats(-50.0, 1500.0), min_size=9, max_size=9),
    dt=st.floats(0.01, 500.0),
    parts=st.integers(2, 6),
)
def test_creep_steps_compose_exactly(tensions: list[float], dt: float, parts: int):
    """Under a held tension the update is the exact solution: one step of dt equals
    ``parts`` steps of dt / parts (slack cables, T < 0, creep nothing)."""
    whole, split = CableCreep(CFG), CableCreep(CFG)
    whole.step(np.array(tensions), dt)
    for _ in range(parts):
        split.step(np.array(tensions), dt / parts)
    np.testing.assert_allclose(split.recoverable, whole.recoverable, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(split.permanent, whole.permanent, rtol=1e-9, atol=1e-15)
    slack = np.array(tensions) <= 0
    assert np.all(whole.strain[slack] == 0.0)


def test_creep_follows_its_closed_form_and_settles():
    t, tension = 30.0, 400.0
    creep = CableCreep(CFG)
    creep.step(np.full(9, tension), t)
    elastic = tension / CFG.cable_ea
    recoverable = CFG.creep_recoverable * elastic * (1 - np.exp(-t / CFG.creep_recoverable_time))
    e_max = CFG.creep_permanent_max
    permanent = e_max * (1 - np.exp(-CFG.creep_permanent_rate * elastic * t / e_max))
    np.testing.assert_allclose(creep.recoverable, recoverable, rtol=1e-12)
    np.testing.assert_allclose(creep.permanent, permanent, rtol=1e-12)
    creep.step(np.full(9, tension), 1e6)  # held for ever: the equilibria
    np.testing.assert_allclose(creep.recoverable, CFG.creep_recoverable * elastic, rtol=1e-12)
    np.testing.assert_allclose(creep.permanent, e_max, rtol=1e-12)


def test_encoder_noise_is_the_generators_stream_across_blocks():
    """Noise drawn NOISE_BLOCK readings at a time is the stream of one draw per reading."""
    std = 1e-3
    cfg = ArmConfig.ideal().replace(joint_encoder_noise=std)
    readings = 2 * NOISE_BLOCK + 17
    with SimArm(cfg, seed=11) as arm:  # connecting resets and reads once
        noise = np.array([arm.get_observation().joint_angles for _ in range(readings)])
        noise -= arm.true_joint_angles()
    z = np.random.default_rng(11).standard_normal((readings + 1, arm.n_joints))[1:]
    np.testing.assert_allclose(noise, std * z, rtol=1e-9, atol=1e-15)


angles = st.lists(st.floats(-1.2, 1.2), min_size=6, max_size=6).map(np.array)


@settings(max_examples=60, deadline=None)
@given(target=angles, joints=angles, gain=st.floats(0.1, 50.0), speed=st.floats(0.01, 5.0))
def test_joint_loop_command_is_the_clipped_loop_through_the_cable_map(
    target: np.ndarray, joints: np.ndarray, gain: float, speed: float
):
    M = np.ascontiguousarray(motor_joint_map(ArmConfig()))
    out = np.full(9, np.nan)
    joint_loop_command(target, joints, gain, speed, M, out)
    expected = M @ np.clip(gain * (target - joints), -speed, speed)
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(beta=angles, goal=angles, limit=st.floats(0.1, 1.0), band=st.floats(0.0, 0.5))
def test_goal_error_is_its_numpy_definition(
    beta: np.ndarray, goal: np.ndarray, limit: float, band: float
):
    distance, worst, at_limit, overrun = goal_error(beta, goal, limit, limit - band)
    assert distance == pytest.approx(np.linalg.norm(beta - goal), rel=1e-12, abs=1e-15)
    assert worst == pytest.approx(np.abs(beta - goal).max(), rel=1e-12, abs=1e-15)
    assert at_limit == bool(np.any(np.abs(beta) >= limit))
    expected = np.linalg.norm(np.maximum(np.abs(beta) - (limit - band), 0.0))
    assert overrun == pytest.approx(expected, rel=1e-12, abs=1e-15)


@settings(max_examples=40, deadline=None)
@given(
    joints=angles,
    previous=angles,
    goal=angles,
    action=angles,
    motors=st.lists(st.floats(-800.0, 800.0), min_size=9, max_size=9).map(np.array),
)
def test_joint_goal_observation_is_the_clipped_concatenation(
    joints, previous, goal, action, motors
):
    dt, scale = 0.02, 1.0 / 110.0
    high = np.concatenate([np.full(6, np.pi), np.full(6, 10.0), np.full(6, 2 * np.pi),
                           np.ones(6), np.full(9, 3.0)])  # fmt: skip
    out = np.full(33, np.nan)
    joint_goal_observation(joints, previous, goal, action, motors, dt, scale, -high, high, out)
    expected = np.clip(
        np.concatenate([joints, (joints - previous) / dt, goal - joints, action, motors * scale]),
        -high,
        high,
    )
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    joints=angles,
    goal=angles,
    motors=st.lists(st.floats(-800.0, 800.0), min_size=9, max_size=9).map(np.array),
)
def test_motor_goal_observation_is_the_clipped_concatenation(joints, motors, goal):
    high = np.concatenate([np.full(6, 1.0), np.full(9, 500.0), np.full(6, 0.8)])
    out = np.full(21, np.nan)
    motor_goal_observation(joints, motors, goal, -high, high, out)
    expected = np.clip(np.concatenate([joints, motors, goal]), -high, high)
    np.testing.assert_array_equal(out, expected)
