"""``fcra twin-report --against``: the twin side by side with recordings of an arm. The
estimators are checked on systems whose answer is known, then the report on the twin's own
recordings (it must agree with itself) and on the stand-in (the true twin must be closer)."""

from __future__ import annotations

import json
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim.cli import main
from fcra_sim.config import ArmConfig
from fcra_sim.datasets import dataset as datasets
from fcra_sim.datasets.collection import collect_dataset
from fcra_sim.datasets.excitation import make_excitation
from fcra_sim.identification import against
from fcra_sim.identification.recordings import Recording
from fcra_sim.identification.standin import make, truth
from fcra_sim.twin.model import motor_joint_map
from fcra_sim.twin.sim_arm import SimArm

DT = 0.02


@cache
def kinematic_map() -> np.ndarray:
    return motor_joint_map(ArmConfig())


def commands_for(v: np.ndarray) -> np.ndarray:
    """[N, 9] motor commands whose joint rates (M^+ u) are ``v`` [N, 6]."""
    return v @ kinematic_map().T


def integrate(v: np.ndarray, gain: float, delay: int) -> np.ndarray:
    """Joint angles of y[t + 1] = y[t] + dt gain v[t - delay], y[0] = 0."""
    shifted = np.vstack([np.zeros((delay, v.shape[1])), v[: len(v) - delay]])
    return np.vstack([np.zeros(v.shape[1]), np.cumsum(DT * gain * shifted, axis=0)[:-1]])


@settings(max_examples=6, deadline=None)
@given(gain=st.floats(0.7, 1.3), delay=st.integers(0, 3), seed=st.integers(0, 10))
def test_step_response_of_a_delayed_integrator(gain, delay, seed):
    v = np.random.default_rng(seed).choice([-0.2, 0.2], size=(1200, 6))
    step = against.step_response(commands_for(v), integrate(v, gain, delay), DT, ArmConfig())
    np.testing.assert_allclose(step[-1], gain, rtol=1e-6)
    np.testing.assert_allclose(step[:delay], 0.0, atol=1e-8)  # nothing before the delay
    np.testing.assert_allclose(against.rise_time(step, DT), (delay + 1) * DT)


def test_frequency_response_of_an_integrator():
    v = np.random.default_rng(0).standard_normal((6000, 6)) * 0.2
    fr = against.frequency_response(commands_for(v), integrate(v, 1.0, 0), DT, ArmConfig())
    band = (fr["freq_hz"] > 0.5) & (fr["freq_hz"] < 5.0)
    f = fr["freq_hz"][band]
    expected = 20 * np.log10(1 / (2 * np.pi * f))
    assert np.abs(fr["gain_db"][band] - expected[:, None]).max() < 1.0  # windows leak a little
    slope = np.polyfit(np.log10(f), fr["gain_db"][band], 1)[0]
    np.testing.assert_allclose(slope, -20.0, atol=0.5)  # dB per decade: an integrator
    # an integrator lags by 90 deg, plus the half period of the discrete sum
    expected_phase = -90.0 - 180.0 * f * DT
    assert np.abs(fr["phase_deg"][band] - expected_phase[:, None]).max() < 5.0
    assert np.isnan(fr["phase_deg"][0]).all()  # no phase at DC
    assert fr["coherence"][band].min() > 0.9  # below 1 only by the segments' edges


@settings(max_examples=5, deadline=None)
@given(play_deg=st.floats(0.05, 1.0))
def test_loop_width_of_a_play(play_deg):
    """A joint that trails the motors by a play: the loop's width is twice the play."""
    t = np.arange(3000) * DT
    implied = np.deg2rad(10) * np.sin(2 * np.pi * 0.1 * t)[:, None] * np.ones(6)
    direction = np.sign(np.cos(2 * np.pi * 0.1 * t))[:, None]
    y = implied - np.deg2rad(play_deg) * direction
    theta = implied @ kinematic_map().T
    width, _ = against.hysteresis_width(y, theta, DT, ArmConfig())
    np.testing.assert_allclose(width, 2 * play_deg, rtol=1e-6)


def record(arm, n: int = 1000) -> datasets.Dataset:
    with arm:
        return collect_dataset(
            arm, make_excitation("prbs"), n, payload=0.5, rng=np.random.default_rng(1)
        )


@pytest.fixture(scope="module")
def own() -> Recording:
    return Recording("own.npz", record(SimArm(payload=0.5, seed=1)))


@pytest.fixture(scope="module")
def standin() -> Recording:
    return Recording("standin.npz", record(make(0.5, 1)))


def test_the_twin_agrees_with_its_own_recording(own):
    numbers, _ = against.compare_recording(own, ArmConfig())
    assert numbers["replay"]["rmse_deg"] < 0.05  # encoder noise and quantisation only
    assert numbers["payload_kg"] == 0.5 and numbers["samples"] == 1000
    np.testing.assert_allclose(numbers["twin"]["step_final"], numbers["arm"]["step_final"],
                               atol=0.02)  # fmt: skip
    np.testing.assert_allclose(numbers["twin"]["hysteresis_width_deg"],
                               numbers["arm"]["hysteresis_width_deg"], atol=0.02)  # fmt: skip


def test_the_true_twin_is_closer_to_the_standin_than_the_default(standin):
    default, _ = against.compare_recording(standin, ArmConfig())
    true, _ = against.compare_recording(standin, truth().config)
    assert true["replay"]["rmse_deg"] < 0.7 * default["replay"]["rmse_deg"]
    arm_gain = np.array(true["arm"]["step_final"])
    miss = {k: np.abs(np.array(r["twin"]["step_final"]) - arm_gain).mean()
            for k, r in (("default", default), ("true", true))}  # fmt: skip
    assert miss["true"] < miss["default"]  # the drive gains show in the step response


def test_the_cli_writes_the_report_per_payload(tmp_path, own, standin, capsys):
    rec = tmp_path / "rec"
    datasets.save(own.data, rec / "own.npz")
    datasets.save(standin.data, rec / "standin.npz")
    out = tmp_path / "report"
    arm_file = truth().config.to_toml(tmp_path / "truth.toml")
    assert main(["twin-report", "--against", str(rec), "--arm-config", str(arm_file),
                 "--out", str(out)]) == 0  # fmt: skip
    numbers = json.loads((out / "against.json").read_text())
    assert numbers["twin"] == str(arm_file)
    assert [r["name"] for r in numbers["recordings"]] == [str(rec / "own.npz"),
                                                          str(rec / "standin.npz")]  # fmt: skip
    assert len(numbers["by_payload"]["0.5"]["rmse_deg_per_joint"]) == 6
    assert len(numbers["recordings"][0]["arm"]["gain_db"]) == len(against.FREQUENCIES_HZ)
    for name in ("against.png", "against_own.png", "against_standin.png"):
        assert (out / name).stat().st_size > 10_000
    short = tmp_path / "short"
    datasets.save(own.data[:100], short / "short.npz")
    assert main(["twin-report", "--against", str(short), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"fcra twin-report: error: {short / 'short.npz'}: too short: 100 samples")
