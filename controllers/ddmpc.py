"""Data-driven MPC (DDMPC) from input-output Hankel matrices on OSQP (paper Sec. IV-B, IV-C).

Predictor (eq. 10-12). With ``L = n_ini + l`` and the stacked block Hankel matrices
``[U_p; U_f] = H_L(u^d)``, ``[Y_p; Y_f] = H_L(y^d)`` (eq. 3), the minimum-norm ``K`` of
eq. (10) gives the linear predictor::

    y = G [u_ini; y_ini; u],        G = Y_f [U_p; Y_p; U_f]^+          [l*c, (m+c) n_ini + m l]

``G`` is computed from the small triangular factor ``R`` of the Hankel Gram matrix
(:func:`controllers.hankel.hankel_r_factor`): with ``H^T = Q R``, ``G = R_Yf^T (R_Z^T)^+``
where ``R_Z``, ``R_Yf`` are ``R``'s columns of ``[U_p; Y_p; U_f]`` and ``Y_f``. So neither the
pseudo-inverse of the ``[*, N]`` matrix nor ``K`` is ever formed, and the cost is one QR of
``[N, L(m+c)]`` (blockwise) plus an SVD of a ``[L(m+c), (m+c) n_ini + m l]`` matrix.

Velocity form (``DDMPCSettings.eq12 = False``, the closed-loop default): the same predictor
fitted on the pairs ``(u_t, dy_t)`` with ``dy_t = y_t - y_{t-1}`` (the change of the output
over each input's step) predicts the changes, and the outputs are their running sum from the
last measurement::

    dy = G [u_ini; dy_ini; u],        y_k = y_0 + dy_1 + ... + dy_k

so the past window is ``n_ini + 1`` outputs (``n_past``). For an LTI system ``dy`` is another
LTI output of the same state, so the prediction is exact on noise-free data like eq. (12).
What changes is the structure on a plant whose outputs hold still at zero input (the arm:
motor velocities in, joint angles out): with ``u_ini = 0`` and ``dy_ini = 0`` the predicted
outputs are exactly ``y_0`` whatever the data, so the MPC at rest is in equilibrium only at
``y_0 = y_tar`` (zero input target): constant output offsets, and gains or sag that differ
between the data and the plant, leave no steady-state error. Eq. (12) fits the output *level*
too; on data whose level-dependent part no linear map explains (gravity sag under a payload)
its free response drifts, the MPC holds a command against a drift that does not happen, and
an offset stays (see ``tests/test_ddmpc.py``). ``eq12 = True`` is eq. (12) as written.

Noisy data (``DDMPCSettings.regularization``):

* ``None``: exact pseudo-inverse, singular values below ``s_max * max(rows, columns) * eps``
  (numpy's rank tolerance) are dropped;
* ``("rank", k)``: truncated SVD, keep the ``k`` largest singular values of ``[U_p; Y_p; U_f]``
  (``mL + h`` is the rank of noise-free data from a system with ``h`` states);
* ``("ridge", lam)``: Tikhonov, ``[.]^+`` becomes ``Z^T (Z Z^T + lam * s_max^2 I)^{-1}``,
  ``lam`` dimensionless (relative to the largest squared singular value ``s_max^2``).

Controller (eq. 14). Decision variables are the inputs ``u_1..u_l`` and output slacks only;
``y = G [u_ini; y_ini; u]`` is substituted, so the QP size is independent of N::

    min  ||y_l - y_ter||_S^2 + sum_k ||u_k - u_tar_k||_R^2 + ||y_k - y_tar_k||_Q^2
                             + ||u_k - u_{k-1}||_F^2 + ||y_k - y_{k-1}||_P^2
         + slack_weight ||e||^2
    s.t. u_min <= u_k <= u_max                                   (hard)
         y_min <= y_k + e_y <= y_max                              (soft)
         dy_min <= y_k - y_{k-1} + e_dy <= dy_max                 (soft)

(``e`` stacks every slack; soft rows exist only for channels with a finite bound).

The rate terms run over ``k = 1..l`` and connect to the past: ``u_0 = u_ini[-1]`` is the last
applied input and ``y_0 = y_ini[-1]`` the last measured output, so the first move is
penalized against what the arm is doing now (eq. 14's ``u_{k+1} - u_k`` shifted by one step;
``u_{l+1}`` does not exist). Output and output-rate bounds are soft: each bounded entry has
a free slack with the quadratic penalty ``slack_weight`` (default ``1e3 * lambda_max(Q)``),
so the QP is always feasible. A bound that the tracking terms push against gives a bit:
about ``lambda_max(Q) / slack_weight`` (1e-3 by default) of the distance the reference lies
beyond it. ``MPCResult.slack_active`` says when a slack exceeds ``slack_tol``. (An exact L1
penalty needs weights so large that ADMM's duals take thousands of iterations to build.)
OSQP is set up once in the constructor (``P`` and ``A`` are fixed); ``solve`` only updates
``q`` (and ``l``, ``u`` when there are soft bounds) and warm-starts from the last solution.

OSQP sees whitened inputs ``v`` with ``u = T v`` and ``T^T H_u T = I`` (``H_u`` the condensed
Hessian): the Hessian becomes the identity and ADMM converges in a handful of iterations even
with badly scaled weights (Q = 1e4 against R = 70).

Every setting (form, weights, bounds, regularization, slack, OSQP) is one validated
:class:`~controllers.ddmpc_settings.DDMPCSettings`. Weights are an
:class:`~controllers.weights.MPCWeights` in SI units: the default is
:meth:`~controllers.weights.MPCWeights.velocity_form` (the paper's numbers with R a fifth) for
the velocity form, and :meth:`DDMPCSettings.paper` is eq. (12) with the paper's numbers
(stated with the joint angles in degrees) converted to radians.

Units follow the data: for the FCRA, u are motor velocities [rad/s] and y joint angles [rad].
The pairs ``(u_t, y_t)`` are used as given: the predicted ``y_1`` is whatever output the data
pairs with ``u_1`` (on the arm, build the data from the outputs measured after each input).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from typing import Unpack

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from controllers.ddmpc_settings import (
    PAPER_SETTINGS,
    DDMPCSettings,
    Overrides,
    Regularization,
    checked,
)
from controllers.hankel import check_persistently_exciting, hankel_r_factor
from controllers.mpc_base import (
    DEFAULT_OSQP,
    OSQP_INFTY,
    HankelMPCBase,
    MPCResult,
    bound_pair,
    check_finite,
    difference,
    segments,
    terminal_selector,
    window_rows,
)

__all__ = [
    "BOX_ONLY_OSQP",
    "DDMPC",
    "DDMPCSettings",
    "MPCResult",
    "model_segments",
    "predictor_from_factor",
]

BOX_ONLY_OSQP = DEFAULT_OSQP | {"scaling": 0, "alpha": 1.0, "check_termination": 1}
"""OSQP settings of a DDMPC with the input box only (no soft output bounds), whose whitened QP
has the Hessian ``2 I`` and the constraint matrix ``T``: no Ruiz equilibration (an identity
Hessian has nothing to equilibrate), no over-relaxation (``alpha = 1``: with the box inactive
one ADMM step from the warm start lands on the minimizer, over-relaxed steps oscillate around
it) and termination checked every iteration. On the twin's closed loop (task five) that is
1.2 iterations per solve against 10.4 with :data:`DEFAULT_OSQP`, and closer to the exact
optimum (largest input difference 2.7e-3 against 6.2e-3 rad/s); with the box active (motor
limits cut to 15 %) 10.1 against 13.6. With soft bounds (slack weights 1e3 above the input
Hessian) Ruiz equilibration is needed, and :data:`DEFAULT_OSQP` is used."""


def model_segments(
    pairs: Sequence[tuple[np.ndarray, np.ndarray]], eq12: bool
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The data the predictor is fitted on: the pairs ``(u, y)`` as given (``eq12``), or
    ``(u[1:], y[1:] - y[:-1])`` (the velocity form: each input with the output's change over
    that step)."""
    if eq12:
        return list(pairs)
    return [(u[1:], np.diff(y, axis=0)) for u, y in pairs]


