"""DDMPC on random LTI systems: exact prediction, the QP's optimum, constraints, closed loop,
and the velocity form's offset-free tracking against the paper's eq. (12)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from lti import LTI, TERMS, integrating_lti, random_lti

from controllers.ddmpc import DDMPC, DDMPCSettings, MPCResult
from controllers.hankel import min_samples
from controllers.weights import MPCWeights

TIGHT = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000, "polishing": True}
# Steady-state errors are bounded by the solver tolerance: 1e-6 needs tighter than the default.
FINE = {"eps_abs": 1e-8, "eps_rel": 1e-8}


# The paper's numbers taken as they stand, for outputs of order one (the SI default,
# MPCWeights.paper(), is for joint angles in rad: Q = 3.3e7).
UNIT = MPCWeights(Q=1e4, R=70.0, S=0.01, F=0.01, P=0.1)


def _settings(eq12: bool, weights: MPCWeights = UNIT, **fields) -> DDMPCSettings:
    """Settings whose weights are ``weights`` with the single terms ``Q`` .. ``P`` among
    ``fields`` replaced."""
    terms = {k: fields.pop(k) for k in "QRSFP" if k in fields}
    return DDMPCSettings(eq12=eq12, weights=weights.replace(**terms), **fields)


def _form(paper: bool, **fields) -> DDMPCSettings:
    """The preset of a form with ``fields`` changed: the paper's or the default."""
    return DDMPCSettings.paper(**fields) if paper else DDMPCSettings(**fields)


def _paper(*args, **kwargs) -> DDMPC:
    """The paper's formulation (eq. 12 on (u, y)) with the weights ``UNIT``: the tests of its
    predictor, QP and bounds. ``kwargs``: DDMPC's data arguments and settings' fields."""
    data = {k: kwargs.pop(k) for k in ("y_data", "n_ini", "horizon") if k in kwargs}
    return DDMPC(*args, **data, settings=_settings(True, **kwargs))


def _paper_from(G: np.ndarray, *args, **kwargs) -> DDMPC:
    return DDMPC.from_predictor(G, *args, settings=_settings(True, **kwargs))


def _data(system: LTI, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, system.m))
    y, _ = system.simulate(u, rng.standard_normal(system.h))
    return u, y


def _window(system: LTI, n_ini: int, horizon: int, seed: int):
    """A fresh trajectory: (u_ini, y_ini, u_future, y_future)."""
    u, y = _data(system, n_ini + horizon, seed)
    return u[:n_ini], y[:n_ini], u[n_ini:], y[n_ini:]


@pytest.mark.parametrize(
    ("h", "m", "c", "direct", "n_ini", "horizon"),
    [(4, 2, 2, False, 4, 5), (6, 3, 2, True, 6, 4), (5, 2, 3, False, 3, 6), (3, 1, 1, True, 3, 8)],
)
@pytest.mark.parametrize("paper", [True, False])
def test_predict_matches_true_response(h, m, c, direct, n_ini, horizon, paper) -> None:
    """Both forms are exact on noise-free LTI data: dy is an LTI output too, of the state and,
    with a direct feed-through, the last input (m more states: one more past sample here)."""
    system = random_lti(h, m, c, seed=h * 10 + m, direct=direct)
    n_ini += int(direct and not paper and n_ini * c < h + m)
    n = 3 * min_samples(m, n_ini + horizon, h)
    mpc = DDMPC(*_data(system, n, 0), n_ini, horizon, settings=_form(paper, n_states=h))
    assert mpc.n_past == (n_ini if paper else n_ini + 1)
    for seed in range(3):
        u_ini, y_ini, u_f, y_f = _window(system, mpc.n_past, horizon, 100 + seed)
        y_pred = mpc.predict(u_ini, y_ini, u_f)
        assert y_pred.shape == (horizon, c)
        assert np.linalg.norm(y_pred - y_f) <= 1e-8 * np.linalg.norm(y_f)


