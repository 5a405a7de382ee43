"""DeePC: the same MPC as :class:`~controllers.ddmpc.DDMPC` with the Hankel coefficients K as
decision variables (paper eq. 9-10 before ``K`` is eliminated).

With ``L = n_ini + l`` and ``[U_p; U_f] = H_L(u^d)``, ``[Y_p; Y_f] = H_L(y^d)`` (eq. 3), the
QP over ``x = [K (n_K); u (l m); y (l c); sigma (n_ini c)]`` is::

    min  eq. (14) in u, y  +  lam_k ||K||^2  +  lam_sigma ||sigma||^2
    s.t. U_p K = u_ini,  Y_p K = y_ini + sigma,  U_f K = u,  Y_f K = y,
         u_min <= u <= u_max

(``lam_k``, ``lam_sigma`` are relative to ``lambda_max(Q)``, see the class.)
``n_K = N - L + 1`` grows with the data, so each solve costs O(N) (the condensed DDMPC's
QP does not depend on N). ``u`` and ``y`` are kept as variables so that the Hessian stays
diagonal in ``K`` and the constraint matrix holds the Hankel matrix once. With noise-free
data from an LTI system, ``lam_k -> 0`` and ``lam_sigma -> inf`` give DDMPC's
minimum-norm-``K`` optimum; on noisy data it needs the ridge (see ``lam_k``).

This is eq. (12)'s form (outputs ``y``, past window ``n_ini``), the one DDMPC builds with
:meth:`~controllers.ddmpc_settings.DDMPCSettings.paper`; the velocity form of DDMPC has no
DeePC counterpart here.

OSQP is set up once (``P`` and ``A`` are fixed); :meth:`DeePC.solve` updates ``q``, ``l``,
``u`` and warm-starts. Its answer is clipped to the input box; any status other than
"solved" / "solved inaccurate" (or a non-finite solution) gives the safe command, zero
velocity clipped to the box.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Unpack

import numpy as np
import osqp
import scipy.sparse as sp

from controllers.hankel import block_hankel
from controllers.mpc_base import (
    DEFAULT_OSQP,
    HankelMPCBase,
    check_finite,
    difference,
    segments,
    terminal_selector,
    window_rows,
)
from controllers.weights import MPCWeights, WeightTerms

__all__ = ["DeePC"]

#: OSQP's proximal term sigma raised from 1e-6: with the tiny ridge on K, the KKT matrix is
#: so badly conditioned that a refactorization after a rho update reports "non convex".
_DEEPC_OSQP = DEFAULT_OSQP | {"sigma": 1e-3}
_NON_CONVEX = osqp.SolverStatus.OSQP_NON_CVX
"""OSQP's status value of a problem found non-convex (its objective value is meaningless)."""