def predictor_from_factor(
    R: np.ndarray,
    m: int,
    c: int,
    n_ini: int,
    horizon: int,
    regularization: Regularization = None,
    n_columns: int | None = None,
) -> np.ndarray:
    """The predictor ``G`` [horizon*c, (m+c) n_ini + m horizon] from the Hankel Gram factor.

    Args:
        R: factor from :func:`controllers.hankel.hankel_r_factor` at depth ``n_ini + horizon``
            ([r, L(m+c)], ``R^T R = H H^T``).
        m, c: numbers of inputs and outputs.
        n_ini, horizon: past and future lengths.
        regularization: see the module docstring.
        n_columns: Hankel columns behind ``R`` (sets the default rank tolerance).
    """
    L = n_ini + horizon
    if R.shape[1] != L * (m + c):
        raise ValueError(f"factor has {R.shape[1]} columns, expected L(m+c) = {L * (m + c)}")
    mu = m * L
    z_cols = np.r_[0 : m * n_ini, mu : mu + c * n_ini, m * n_ini : mu]
    R_z, R_yf = R[:, z_cols], R[:, mu + c * n_ini :]
    # Z = R_z^T Q^T, so Z^+ = Q (R_z^T)^+ and G = Y_f Z^+ = R_yf^T (R_z^T)^+.
    U, s, Vt = np.linalg.svd(R_z.T, full_matrices=False)
    gain = _inverse_gains(s, regularization, max(R_z.shape[1], n_columns or R.shape[0]))
    return (R_yf.T @ Vt.T) * gain @ U.T