def test_pooled_segments_never_mix_experiments() -> None:
    """Two experiments whose states jump between them: a window across the seam would be no
    trajectory, so exact prediction shows the per-segment Hankel matrices were concatenated."""
    system = random_lti(4, 2, 2, seed=7)
    n_ini, horizon = 4, 4
    segments = [_data(system, 60, s) for s in (1, 2, 3)]
    mpc = _paper(segments, n_ini=n_ini, horizon=horizon)
    u_ini, y_ini, u_f, y_f = _window(system, n_ini, horizon, 9)
    assert np.linalg.norm(mpc.predict(u_ini, y_ini, u_f) - y_f) <= 1e-8 * np.linalg.norm(y_f)
    as_lists = _paper(
        [s[0] for s in segments], [s[1] for s in segments], n_ini=n_ini, horizon=horizon
    )
    np.testing.assert_allclose(as_lists.G, mpc.G)
    with pytest.raises(ValueError, match="3 input segments but 2 output segments"):
        _paper([s[0] for s in segments], [s[1] for s in segments[:2]], n_ini=4, horizon=4)
    # The same samples glued into one record give windows across the seams: worse predictor.
    glued = _paper(
        np.vstack([s[0] for s in segments]),
        np.vstack([s[1] for s in segments]),
        n_ini=n_ini,
        horizon=horizon,
    )
    assert np.linalg.norm(glued.predict(u_ini, y_ini, u_f) - y_f) > 1e-6 * np.linalg.norm(y_f)


def test_regularization_options() -> None:
    system = random_lti(4, 2, 2, seed=3)
    data = _data(system, 400, 0)
    n_ini, horizon = 4, 4
    exact = _paper(*data, n_ini=n_ini, horizon=horizon)
    # Noise-free data have rank m L + h = 20: truncating there changes nothing.
    rank = _paper(*data, n_ini=n_ini, horizon=horizon, regularization=("rank", 2 * 8 + 4))
    np.testing.assert_allclose(rank.G, exact.G, rtol=1e-7, atol=1e-9 * np.abs(exact.G).max())
    norms = [
        np.linalg.norm(_paper(*data, n_ini=n_ini, horizon=horizon, regularization=("ridge", lam)).G)
        for lam in (1e-6, 1e-2, 1.0)
    ]
    assert norms[0] > norms[1] > norms[2]
    with pytest.raises(ValueError, match="integer 1 <= k <= 24"):
        _paper(*data, n_ini=n_ini, horizon=horizon, regularization=("rank", 100))
    with pytest.raises(ValueError, match=r"regularization \(.ridge., lam\) must be > 0, got 0.0"):
        _paper(*data, n_ini=n_ini, horizon=horizon, regularization=("ridge", 0.0))
    with pytest.raises(ValueError, match="must be None"):
        _paper(*data, n_ini=n_ini, horizon=horizon, regularization=("lasso", 1.0))


def _eq14_least_squares(mpc: DDMPC, u_ini, y_ini, y_tar, u_tar, y_ter) -> tuple[np.ndarray, float]:
    """Unconstrained minimizer of eq. (14), written term by term as one least-squares problem."""
    l, m, c = mpc.horizon, mpc.m, mpc.c
    w = np.r_[u_ini.ravel(), y_ini.ravel()]
    y_free, G2 = mpc.G[:, : w.size] @ w, mpc.G[:, w.size :]
    rows, rhs = [], []

    def add(weight: np.ndarray, A: np.ndarray, b: np.ndarray) -> None:  # ||A u - b||_W^2
        root = np.linalg.cholesky(weight + 1e-300 * np.eye(len(weight))).T
        rows.append(root @ A)
        rhs.append(root @ b)

    Ym = [G2[k * c : (k + 1) * c] for k in range(l)]  # y_k = y_free_k + Ym[k] u
    Um = [np.eye(l * m)[k * m : (k + 1) * m] for k in range(l)]
    yf = y_free.reshape(l, c)
    for k in range(l):
        add(mpc.Q, Ym[k], y_tar[k] - yf[k])
        add(mpc.R, Um[k], u_tar[k])
        prev_y = (Ym[k - 1], yf[k - 1]) if k else (np.zeros((c, l * m)), y_ini[-1])
        add(mpc.P, Ym[k] - prev_y[0], prev_y[1] - yf[k])
        prev_u = (Um[k - 1], np.zeros(m)) if k else (np.zeros((m, l * m)), u_ini[-1])
        add(mpc.F, Um[k] - prev_u[0], prev_u[1])
    add(mpc.S, Ym[-1], y_ter - yf[-1])
    A, b = np.vstack(rows), np.concatenate(rhs)
    u = np.linalg.lstsq(A, b, rcond=None)[0]
    return u.reshape(l, m), float(np.sum((A @ u - b) ** 2))


