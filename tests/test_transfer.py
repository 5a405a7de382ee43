"""``fcra transfer``: the same controllers on an arm and on twins; predictions per cell, failed
predictions and the ranking."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controllers.pid import PID, PIDGains, identify_joint_to_motor_map
from fcra_sim import datasets
from fcra_sim.cli import main
from fcra_sim.config import ArmConfig
from fcra_sim.datasets.collection import collect_dataset
from fcra_sim.datasets.excitation import make_excitation
from fcra_sim.identification.standin import truth
from fcra_sim.identification.transfer import markdown, summarize, transfer, within
from fcra_sim.twin.sim_arm import SimArm

TWIN = "fcra_sim.twin.sim_arm:SimArm"


@given(measured=st.floats(0.1, 10.0), ratio=st.floats(-0.5, 0.5))
def test_a_prediction_holds_within_20_percent(measured, ratio):
    predicted = measured * (1 + ratio)
    assert within(predicted, measured) == (abs(predicted - measured) <= 0.2 * measured)


@given(measured=st.floats(0.0, 0.05), error=st.floats(-0.05, 0.05))
def test_small_errors_hold_within_two_hundredths_of_a_degree(measured, error):
    predicted = measured + error
    expected = abs(predicted - measured) <= max(0.2 * measured, 0.02)
    assert within(predicted, measured) == expected


def runs_of(values: dict[tuple, float | None]) -> list[dict]:
    """Runs from {(side, controller, payload, seed): MAE or None (failed)}."""
    return [
        {"side": side, "controller": c, "task": "five", "payload": p, "seed": s,
         "mae_deg": mae, "rmse_deg": None if mae is None else 1.5 * mae,
         "failure": "diverged" if mae is None else None}
        for (side, c, p, s), mae in values.items()
    ]  # fmt: skip


def test_cells_predictions_and_ranking():
    values = {}
    for s in (0, 1, 2):
        for p in (0.0, 2.0):
            values[("arm", "ddmpc", p, s)] = 0.30 + 0.01 * s
            values[("arm", "pid", p, s)] = 0.60 + 0.01 * s
            values[("twin", "ddmpc", p, s)] = 0.33 + 0.01 * s  # +10 %: holds
            values[("twin", "pid", p, s)] = 0.55 + 0.01 * s
            values[("default", "ddmpc", p, s)] = 0.20 + 0.01 * s  # -33 %: does not
            values[("default", "pid", p, s)] = 0.15 if p == 2.0 else 0.61  # ranking flips at 2 kg
    values[("twin", "pid", 2.0, 1)] = None  # fails on the twin only: a failed prediction
    summary = summarize(runs_of(values), ["arm", "twin", "default"])
    cells = {(c["controller"], c["payload"]): c for c in summary["cells"]}
    ddmpc = cells[("ddmpc", 0.0)]
    assert ddmpc["arm"]["mae_deg"] == pytest.approx(0.31)  # the median over the seeds
    assert ddmpc["twin_prediction"]["mae_deg_relative_error"] == pytest.approx(0.03 / 0.31)
    assert ddmpc["twin_prediction"]["mae_deg_within"]
    assert not ddmpc["default_prediction"]["mae_deg_within"]
    pid2 = cells[("pid", 2.0)]
    assert pid2["failed_seeds"]["twin"] == [1] and pid2["failed_seeds"]["arm"] == []
    assert pid2["twin_prediction"] == {"stable": False, "failed_prediction": True}
    twin, default = summary["predictors"]["twin"], summary["predictors"]["default"]
    assert (twin["stable_cells"], twin["mae_within"], twin["failed_predictions"]) == (3, 3, 1)
    assert not twin["all_mae_within"]  # a failed prediction is not a held one
    assert summary["ranking"]["holds"] == {"twin": True, "default": False}
    assert twin["mean_abs_relative_mae_error"] < default["mean_abs_relative_mae_error"]
    table = markdown(summary)
    assert "| pid | five | 2 | 0.6100 |" in table and "FAILED PREDICTION" in table


@pytest.fixture(scope="module")
def recording() -> datasets.Dataset:
    with SimArm(payload=0.5, seed=4) as arm:
        return collect_dataset(
            arm, make_excitation("prbs"), 2500, payload=0.5, rng=np.random.default_rng(4)
        )


def test_a_twin_of_the_arm_itself_predicts_it_exactly(recording):
    """The arm is the default twin (through its factory): the default twin's predictions are
    the measurements to the bit, the stand-in's true twin's are not."""
    M = identify_joint_to_motor_map(recording.y, recording.motor_angles)
    u_max = ArmConfig().motor_max_velocity
    pid = PID(PIDGains(6.0, 3.0, 0.1), M, 0.02, -u_max, u_max)
    result = transfer(TWIN, ArmConfig(), [recording], pid, tasks=("five",), payloads=(0.5,),
                      seeds=(0,), baseline=truth().config, workers=1)  # fmt: skip
    assert len(result.runs) == 6
    for run in result.runs:
        assert run["failure"] is None and 0.0 < run["mae_deg"] < 3.0
    for cell in result.summary["cells"]:
        assert cell["twin"] == cell["arm"]
        assert cell["twin_prediction"]["mae_deg_error"] == 0.0
        assert cell["default_prediction"]["mae_deg_error"] != 0.0
    assert result.summary["ranking"]["holds"]["twin"]


def test_the_cli_writes_json_and_table_and_names_bad_input(tmp_path, recording, capsys):
    data = tmp_path / "rec"
    datasets.save(recording, data / "load_0.50kg.npz")
    out = tmp_path / "out"
    base = ["transfer", "--data", str(data), "--tasks", "five", "--payloads", "0.5",
            "--no-baseline", "--jobs", "1", "--quiet", "--out", str(out)]  # fmt: skip
    assert main([*base, "--arm", TWIN, "--seeds", "0", "1"]) == 2
    assert "give at least 3 --seeds" in capsys.readouterr().err
    assert main([*base, "--arm", "nowhere:make", "--seeds", "0", "1", "2"]) == 2
    assert "--arm 'nowhere:make': cannot import 'nowhere': no module named 'nowhere'" in (
        capsys.readouterr().err
    )
    assert main([*base, "--arm", TWIN, "--seeds", "0", "1", "2"]) == 0
    saved = json.loads((out / "transfer.json").read_text())
    assert len(saved["runs"]) == 6  # DDMPC only (no gains), arm and twin, three seeds
    assert saved["summary"]["predictors"]["twin"]["all_mae_within"]
    assert (out / "transfer.md").read_text() in capsys.readouterr().out
