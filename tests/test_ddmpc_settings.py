"""DDMPCSettings: the presets, what each field accepts, and the errors that name the field and
the value."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from lti import random_lti

from controllers.ddmpc import DDMPC, DDMPCSettings
from controllers.weights import MPCWeights

DEG2 = (180 / np.pi) ** 2


def _data(n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    system = random_lti(3, 2, 2, seed=4)
    rng = np.random.default_rng(0)
    u = rng.standard_normal((n, 2))
    y, _ = system.simulate(u)
    return u, y


def test_paper_preset_is_a_bare_ddmpcs_default_and_settings_default_to_the_velocity_form():
    paper, default = DDMPCSettings.paper(), DDMPCSettings()
    assert paper.eq12 and not default.eq12
    assert paper.weights.as_dict() == pytest.approx(
        {"Q": 1e4 * DEG2, "R": 70.0, "S": 0.01 * DEG2, "F": 0.01, "P": 0.1 * DEG2}
    )
    assert default.weights.as_dict() == pytest.approx(paper.weights.as_dict() | {"R": 14.0})
    u, y = _data()
    on_paper = DDMPC(u, y, 2, 3, settings=paper)
    on_default = DDMPC(u, y, 2, 3, settings=default)
    assert (on_paper.n_past, on_default.n_past) == (2, 3)  # eq. 12: n_ini; velocity: n_ini + 1
    np.testing.assert_allclose(on_paper.R, 70.0 * np.eye(2))
    np.testing.assert_allclose(on_default.R, 14.0 * np.eye(2))
    assert on_paper.settings is paper
    # A DDMPC built without settings is the paper's: eq. 12 with its weights.
    bare = DDMPC(u, y, 2, 3)
    assert bare.n_past == 2 and bare.settings.eq12
    np.testing.assert_allclose(bare.R, 70.0 * np.eye(2))
    # The preset's changes go on top of it.
    boxed = DDMPCSettings.paper(u_max=2.0, slack_tol=1e-3)
    assert boxed.eq12 and boxed.u_max == 2.0 and boxed.slack_tol == 1e-3
    assert boxed.weights.R == 70.0


def test_settings_reach_the_controller():
    u, y = _data()
    s = DDMPCSettings(
        weights=MPCWeights(Q=[1.0, 2.0], R=0.5, S=0.0, F=0.0, P=0.0),
        y_min=-0.5,
        y_max=[0.5, 0.25],
        dy_max=0.1,
        slack_weight=5e3,
        slack_tol=1e-3,
    ).box([1.0, 3.0])
    mpc = DDMPC(u, y, 2, 3, settings=s)
    np.testing.assert_array_equal(mpc.u_min, [-1.0, -3.0])
    np.testing.assert_array_equal(mpc.u_max, [1.0, 3.0])
    np.testing.assert_array_equal(mpc.y_max, [0.5, 0.25])
    np.testing.assert_array_equal(mpc.dy_min, [-np.inf, -np.inf])
    np.testing.assert_allclose(mpc.Q, np.diag([1.0, 2.0]))
    assert mpc.slack_tol == 1e-3
    # 1 iteration is too few for the soft bounds: the OSQP setting is applied.
    capped = DDMPC(u, y, 2, 3, settings=s.replace(osqp={"max_iter": 1}))
    res = capped.solve(u[:3], y[:3], np.array([2.0, -2.0]))
    assert res.status == "maximum iterations reached" and res.iterations == 1


def test_keyword_weights_and_bounds_go_over_the_settings():
    """``DDMPC(u, y, n_ini, horizon, Q=.., R=.., u_min=.., ...)`` is the DDMPC on its settings
    with those terms and bounds replaced; its windows are ``n_ini`` long and an LTI system's
    prediction is exact."""
    u, y = _data(300)
    kw = {"Q": [1.0, 2.0], "R": 0.5, "S": 0.1, "F": 0.01, "P": 0.0}
    box = {"u_min": -1.0, "u_max": [1.0, 3.0], "y_min": -0.5, "y_max": 0.5, "dy_max": 0.1}
    by_keyword = DDMPC(u, y, n_ini=2, horizon=6, **kw, **box)
    explicit = DDMPC(u, y, 2, 6, settings=DDMPCSettings.paper(weights=MPCWeights(**kw), **box))
    for name in ("Q", "R", "S", "F", "P", "u_min", "u_max", "y_max", "dy_min", "dy_max"):
        np.testing.assert_array_equal(getattr(by_keyword, name), getattr(explicit, name))
    assert by_keyword.n_past == 2
    np.testing.assert_allclose(by_keyword.predict(u[:2], y[:2], u[2:8]), y[2:8], atol=1e-8)
    plan_kw = by_keyword.solve(u[-2:], y[-2:], np.array([0.3, -0.2]))
    plan = explicit.solve(u[-2:], y[-2:], np.array([0.3, -0.2]))
    np.testing.assert_array_equal(plan_kw.u, plan.u)
    assert np.all(plan_kw.u <= [1.0, 3.0]) and np.all(plan_kw.u >= -1.0)
    # Over given settings, only the named terms change.
    velocity = DDMPC(u, y, 2, 6, settings=DDMPCSettings(), R=7.0)
    np.testing.assert_allclose(velocity.R, 7.0 * np.eye(2))
    np.testing.assert_allclose(velocity.Q, DDMPCSettings().weights.Q * np.eye(2))
    assert velocity.n_past == 3
    with pytest.raises(TypeError, match=r"unknown DDMPC keyword\(s\) \['lam'\]"):
        DDMPC(u, y, 2, 6, lam=1.0)
    with pytest.raises(ValueError, match=r"DDMPCSettings\.u_min > u_max"):
        DDMPC(u, y, 2, 6, u_min=1.0, u_max=-1.0)


def test_a_setting_is_frozen_and_its_arrays_read_only():
    s = DDMPCSettings(u_max=[1.0, 2.0], osqp={"eps_abs": 1e-6})
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.u_max = 3.0
    with pytest.raises(ValueError, match="read-only"):
        s.u_max[0] = 5.0
    with pytest.raises(TypeError):
        s.osqp["eps_abs"] = 1.0


def test_unknown_settings_are_named():
    with pytest.raises(ValueError, match=r"unknown DDMPC setting\(s\) \['horizon', 'paper'\]"):
        DDMPCSettings().replace(horizon=6, paper=True)
    with pytest.raises(TypeError, match="'Q'"):
        DDMPCSettings(Q=1.0)
    u, y = _data()
    with pytest.raises(ValueError, match=r"Unrecognized settings.*'tolerance'"):
        DDMPC(u, y, 2, 3, settings=DDMPCSettings(osqp={"tolerance": 1e-3}))
    with pytest.raises(TypeError, match="settings must be a DDMPCSettings, got dict"):
        DDMPC(u, y, 2, 3, settings={"u_max": 1.0})


@pytest.mark.parametrize(
    ("fields", "error", "match"),
    [
        ({"eq12": "yes"}, TypeError, r"DDMPCSettings.eq12 must be a bool, got 'yes'"),
        ({"weights": {"Q": 1.0}}, TypeError, r"DDMPCSettings.weights must be an MPCWeights"),
        ({"u_max": "fast"}, TypeError, r"DDMPCSettings.u_max must be None, a number .* 'fast'"),
        ({"y_min": [[0.0]]}, ValueError, r"DDMPCSettings.y_min must be a scalar or a vector"),
        ({"dy_max": [0.1, np.nan]}, ValueError, r"DDMPCSettings.dy_max contains NaN"),
        ({"y_min": [0, 0, 0], "y_max": [1, 1]}, ValueError, r"y_min \(3,\) and y_max \(2,\)"),
        ({"regularization": "rank"}, ValueError, r"regularization must be None.* got 'rank'"),
        ({"regularization": ("lasso", 1.0)}, ValueError, r"got 'lasso'"),
        (
            {"regularization": ("rank", 2.5)},
            TypeError,
            r"\('rank', k\) must be an integer, got 2.5",
        ),
        ({"n_states": 1.0}, TypeError, r"DDMPCSettings.n_states must be an integer, got 1.0"),
        ({"slack_weight": "big"}, TypeError, r"slack_weight must be a number, got 'big'"),
        ({"slack_tol": True}, TypeError, r"slack_tol must be a number, got True"),
        ({"osqp": [("eps_abs", 1e-3)]}, TypeError, r"DDMPCSettings.osqp must be a mapping"),
    ],
)
def test_wrong_values_name_the_field_and_the_value(fields, error, match):
    with pytest.raises(error, match=match):
        DDMPCSettings(**fields)


@settings(max_examples=40, deadline=None)
@given(
    field=st.sampled_from(["slack_weight", "slack_tol", "ridge", "rank", "n_states"]),
    value=st.one_of(st.floats(-1e6, -1e-12), st.integers(-1000, -1)),
)
def test_negative_numbers_are_rejected_with_the_field_and_value(field: str, value) -> None:
    if field in ("rank", "n_states"):
        value = int(value) if isinstance(value, int) else -1
    fields = {
        "ridge": {"regularization": ("ridge", value)},
        "rank": {"regularization": ("rank", value)},
    }.get(field, {field: value})
    with pytest.raises(ValueError, match=r"DDMPCSettings\..* must be >=? [01], got") as err:
        DDMPCSettings(**fields)
    assert repr(value) in str(err.value)


@settings(max_examples=30, deadline=None)
@given(
    term=st.sampled_from("QRSFP"),
    value=st.floats(-1e6, -1e-6),
    vector=st.booleans(),
)
def test_a_negative_weight_is_rejected_naming_the_term_and_value(term, value, vector) -> None:
    weight = [1.0, value] if vector else value
    with pytest.raises(ValueError, match=f"weight {term} must be positive semidefinite") as err:
        DDMPCSettings(weights=MPCWeights.velocity_form().replace(**{term: weight}))
    assert f"{value:.3g}" in str(err.value)


@settings(max_examples=30, deadline=None)
@given(
    lo=st.floats(-10, 10),
    width=st.floats(0, 10),
    name=st.sampled_from(["u", "y", "dy"]),
)
def test_bounds_in_order_are_kept_and_swapped_ones_rejected(lo, width, name) -> None:
    hi = lo + width
    s = DDMPCSettings(**{f"{name}_min": lo, f"{name}_max": hi})
    assert (getattr(s, f"{name}_min"), getattr(s, f"{name}_max")) == (lo, hi)
    if hi > lo:
        with pytest.raises(ValueError, match=f"DDMPCSettings.{name}_min > {name}_max"):
            DDMPCSettings(**{f"{name}_min": hi, f"{name}_max": lo})
