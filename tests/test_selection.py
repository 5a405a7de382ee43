"""Data selection (eq. 15, its objective, the prediction error) against direct solves, on LTI
families and random plants that differ in gain, and the selecting controller online."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from lti import LTI, TERMS, integrating_lti

from controllers.ddmpc_settings import DDMPCSettings
from controllers.hankel import block_hankel
from controllers.selection import (
    CRITERIA,
    DataSelector,
    SelectingController,
    Vote,
    slack_weight_for_noise,
)
from controllers.weights import MPCWeights

NOISE = 1e-3  # rad: output noise on data and windows (noise-free Hankel matrices are
# rank-deficient, and the slack then absorbs mismatches in their null directions unseen).

_BASE = integrating_lti(6, 3, 2, seed=0)


def _family(p: int) -> LTI:
    """Same structure, parameter p changes the cable-like filter and the gain (a 'payload')."""
    A, B = _BASE.A.copy(), _BASE.B.copy()
    A[:4, :4] *= 1 - 0.1 * p
    B[4:] *= 1 - 0.15 * p
    return LTI(A, B, _BASE.C, _BASE.D)


def _record(system: LTI, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    u = rng.standard_normal((n, system.m))
    y, _ = system.simulate(u, rng.standard_normal(system.h))
    return u, y + NOISE * rng.standard_normal(y.shape)


def _direct_k(u, y, u_win, y_win, window: int, lam: float) -> np.ndarray:
    """min ||K||^2 + lam ||H_y K - y_win||^2 s.t. H_u K = u_win, by its KKT system."""
    Hu, Hy = block_hankel(u, window), block_hankel(y, window)
    n = Hu.shape[1]
    kkt = np.block([[2 * (np.eye(n) + lam * Hy.T @ Hy), Hu.T], [Hu, np.zeros((len(Hu),) * 2)]])
    rhs = np.r_[2 * lam * Hy.T @ y_win.ravel(), u_win.ravel()]
    return np.linalg.solve(kkt, rhs)[:n]


@pytest.mark.parametrize("lam", [1e-2, 1.0, 1e3])
def test_scores_match_direct_least_squares(lam: float) -> None:
    rng = np.random.default_rng(0)
    datasets = [_record(_family(p), n, rng) for p, n in ((0, 60), (2, 45), (4, 80))]
    window = 4
    sel = DataSelector(datasets, window=window, slack_weight=lam)
    u_win, y_win = _record(_family(1), window, rng)
    expected = [np.linalg.norm(_direct_k(u, y, u_win, y_win, window, lam)) for u, y in datasets]
    np.testing.assert_allclose(sel.scores(u_win, y_win), expected, rtol=1e-6)
    assert sel.select(u_win, y_win) == int(np.argmin(expected))


@pytest.mark.parametrize("lam", [1e-2, 1e3])
def test_objective_is_the_eq15_optimal_value(lam: float) -> None:
    rng = np.random.default_rng(10)
    datasets = [_record(_family(p), n, rng) for p, n in ((0, 60), (3, 70))]
    window = 4
    sel = DataSelector(datasets, window=window, slack_weight=lam)
    u_win, y_win = _record(_family(1), window, rng)
    expected = []
    for u, y in datasets:
        K = _direct_k(u, y, u_win, y_win, window, lam)
        sigma = block_hankel(y, window) @ K - y_win.ravel()
        expected.append(K @ K + lam * sigma @ sigma)
    np.testing.assert_allclose(sel.objectives(u_win, y_win), expected, rtol=1e-6)


def test_large_slack_weight_tends_to_minimum_norm_exact_fit() -> None:
    rng = np.random.default_rng(1)
    u, y = _record(_family(0), 70, rng)
    window = 3
    u_win, y_win = _record(_family(0), window, rng)
    H = np.vstack([block_hankel(u, window), block_hankel(y, window)])
    exact = np.linalg.norm(np.linalg.pinv(H) @ np.r_[u_win.ravel(), y_win.ravel()])
    score = DataSelector([(u, y)], window=window, slack_weight=1e12).scores(u_win, y_win)[0]
    np.testing.assert_allclose(score, exact, rtol=1e-5)
    # A tiny weight leaves only the input constraint: ||pinv(H_u) u_win||.
    only_u = np.linalg.norm(np.linalg.pinv(block_hankel(u, window)) @ u_win.ravel())
    loose = DataSelector([(u, y)], window=window, slack_weight=1e-12).scores(u_win, y_win)[0]
    np.testing.assert_allclose(loose, only_u, rtol=1e-5)


def test_window_from_system_j_selects_dataset_j() -> None:
    rng = np.random.default_rng(2)
    systems = [_family(p) for p in range(6)]
    n = 1000
    sel = DataSelector(
        [_record(s, n, rng) for s in systems],
        window=8,
        slack_weight=slack_weight_for_noise(NOISE, n, 8),
    )
    for j, system in enumerate(systems):
        for _ in range(4):
            u_win, y_win = _record(system, 8, rng)
            scores = sel.scores(u_win, y_win)
            assert scores.shape == (6,)
            assert sel.select(u_win, y_win) == j, scores


def test_slack_weight_for_noise() -> None:
    assert slack_weight_for_noise(1e-3, 1007, 8) == pytest.approx(1e6 / 1000)
    with pytest.raises(ValueError, match="noise_std must be > 0"):
        slack_weight_for_noise(0.0, 100)


def test_selector_rejects_bad_input() -> None:
    rng = np.random.default_rng(3)
    good = _record(_family(0), 100, rng)
    flat = (np.ones((100, 3)), good[1])
    with pytest.raises(ValueError, match="dataset 1: inputs are not persistently exciting"):
        DataSelector([good, flat], window=4)
    with pytest.raises(ValueError, match="at least one dataset"):
        DataSelector([], window=4)
    with pytest.raises(ValueError, match="slack_weight must be > 0"):
        DataSelector([good], window=4, slack_weight=0.0)
    with pytest.raises(ValueError, match=r"dataset 0: .*NaN"):
        DataSelector([(good[0], np.full_like(good[1], np.nan))], window=4)
    sel = DataSelector([good], window=4)
    with pytest.raises(ValueError, match=r"windows must be shaped u \[4, 3\] and y \[4, 2\]"):
        sel.scores(np.zeros((5, 3)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="contains NaN"):
        sel.scores(np.zeros((4, 3)), np.full((4, 2), np.nan))


def _run(ctl: SelectingController, plants: list[LTI], switch_at: int, steps: int, seed: int):
    """Closed loop on plants[0] until switch_at, then plants[1] (same state); index per step."""
    rng = np.random.default_rng(seed)
    x = np.zeros(plants[0].h)
    u_hist, y_hist = np.zeros((ctl.n_past, 3)), np.zeros((ctl.n_past, 2))
    chosen = []
    for t in range(steps):
        plant = plants[0] if t < switch_at else plants[1]
        y_ref = np.array([np.sin(0.1 * t), np.cos(0.07 * t)])
        u = ctl.solve(u_hist, y_hist, y_ref).command
        y = plant.C @ x + NOISE * rng.standard_normal(2)
        x = plant.A @ x + plant.B @ u
        u_hist = np.vstack([u_hist[1:], u])
        y_hist = np.vstack([y_hist[1:], y])
        chosen.append(ctl.index)
    return np.array(chosen)


def _controller(
    reselect_every: int | None, criterion: str = "k_norm", osqp: dict | None = None, **kwargs
):
    rng = np.random.default_rng(4)
    datasets = [_record(_family(p), 1000, rng) for p in range(4)]
    return SelectingController(
        datasets,
        n_ini=6,
        horizon=6,
        window=12,
        criterion=criterion,
        reselect_every=reselect_every,
        settings=DDMPCSettings(weights=MPCWeights(**TERMS), u_min=-2.0, u_max=2.0, osqp=osqp or {}),
        **kwargs,
    )


@pytest.mark.parametrize("criterion", CRITERIA)
def test_selection_follows_a_plant_that_changes_mid_run(criterion: str) -> None:
    ctl = _controller(1, criterion, vote_steps=5)
    chosen = _run(ctl, [_family(1), _family(3)], switch_at=100, steps=200, seed=5)
    assert np.all(chosen[30:100] == 1)
    assert np.all(chosen[100 + 30 :] == 3)  # within 30 steps (window 12, 5 votes)
    assert ctl.scores.shape == (4,) and ctl.index == int(np.argmin(ctl.scores))
    assert ctl.mpc is ctl.mpcs[3]
    assert ctl.switches >= 2


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), gains=st.permutations([0.6, 1.0, 1.6]))
def test_each_criterion_picks_the_plant_that_made_the_data(seed: int, gains) -> None:
    """Random plants that differ in input gain: a window recorded on plant j is best explained
    by dataset j, by every criterion (eq. 15's ||K||, its objective, the prediction error)."""
    base = integrating_lti(5, 3, 2, seed=seed)
    plants = [LTI(base.A, g * base.B, base.C, base.D) for g in gains]
    rng = np.random.default_rng(seed)
    n, window = 600, 10
    datasets = [_record(p, n, rng) for p in plants]
    lam = slack_weight_for_noise(NOISE, n, window)
    for criterion in CRITERIA:
        ctl = SelectingController(
            datasets, n_ini=4, horizon=4, window=window, criterion=criterion, slack_weight=lam
        )
        for j, plant in enumerate(plants):
            u, y = _record(plant, ctl.n_past, rng)
            scores = ctl.step_scores(u, y)
            assert int(np.argmin(scores)) == j, (criterion, scores)


@pytest.mark.parametrize("paper", [False, True])
def test_prediction_scores_are_each_predictors_error_on_the_last_horizon(paper: bool) -> None:
    """The stacked one-mat-vec scoring equals, per dataset, the squared error of its DDMPC's
    prediction from the window ``horizon`` steps ago, fed the inputs applied since."""
    rng = np.random.default_rng(3)
    datasets = [_record(_family(p), 400, rng) for p in (0, 2)]
    settings = DDMPCSettings.paper() if paper else DDMPCSettings()
    ctl = SelectingController(datasets, n_ini=3, horizon=4, settings=settings)
    u, y = _record(_family(1), ctl.n_past, rng)
    l = ctl.mpc.horizon
    expected = [np.sum((mpc.predict(u[:-l], y[:-l], u[-l:]) - y[-l:]) ** 2) for mpc in ctl.mpcs]
    np.testing.assert_allclose(ctl.step_scores(u, y), expected, rtol=1e-10)
    y[0, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ctl.step_scores(u, y)


def test_reselect_every_k_steps() -> None:
    ctl = _controller(5)
    chosen = _run(ctl, [_family(2), _family(0)], switch_at=50, steps=100, seed=6)
    changes = np.flatnonzero(np.diff(chosen)) + 1
    assert changes.size >= 1 and np.all(changes % 5 == 0)
    assert chosen[-1] == 0


def test_never_reselecting_keeps_the_initial_dataset() -> None:
    ctl = _controller(None, initial_index=2)
    chosen = _run(ctl, [_family(0), _family(3)], switch_at=20, steps=40, seed=6)
    assert np.all(chosen == 2) and ctl.scores is None


def test_inverse_model_gives_feedforward_velocity() -> None:
    M = np.random.default_rng(7).standard_normal((3, 2))
    dt = 0.02
    models = [(lambda q, k=k: q @ M.T * (1 + 0.1 * k)) for k in range(4)]
    tight = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 100000}
    ctl = _controller(1, inverse_models=models, dt=dt, osqp=tight)
    rng = np.random.default_rng(8)
    u_hist, y_hist = _record(_family(2), ctl.n_past, rng)
    y_ref = np.linspace([0.0, 0.0], [0.5, -0.2], 6)
    now = np.array([-0.1, 0.1])
    res = ctl.solve(u_hist, y_hist, y_ref, y_ref_now=now)
    j = ctl.index
    expected_ff = np.diff(np.vstack([now, y_ref]) @ M.T * (1 + 0.1 * j), axis=0) / dt
    direct = ctl.mpcs[j].solve(u_hist, y_hist, y_ref, u_ref=expected_ff)
    np.testing.assert_allclose(res.u, direct.u, rtol=1e-6, atol=1e-8)
    with pytest.raises(ValueError, match="need the control period dt"):
        _controller(1, inverse_models=models)
    with pytest.raises(ValueError, match="3 inverse models for 4 datasets"):
        _controller(1, inverse_models=models[:3], dt=dt)


def test_selecting_controller_checks_input() -> None:
    ctl = _controller(1)
    assert ctl.n_past == 12  # the eq. (15) window; the velocity-form DDMPC needs 7
    with pytest.raises(ValueError, match="need at least 12 samples"):
        ctl.solve(np.zeros((6, 3)), np.zeros((6, 2)), np.zeros(2))
    assert _controller(1, "prediction").n_past == 7 + 6  # past window and one horizon
    with pytest.raises(ValueError, match="criterion must be one of"):
        _controller(1, "aic")


@pytest.mark.parametrize("criterion", CRITERIA)
def test_window_at_rest_keeps_the_current_dataset(criterion: str) -> None:
    ctl = _controller(1, criterion, initial_index=2)
    for _ in range(3):
        ctl.solve(np.zeros((ctl.n_past, 3)), np.zeros((ctl.n_past, 2)), np.zeros(2))
    np.testing.assert_array_equal(ctl.scores, 0.0)  # no information at rest: a tie
    assert ctl.index == 2 and ctl.switches == 0


def test_vote_sums_recent_scores_with_hysteresis() -> None:
    vote = Vote(3, steps=3, switch_margin=0.2, initial_index=0)
    assert vote.update(np.array([1.0, 0.9, 2.0])) == 0  # 0.9 is not 20 % better than 1.0
    assert vote.update(np.array([1.0, 0.1, 2.0])) == 1  # sums 2.0 vs 1.0
    np.testing.assert_allclose(vote.sums, [2.0, 1.0, 4.0])
    for _ in range(3):  # the old scores leave the window
        vote.update(np.array([0.0, 1.0, 1.0]))
    np.testing.assert_allclose(vote.sums, [0.0, 3.0, 3.0])
    assert vote.index == 0 and vote.switches == 2
    with pytest.raises(ValueError, match="switch_margin must be in"):
        Vote(3, 3, 1.0, 0)
    with pytest.raises(ValueError, match="vote steps must be a positive integer"):
        Vote(3, 0, 0.1, 0)
    with pytest.raises(ValueError, match=r"initial_index 3 outside 0\.\.2"):
        Vote(3, 3, 0.1, 3)
