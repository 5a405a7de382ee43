"""The twin's plausibility, measured (issues 2, 10): reach, holding, payload, hysteresis,
capstan friction, creep, coupling."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fcra_sim import ArmConfig, SimArm
from fcra_sim.experiments import twin_report as tr
from fcra_sim.twin.model import guide_friction_torque


def test_paper_workspace_points_are_reachable():
    numbers = tr.reach().numbers
    for point in ("E_s", "E_e"):
        assert numbers[point]["residual_mm"] < 0.011
        assert numbers[point]["max_joint_deg"] < numbers["joint_range_deg"]


def test_holds_itself_for_every_payload():
    numbers = tr.holding().numbers
    assert set(numbers) == {f"{p:g}" for p in tr.PAYLOADS}
    for payload, n in numbers.items():
        assert n["settle_time_s"] <= 2.0, payload
        assert n["drift_deg_s"] < 0.05, payload
        assert n["max_joint_fraction"] < 0.5, payload  # nowhere near a limit
        assert n["min_tension_n"] > 5.0, payload  # every cable taut


def test_heavier_payload_sags_more():
    finals = [tr.holding(payloads=(p,)).numbers[f"{p:g}"]["final_joint_deg"] for p in (0.0, 2.5)]
    sag = np.subtract(finals[1], finals[0])
    assert np.all(sag[1::2] > 0.1)  # every b hinge bends further down


def test_payload_changes_the_response():
    assert tr.payload_effect().numbers["rms_difference_deg"] >= 1.0


def test_friction_gives_hysteresis_and_ideal_does_not():
    assert tr.hysteresis().numbers["loop_width_deg"] >= 0.3
    assert tr.hysteresis(ArmConfig.ideal()).numbers["loop_width_deg"] < 0.05


def test_capstan_friction_widens_the_loop_with_pretension_and_payload():
    f = tr.friction_sweep(pretensions=(80.0, 200.0), payloads=(2.5,)).numbers
    low, high = f["width_by_pretension_deg"]
    assert high > 1.5 * low  # friction proportional to tension: about 200 / 80
    default = tr.hysteresis().numbers["loop_width_deg"]
    assert f["width_by_payload_deg"][0] > default


def test_guide_friction_follows_the_capstan_law():
    cfg = ArmConfig()
    tensions = np.full(9, 100.0)
    straight = guide_friction_torque(cfg, tensions, np.zeros(3))
    bent = guide_friction_torque(cfg, tensions, np.array([0.5, 0.0, 0.0]))
    lost = 100.0 * (1 - np.exp(-cfg.guide_friction * (cfg.guide_wrap + 0.5)))
    assert bent[0] == pytest.approx(cfg.joint_friction + cfg.disc_radius * 9 * lost)
    assert bent[0] > straight[0] and bent[1] == straight[1]
    np.testing.assert_allclose(
        guide_friction_torque(cfg, 2 * tensions, np.zeros(3)) - cfg.joint_friction,
        2 * (straight - cfg.joint_friction),
    )


def test_cables_creep_under_load_and_recover_only_the_recoverable_part():
    cfg = ArmConfig(creep_recoverable_time=5.0, creep_permanent_rate=1e-3)
    with SimArm(cfg.replace(joint_encoder_noise=0.0), payload=2.5, seed=0) as arm:
        t0 = arm.cable_tensions()
        for _ in range(500):  # 10 s holding 2.5 kg
            arm.send_action(np.zeros(9))
        loaded = arm.creep.recoverable.copy(), arm.creep.permanent.copy()
        assert np.all(loaded[0] > 0) and np.all(loaded[1] > 0)
        assert np.all(arm.cable_tensions() < t0)  # longer cables, less pretension
        creep = arm.creep
        creep.step(np.zeros(9), 60.0)  # unloaded for a minute
        assert np.all(creep.recoverable < 0.01 * loaded[0])
        np.testing.assert_array_equal(creep.permanent, loaded[1])
        arm.reset()  # re-tensioned
        assert np.all(arm.creep.strain == 0.0)
    with SimArm(ArmConfig.ideal(), payload=2.5) as arm:
        for _ in range(50):
            arm.send_action(np.zeros(9))
        assert not arm.creep.active and np.all(arm.creep.strain == 0.0)


def test_moving_joint_one_moves_the_distal_joints():
    change = tr.coupling().numbers["per_joint_max_change_deg"]
    assert change[0] > 10.0
    # routing: joint 2's cables cross joint 1, so joint 2 counter-bends almost one for one
    assert change[1] > 0.8 * change[0]
    assert change[2] > 0.01  # joint 3 moves through the elastic redistribution


@pytest.mark.parametrize("n", [2, 4])
def test_other_arm_sizes_hold_and_respond(n: int):
    cfg = ArmConfig(n_segments=n)
    numbers = tr.holding(cfg, payloads=(0.0, 2.5)).numbers
    for payload in numbers.values():
        assert payload["min_tension_n"] > 0.0
        assert payload["drift_deg_s"] < 0.05
    assert len(tr.coupling(cfg).numbers["joint_change_deg"]) == 2 * n


@pytest.mark.parametrize("payload", [0.0, 2.5])
def test_the_step_follows_a_four_times_finer_step(payload: float):
    """The 2 ms Euler step against 0.5 ms steps of MuJoCo's implicitfast integrator (same
    commands, same 4 ms latency, no creep): the integrator and step change the joints by
    hundredths of a degree (measured 0.020 / 0.029 deg RMS), far below what the controllers
    resolve."""

    def joints(cfg: ArmConfig) -> np.ndarray:
        with SimArm(cfg, payload=payload, seed=0) as arm:
            out = []
            for u in tr.probe_excitation(cfg, duration=10.0):
                arm.send_action(u)
                out.append(arm.true_joint_angles())
        return np.rad2deg(out)

    cfg = ArmConfig(creep_recoverable=0.0, creep_permanent_rate=0.0)
    fine_step = 0.0005  # the same delay in seconds: latency_steps counts steps
    fine = joints(
        replace(
            cfg,
            timestep=fine_step,
            latency_steps=round(cfg.latency / fine_step),
            integrator="implicitfast",
        )
    )
    error = joints(cfg) - fine
    assert np.sqrt(np.mean(error**2)) < 0.05
    assert np.abs(error).max() < 0.5
    assert np.abs(fine).max() > 10.0  # the probe moves the joints
