"""The data selection algorithm on the twin: paper Table II, and a payload changed mid-run."""

from __future__ import annotations

import numpy as np
import pytest

from fcra_sim import ArmConfig, SimArm
from fcra_sim.control import probe
from fcra_sim.datasets.collection import collect_dataset
from fcra_sim.datasets.excitation import make_excitation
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
        assert run["window_accuracy"] > 0.6  # single 16-sample probe windows


@pytest.fixture(scope="module")
def selector(datasets):
    return probe.selector_for(datasets)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_probe_before_a_task_picks_the_nearest_load(datasets, selector, seed):
    """What `fcra run` and `fcra reproduce` do before a task (``probe.identify``: a 4 s probe,
    eq. (15) averaged over its windows) picks the dataset nearest each of the paper's loads."""
    guard = probe.guard_for(datasets[0])
    picked = []
    for payload in dsa.PAPER_PAYLOADS:
        with SimArm(CFG, payload=payload, seed=seed) as arm:
            index, scores = probe.identify(arm, selector, guard, seed=seed)
        assert scores.shape == (6,) and scores.min() > 0 and index == int(np.argmin(scores))
        picked.append(LOADS[index])
    assert picked == [0.0, 1.0, 2.0]


@pytest.mark.parametrize("seed", [7, 8])
@pytest.mark.parametrize(("before", "after"), [(0.0, 2.0), (2.0, 0.5)])
def test_selection_follows_a_payload_change(datasets, before, after, seed):
    """eq. (15) voted over the last 0.2 s of windows (``dsa.payload_switch``) finds the new
    load within 1 s of a change, on two seeds."""
    result = dsa.payload_switch(
        datasets, before=before, after=after, switch_time=6.0, total_time=12.0, seed=seed
    )
    assert result["accuracy_before"] > 0.8
    assert result["delay_s"] is not None and result["delay_s"] < 1.0  # the 1 s
    assert result["settle_s"] is not None and result["settle_s"] < 2.0
    assert result["accuracy_after_2s"] > 0.5


def test_predictor_fit_shows_the_level_drift_of_loaded_data(datasets):
    """eq. (12) fitted on loaded data predicts motion at rest (the sag that a linear map of the
    output level cannot explain) far more than on unloaded data; the velocity form fits the
    same windows no worse."""
    fit = dsa.predictor_fit([datasets[0], datasets[-1]], n_ini=2, horizon=6, rest_points=50)
    assert [f["payload_kg"] for f in fit] == [0.0, 2.5]
    assert fit[1]["rest_drift_mdeg"] > 3 * fit[0]["rest_drift_mdeg"] > 0
    for f in fit:
        assert f["rms_mdeg"]["velocity"] <= 1.05 * f["rms_mdeg"]["paper"]


def test_tension_free_feedforward_and_the_default_r_track_loaded_data_better(datasets):
    """The heaviest dataset's DDMPC at its own load: the default feed-forward (tension-free)
    and R (a fifth of the paper's) each cut the error of the paper's fit-as-is with R = 70."""
    rows = dsa.feedforward_ablation([datasets[-1]], 2.5, task="es-ee")
    mae = {(r["feedforward"], r["R"]): r["mae_deg"] for r in rows}
    assert set(mae) == {(f, R) for f in ("fit", "tension-free") for R in (70.0, 14.0)}
    assert all(np.isfinite(list(mae.values())))
    assert mae[("tension-free", 70.0)] < mae[("fit", 70.0)]
    assert mae[("tension-free", 14.0)] < 0.8 * mae[("fit", 70.0)]


def test_tracking_by_dataset_runs_each_datasets_ddmpc_at_a_held_out_payload(datasets):
    """The oracle check at a payload between the loads: one closed-loop run per dataset, each
    tracking es-ee on the twin at 1.25 kg to well under a degree."""
    rows = dsa.tracking_by_dataset([datasets[0], datasets[-1]], 1.25, task="es-ee")
    assert [r["data_kg"] for r in rows] == [0.0, 2.5]
    for r in rows:
        assert r["failed_solves"] == 0 and 0.0 < r["mae_deg"] < 0.5, r
