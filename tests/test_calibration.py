"""fcra calibrate: the stand-in arm's drive gains, delay and offsets recovered; honest
uncertainty; the held-out rules; bad recordings named, nothing written lost."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fcra_sim.cli import main
from fcra_sim.config import ArmConfig
from fcra_sim.datasets import dataset as datasets
from fcra_sim.datasets.collection import collect_dataset
from fcra_sim.datasets.excitation import make_excitation
from fcra_sim.identification import uncertainty
from fcra_sim.identification.fit import calibrate, delay_and_gain_estimate, write_outputs
from fcra_sim.identification.recordings import (
    Recording,
    RecordingError,
    Segment,
    check_recording,
    split,
)
from fcra_sim.identification.replay import offsets, replay
from fcra_sim.identification.standin import StandInArm, StandInSpec
from fcra_sim.twin.sim_arm import SimArm


def record(arm, payload: float, n: int, seed: int) -> datasets.Dataset:
    with arm:
        return collect_dataset(
            arm, make_excitation("prbs"), n, payload=payload, rng=np.random.default_rng(seed)
        )


DRIVES_ONLY = StandInSpec(physics={}, backlash=0.0, arm_seed=3)
"""A stand-in that differs from the twin in its drives and sensors only: per-motor gains
within 10 %, a control period more delay, offsets of 0.3 deg, extra encoder noise."""


@pytest.fixture(scope="module")
def drives_only():
    """Two recordings of 500 samples (10 s) of that stand-in, and one more held out."""
    recs = [
        Recording(f"standin_{k}", record(StandInArm(p, k, DRIVES_ONLY), p, 500, k))
        for k, p in enumerate((0.0, 2.0, 1.0))
    ]
    return StandInArm(spec=DRIVES_ONLY).truth, recs


def test_replay_of_the_stand_ins_truth_matches_its_recording(drives_only):
    """The twin of the stand-in's true values replays its recording to the encoder noise: the
    config holds what the stand-in is (gains, the whole delay, offsets)."""
    truth, recs = drives_only
    ds = recs[0].data
    y, _ = replay(truth.config, ds, Segment(0, ds.n_samples, 0))
    error = y + offsets(truth.config) - ds.y
    assert np.sqrt(np.mean(error**2)) < 3 * truth.joint_noise
    default, _ = replay(ArmConfig(), ds, Segment(0, ds.n_samples, 0))
    assert np.sqrt(np.mean((default - ds.y) ** 2)) > 10 * truth.joint_noise


@pytest.mark.slow
def test_calibration_recovers_gains_delay_and_offsets_of_the_stand_in(drives_only, tmp_path):
    truth, recs = drives_only
    cal = calibrate(
        recs,
        parameters=(),
        holdout_files=["standin_2"],
        max_iterations=3,
        parallel={"workers": 1},
        show_progress=False,
    )
    fitted = cal.fitted
    assert fitted.latency_steps == truth.delay_steps == ArmConfig().latency_steps + 10
    np.testing.assert_allclose(fitted.drive_gain, truth.drive_gain, rtol=0.02)
    np.testing.assert_allclose(offsets(fitted), truth.joint_offset, atol=np.deg2rad(0.03))
    assert fitted.joint_encoder_noise == pytest.approx(truth.joint_noise, rel=0.35)
    before, after = cal.holdout_rmse_deg
    assert after < before / 5 and after < 3 * np.rad2deg(truth.joint_noise)
    assert "standin_2" in cal.split_rule and set(cal.holdout_per_joint_deg) == {1.0}
    files = write_outputs(cal, tmp_path)
    again = ArmConfig.from_toml(files["arm"])
    assert again.drive_gain == fitted.drive_gain and again.latency_steps == fitted.latency_steps
    # the arm file replays like the recorded arm: SimArm(from_toml) reads its encoders too
    ds = recs[2].data
    with SimArm(again, payload=ds.payload, seed=9) as twin:
        readings = [twin.get_observation().joint_angles]
        for u in ds.u[:-1]:
            twin.send_action(u)
            readings.append(twin.get_observation().joint_angles)
    assert np.sqrt(np.mean((np.array(readings) - ds.y) ** 2)) < 3 * truth.joint_noise


def test_a_delay_alone_is_found_to_the_physics_step():
    """Two control periods and three steps of delay, nothing else fitted: the grid search
    of replays lands on it exactly, and the held-out tail says it is the same replay."""
    arm_cfg = ArmConfig(latency_steps=23)
    recs = [Recording("late", record(SimArm(arm_cfg, payload=1.0, seed=0), 1.0, 400, 0))]
    cal = calibrate(
        recs, parameters=(), fit_gains=False, parallel={"workers": 1}, show_progress=False
    )
    assert cal.fitted.latency_steps == 23 and cal.fitted.drive_gain == 1.0
    assert min(cal.delay_costs, key=cal.delay_costs.get) == 23
    assert "NOT an independent recording" in cal.split_rule
    before, after = cal.holdout_rmse_deg
    assert after < before / 5


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(delay=st.integers(0, 30), gain=st.floats(0.9, 1.1))
def test_delay_estimate_from_impulse_responses_is_within_the_grid(delay: int, gain: float):
    """From 300 samples, the FIR estimate of the delay lands within the grid search's reach
    (+-2 steps) and the gain within 3 %, whatever the delay (0 to 3 control periods)."""
    arm_cfg = ArmConfig(latency_steps=delay, drive_gain=gain)
    ds = record(SimArm(arm_cfg, payload=1.0, seed=0), 1.0, 300, 0)
    _, theta = replay(ArmConfig(), ds, Segment(0, ds.n_samples, 0))
    steps, gains = delay_and_gain_estimate([(ds.u, ds.motor_angles)], [(ds.u, theta)], ArmConfig())
    assert abs(steps - delay) <= 2
    np.testing.assert_allclose(gains, gain, rtol=0.03)


@settings(max_examples=10, deadline=None)
@given(rho=st.floats(0.0, 0.95), seed=st.integers(0, 2**16))
def test_hac_standard_error_covers_correlated_residuals(rho: float, seed: int):
    """A mean fitted to AR(1) residuals: the HAC standard error is near the true one,
    sigma sqrt((1 + rho) / (1 - rho) / n), which the Gauss-Newton one misses by that factor."""
    rng = np.random.default_rng(seed)
    n = 4000
    e = np.empty(n)
    e[0] = rng.standard_normal()
    for t in range(1, n):
        e[t] = rho * e[t - 1] + np.sqrt(1 - rho**2) * rng.standard_normal()
    jac = np.ones((n, 1))
    sd = np.sqrt(uncertainty.hac_covariance(jac, e - e.mean(), [(n, 1)])[0, 0])
    true = np.sqrt((1 + rho) / (1 - rho) / n)
    assert 0.6 * true < sd < 1.4 * true


def test_structure_names_what_the_residual_follows():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 20, 2000)
    v = np.c_[np.sin(t), np.cos(1.3 * t)]
    white = [0.01 * rng.standard_normal((2000, 2))]
    assert not any(s.structured for s in uncertainty.residual_structure(white, [v], [0.0]))
    coulomb = [0.01 * np.sign(v) + white[0] * 0.3]
    found = {s.feature: s for s in uncertainty.residual_structure(coulomb, [v], [0.0])}
    assert found["velocity"].structured and "friction" in found["velocity"].likely_missing
    two = [white[0][:1000] + 0.02, white[0][1000:] - 0.02]
    found = {
        s.feature: s for s in uncertainty.residual_structure(two, [v[:1000], v[1000:]], [0.0, 2.5])
    }
    assert found["payload"].structured and not found["velocity"].structured
    pairs = uncertainty.correlated_pairs(
        ["a", "b", "c"], np.array([[1, 0.97, 0.1], [0.97, 1, -0.2], [0.1, -0.2, 1]])
    )
    assert [(p["a"], p["b"]) for p in pairs] == [("a", "b")]


def test_spread_flags_free_parameters_at_a_bound_undetermined_or_correlated():
    """Known covariance: standard errors from its diagonal, a free parameter at its bound and
    one with a 40 % error flagged, a fixed one never, a 0.98 pair listed."""
    names = ["a", "b", "c", "d"]
    x = np.array([0.0, 1.0 - 1e-4, 0.5, -1.0])
    lower, upper = np.full(4, -1.0), np.full(4, 1.0)
    free = np.array([True, True, True, False])
    cov = np.diag([0.01, 0.0004, 0.16, 0.0])
    cov[0, 1] = cov[1, 0] = 0.98 * 0.1 * 0.02
    s = uncertainty.spread(names, x, lower, upper, free, cov)
    np.testing.assert_allclose(s["log_std"], [0.1, 0.02, 0.4, 0.0])
    assert s["correlation"][0, 1] == pytest.approx(0.98)
    assert s["at_bound"] == ["b"]  # d sits on its bound too, but the fit did not move it
    assert s["undetermined"] == ["c"]
    assert [(p["a"], p["b"]) for p in s["correlated"]] == [("a", "b")]


def _rec(name: str, payload: float, n: int = 400) -> Recording:
    m, c = 9, 6
    rng = np.random.default_rng(len(name))
    ds = datasets.Dataset(
        u=rng.standard_normal((n, m)),
        y=np.zeros((n, c)),
        motor_angles=np.zeros((n, m)),
        time=0.02 * np.arange(n),
        payload=payload,
        dt=0.02,
    )
    return Recording(name, ds)


def test_held_out_rules():
    # several recordings of a payload: the last of them is held out whole
    recs = [_rec("a0", 0.0), _rec("b0", 0.0), _rec("a2", 2.5)]
    fitted, held, rule = split(recs)
    assert [s.index for s in held] == [1] and all(s.scored_from == 0 for s in held)
    assert sorted(s.index for s in fitted) == [0, 2] and "several" in rule
    # one per payload: the middle payload's recording, a payload the fit has not seen
    recs = [_rec("x", 0.0), _rec("y", 2.5), _rec("z", 1.25)]
    _, held, rule = split(recs)
    assert [s.index for s in held] == [2] and "1.25 kg" in rule
    # explicit files, by stem
    _, held, _ = split(recs, holdout_files=["x"])
    assert [s.index for s in held] == [0]
    # two recordings: the tail of the same replay, and the rule says so
    fitted, held, rule = split(recs[:2], holdout=0.25)
    assert [(s.stop, s.scored_from) for s in held] == [(400, 300)] * 2
    assert all(s.stop == 300 for s in fitted) and "NOT an independent" in rule
    with pytest.raises(RecordingError, match="'w' is none of the recordings"):
        split(recs, holdout_files=["w"])
    with pytest.raises(RecordingError, match="nothing is left to fit"):
        split(recs, holdout_files=["x", "y", "z"])


def test_bad_recordings_are_named():
    cfg = ArmConfig()
    good = _rec("good.npz", 1.0)
    check_recording(good, cfg)
    ds = good.data
    cases = {
        "too short: 150 samples": ds[:150],
        "control period 0.01 s": datasets.Dataset(
            ds.u, ds.y, ds.motor_angles, ds.time / 2, 1.0, 0.01
        ),
        "time is not uniform: time\\[201\\] - time\\[200\\]": datasets.Dataset(
            ds.u, ds.y, ds.motor_angles, np.r_[ds.time[:201], ds.time[201:] + 0.5], 1.0, 0.02
        ),
        "not persistently exciting": datasets.Dataset(
            np.c_[ds.u[:, :8], np.zeros(400)], ds.y, ds.motor_angles, ds.time, 1.0, 0.02
        ),
        "4 joints, the twin has 9 / 6": datasets.Dataset(
            ds.u, ds.y[:, :4], ds.motor_angles, ds.time, 1.0, 0.02
        ),
        "payload 3 kg is outside": datasets.Dataset(
            ds.u, ds.y, ds.motor_angles, ds.time, 3.0, 0.02
        ),
    }
    for problem, bad in cases.items():
        with pytest.raises(RecordingError, match=f"^bad.npz: .*{problem}"):
            check_recording(Recording("bad.npz", bad), cfg)


def test_cli_names_a_bad_file_and_keeps_what_was_written(tmp_path: Path, capsys):
    good = _rec("good", 1.0).data
    datasets.save(good, tmp_path / "data" / "good.npz")
    with np.load(tmp_path / "data" / "good.npz") as f:
        arrays = dict(f)
    arrays["y"][7, 2] = np.nan
    np.savez(tmp_path / "data" / "nan.npz", **arrays)
    out = tmp_path / "out"
    out.mkdir()
    (out / "arm.toml").write_text("# an earlier calibration\n")
    code = main(["calibrate", str(tmp_path / "data"), "--out", str(out), "--quiet"])
    assert code == 2
    message = capsys.readouterr().err
    assert message.startswith("fcra calibrate: error: ")
    assert "nan.npz" in message and "NaN" in message
    assert (out / "arm.toml").read_text() == "# an earlier calibration\n"
    assert sorted(p.name for p in out.iterdir()) == ["arm.toml"]
