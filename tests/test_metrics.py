"""The campaign's metrics on runs whose answer is known: offsets, first-order settling, limits,
slack cables, step-time percentiles, CVaR."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim.config import ArmConfig
from fcra_sim.control import metrics
from fcra_sim.loop import RunResult, StepInfo
from fcra_sim.reference import Reference
from fcra_sim.twin.kinematics import Kinematics

CFG = ArmConfig()
DT = CFG.control_dt
U_MAX = np.full(9, CFG.motor_max_velocity)


def result_of(y: np.ndarray, ref: Reference, u: np.ndarray | None = None) -> RunResult:
    n = len(y)
    return RunResult(
        time=np.arange(n) * DT, y=y, motor_angles=np.zeros((n, 9)), y_ref=ref.y[:n],
        y_ter=ref.terminal[:n], u=np.zeros((n - 1, 9)) if u is None else u,
        u_ref=np.full((n - 1, 9), np.nan), solve_time=np.full(n - 1, 1e-4),
        status=["ok"] * (n - 1), choice=np.full(n - 1, -1), scores=None, ee=None,
    )  # fmt: skip


@pytest.fixture(scope="module")
def kin():
    return Kinematics(CFG)


def test_a_constant_offset_is_every_error(kin):
    ref = Reference.path(np.tile(np.full(6, 0.1), (50, 1)), DT)
    offset = np.deg2rad(0.5)
    m = metrics.tracking(result_of(ref.y + offset, ref), kin)
    assert m["rmse_deg"] == pytest.approx(0.5) and m["mae_deg"] == pytest.approx(0.5)
    assert m["max_error_deg"] == pytest.approx(0.5)
    # the tool point moves by |J d_beta| for a small joint offset
    expected = np.linalg.norm(kin.jacobian(ref.y[0]) @ np.full(6, offset)) * 1e3
    assert m["tool_rmse_mm"] == pytest.approx(expected, rel=0.02)


@settings(max_examples=20, deadline=None)
@given(tau=st.floats(0.05, 0.5), step_deg=st.floats(5.0, 20.0))
def test_first_order_response_settles_at_tau_ln20(tau, step_deg):
    """y approaches each target as exp(-t / tau) from the move's start: it stays within 5 %
    of the step from t = tau ln 20 on (to one period)."""
    target = np.deg2rad(np.array([step_deg, 0, -step_deg / 2, 0, 0, 0]))
    ref = Reference.via_points(np.vstack([np.zeros(6), target, np.zeros(6)]), 1.0, DT, 2.0)
    (a0, d0, b0), (a1, d1, b1) = metrics.moves(ref)
    assert (d0 - a0, b0 - d0, d1 - a1, b1 - d1) == (50, 101, 49, 101) and a1 == b0
    y = np.empty_like(ref.y)
    y[:b0] = target * (1 - np.exp(-np.arange(b0)[:, None] * DT / tau))
    y[b0:] = target * np.exp(-np.arange(len(y) - b0)[:, None] * DT / tau)
    s = metrics.settling(result_of(y, ref), ref)
    expected = tau * np.log(20)
    for move in s["per_move"]:
        assert move["step_deg"] == pytest.approx(step_deg)
        assert expected - 1e-9 <= move["settling_s"] <= expected + DT
        assert move["steady_state_deg"] < 0.01 * step_deg  # exp(-2.5 s / tau) at most
    assert s["unsettled_moves"] == 0 and s["settling_s_max"] <= expected + DT


def test_a_move_that_never_settles_and_a_path_without_dwells(kin):
    target = np.deg2rad(np.full(6, 10.0))
    ref = Reference.via_points(np.vstack([np.zeros(6), target]), 1.0, DT, 1.0)
    s = metrics.settling(result_of(ref.y * 0.5, ref), ref)  # stops halfway
    assert s["settling_s_max"] is None and s["unsettled_moves"] == 1
    assert s["steady_state_deg"] == pytest.approx(5.0)
    path = Reference.path(np.linspace(np.zeros(6), target, 200), DT)
    assert metrics.settling(result_of(path.y, path), path) is None


def test_constraints_time_at_the_velocity_limit_and_margin_to_the_stops():
    ref = Reference.path(np.zeros((41, 6)), DT)
    u = np.zeros((40, 9))
    u[:10, 3] = U_MAX[3]  # 10 of 40 steps with a motor at its limit
    u[10:20, 4] = 0.5 * U_MAX[4]
    y = np.zeros((41, 6))
    y[5, 2] = -(CFG.joint_range - np.deg2rad(3.0))  # 3 deg from the stop at one instant
    m = metrics.constraints(result_of(y, ref, u), U_MAX, CFG.joint_range)
    assert m["velocity_limit_share"] == pytest.approx(0.25)
    assert m["joint_limit_margin_deg"] == pytest.approx(3.0)


def test_cable_events_count_onsets():
    tensions = np.full((10, 9), 100.0)
    tensions[2:4, 0] = 0.0  # slack, taken up, slack again
    tensions[6, 0] = 0.0
    tensions[8:, 5] = 2000.0  # one over-tension onset
    e = metrics.cable_events(tensions, metrics.over_tension_limit(CFG))
    assert e["slack_events"] == 2 and e["slack_share"] == pytest.approx(0.3)
    assert e["over_tension_events"] == 1 and e["tension_max_n"] == 2000.0
    assert metrics.over_tension_limit(CFG) == pytest.approx(1099.6, abs=0.1)
    assert metrics.cable_events(None, 1000.0) is None


def test_step_times_are_percentiles_of_the_measured_act():
    class Sleepy:
        horizon = 1

        def reset(self, obs):
            pass

        def act(self, obs, u_last, y_ref, y_ter):
            time.sleep(0.002)
            return StepInfo(u=np.zeros(9), solve_time=123.0)  # overwritten by the wrapper

    p = metrics.MeasuredPolicy(Sleepy(), tension_source=lambda: np.full(9, 50.0))
    p.reset(None)
    times = [p.act(None, None, None, None).solve_time for _ in range(20)]
    assert min(times) >= 0.002 and max(times) < 1.0 and len(p.tensions) == 20
    s = metrics.step_times(np.array(times))
    assert 2.0 <= s["step_ms_p50"] <= s["step_ms_p90"] <= s["step_ms_p99"] <= s["step_ms_max"]
    assert s["step_ms_max"] == pytest.approx(max(times) * 1e3)
    assert all(n >= 1 for n in metrics.thread_counts().values())


@given(st.lists(st.floats(0.0, 10.0), min_size=0, max_size=40))
def test_cvar_is_the_mean_of_the_worst_tenth(values):
    c = metrics.cvar(values)
    if len(values) < metrics.CVAR_MIN_RUNS:
        assert c is None
        return
    worst = sorted(values, reverse=True)[: max(1, int(np.ceil(0.1 * len(values))))]
    assert c == pytest.approx(np.mean(worst))
    assert np.mean(values) - 1e-9 <= c <= max(values) + 1e-9


def test_a_bare_controller_gets_a_horizon_a_reset_and_a_step_info():
    class Bare:  # only act, returning the command itself
        def act(self, obs, u_last, y_ref, y_ter):
            return [1.0] * 9

    p = metrics.MeasuredPolicy(Bare())
    p.reset(None)
    info = p.act(None, None, None, None)
    assert p.horizon == 1 and isinstance(info, StepInfo)
    assert np.array_equal(info.u, np.ones(9)) and info.solve_time > 0
