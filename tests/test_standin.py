"""The stand-in arm: an Arm by the contract, its truth as its spec draws it, bad specs named."""

from __future__ import annotations

import numpy as np
import pytest
from arm_contract import ArmContract

from fcra_sim.arm import Arm
from fcra_sim.config import ArmConfig
from fcra_sim.identification.standin import StandInArm, StandInSpec, make, truth


class TestStandInContract(ArmContract):
    simulated = False  # another arm: its true state is its own

    def make_arm(self) -> Arm:
        return make(payload=1.0, seed=0)


def test_truth_is_what_the_spec_draws():
    spec = StandInSpec(gain_error=0.05, extra_delay_steps=17, joint_offset=0.01, arm_seed=4)
    t = truth(spec)
    assert np.all(np.abs(t.drive_gain - 1) <= 0.05) and np.ptp(t.drive_gain) > 0.02
    assert np.all(np.abs(t.joint_offset) <= 0.01)
    assert t.delay_steps == ArmConfig().latency_steps + 17 == t.config.latency_steps
    assert t.physics.latency_steps == t.delay_steps % ArmConfig().substeps
    assert t.physics.cable_ea == pytest.approx(0.8 * ArmConfig().cable_ea)
    np.testing.assert_array_equal(t.config.drive_gain, t.drive_gain)
    # every recording of one stand-in has the same drives; the noise seed differs
    a, b = StandInArm(0.0, 1, spec), StandInArm(2.0, 2, spec)
    np.testing.assert_array_equal(a.truth.drive_gain, b.truth.drive_gain)


def test_backlash_is_taken_up_by_the_shaft_before_the_screw_turns():
    """Out and back by the same travel from a centred play, against the same arm without
    play: the motor encoders (on the shafts) read alike; the screw turned the travel less
    the half play out and less the whole play back, so it ends ``backlash`` further."""
    backlash = 0.004
    spec = StandInSpec(
        physics={},
        gain_error=0.0,
        extra_delay_steps=0,
        backlash=backlash,
        joint_offset=0.0,
        joint_noise=0.0,
    )
    shaft, screw = [], []
    for s in (spec, StandInSpec(**{**spec.__dict__, "backlash": 0.0})):
        with StandInArm(1.0, 0, s) as arm:
            u = np.zeros(arm.n_motors)
            for v in (20.0, -20.0, 0.0):
                u[0] = v
                for _ in range(10):
                    arm.send_action(u)
            shaft.append(arm.get_observation().motor_angles[0])
            screw.append(arm.screw_angles()[0])
    assert shaft[0] - shaft[1] == pytest.approx(0.0, abs=0.2 * backlash)
    assert screw[0] - screw[1] == pytest.approx(backlash, rel=0.2)


def test_bad_specs_are_named():
    with pytest.raises(ValueError, match="physics: unknown ArmConfig field 'stiffness'"):
        StandInSpec(physics={"stiffness": 2.0})
    with pytest.raises(ValueError, match="gain_error must be below 1"):
        StandInSpec(gain_error=1.5)
    with pytest.raises(ValueError, match="extra_delay_steps must be >= -2"):
        StandInSpec(extra_delay_steps=-3)
