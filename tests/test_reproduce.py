"""`fcra reproduce` at a tiny scale: every experiment runs, results.json has the paper's keys,
shapes and sane numbers, the command and the machine; REPORT.md is the text the table
renderers return; the repeatability statistics on known points, and its positions through
the kinematics."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image
from rrd_readback import read_scalars

from fcra_sim import ArmConfig, SimArm
from fcra_sim.control.task_space import reached_positions, repeatability
from fcra_sim.control.tasks import FIVE_POINTS, repeatability_reference, task_reference
from fcra_sim.experiments import report as rp
from fcra_sim.experiments.paper import PAPER
from fcra_sim.experiments.reproduce import EXPERIMENTS, Scale, reproduce
from fcra_sim.parallel import available_cpus
from fcra_sim.twin.kinematics import Kinematics

TINY = Scale(
    samples=2000,
    cycles=3,
    sweep_samples=(100, 401),
    sweep_n_ini=(8,),
    sweep_horizons=(4,),
    deepc_samples=500,
    dsa_seconds=4.0,
    pid_evaluations=13,
)


COMMAND = "fcra reproduce --out out/tiny --jobs 2"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    reproduce(out, TINY, jobs=2, log=lambda _: None, command=COMMAND)
    return out, json.loads((out / "results.json").read_text())


def _joint_errors_deg(path) -> tuple[np.ndarray, np.ndarray]:
    """Steps [T] and |y - y_ref| [T, 6] (deg) of a recording, read back from the .rrd."""
    err = []
    for j in range(1, 7):
        steps, y = read_scalars(path, f"/joints/beta_{j}/y")
        _, y_ref = read_scalars(path, f"/joints/beta_{j}/y_ref")
        err.append(np.rad2deg(np.abs(y[:, 0] - y_ref[:, 0])))
    return steps, np.stack(err, axis=1)


def test_results_record_the_command_and_the_machine(run) -> None:
    _, res = run
    assert res["command"] == COMMAND
    assert res["machine"]["cpus"] == available_cpus()
    assert isinstance(res["machine"]["cpu_model"], str) and res["machine"]["cpu_model"]
    assert res["scale"]["samples"] == TINY.samples and res["seconds"]["total"] > 0


def test_report_holds_exactly_the_tables_the_renderers_return(run) -> None:
    out, res = run
    report = (out / "REPORT.md").read_text()
    assert report == rp.report_markdown(res, out)
    assert set(rp.TABLES) == {table for _, table, _, _ in rp.SECTIONS}
    for name, render in rp.TABLES.items():
        assert (out / f"{name}.md").read_text() == render(res) and render(res) in report
    assert rp.measured(res) in report and rp.summary(res) in report
    rep = res["repeatability_mm"]["average"]
    assert f"| {rep['mean']:.3f} / {rep['std']:.3f} / {rep['three_sigma']:.3f} | 2.070 / " in (
        rp.summary(res)
    )
    assert f"Measured with `{COMMAND}` ({res['machine']['cpu_model']}, " in report
    assert f"6 loads x {TINY.samples} samples, {TINY.cycles} repeatability cycles (a quick " in (
        report
    )


@given(samples=st.sampled_from([2000, 6000, 120_000]), cycles=st.sampled_from([3, 30]))
def test_measured_names_a_run_smaller_than_the_papers_quick(samples: int, cycles: int) -> None:
    results = {"scale": {"samples": samples, "cycles": cycles}, "loads_kg": [0.0, 2.5],
               "seconds": {"total": 12.4}}  # fmt: skip
    line = rp.measured(results)  # a results.json from before command and machine were kept
    assert line.startswith("Measured with `fcra reproduce` (machine not recorded): 2 loads x ")
    paper = (samples, cycles) == (PAPER["samples_per_load"], PAPER["repeatability_cycles"])
    assert ("(the paper's scale)" in line) == paper and ("a quick run" in line) != paper
    assert line.endswith("; 12 s in all.\n")


def test_report_figures_and_recordings_hold_the_results(run) -> None:
    out, res = run
    assert set(EXPERIMENTS) <= set(res)
    report = (out / "REPORT.md").read_text()
    for *_, figure, _ in rp.SECTIONS:  # every figure of the report, drawn
        if figure:
            assert f"]({figure})" in report
            with Image.open(out / figure) as image:
                assert image.format == "PNG" and min(image.size) >= 300
                assert np.asarray(image.convert("L")).std() > 10  # drawn, not blank
    tr = res["tracking_deg"]
    average = [f"**{tr[n]['mean']:.3f}**" for n in ("pid", "pid_grid", "ddmpc")]
    assert f"| **Average** | {' | '.join(average)} |" in report
    for name in ("ddmpc", "pid_grid"):  # the tracking runs: 5 targets x 200 steps
        steps, err = _joint_errors_deg(out / f"tracking_{name}.rrd")
        np.testing.assert_array_equal(steps, np.arange(1000))
        # the recording holds the reading before each command (steps 0..999), the table the
        # reading after it (1..1000): one step apart, their means agree to 1 %
        assert err.mean() == pytest.approx(tr[name]["mean"], rel=0.01)
    steps, _ = _joint_errors_deg(out / "repeatability.rrd")
    assert len(steps) == res["repeatability_mm"]["cycles"] * 5 * 200
    _, scores = read_scalars(out / "dsa_probe.rrd", "/dsa/scores")
    _, choice = read_scalars(out / "dsa_probe.rrd", "/dsa/choice")
    assert scores.shape[1] == 6
    np.testing.assert_array_equal(choice[:, 0], scores.argmin(axis=1))
    assert int(scores.mean(axis=0).argmin()) == res["probe"]["selected"]  # the probe's pick
    for name in ("tracking_pid", "letters", "sweep"):
        steps, err = _joint_errors_deg(out / f"{name}.rrd")
        assert len(steps) > 500 and np.isfinite(err).all()


def test_dsa_table(run) -> None:
    _, res = run
    table = res["dsa_table"]
    assert table["loads_kg"] == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5]
    picks = [r["selected_load_kg"] for r in table["runs"]]
    assert [len(r["scores"]) for r in table["runs"]] == [6, 6, 6]
    for r in table["runs"]:
        assert abs(r["selected_load_kg"] - r["payload_kg"]) <= 0.5
    assert picks == sorted(picks) and picks[0] == 0.0
    assert res["probe"]["selected"] in (2, 3)  # 1.092 kg: the 1 kg dataset (or 1.5 kg)


def test_solve_time(run) -> None:
    _, res = run
    cases = res["solve_time_ms"]["cases"]
    assert len(cases) == 6
    for name, c in cases.items():
        assert c["failed_solves"] == 0, name
        assert 0 < c["solve_ms_median"] <= c["solve_ms_p99"]
        assert np.isfinite(c["error_eq16"])
    assert cases["ddmpc_dsa"]["mae_deg"] < 2.0
    # DeePC on 500 samples with the ridge chosen for N >= 1000 is over-regularized (see
    # controllers.deepc): it must still track the 30 deg moves, not diverge
    assert cases["deepc_dsa_small"]["mae_deg"] < 15.0


def test_sweep_shapes_and_bound(run) -> None:
    _, res = run
    a, b = res["sweep"]["over_N"], res["sweep"]["over_n_ini"]
    assert a["N"] == [100, 401] and b["n_ini"] == [8]
    assert a["bound_eq17"] == {"4": 270}  # max{10 * 27, 16 * 12}
    assert a["error_eq16"]["4"][0] is None  # 100 samples: 89 columns < L m = 108 rows
    assert a["status"]["4"] == ["not PE", "ok"]
    assert 0 < a["error_eq16"]["4"][1] == b["error_eq16"]["4"][0]


def test_repeatability_tracking_letters(run) -> None:
    _, res = run
    rep = res["repeatability_mm"]
    assert rep["cycles"] == 3 and len(rep["points"]) == 5
    assert np.array(rep["reached_mm"]).shape == (3, 5, 3)
    assert all(np.isfinite(p["std"]) and p["mean"] < 5.0 for p in rep["points"])
    tr = res["tracking_deg"]
    for name in ("ddmpc", "pid", "pid_grid"):
        assert len(tr[name]["per_target"]) == 5
        assert tr[name]["mean"] == pytest.approx(np.mean(tr[name]["per_target"]))
    assert tr["ddmpc"]["mean"] < 2.0 and tr["pid_grid"]["mean"] < 2.0
    let = res["letters"]
    assert let["stroke_samples"] > 500
    assert 0 < let["path_rms_mm"] <= let["path_max_mm"] < 30.0


def test_repeatability_statistics() -> None:
    """Reached points +-1 mm along x around a centre: distances 1 mm, std 0; and a spread."""
    centre = np.array([0.3, 0.1, 0.0])
    step = np.array([1e-3, 0.0, 0.0])
    reached = np.stack([centre + step, centre - step])[:, None].repeat(5, axis=1)
    stats = repeatability(reached)
    assert stats["average"]["mean"] == pytest.approx(1.0)
    assert stats["average"]["std"] == pytest.approx(0.0, abs=1e-12)
    spread = np.stack([centre, centre, centre + 3 * step, centre - 3 * step])[:, None]
    row = repeatability(spread)["points"][0]
    # distances 0, 0, 3, 3 mm: mean 1.5, std 1.5, 3-sigma = mean + 3 std = 6
    assert (row["mean"], row["std"], row["three_sigma"]) == pytest.approx((1.5, 1.5, 6.0))


def test_repeatability_reference_dwells_on_each_point_where_it_is_measured() -> None:
    """``cycles`` x P1..P5, 2 s moves and 2 s dwells; the measuring samples are the ends of
    the dwells, where the reference sits on the point's IK target; the standard task is the
    same reference."""
    cfg = ArmConfig()
    kin = Kinematics(cfg)
    start = np.zeros(6)
    ref, ends = repeatability_reference(kin, start, 3, cfg.control_dt)
    assert ends.shape == (3, 5) and ref.steps == 3 * 5 * 200 == ends[-1, -1]
    goals = np.array([kin.inverse(p).joint_angles for p in FIVE_POINTS])
    np.testing.assert_allclose(ref.y[ends], np.broadcast_to(goals, (3, 5, 6)), atol=1e-12)
    np.testing.assert_allclose(ref.y[ends - 99], ref.y[ends], atol=1e-12)  # resting 2 s
    same = task_reference("repeatability", cfg, start, cycles=3)
    np.testing.assert_array_equal(same.y, ref.y)
    with pytest.raises(ValueError, match="cycles must be >= 1"):
        repeatability_reference(kin, start, 0, cfg.control_dt)


def test_positions_from_noise_free_encoders_are_the_end_effectors() -> None:
    """The forward kinematics of exact joint readings is the twin's end-effector site (rigid
    links), whatever the payload's sag; without an end effector (a real arm) only the
    encoders' positions are given."""
    cfg = ArmConfig.ideal().replace(payload=2.0)
    rng = np.random.default_rng(0)
    y, ee = [], []
    with SimArm(cfg) as arm:
        for _ in range(40):
            arm.send_action(rng.uniform(-20.0, 20.0, 9))
            y.append(arm.get_observation().joint_angles)
            ee.append(arm.end_effector_position())
    result = SimpleNamespace(y=np.array(y), ee=np.array(ee))
    ends = np.array([[10, 20], [30, 39]])
    reached = reached_positions(result, ends, cfg)
    assert reached["encoders"].shape == (2, 2, 3)
    assert np.ptp(reached["encoders"], axis=(0, 1)).max() > 1e-3  # the arm moved
    np.testing.assert_allclose(reached["encoders"], reached["end_effector"], atol=1e-9)
    blind = reached_positions(SimpleNamespace(y=result.y, ee=None), ends, cfg)
    assert set(blind) == {"encoders"}


def test_markdown_table() -> None:
    assert rp.markdown_table(["a", "b"], [["1", "2"]]) == "| a | b |\n|---|---|\n| 1 | 2 |\n"
    assert rp.markdown_table(["a"], [["1"]], "note") == "| a |\n|---|\n| 1 |\n\nnote\n"