def _inverse_gains(s: np.ndarray, regularization: Regularization, size: int) -> np.ndarray:
    """Factors replacing 1/s in the pseudo-inverse, per the regularization option."""
    s_max = s[0] if s.size else 0.0
    if regularization is None:
        keep = s > s_max * size * np.finfo(float).eps
        return np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    kind, value = regularization
    if kind == "rank":
        k = int(value)
        if k != value or not 1 <= k <= s.size:
            raise ValueError(
                f"regularization ('rank', k) needs an integer 1 <= k <= {s.size}, got {value!r}"
            )
        gains = np.zeros_like(s)
        gains[:k] = 1.0 / s[:k]
        return gains
    if kind == "ridge":
        if not value > 0:
            raise ValueError(f"regularization ('ridge', lam) needs lam > 0, got {value!r}")
        return s / (s**2 + value * s_max**2)
    raise ValueError(f"regularization must be None, ('rank', k) or ('ridge', lam), got {kind!r}")


class DDMPC(HankelMPCBase):
    """Data-driven MPC on one dataset (or several experiments pooled into one Hankel matrix).

    Args:
        u_data: inputs [N, m] (motor velocities, rad/s), or a list of ``(u [N_s, m],
            y [N_s, c])`` segments with ``y_data`` omitted: their Hankel matrices are
            concatenated horizontally (no window spans two experiments).
        y_data: outputs [N, c] (joint angles, rad) sampled with ``u_data``.
        n_ini: past samples that fix the initial condition.
        horizon: prediction horizon l.
        settings: the form, weights, bounds, regularization, slack and OSQP settings
            (:class:`~controllers.ddmpc_settings.DDMPCSettings`; the default is the paper's
            eq. 12, :meth:`DDMPCSettings.paper`; ``DDMPCSettings()`` is the offset-free
            velocity form the closed-loop controllers use). The past window is
            ``n_past`` = ``n_ini`` samples (eq. 12) or ``n_ini + 1`` (velocity form).
            The OSQP defaults are :data:`BOX_ONLY_OSQP` with the input box only,
            :data:`~controllers.mpc_base.DEFAULT_OSQP` with soft bounds.
        **overrides: single weight terms ``Q``, ``R``, ``S``, ``F``, ``P`` (SI, over
            ``settings.weights``) and bounds ``u_min`` .. ``dy_max`` over ``settings``
            (:class:`~controllers.ddmpc_settings.Overrides`), e.g.
            ``DDMPC(u, y, n_ini=2, horizon=6, Q=1e4, R=70, u_min=-1, u_max=1)``.
    """

    def __init__(
        self,
        u_data: np.ndarray | Sequence[tuple[np.ndarray, np.ndarray]],
        y_data: np.ndarray | None = None,
        n_ini: int = 2,
        horizon: int = 6,
        *,
        settings: DDMPCSettings = PAPER_SETTINGS,
        **overrides: Unpack[Overrides],
    ) -> None:
        settings = checked(settings).overridden(**overrides)
        segs = model_segments(segments(u_data, y_data), settings.eq12)
        L = n_ini + horizon
        factor = hankel_r_factor(segs, L)
        m, c = segs[0][0].shape[1], segs[0][1].shape[1]
        n_columns = sum(u.shape[0] - L + 1 for u, _ in segs)
        _check_excitation(segs, factor[:, : L * m], L, n_columns, settings.n_states)
        G = predictor_from_factor(factor, m, c, n_ini, horizon, settings.regularization, n_columns)
        self._setup(G, m, c, n_ini, horizon, settings)

    @classmethod
    def from_factor(
        cls,
        factor: np.ndarray,
        m: int,
        c: int,
        n_ini: int = 2,
        horizon: int = 6,
        *,
        n_columns: int,
        settings: DDMPCSettings = PAPER_SETTINGS,
        **overrides: Unpack[Overrides],
    ) -> DDMPC:
        """A DDMPC from a Gram factor of depth ``n_ini + horizon`` (shared with a selector).

        ``factor`` comes from :func:`controllers.hankel.hankel_r_factor` on
        :func:`model_segments` of the data (``(u, y)`` with ``settings.eq12``, ``(u, dy)``
        otherwise), ``n_columns`` is the number of Hankel columns behind it; the data must be
        PE of order ``n_ini + horizon`` (``settings.n_states`` is not used).
        """
        L = n_ini + horizon
        _check_factor_excitation(factor[:, : L * m], L, n_columns)
        settings = checked(settings).overridden(**overrides)
        G = predictor_from_factor(factor, m, c, n_ini, horizon, settings.regularization, n_columns)
        return cls.from_predictor(G, m, c, n_ini, horizon, settings=settings)

    @classmethod
    def from_predictor(
        cls,
        G: np.ndarray,
        m: int,
        c: int,
        n_ini: int = 2,
        horizon: int = 6,
        *,
        settings: DDMPCSettings = PAPER_SETTINGS,
        **overrides: Unpack[Overrides],
    ) -> DDMPC:
        """A DDMPC on a given predictor ``G`` [horizon*c, (m+c) n_ini + m horizon] of the
        model data (``y`` with ``settings.eq12``, ``dy`` otherwise; e.g. another DDMPC's
        ``G``); ``settings.regularization`` and ``n_states`` are not used."""
        obj = cls.__new__(cls)
        settings = checked(settings).overridden(**overrides)
        obj._setup(np.asarray(G, dtype=float), m, c, n_ini, horizon, settings)
        return obj

    # ------------------------------------------------------------------ construction
    def _setup(
        self, G: np.ndarray, m: int, c: int, n_ini: int, horizon: int, settings: DDMPCSettings
    ) -> None:
        """The controller on the predictor ``G`` with ``settings``."""
        self.settings = checked(settings)
        eq12 = settings.eq12
        self._init_base(m, c, n_ini, horizon, settings.weights, settings.u_min, settings.u_max)
        l = horizon
        n_model = (m + c) * n_ini
        if G.shape != (l * c, n_model + m * l):
            raise ValueError(f"G must be [{l * c}, {n_model + m * l}], got {G.shape}")
        if not np.all(np.isfinite(G)):
            raise ValueError("G contains NaN or inf")
        self.n_past = n_ini if eq12 else n_ini + 1
        self.G = G
        # y = G1 w + G2 u with w = [u_ini (n_ini m); y_past (n_y c)], the last n_y outputs.
        self._n_y = n_ini if eq12 else n_ini + 1
        G1, G2 = (G[:, :n_model], G[:, n_model:]) if eq12 else _velocity(G, m, c, n_ini, l)
        n_w, n_u = G1.shape[1], m * l
        self._G1, self._G2 = G1, G2
        self.y_min, self.y_max = bound_pair(settings.y_min, settings.y_max, c, "y")
        self.dy_min, self.dy_max = bound_pair(settings.dy_min, settings.dy_max, c, "dy")
        self.slack_tol = settings.slack_tol
        slack_weight = 1e3 * self.q_max if settings.slack_weight is None else settings.slack_weight

        eye_l = np.eye(l)
        Qb, Rb, Pb, Fb = (np.kron(eye_l, W) for W in (self.Q, self.R, self.P, self.F))
        E_last = terminal_selector(l, c)
        Dc, Dm = difference(l, c), difference(l, m)
        # Selectors of the last measured output y_0 = y_past[-1] and last input u_0 = u_ini[-1]
        # from w (flattened), placed at step 1 of a stacked vector.
        sel_y0 = np.zeros((l * c, n_w))
        sel_y0[:c, n_w - c :] = np.eye(c)
        sel_u0 = np.zeros((n_u, n_w))
        sel_u0[:m, m * (n_ini - 1) : m * n_ini] = np.eye(m)
        W_y = Qb + E_last.T @ self.S @ E_last + Dc.T @ Pb @ Dc
        H_u = G2.T @ W_y @ G2 + Rb + Dm.T @ Fb @ Dm
        # q_u = 2 * M_q @ [w; y_tar; y_ter; u_tar]
        self._M_q = 2.0 * np.hstack(
            [
                G2.T @ W_y @ G1 - G2.T @ Dc.T @ Pb @ sel_y0 - Dm.T @ Fb @ sel_u0,
                -G2.T @ Qb,
                -G2.T @ E_last.T @ self.S,
                -Rb,
            ]
        )
        # OSQP works on whitened inputs v with u = T v and T^T H_u T = I: ADMM then converges in
        # a few tens of iterations instead of hundreds on the badly scaled H_u (Q = 1e4 I).
        self._T = _whitening(H_u)
        self._M_q = self._T.T @ self._M_q
        # The step's vectors live in one buffer z = [u (n_u); w (n_w); y_tar; y_ter; u_tar]:
        # q_u = 2 M_q z[n_u:], and [y; r] = M_out z gives the prediction y = [G2, G1] [u; w]
        # and the weighted residuals r of eq. (14), whose squared norm is its cost.
        n_p = n_w + l * c + c + n_u
        self._z = np.zeros(n_u + n_p)
        zero = np.zeros
        C_y = np.hstack([G2, G1, zero((l * c, n_p - n_w))])  # y
        C_tar = np.hstack([zero((l * c, n_u + n_w)), np.eye(l * c), zero((l * c, c + n_u))])
        C_ter = np.hstack([zero((c, n_u + n_w + l * c)), np.eye(c), zero((c, n_u))])
        C_utar = np.hstack([zero((n_u, n_p)), np.eye(n_u)])
        C_u = np.hstack([np.eye(n_u), zero((n_u, n_p))])
        C_w = np.hstack([zero((n_w, n_u)), np.eye(n_w), zero((n_w, n_p - n_w))])
        residuals = (
            (Qb, C_y - C_tar),  # y_k - y_tar_k
            (Rb, C_u - C_utar),  # u_k - u_tar_k
            (Pb, Dc @ C_y - sel_y0 @ C_w),  # y_k - y_{k-1}
            (Fb, Dm @ C_u - sel_u0 @ C_w),  # u_k - u_{k-1}
            (self.S, E_last @ C_y - C_ter),  # y_l - y_ter
        )
        self._M_out = np.vstack([C_y] + [_psd_sqrt(W) @ C for W, C in residuals])

        # Soft rows: outputs (y = y_free + G2 u) and output rates (dy = dy_free + Dc G2 u),
        # only for channels with a finite bound.
        y_idx = _bounded_rows(self.y_min, self.y_max, l)
        dy_idx = _bounded_rows(self.dy_min, self.dy_max, l)
        n_e = y_idx.size + dy_idx.size
        soft_A = np.vstack([G2[y_idx], (Dc @ G2)[dy_idx]])
        self._soft_free = np.vstack([G1[y_idx], (Dc @ G1 - sel_y0)[dy_idx]])
        hi = np.r_[np.tile(self.y_max, l)[y_idx], np.tile(self.dy_max, l)[dy_idx]]
        lo = np.r_[np.tile(self.y_min, l)[y_idx], np.tile(self.dy_min, l)[dy_idx]]
        self._soft_hi = np.minimum(hi, OSQP_INFTY)  # an infinite side stays infinite to OSQP
        self._soft_lo = np.maximum(lo, -OSQP_INFTY)
        self._n_u, self._n_e = n_u, n_e

        # x = [v (n_u); e (n_e)]: one row per soft bound, lo - free <= soft_A T v + e <= hi - free,
        # e free and penalized quadratically (no sign constraints, so no large duals for ADMM).
        P_qp = sp.block_diag([2.0 * sp.eye(n_u), 2.0 * slack_weight * sp.eye(n_e)], format="csc")
        A_qp = sp.vstack(
            [
                sp.hstack([sp.csc_matrix(self._T), sp.csc_matrix((n_u, n_e))]),
                sp.hstack([sp.csc_matrix(soft_A @ self._T), sp.eye(n_e)]),
            ],
            format="csc",
        )
        self._q = np.zeros(n_u + n_e)
        self._l = np.r_[np.tile(self.u_min, l), np.zeros(n_e)]
        self._u = np.r_[np.tile(self.u_max, l), np.zeros(n_e)]
        defaults = DEFAULT_OSQP if n_e else BOX_ONLY_OSQP
        self._setup_solver(P_qp, A_qp, defaults | dict(settings.osqp), fixed_bounds=n_e == 0)

    # ------------------------------------------------------------------ online
    def _past(self, u_past, y_past) -> np.ndarray:
        """w = [u_ini; y_past] from the last ``n_ini`` inputs and ``n_past`` outputs, written
        into the step's buffer (the view is returned; finiteness is checked with the targets
        in :meth:`_set_vectors`)."""
        n_u = self._n_u
        return self._window(u_past, y_past, self._z[n_u : n_u + self._G1.shape[1]])

    def _window(self, u_past, y_past, out: np.ndarray) -> np.ndarray:
        """``out`` [n_w] := the last ``n_ini`` rows of ``u_past`` and ``n_past`` of
        ``y_past``, flattened (shapes checked)."""
        u = _tail(u_past, self.n_ini, self.m, "u_past")
        y = _tail(y_past, self._n_y, self.c, "y_past")
        out[: u.size] = u.ravel()
        out[u.size :] = y.ravel()
        return out

    def past_vector(self, u_past: np.ndarray, y_past: np.ndarray) -> np.ndarray:
        """``w`` [n_w] of ``y = G1 w + G2 u`` (see :attr:`prediction_matrices`): the last
        ``n_ini`` inputs and the last ``n_past`` (eq. 12: ``n_ini``) outputs, flattened."""
        w = self._window(u_past, y_past, np.empty(self._G1.shape[1]))
        check_finite(u_past=w[: self.n_ini * self.m], y_past=w[self.n_ini * self.m :])
        return w

    @property
    def prediction_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``(G1 [l c, n_w], G2 [l c, l m])`` of the predicted outputs ``y = G1 w + G2 u``
        (both forms; the velocity form's running sum included)."""
        return self._G1, self._G2

    def replay_matrix(self) -> np.ndarray:
        """E [l c, (n_ini + l) m + (n_past + l) c]: the error of this predictor on the last
        ``l`` steps, ``E [u_win; y_win] = G1 w_then + G2 u_applied - y_measured`` (flat), for
        ``u_win`` the last ``n_ini + l`` inputs and ``y_win`` the last ``n_past + l`` outputs,
        flattened (``w_then``: the past window ``l`` steps ago)."""
        k_u, l, c = self.n_ini * self.m, self.horizon, self.c
        G1u, G1y = self._G1[:, :k_u], self._G1[:, k_u:]
        return np.hstack([G1u, self._G2, G1y, -np.eye(l * c)])

    def predict(self, u_past: np.ndarray, y_past: np.ndarray, u_future: np.ndarray) -> np.ndarray:
        """Predicted outputs [horizon, c] (eq. 12; velocity form: ``y_0`` plus the summed
        predicted changes) for the past inputs u_past and outputs y_past (at least
        ``n_past`` rows each, [T, m] and [T, c], oldest first; the last ones are used) and
        future inputs u_future [horizon, m]."""
        w = self.past_vector(u_past, y_past)
        u_f = window_rows(u_future, self.horizon, self.m, "u_future")
        return (self._G1 @ w + self._G2 @ u_f.ravel()).reshape(self.horizon, self.c)

    def _set_vectors(self, w, y_tar, u_tar, y_ter) -> None:
        """q = M_q [w; y_tar; y_ter; u_tar] (``w`` is already in place, see :meth:`_past`) and
        the soft rows' bounds less the free response."""
        l, c, n_u = self.horizon, self.c, self._n_u
        z, k = self._z, n_u + w.size
        z[k : k + l * c] = y_tar.ravel()
        z[k + l * c : k + l * c + c] = y_ter
        z[k + l * c + c :] = u_tar.ravel()
        p = z[n_u:]
        if not np.isfinite(p).all():
            k_u = self.n_ini * self.m
            check_finite(u_past=w[:k_u], y_past=w[k_u:], y_ref=y_tar, u_ref=u_tar, y_terminal=y_ter)
        np.dot(self._M_q, p, out=self._q[:n_u])  # np.dot: less call overhead than matmul
        n_e = self._n_e
        if n_e:
            free = np.dot(self._soft_free, w)
            np.subtract(self._soft_hi, free, out=self._u[n_u : n_u + n_e])
            np.subtract(self._soft_lo, free, out=self._l[n_u : n_u + n_e])

    def _answer(self, x, info, usable, w, y_tar, u_tar, y_ter):
        """The inputs from the whitened solution (clipped to the box), the largest slack, and
        their predicted outputs and cost of eq. (14) when asked for."""
        l, m, c, n_u = self.horizon, self.m, self.c, self._n_u
        if usable:
            u = np.dot(self._T, x[:n_u]).reshape(l, m)
            np.minimum(np.maximum(u, self.u_min, out=u), self.u_max, out=u)
            slack_max = float(np.abs(x[n_u:]).max()) if self._n_e else 0.0
        else:
            u = self._safe_u.copy()
            slack_max = 0.0
        z = self._z.copy()
        z[:n_u] = u.ravel()
        return u, slack_max, partial(_outputs_and_cost, self._M_out, z, l, c)


def _outputs_and_cost(M_out: np.ndarray, z: np.ndarray, l: int, c: int) -> tuple[np.ndarray, float]:
    """(y [l, c], cost of eq. (14)) from ``[y; r] = M_out z`` (r: the weighted residuals)."""
    out = M_out @ z
    r = out[l * c :]
    return out[: l * c].reshape(l, c), float(r @ r)


def _psd_sqrt(W: np.ndarray) -> np.ndarray:
    """Symmetric square root of a PSD weight W [n, n] (eigenvalues below 0 count as 0)."""
    lam, V = np.linalg.eigh(W)
    return (V * np.sqrt(np.clip(lam, 0.0, None))) @ V.T


def _tail(x, rows: int, cols: int, name: str) -> np.ndarray:
    """The last ``rows`` rows of ``x`` [T >= rows, cols] (shape checked)."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 2 or arr.shape[0] < rows or arr.shape[1] != cols:
        raise ValueError(f"{name} must be shaped [T >= {rows}, {cols}], got {arr.shape}")
    return arr[-rows:]


def _velocity(G: np.ndarray, m: int, c: int, n_ini: int, l: int):
    """(G1, G2) of ``y = G1 [u_ini; y_past] + G2 u`` from the predictor ``G`` of the changes
    ``dy = G [u_ini; dy_ini; u]``: ``y_k = y_0 + dy_1 + ... + dy_k`` and
    ``dy_ini = y_past[1:] - y_past[:-1]`` (``y_past``: the last n_ini + 1 outputs)."""
    Gu, Gdy, Gf = G[:, : m * n_ini], G[:, m * n_ini : (m + c) * n_ini], G[:, (m + c) * n_ini :]
    C_sum = np.kron(np.tril(np.ones((l, l))), np.eye(c))
    shift = np.eye(n_ini, n_ini + 1, k=1) - np.eye(n_ini, n_ini + 1)
    D_y = np.kron(shift, np.eye(c))  # [n_ini c, (n_ini + 1) c]
    hold = np.kron(np.ones((l, 1)), np.eye(c, (n_ini + 1) * c, k=n_ini * c))  # y_0 every step
    G1 = np.hstack([C_sum @ Gu, C_sum @ Gdy @ D_y + hold])
    return G1, C_sum @ Gf


def _whitening(H: np.ndarray) -> np.ndarray:
    """Upper-triangular T with T^T (H + d I) T = I, d = 1e-10 * mean(diag H) (so a singular
    H, e.g. R = F = 0 with inputs that move no output, is regularized): T = chol(H + d I)^-T.
    Triangular keeps OSQP's constraint matrix and its factorization half as dense."""
    d = 1e-10 * max(float(np.trace(H)) / len(H), np.finfo(float).tiny)
    chol = np.linalg.cholesky(H + d * np.eye(len(H)))
    return scipy.linalg.solve_triangular(chol, np.eye(len(H)), lower=True).T


def _bounded_rows(lo: np.ndarray, hi: np.ndarray, l: int) -> np.ndarray:
    """Flat indices k*c + j (k < l) of channels j with a finite lower or upper bound."""
    bounded = np.isfinite(lo) | np.isfinite(hi)
    return np.flatnonzero(np.tile(bounded, l))


def _check_excitation(
    segments, R_u: np.ndarray, L: int, n_columns: int, n_states: int | None
) -> None:
    """The data must be PE of order L (order L + n_states when given)."""
    if n_states is None:
        _check_factor_excitation(R_u, L, n_columns)
        return
    u_all = [u for u, _ in segments]
    if len(u_all) == 1:
        check_persistently_exciting(u_all[0], L + n_states)
        return
    L = L + n_states
    R_u = hankel_r_factor([(u, u[:, :0]) for u in u_all], L)
    _check_factor_excitation(R_u, L, sum(u.shape[0] - L + 1 for u in u_all))


def _check_factor_excitation(R_u: np.ndarray, L: int, n_columns: int) -> None:
    """Rank of the (mosaic) H_L(u) from its R factor R_u [r, L*m] must be L*m."""
    needed = R_u.shape[1]
    s = np.linalg.svd(R_u, compute_uv=False)
    tol = s[0] * max(n_columns, needed) * np.finfo(float).eps if s.size else 0.0
    rank = int(np.sum(s > tol))
    if rank < needed:
        raise ValueError(
            f"input data are not persistently exciting of order L={L}: rank H_L(u) = {rank}, "
            f"needed L*m = {needed} (m={needed // L}, {n_columns} Hankel columns), "
            f"short by {needed - rank}"
        )
