"""Quintic references: boundary conditions, shape, monotonicity, derivatives, via points."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.trajectory import quintic, quintic_via

finite = st.floats(-10.0, 10.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    q0=st.lists(finite, min_size=1, max_size=6),
    shift=st.lists(finite, min_size=6, max_size=6),
    steps=st.integers(1, 300),
    dt=st.sampled_from([0.001, 0.01, 0.02, 0.05]),
)
def test_boundary_conditions_and_shapes(q0, shift, steps, dt) -> None:
    a = np.array(q0)
    b = a + np.array(shift[: len(a)])
    T = steps * dt
    t, q, qd, qdd = quintic(a, b, T, dt, derivatives=True)
    assert t.shape == (steps + 1,) and q.shape == qd.shape == qdd.shape == (steps + 1, len(a))
    np.testing.assert_allclose(np.diff(t), dt, rtol=1e-9)
    assert t[0] == 0.0 and t[-1] == pytest.approx(T)
    np.testing.assert_array_equal(q[0], a)
    np.testing.assert_array_equal(q[-1], b)
    np.testing.assert_array_equal(qd[[0, -1]], 0.0)
    np.testing.assert_allclose(qdd[[0, -1]], 0.0, atol=1e-12 * (1 + np.abs(b - a).max()) / T**2)
    # Monotone per joint and never beyond the end points.
    steps_q = np.diff(q, axis=0) * np.sign(b - a)
    assert np.all(steps_q >= -1e-12 * (1 + np.abs(b - a).max()))
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)


def test_scalar_move_is_strictly_monotone_with_known_peak_speed() -> None:
    _, q, qd, qdd = quintic(0.2, -0.5, 2.0, 0.01, derivatives=True)
    assert q.shape == (201, 1)
    assert np.all(np.diff(q[:, 0]) < 0)
    # Peak speed 15/8 * |delta| / T at the middle, peak acceleration 10/sqrt(3) |delta| / T^2.
    assert qd[100, 0] == pytest.approx(-15 / 8 * 0.7 / 2.0)
    assert np.abs(qdd).max() == pytest.approx(10 / np.sqrt(3) * 0.7 / 4.0, rel=1e-3)
    assert q[100, 0] == pytest.approx(-0.15)  # half way at half time (symmetry)


def test_derivatives_are_consistent_with_positions() -> None:
    dt = 1e-3
    _, q, qd, qdd = quintic([0.0, 1.0], [1.0, -2.0], 1.5, dt, derivatives=True)
    np.testing.assert_allclose(np.gradient(q, dt, axis=0)[1:-1], qd[1:-1], atol=1e-5)
    np.testing.assert_allclose(np.gradient(qd, dt, axis=0)[1:-1], qdd[1:-1], atol=1e-4)


def test_default_return_is_time_and_position() -> None:
    out = quintic(0.0, 1.0, 0.1, 0.02)
    assert len(out) == 2 and out[1].shape == (6, 1)


def test_via_points_pass_through_each_point_at_rest() -> None:
    pts = np.array([[0.0, 0.0], [0.3, -0.1], [0.3, 0.4], [-0.2, 0.0]])
    dt, seg = 0.02, 1.0
    t, q, qd, qdd = quintic_via(pts, seg, dt, derivatives=True)
    n = 50
    assert t.shape == (3 * n + 1,) and q.shape == (3 * n + 1, 2)
    np.testing.assert_allclose(np.diff(t), dt)
    for k, p in enumerate(pts):
        np.testing.assert_array_equal(q[k * n], p)
        np.testing.assert_array_equal(qd[k * n], 0.0)
        np.testing.assert_allclose(qdd[k * n], 0.0, atol=1e-12)
    np.testing.assert_array_equal(quintic_via(pts, seg, dt)[1], q)
    # The channel that does not move between points 1 and 2 stays put.
    np.testing.assert_array_equal(q[n : 2 * n + 1, 0], 0.3)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((0.0, 1.0, 0.03, 0.02), "not a whole number of steps"),
        ((0.0, 1.0, 0.0, 0.02), "must be positive"),
        ((0.0, 1.0, 1.0, -0.02), "must be positive"),
        (([0.0, 1.0], [1.0], 1.0, 0.02), "equal-length vectors"),
        ((np.nan, 1.0, 1.0, 0.02), "NaN"),
    ],
)
def test_quintic_rejects_bad_input(args, match) -> None:
    with pytest.raises(ValueError, match=match):
        quintic(*args)


def test_via_rejects_single_point() -> None:
    with pytest.raises(ValueError, match=r"points must be shaped \[P >= 2, c\]"):
        quintic_via(np.zeros((1, 2)), 1.0, 0.02)