def test_unconstrained_optimum_matches_closed_form() -> None:
    system = random_lti(5, 3, 2, seed=11, direct=True)
    n_ini, horizon = 5, 4
    rng = np.random.default_rng(5)
    A = rng.standard_normal((3, 3))
    mpc = _paper(
        *_data(system, 300, 0),
        n_ini=n_ini,
        horizon=horizon,
        Q=[10.0, 3.0],
        R=A @ A.T + np.eye(3),
        S=2.0,
        F=[0.5, 1.0, 2.0],
        P=0.3,
        osqp=TIGHT,
    )
    u_ini, y_ini, _, _ = _window(system, n_ini, horizon, 1)
    y_tar = rng.standard_normal((horizon, 2))
    u_tar = rng.standard_normal((horizon, 3))
    y_ter = rng.standard_normal(2)
    res = mpc.solve(u_ini, y_ini, y_tar, u_ref=u_tar, y_terminal=y_ter)
    u_star, cost_star = _eq14_least_squares(mpc, u_ini, y_ini, y_tar, u_tar, y_ter)
    assert res.status == "solved"
    np.testing.assert_allclose(res.u, u_star, rtol=1e-6, atol=1e-8 * np.abs(u_star).max())
    np.testing.assert_allclose(res.cost, cost_star, rtol=1e-8)
    np.testing.assert_allclose(res.y, mpc.predict(u_ini, y_ini, res.u), rtol=1e-12)
    assert not res.slack_active


def test_held_references_equal_repeated_rows() -> None:
    system = random_lti(3, 2, 2, seed=2)
    mpc = _paper(*_data(system, 200, 0), n_ini=3, horizon=4, osqp=TIGHT)
    u_ini, y_ini, _, _ = _window(system, 3, 4, 1)
    a = mpc.solve(u_ini, y_ini, np.array([0.3, -0.2]), u_ref=np.array([0.1, 0.0]))
    b = mpc.solve(
        u_ini,
        y_ini,
        np.tile([0.3, -0.2], (4, 1)),
        u_ref=np.tile([0.1, 0.0], (4, 1)),
        y_terminal=np.array([0.3, -0.2]),
    )
    np.testing.assert_allclose(a.u, b.u, rtol=1e-7, atol=1e-9)


_SYS = random_lti(4, 2, 2, seed=21)
_BASE = _paper(*_data(_SYS, 300, 0), n_ini=4, horizon=5, weights=UNIT)


@settings(max_examples=30, deadline=None)
@given(
    u_lim=st.tuples(st.floats(-2.0, 0.5), st.floats(0.05, 2.0)),
    y_half=st.floats(0.2, 5.0),
    dy_half=st.floats(0.05, 2.0),
    target=st.tuples(st.floats(-10, 10), st.floats(-10, 10)),
    seed=st.integers(0, 1000),
)
def test_constraints_hold(u_lim, y_half, dy_half, target, seed) -> None:
    u_min, u_max = u_lim[0], u_lim[0] + u_lim[1]
    mpc = _paper_from(
        _BASE.G,
        2,
        2,
        4,
        5,
        u_min=u_min,
        u_max=u_max,
        y_min=-y_half,
        y_max=y_half,
        dy_min=-dy_half,
        dy_max=dy_half,
    )
    u_ini, y_ini, _, _ = _window(_SYS, 4, 5, seed)
    res = mpc.solve(u_ini, y_ini, np.array(target))
    assert res.ok
    assert np.all(np.isfinite(res.u)) and np.all(np.isfinite(res.y))
    assert np.all(res.u >= u_min) and np.all(res.u <= u_max)
    # Soft bounds: either they hold (to the solver tolerance) or the result says a slack is on.
    dy = np.diff(np.vstack([y_ini[-1], res.y]), axis=0)
    violation = max(np.abs(res.y).max() - y_half, np.abs(dy).max() - dy_half)
    assert violation <= 1e-3 or res.slack_active


