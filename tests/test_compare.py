"""The compare campaign on a tiny grid: structure, failures counted (not raised), resuming."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fcra_sim import datasets
from fcra_sim.cli.compare import README_BEGIN, README_END
from fcra_sim.datasets.collection import collect_payloads
from fcra_sim.experiments import compare as cp
from fcra_sim.experiments import compare_report, compare_spec, docs_report, pid_tuning

SPEC = cp.Spec(
    payloads=(1.0,),
    seeds=(0,),
    tasks=("five",),
    load_changes=((0.0, 2.0),),
    controllers=("ddmpc-online", "ddmpc-0kg"),
    controllers_pid=("pid-nominal",),
    pid_evaluations=1,  # one grid candidate, made unstable below: no stable gains
)
UNSTABLE_GRID = ((200.0, 0.5, 0.01),)
"""kp 200 /s at 50 Hz: the loop's discrete pole lies at 1 - kp dt = -3, whatever the twin."""
SERIAL = {"workers": 1}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("data")
    collect_payloads((0.0, 2.0), 2500, folder, jobs=1, show_progress=False, log=lambda _: None)
    return datasets.load_all(folder)


@pytest.fixture(scope="module")
def campaign(data, tmp_path_factory):
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(pid_tuning, "GRID", UNSTABLE_GRID)
        return cp.compare(
            SPEC, data, tmp_path_factory.mktemp("cmp"), backend=SERIAL, progress=False
        )


def test_cells_cover_the_grid_with_metrics_and_choices(campaign):
    assert campaign.controllers == ("ddmpc-online", "ddmpc-0kg", "pid-nominal")
    keys = {(r["controller"], r["load"]) for r in campaign.records}
    assert keys == {(c, load) for c in campaign.controllers for load in ("1", "0->2")}
    for r in campaign.records:
        if r["controller"].startswith("ddmpc"):
            assert r["failure"] is None, r
            assert 0 <= r["mae_deg"] <= r["max_error_deg"] and r["step_ms_p50"] > 0
            assert r["step_ms_max"] >= r["step_ms_p99"] >= r["step_ms_p90"] >= r["step_ms_p50"]
    online = [r for r in campaign.records if r["controller"] == "ddmpc-online"]
    for r in online:  # the selection ran during the task and its choices are recorded
        assert len(r["choices"]) <= 2 and sum(r["choices"]) == 1000
    change = next(r for r in online if r["change_to"] == 2.0)
    assert len(change["error_series_deg"]) == 1001
    assert change["recovery_s"] is None or 0.0 <= change["recovery_s"] < compare_spec.DWELL


def test_failures_are_counted_not_raised(campaign, data, tmp_path):
    pid = [r for r in campaign.records if r["controller"] == "pid-nominal"]
    assert [r["failure"] for r in pid] == ["no stable gains"] * 2
    assert campaign.pid["pid-nominal"]["error"].startswith("no PID gains")
    summary = compare_report.summarize(campaign)
    assert summary["table"]["pid-nominal"]["1"]["failures"] == 1
    assert summary["table"]["pid-nominal"]["1"]["mae_deg"] is None
    # a controller that cannot be built (too little data) fails its cells, the rest runs
    short = [d[:40] if d.payload == 0.0 else d for d in data]
    spec = cp.Spec(payloads=(1.0,), seeds=(0,), tasks=("five",), load_changes=(),
                   controllers=("ddmpc-0kg",), controllers_pid=())  # fmt: skip
    camp = cp.compare(spec, short, tmp_path, backend=SERIAL, progress=False)
    (record,) = camp.records
    assert record["failure"] == "error: build" and "mae_deg" not in record