class DeePC(HankelMPCBase):
    """DeePC with K as decision variables on one dataset.

    Args:
        u_data: inputs [N, m] (motor velocities, rad/s), or a list of ``(u, y)`` segments with
            ``y_data`` omitted (their Hankel matrices side by side, as in DDMPC).
        y_data: outputs [N, c] (joint angles, rad), paired with ``u_data`` as in DDMPC.
        n_ini, horizon: past and future lengths.
        weights: the weights of eq. (14) in SI; None is :meth:`MPCWeights.paper`.
        Q, R, S, F, P: single terms replacing those of ``weights`` (as in
            :class:`~controllers.ddmpc.DDMPC`).
        u_min, u_max: hard input box [m] or scalar (None = unbounded).
        lam_k: ridge weight on ``||K||^2`` relative to ``lambda_max(Q)`` and per Hankel
            column (the weight is ``lam_k * lambda_max(Q) * n_K``: the ``K`` that explains a
            given trajectory shrinks like ``1 / n_K``). On noisy data with more columns than
            rows, ``Y_f K`` can fit any y through the noise, so a small ``lam_k`` lets the QP
            "predict" whatever it wants (the input is then the feed-forward alone); the
            default is the best of a closed-loop scan on the twin at N = 1000 and 2000 (1e-7
            to 1e-3); with fewer columns (N = 500, the Hankel matrix four times wider than
            tall) a smaller ridge (1e-6) tracks better and 1e-4 over-regularizes.
            Near 0 (with noise-free data) the optimum is DDMPC's.
        lam_sigma: weight on the slack of the past outputs ``||sigma||^2``, relative to
            ``lambda_max(Q)``.
        osqp_settings: overrides of the OSQP settings (DDMPC's, with sigma = 1e-3).
    """

    def __init__(
        self,
        u_data: np.ndarray | Sequence[tuple[np.ndarray, np.ndarray]],
        y_data: np.ndarray | None = None,
        n_ini: int = 2,
        horizon: int = 6,
        *,
        weights: MPCWeights | None = None,
        u_min: float | np.ndarray | None = None,
        u_max: float | np.ndarray | None = None,
        lam_k: float = 1e-4,
        lam_sigma: float = 30.0,
        osqp_settings: dict | None = None,
        **terms: Unpack[WeightTerms],
    ) -> None:
        L = n_ini + horizon
        segs = segments(u_data, y_data)
        m, c, l = segs[0][0].shape[1], segs[0][1].shape[1], horizon
        weights = MPCWeights.paper() if weights is None else weights
        if terms:
            weights = weights.replace(**terms)
        self._init_base(m, c, n_ini, horizon, weights, u_min, u_max)
        self.n_past = n_ini
        Hu = np.hstack([block_hankel(u, L) for u, _ in segs])
        Hy = np.hstack([block_hankel(y, L) for _, y in segs])
        _check_rank(Hu, L)
        self.n_k = Hu.shape[1]
        n_u, n_y, n_s = l * m, l * c, n_ini * c
        self._slices = _layout(self.n_k, n_u, n_y, n_s)
        P_qp = self._hessian(lam_k * self.q_max * self.n_k, lam_sigma * self.q_max)
        self._A = _constraints(Hu, Hy, m, c, n_ini, self.n_k, n_u, n_y, n_s)
        self._q = np.zeros(P_qp.shape[0])
        n_eq = n_ini * (m + c) + n_u + n_y
        self._l = np.r_[np.zeros(n_eq), np.tile(self.u_min, l)]
        self._u = np.r_[np.zeros(n_eq), np.tile(self.u_max, l)]
        self._n_eq = n_eq
        self._setup_solver(P_qp, self._A, _DEEPC_OSQP | (osqp_settings or {}))

    def _hessian(self, lam_k: float, lam_sigma: float) -> sp.csc_matrix:
        """P of the QP (the cost is ``x^T P x / 2 + q^T x``): eq. (14) quadratic terms."""
        l, m, c = self.horizon, self.m, self.c
        eye_l = np.eye(l)
        E_last = terminal_selector(l, c)
        Dc, Dm = difference(l, c), difference(l, m)
        H_y = (
            np.kron(eye_l, self.Q) + E_last.T @ self.S @ E_last + Dc.T @ np.kron(eye_l, self.P) @ Dc
        )
        H_u = np.kron(eye_l, self.R) + Dm.T @ np.kron(eye_l, self.F) @ Dm
        self._lin = (np.kron(eye_l, self.Q), E_last.T @ self.S, np.kron(eye_l, self.R))
        self._rate = (np.kron(eye_l, self.F)[:, :m], np.kron(eye_l, self.P)[:, :c])
        blocks = [
            lam_k * sp.eye(self.n_k),
            sp.csc_matrix(H_u),
            sp.csc_matrix(H_y),
            lam_sigma * sp.eye(self.n_ini * c),
        ]
        return 2.0 * sp.block_diag(blocks, format="csc")

    def _past(self, u_ini, y_ini) -> tuple[np.ndarray, np.ndarray]:
        """(u_ini [n_ini, m], y_ini [n_ini, c]): exactly the last ``n_ini`` samples."""
        return (
            window_rows(u_ini, self.n_ini, self.m, "u_ini"),
            window_rows(y_ini, self.n_ini, self.c, "y_ini"),
        )

    def _set_vectors(self, past, y_tar, u_tar, y_ter) -> None:
        """q (linear cost) and the equality right-hand sides for this window."""
        check_finite(y_ref=y_tar, u_ref=u_tar, y_terminal=y_ter)
        u_ini, y_ini = past
        Qb, ES, Rb = self._lin
        F1, P1 = self._rate
        _, s_u, s_y, _ = self._slices
        # Linear terms of the expanded squares; the rate terms of step 1 reach back to
        # u_0 = u_ini[-1] and y_0 = y_ini[-1].
        self._q[s_u] = -2.0 * (Rb @ u_tar.ravel() + F1 @ u_ini[-1])
        self._q[s_y] = -2.0 * (Qb @ y_tar.ravel() + ES @ y_ter + P1 @ y_ini[-1])
        rhs = np.r_[u_ini.ravel(), y_ini.ravel()]
        self._l[: rhs.size] = rhs
        self._u[: rhs.size] = rhs

    def _answer(self, x, info, usable, past, y_tar, u_tar, y_ter):
        """u (clipped to the box) and y from the solution, or the safe command and the last
        output held; the QP's objective as the cost; no output slacks."""
        l, m, c = self.horizon, self.m, self.c
        _, s_u, s_y, _ = self._slices
        if usable:
            u = np.clip(x[s_u].reshape(l, m), self.u_min, self.u_max)
            y = x[s_y].reshape(l, c)
        else:
            u, y = self._safe_u.copy(), np.repeat(past[1][-1:], l, axis=0)
        valid = info.status_val != _NON_CONVEX and np.isfinite(info.obj_val)
        cost = float(info.obj_val) if valid else float("nan")
        return u, 0.0, lambda: (y, cost)