@pytest.mark.parametrize(("Q", "R"), [(10.0, 0.01), (1e4 * (180 / np.pi) ** 2, 70.0)])
def test_soft_bound_gives_by_the_documented_fraction(Q: float, R: float) -> None:
    # Start at rest at y = 0, ask for y = 3 beyond y_max = 1: the output stops at the bound
    # up to about Q / slack_weight (1e-3 by default) of the distance d = 2 beyond it. The
    # second case is the paper's weights in SI units (outputs in rad).
    system = integrating_lti(5, 3, 2, seed=4)
    data = _data(system, 400, 0)
    opts = {
        "n_ini": 5,
        "horizon": 6,
        "Q": Q,
        "R": R,
        "F": 0.0,
        "P": 0.0,
        "u_min": -5,
        "u_max": 5,
        "y_max": 1.0,
        "osqp": FINE,
    }
    excess = []
    for factor in (1e3, 1e4):
        mpc = _paper(*data, slack_weight=factor * Q, **opts)
        res = mpc.solve(np.zeros((5, 3)), np.zeros((5, 2)), np.array([3.0, 3.0]))
        assert res.ok
        excess.append(res.y.max() - 1.0)
        assert 0.0 < excess[-1] <= 2.0 * 2.0 / factor  # d = 2, within a factor 2
        assert res.slack_max == pytest.approx(excess[-1], rel=1e-3, abs=1e-6)
        assert res.slack_active == (res.slack_max > mpc.slack_tol)
    assert excess[1] < 0.2 * excess[0]  # ten times the weight, about a tenth the give


def test_unmeetable_output_bound_reports_active_slack() -> None:
    mpc = _paper_from(_BASE.G, 2, 2, 4, 5, u_min=-0.01, u_max=0.01, y_min=-0.1, y_max=0.1)
    u_ini, y_ini, _, _ = _window(_SYS, 4, 5, 3)
    res = mpc.solve(u_ini, 5.0 + y_ini, np.zeros(2))  # far outside the box, tiny inputs
    assert res.ok and res.slack_active and res.slack_max > 1.0
    assert np.all(np.abs(res.u) <= 0.01)


def _closed_loop(system: LTI, mpc: DDMPC, y_ref: np.ndarray, steps: int, u_ref=None, y_offset=0.0):
    """Run ``mpc`` on ``system`` whose measurements carry the constant ``y_offset``."""
    n_past = mpc.n_past
    rng = np.random.default_rng(0)
    x = rng.standard_normal(system.h) * 0.1
    u_hist = np.zeros((n_past, system.m))
    y_hist = np.zeros((n_past, system.c))
    for k in range(n_past):  # measure before the controller starts
        y_hist[k] = system.C @ x + y_offset
        x = system.A @ x
    results: list[MPCResult] = []
    for _ in range(steps):
        res = mpc.solve(u_hist, y_hist, y_ref, u_ref=u_ref)
        results.append(res)
        u = res.command
        y = system.C @ x + system.D @ u + y_offset
        x = system.A @ x + system.B @ u
        u_hist = np.vstack([u_hist[1:], u])
        y_hist = np.vstack([y_hist[1:], y])
    return y_hist[-1], results


@pytest.mark.parametrize("paper", [True, False])
def test_closed_loop_integrating_plant_zero_steady_state_error(paper: bool) -> None:
    system = integrating_lti(5, 2, 2, seed=0)
    settings = _settings(paper, MPCWeights(**TERMS), u_min=-2.0, u_max=2.0, osqp=FINE)
    mpc = DDMPC(*_data(system, 400, 1), n_ini=5, horizon=6, settings=settings)
    y_ref = np.array([1.5, -0.7])
    y_end, results = _closed_loop(system, mpc, y_ref, 150)
    assert all(r.ok for r in results)
    assert np.all(np.abs(np.array([r.command for r in results])) <= 2.0)
    np.testing.assert_allclose(y_end, y_ref, atol=1e-6)


