"""The twin's compiled per-period arithmetic (fcra_sim/twin/kernels.py): known answers and
invariants of the creep law, and encoder noise that is the generator's own stream."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim import ArmConfig, SimArm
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
