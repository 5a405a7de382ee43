"""The twin's plausibility, measured (issue 2): reach, holding, payload, hysteresis, coupling."""

from __future__ import annotations

import numpy as np
import pytest

from fcra_sim import ArmConfig
from fcra_sim import twin_report as tr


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