@pytest.mark.parametrize("paper", [True, False])
def test_closed_loop_stable_plant_with_input_reference(paper: bool) -> None:
    # Seed 13 is minimum phase (transmission zeros 0.55, 0.79); with non-minimum-phase zeros a
    # six-step horizon without terminal ingredients can destabilize the loop (seed 12 does).
    system = random_lti(4, 2, 2, seed=13)
    y_ref = np.array([0.5, -0.3])
    u_ss = np.linalg.solve(system.dc_gain(), y_ref)  # what an inverse model supplies
    settings = _settings(paper, MPCWeights(**TERMS), osqp=FINE)
    mpc = DDMPC(*_data(system, 300, 2), n_ini=4, horizon=6, settings=settings)
    y_end, _ = _closed_loop(system, mpc, y_ref, 150, u_ref=u_ss)
    np.testing.assert_allclose(y_end, y_ref, atol=1e-6)


def test_solver_failure_gives_safe_command() -> None:
    mpc = _paper_from(
        _BASE.G,
        2,
        2,
        4,
        5,
        u_min=[0.2, -1.0],
        u_max=[1.0, 1.0],
        y_min=-0.1,
        y_max=0.1,
        osqp={"max_iter": 1},
    )
    u_ini, y_ini, _, _ = _window(_SYS, 4, 5, 3)
    res = mpc.solve(u_ini, y_ini, np.array([3.0, 3.0]))
    assert not res.ok and res.status == "maximum iterations reached"
    np.testing.assert_array_equal(res.u, np.tile([0.2, 0.0], (5, 1)))  # zero clipped to box
    assert np.all(np.isfinite(res.y)) and np.isfinite(res.cost)


def test_non_exciting_data_rejected() -> None:
    t = np.arange(300)
    u = np.c_[np.sin(0.2 * t), np.cos(0.5 * t)]
    y, _ = random_lti(3, 2, 2, seed=1).simulate(u)
    with pytest.raises(ValueError, match=r"not persistently exciting of order L=6.*short by 8"):
        _paper(u, y, n_ini=2, horizon=4)
    rng = np.random.default_rng(0)
    u = rng.standard_normal((22, 2))
    y, _ = random_lti(3, 2, 2, seed=1).simulate(u)
    with pytest.raises(ValueError, match=r"order L=9.*short by 4"):  # 6 + 3 states
        _paper(u, y, n_ini=2, horizon=4, n_states=3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"y_data": np.zeros((99, 2))}, "u has 100 samples but y has 99"),
        ({"y_data": np.full((100, 2), np.nan)}, "NaN or inf"),
        ({"n_ini": 0}, "positive integers"),
        ({"Q": np.ones(3)}, r"weight Q as a vector must have 2 entries"),
        ({"R": -np.eye(2)}, "weight R must be positive semidefinite"),
        ({"F": np.array([[1.0, 2.0], [0.0, 1.0]])}, "weight F must be symmetric"),
        ({"u_min": 1.0, "u_max": 0.0}, r"DDMPCSettings.u_min > u_max at channel 0: 1.0 > 0.0"),
        ({"u_min": [0.0, 2.0], "u_max": 1.0}, r"u_min > u_max at channel 1: 2.0 > 1.0"),
        ({"y_max": np.ones(3)}, r"y_max must be a scalar or \[2\]"),
    ],
)
def test_constructor_rejects_bad_input(kwargs, match) -> None:
    u = np.random.default_rng(0).standard_normal((100, 2))
    args = {
        "y_data": np.random.default_rng(1).standard_normal((100, 2)),
        "n_ini": 2,
        "horizon": 3,
    } | kwargs
    with pytest.raises(ValueError, match=match):
        _paper(u, **args)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (
            lambda m: m.solve(np.zeros((3, 2)), np.zeros((4, 2)), np.zeros(2)),
            r"u_past must be shaped \[T >= 4, 2\], got \(3, 2\)",
        ),
        (
            lambda m: m.solve(np.zeros((4, 2)), np.zeros((4, 2)), np.zeros(3)),
            r"y_ref must be shaped \[2\] or \[5, 2\]",
        ),
        (
            lambda m: m.solve(np.zeros((4, 2)), np.full((4, 2), np.nan), np.zeros(2)),
            "y_past contains NaN",
        ),
        (
            lambda m: m.solve(np.zeros((4, 2)), np.zeros((4, 2)), np.zeros(2), u_ref=np.ones(5)),
            r"u_ref must be shaped \[2\] or \[5, 2\]",
        ),
        (
            lambda m: m.predict(np.zeros((4, 2)), np.zeros((4, 2)), np.zeros((4, 2))),
            r"u_future must be shaped \[5, 2\]",
        ),
    ],
)
def test_online_calls_reject_bad_input(call, match) -> None:
    with pytest.raises(ValueError, match=match):
        call(_BASE)