def test_outputs_and_markdown(campaign, tmp_path):
    files = compare_report.write_outputs(campaign, "fcra compare --test")
    for f in files.values():
        assert f.exists() and f.stat().st_size > 0
    report = json.loads(files["json"].read_text())
    assert len(report["cells"]) == len(campaign.records)
    md = files["markdown"].read_text()
    assert "fcra compare --test" in md and "| ddmpc-online |" in md and "(1F)" in md
    # the goals from the cells themselves: online MAE over the oracle's (the only dataset)
    cell_mae = {r["controller"]: r.get("mae_deg") for r in campaign.records if r["load"] == "1"}
    online, oracle = cell_mae["ddmpc-online"], cell_mae["ddmpc-0kg"]
    goal = report["summary"]["goals"]["per_load"]["1"]
    assert goal["oracle"] == "ddmpc-0kg"
    assert goal["online_mae_deg"] == online and goal["oracle_mae_deg"] == oracle
    ratio = online / oracle
    assert np.isclose(goal["ratio"], ratio) and ratio > 0
    assert report["summary"]["goals"]["within_10pct_of_oracle"] == (ratio <= 1.10)
    assert f"| 1 | {online:.3f} | {oracle:.3f} | ddmpc-0kg | {ratio:.2f} |" in md
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n{README_BEGIN}\nold\n{README_END}\ntail\n")
    docs_report.publish(files["json"].read_text(), "compare.json", readme)  # as --readme does
    text = readme.read_text()
    assert "old" not in text and md in text and text.endswith(f"{README_END}\ntail\n")


def test_resume_reuses_finished_cells(campaign, data):
    again = cp.compare(SPEC, data, campaign.out, backend=SERIAL, progress=False)
    assert again.timing["cells_run"] == 0
    assert [r["key"] for r in again.records] == [r["key"] for r in campaign.records]
    # a lost cell, a half-written one and one made with other settings are run again
    cells = campaign.out / "cells"
    (cells / "ddmpc-0kg__five__1kg__s0.json").unlink()
    (cells / "ddmpc-online__five__1kg__s0.json").write_text("{")
    stale = cells / "ddmpc-0kg__five__0-to-2kg__s0.json"
    stale.write_text(json.dumps(json.loads(stale.read_text()) | {"fingerprint": "old"}))
    report = cp.compare(SPEC, data, campaign.out, progress=False, run_cells=False)
    assert report.timing["cells_run"] == 0 and len(report.records) == len(campaign.records) - 2
    assert report.timing["cells_stale"] == 1  # reported, and counted as made otherwise
    summary = compare_report.summarize(report)
    assert "incomplete" in compare_report.markdown(report, summary, "fcra compare")
    third = cp.compare(SPEC, data, campaign.out, backend=SERIAL, progress=False)
    assert third.timing["cells_run"] == 3
    assert not list(cells.glob(".*"))  # no temporary files left behind


def test_unknown_controller_is_named():
    with pytest.raises(ValueError, match="unknown controller 'mpc'"):
        compare_spec.controller_names(cp.Spec(controllers=("mpc",)), [])


def test_reports_are_labelled_with_the_grid_run(campaign, tmp_path):
    """Every metric per cell in the CSV; the goals say n/a (not "no") without a single-dataset
    DDMPC to compare with; held-out payloads are named only when the grid has them."""
    files = compare_report.write_outputs(campaign, "fcra compare --test")
    rows = files["csv"].read_text().splitlines()
    assert len(rows) == 1 + len(campaign.records)
    header = rows[0].split(",")
    keys = ("rmse_deg", "tool_rmse_mm", "settling_s_max", "velocity_limit_share",
            "joint_limit_margin_deg", "slack_events", "step_ms_p90", "threads_blas")  # fmt: skip
    assert set(keys) <= set(header)
    summary = compare_report.summarize(campaign)
    online = summary["per_controller"]["ddmpc-online"]
    assert online["failure_rate"] == 0.0 and online["mae_cvar10_deg"] is None  # one seed
    assert summary["per_controller"]["pid-nominal"]["failure_rate"] == 1.0
    md = files["markdown"].read_text()
    assert "held-out" not in md  # 1 kg is a dataset load
    assert "CVaR10 n/a: 1 seed(s) in this grid" in md
    alone = cp.Campaign(
        compare_spec.with_options(SPEC, payloads=(1.25,), controllers=("ddmpc-online",)),
        ("ddmpc-online",),
        [r | {"payload": 1.25, "load": "1.25"} if r["change_to"] is None else r
         for r in campaign.records if r["controller"] == "ddmpc-online"],
        {}, tmp_path, {"cells_expected": 2},
    )  # fmt: skip
    text = compare_report.markdown(alone, compare_report.summarize(alone), "x")
    assert "n/a (no single-dataset DDMPC in this grid)" in text and "worst ratio" not in text
    assert "held-out payloads in *italics*: 1.25 kg" in text and "**2 runs" not in text