def _check_rank(Hu: np.ndarray, L: int) -> None:
    """The (mosaic) H_L(u) [L m, n_K] must have full row rank (PE of order L)."""
    rank = np.linalg.matrix_rank(Hu)
    if rank < Hu.shape[0]:
        raise ValueError(
            f"input data are not persistently exciting of order L={L}: rank H_L(u) = {rank}, "
            f"needed {Hu.shape[0]}"
        )


def _layout(n_k: int, n_u: int, n_y: int, n_s: int) -> tuple[slice, slice, slice, slice]:
    """Slices of K, u, y and sigma in the decision vector."""
    edges = np.cumsum([0, n_k, n_u, n_y, n_s])
    return tuple(slice(int(a), int(b)) for a, b in itertools.pairwise(edges))


def _constraints(Hu, Hy, m, c, n_ini, n_k, n_u, n_y, n_s) -> sp.csc_matrix:
    """A: rows [U_p K; Y_p K - sigma; U_f K - u; Y_f K - y] (= [u_ini; y_ini; 0; 0]) and the
    input box rows on u."""
    Up, Uf = Hu[: m * n_ini], Hu[m * n_ini :]
    Yp, Yf = Hy[: c * n_ini], Hy[c * n_ini :]
    Z = sp.csc_matrix

    def row(K, u=None, y=None, s=None, height=None):
        height = K.shape[0] if K is not None else height
        parts = [
            Z(K) if K is not None else Z((height, n_k)),
            u if u is not None else Z((height, n_u)),
            y if y is not None else Z((height, n_y)),
            s if s is not None else Z((height, n_s)),
        ]
        return sp.hstack(parts)

    return sp.vstack(
        [
            row(Up),
            row(Yp, s=-sp.eye(n_s)),
            row(Uf, u=-sp.eye(n_u)),
            row(Yf, y=-sp.eye(n_y)),
            row(None, u=sp.eye(n_u), height=n_u),
        ],
        format="csc",
    )