def test_from_predictor_checks_shape() -> None:
    with pytest.raises(ValueError, match=r"G must be \[10, 26\]"):
        _paper_from(np.zeros((10, 17)), 2, 2, 4, 5)


def _leaky(system: LTI, leak: float) -> LTI:
    """``system`` (from :func:`integrating_lti`) with its integrators leaking: y' = leak y + ..
    (what a linear fit makes of data whose level pulls the output back, like payload sag)."""
    A = system.A.copy()
    c = system.c
    A[-c:, -c:] *= leak
    return LTI(A, system.B, system.C, system.D)


def _rest_fixed_point(mpc: DDMPC, y_ref: np.ndarray) -> np.ndarray:
    """The output y at which ``mpc`` at rest (past inputs 0, past outputs all y) commands
    u_1 = 0: where an integrating plant stops. Near it no bound is active and u_1 is affine
    in y, so Newton's method with finite differences lands on it."""
    c, n = mpc.c, mpc.n_past

    def u1(y):
        return mpc.solve(np.zeros((n, mpc.m)), np.tile(y, (n, 1)), y_ref).command

    y = np.array(y_ref, dtype=float)
    for _ in range(4):
        base = u1(y)
        K = np.column_stack([(u1(y + 1e-3 * e) - base) / 1e-3 for e in np.eye(c)])
        y = y - np.linalg.lstsq(K, base, rcond=None)[0]
    return y


def test_velocity_form_is_offset_free_where_the_paper_form_is_not() -> None:
    """Data from a plant whose integrators leak (3 % per step); run on the true integrating
    plant with 30 % more input gain and a constant output offset. The paper's eq. (12)
    predicts a drift at rest that never comes, so the arm stops where its command is zero:
    the fixed point of its control law, off the reference. The velocity form predicts no
    motion at rest from any data, so it stops only at the reference."""
    true = integrating_lti(5, 2, 2, seed=0)
    data = _data(_leaky(true, 0.97), 400, 1)
    plant = LTI(true.A, 1.3 * true.B, true.C, true.D)
    y_ref, offset = np.array([1.5, -0.7]), np.array([0.2, 0.1])
    opts = {"weights": MPCWeights(**TERMS), "u_min": -2.0, "u_max": 2.0, "osqp": FINE}
    paper = DDMPC(*data, 5, 6, settings=DDMPCSettings(eq12=True, **opts))
    y_paper, _ = _closed_loop(plant, paper, y_ref, 300, y_offset=offset)
    expected = _rest_fixed_point(paper, y_ref)
    np.testing.assert_allclose(y_paper, expected, atol=1e-5)
    assert np.abs(expected - y_ref).max() > 0.05  # a real offset, known beforehand
    velocity = DDMPC(*data, 5, 6, settings=DDMPCSettings(**opts))
    y_velocity, results = _closed_loop(plant, velocity, y_ref, 600, y_offset=offset)
    assert all(r.ok for r in results)
    np.testing.assert_allclose(y_velocity, y_ref, atol=1e-6)
    np.testing.assert_allclose(_rest_fixed_point(velocity, y_ref), y_ref, atol=1e-6)


