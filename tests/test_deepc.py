"""DeePC (K as decision variables) against DDMPC on an LTI system with noise-free data."""

from __future__ import annotations

import numpy as np
import pytest
from lti import integrating_lti

from controllers.ddmpc import DDMPC, DDMPCSettings
from controllers.deepc import DeePC
from controllers.weights import MPCWeights

TIGHT = {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iter": 100000}
WEIGHTS = {"Q": 10.0, "R": 0.5, "S": 1.0, "F": 0.1, "P": 0.1, "u_min": -1.5, "u_max": 1.5}
N_INI, HORIZON = 6, 5


@pytest.fixture(scope="module")
def pair():
    system = integrating_lti(6, 3, 2, seed=3)
    rng = np.random.default_rng(0)
    u = rng.standard_normal((300, 3))
    y, _ = system.simulate(u)
    u_run = rng.standard_normal((40, 3))
    y_run, _ = system.simulate(u_run)
    kw = {"n_ini": N_INI, "horizon": HORIZON} | WEIGHTS
    terms = {k: WEIGHTS[k] for k in "QRSFP"}
    box = {"u_min": WEIGHTS["u_min"], "u_max": WEIGHTS["u_max"]}
    settings = DDMPCSettings(eq12=True, weights=MPCWeights(**terms), osqp=TIGHT, **box)
    ddmpc = DDMPC(u, y, N_INI, HORIZON, settings=settings)  # DeePC is eq. (12)'s form
    deepc = DeePC(u, y, lam_k=1e-12, lam_sigma=1e7, osqp_settings=TIGHT, **kw)
    return ddmpc, deepc, u_run, y_run, rng


def test_first_input_matches_ddmpc(pair) -> None:
    ddmpc, deepc, u_run, y_run, rng = pair
    for k in range(4):
        end = len(u_run) - k
        u_ini, y_ini = u_run[end - N_INI : end], y_run[end - N_INI : end]
        y_ref = y_ini[-1] + 0.3 * rng.standard_normal(2)
        u_ref = 0.1 * rng.standard_normal(3)
        a = ddmpc.solve(u_ini, y_ini, y_ref, u_ref=u_ref)
        b = deepc.solve(u_ini, y_ini, y_ref, u_ref=u_ref)
        assert a.ok and b.ok
        np.testing.assert_allclose(b.u[0], a.u[0], atol=1e-4)
        np.testing.assert_allclose(b.y, ddmpc.predict(u_ini, y_ini, b.u), atol=1e-4)


def test_box_held_and_finite(pair) -> None:
    """A far target saturates the inputs: the answer stays inside the box, never NaN."""
    _, deepc, u_run, y_run, _ = pair
    res = deepc.solve(u_run[-N_INI:], y_run[-N_INI:], y_run[-1] + 50.0)
    assert np.all(np.isfinite(res.u))
    assert np.all(np.abs(res.u) <= 1.5)
    assert np.isclose(np.abs(res.u[0]).max(), 1.5)


def test_failed_solve_gives_safe_command(pair) -> None:
    _, _, u_run, y_run, _ = pair
    u = np.random.default_rng(1).standard_normal((200, 3))
    few = DeePC(u, u[:, :2], N_INI, HORIZON, osqp_settings={"max_iter": 1}, **WEIGHTS)
    res = few.solve(u_run[-N_INI:], y_run[-N_INI:], np.ones(2))
    assert res.status == "maximum iterations reached"
    np.testing.assert_array_equal(res.u, np.zeros((HORIZON, 3)))
