"""The data selection algorithm on the twin: paper Table II, and a payload changed mid-run."""

from __future__ import annotations

import numpy as np
import pytest

from fcra_sim import ArmConfig, SimArm
from fcra_sim.collect import collect_dataset
from fcra_sim.excitation import make_excitation
from fcra_sim.experiments import dsa

CFG = ArmConfig()
LOADS = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5)


@pytest.fixture(scope="module")
def datasets():
    out = []
    for i, payload in enumerate(LOADS):
        with SimArm(CFG, payload=payload, seed=20 + i) as arm:
            out.append(
                collect_dataset(
                    arm,
                    make_excitation("prbs"),
                    3000,
                    payload=payload,
                    rng=np.random.default_rng(20 + i),
                    meta={"arm_config": CFG.to_dict()},
                )
            )
    return out


def test_paper_table_two_selects_the_nearest_load(datasets):
    table = dsa.dsa_table(datasets, seconds=6.0)
    assert table["loads_kg"] == list(LOADS)
    picked = [run["selected_load_kg"] for run in table["runs"]]
    assert picked == [0.0, 1.0, 2.0]  # the paper's result for 0.032, 1.092, 2.088 kg
    for run in table["runs"]:
        assert len(run["scores"]) == 6 and min(run["scores"]) > 0
        assert run["window_accuracy"] > 0.7


@pytest.mark.parametrize(("before", "after"), [(0.0, 2.0), (2.0, 0.5)])
def test_selection_follows_a_payload_change(datasets, before, after):
    result = dsa.payload_switch(
        datasets, before=before, after=after, switch_time=6.0, total_time=12.0
    )
    assert result["accuracy_before"] > 0.8
    assert result["delay_s"] is not None and result["delay_s"] < 1.0  # the 1 s
    assert result["settle_s"] is not None and result["settle_s"] < 2.0
    assert result["accuracy_after_2s"] > 0.5