def test_velocity_predictor_at_rest_holds_the_last_output() -> None:
    """With u_ini = 0 and the outputs still, the velocity form predicts exactly y_0 (whatever
    the data); the paper form on the same data does not."""
    system = random_lti(4, 2, 2, seed=5)
    u, y = _data(system, 300, 0)
    y = y + 0.05 * np.random.default_rng(1).standard_normal(y.shape)  # noisy, no exact fit
    velocity = DDMPC(u, y, n_ini=3, horizon=5, settings=DDMPCSettings())
    y0 = np.array([0.4, -1.2])
    rest = velocity.predict(np.zeros((4, 2)), np.tile(y0, (4, 1)), np.zeros((5, 2)))
    np.testing.assert_allclose(rest, np.tile(y0, (5, 1)), rtol=0, atol=1e-12)
    paper = DDMPC(u, y, n_ini=3, horizon=5)
    drift = paper.predict(np.zeros((3, 2)), np.tile(y0, (3, 1)), np.zeros((5, 2))) - y0
    assert np.abs(drift).max() > 1e-2
    # round trip of the model-data predictor
    again = DDMPC.from_predictor(velocity.G, 2, 2, 3, 5, settings=DDMPCSettings())
    np.testing.assert_allclose(
        again.predict(u[:4], y[:4], u[4:9]), velocity.predict(u[:4], y[:4], u[4:9])
    )


def test_weights_paper_in_si_and_validated() -> None:
    w = MPCWeights.paper()
    deg2 = (180 / np.pi) ** 2
    assert (w.Q, w.R, w.S, w.F, w.P) == pytest.approx(
        (1e4 * deg2, 70.0, 0.01 * deg2, 0.01, 0.1 * deg2)
    )
    mats = MPCWeights.from_degrees(Q=[1.0, 2.0], R=3.0, S=0.0, F=0.0, P=0.0).matrices(3, 2)
    np.testing.assert_allclose(mats["Q"], np.diag([deg2, 2 * deg2]))
    np.testing.assert_allclose(mats["R"], 3 * np.eye(3))
    assert w.replace(R=1.0).R == 1.0 and w.R == 70.0  # frozen: replace makes a copy
    with pytest.raises(ValueError, match="weight R must be positive semidefinite"):
        MPCWeights(Q=1.0, R=-1.0, S=0.0, F=0.0, P=0.0)
    with pytest.raises(ValueError, match="weight P must be symmetric"):
        MPCWeights(Q=1.0, R=1.0, S=0.0, F=0.0, P=[[1.0, 2.0], [0.0, 1.0]])
    with pytest.raises(ValueError, match="weight Q as a vector must have 2 entries"):
        MPCWeights(Q=[1.0, 2.0, 3.0], R=1.0, S=0.0, F=0.0, P=0.0).matrices(3, 2)
    with pytest.raises(ValueError, match=r"unknown weight\(s\) \['T'\]"):
        w.replace(T=1.0)
    # The paper preset (eq. 12) has the paper's numbers in SI, the default (the velocity form)
    # the same with R a fifth.
    fast = MPCWeights.velocity_form()
    assert (fast.Q, fast.R, fast.S, fast.F, fast.P) == pytest.approx((w.Q, w.R / 5, w.S, w.F, w.P))
    system = integrating_lti(4, 2, 2, seed=1)
    data = _data(system, 200, 0)
    for paper, R in ((True, 70.0), (False, 14.0)):
        mpc = DDMPC(*data, n_ini=2, horizon=3, settings=_form(paper))
        np.testing.assert_allclose(mpc.Q, 1e4 * deg2 * np.eye(2))
        np.testing.assert_allclose(mpc.R, R * np.eye(2))
    explicit = DDMPC(*data, 2, 3, settings=DDMPCSettings(weights=MPCWeights.paper()))
    np.testing.assert_allclose(explicit.R, 70.0 * np.eye(2))
