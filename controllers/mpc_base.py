"""What the Hankel-matrix MPCs (:class:`~controllers.ddmpc.DDMPC`, :class:`~controllers.deepc.
DeePC`) share: the constructor base (horizons, data segments, weights, input box), the online
``solve`` (argument checks, the OSQP call, the safe fallback, the result), the result type, the
OSQP defaults and the argument checks.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from controllers.weights import MPCWeights

__all__ = [
    "DEFAULT_OSQP",
    "OSQP_INFTY",
    "USABLE_STATUSES",
    "HankelMPCBase",
    "MPCResult",
    "bound_pair",
    "check_finite",
    "difference",
    "segments",
    "terminal_selector",
    "window_rows",
]

#: OSQP statuses whose solution is used; any other status gives the safe command.
USABLE_STATUSES = frozenset({"solved", "solved inaccurate"})

#: OSQP's infinity: bounds beyond it are no bounds (the vectors passed to OSQP are clipped to it).
OSQP_INFTY = float(osqp.constant("OSQP_INFTY"))

DEFAULT_OSQP = {
    "verbose": False,
    "eps_abs": 1e-4,
    "eps_rel": 1e-4,
    "check_termination": 5,
    "max_iter": 4000,
    "polishing": False,
    "warm_starting": True,
}


@dataclass(frozen=True)
class MPCResult:
    """One MPC solve.

    Attributes:
        u: planned inputs [horizon, m] (``u[0]`` is the command to apply), inside the box.
        status: OSQP status string ("solved", ...); ``u`` is the safe command (zero
            velocity clipped to the box) unless it is "solved" or "solved inaccurate".
        solve_time: wall time of the whole ``solve`` call [s].
        slack_active: whether an output or output-rate bound was relaxed by more than
            ``slack_tol`` (the prediction leaves the soft bounds).
        slack_max: largest slack [units of y].
        iterations: OSQP iterations.
        details: returns ``(y, cost)`` (see :attr:`y`, :attr:`cost`), evaluated on first
            access: a controller step that does not read them does not pay for them.
    """

    u: np.ndarray
    status: str
    solve_time: float
    slack_active: bool
    slack_max: float
    iterations: int
    details: Callable[[], tuple[np.ndarray, float]] = field(repr=False, compare=False)

    @cached_property
    def _evaluated(self) -> tuple[np.ndarray, float]:
        return self.details()

    @property
    def y(self) -> np.ndarray:
        """Predicted outputs [horizon, c] for ``u``."""
        return self._evaluated[0]

    @property
    def cost(self) -> float:
        """Value of eq. (14) (without slack penalties) at ``u``, ``y``."""
        return self._evaluated[1]

    @property
    def command(self) -> np.ndarray:
        """The input to apply now, ``u[0]`` [m]."""
        return self.u[0]

    @property
    def ok(self) -> bool:
        """Whether the optimizer's solution is used (not the safe fallback)."""
        return self.status in USABLE_STATUSES


def segments(u_data, y_data) -> list[tuple[np.ndarray, np.ndarray]]:
    """Normalize (u, y) arrays, a list of (u, y) segments, or lists of u's and of y's."""
    if y_data is None:
        if not isinstance(u_data, Sequence) or len(u_data) == 0:
            raise ValueError("pass u_data [N, m] and y_data [N, c], or a list of (u, y) segments")
        pairs = list(u_data)
        if not all(isinstance(p, Sequence) and len(p) == 2 for p in pairs):
            raise ValueError("u_data without y_data must be a list of (u, y) pairs")
    elif isinstance(u_data, list | tuple) and isinstance(y_data, list | tuple):
        if len(u_data) != len(y_data):
            raise ValueError(f"{len(u_data)} input segments but {len(y_data)} output segments")
        pairs = list(zip(u_data, y_data, strict=True))
    else:
        pairs = [(u_data, y_data)]
    out = []
    for s, (u, y) in enumerate(pairs):
        u, y = np.asarray(u, float), np.asarray(y, float)
        if u.ndim != 2 or y.ndim != 2:
            raise ValueError(
                f"segment {s}: u and y must be [N, m] and [N, c], got {u.shape}, {y.shape}"
            )
        if u.shape[0] != y.shape[0]:
            raise ValueError(f"segment {s}: u has {u.shape[0]} samples but y has {y.shape[0]}")
        out.append((u, y))
    return out


def bound_pair(lo, hi, n: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds [n]; None is unbounded, a scalar applies to every channel."""
    out = []
    for value, default, side in ((lo, -np.inf, "min"), (hi, np.inf, "max")):
        if value is None:
            out.append(np.full(n, default))
            continue
        arr = (
            np.broadcast_to(np.asarray(value, dtype=float), (n,))
            if np.ndim(value) == 0
            else np.asarray(value, dtype=float)
        )
        if arr.shape != (n,):
            raise ValueError(f"{name}_{side} must be a scalar or [{n}], got shape {arr.shape}")
        if np.any(np.isnan(arr)):
            raise ValueError(f"{name}_{side} contains NaN")
        out.append(arr.astype(float))
    if np.any(out[0] > out[1]):
        j = int(np.argmax(out[0] > out[1]))
        raise ValueError(f"{name}_min > {name}_max at channel {j}: {out[0][j]} > {out[1][j]}")
    return out[0], out[1]


def window_rows(
    x, rows: int, cols: int, name: str, hold: bool = False, finite: bool = True
) -> np.ndarray:
    """Check ``x`` is [rows, cols] (or [cols] when ``hold``: repeated over rows) and, with
    ``finite``, free of NaN and inf (else the caller checks, see :func:`check_finite`)."""
    arr = np.asarray(x, dtype=float)
    if hold and arr.shape == (cols,):
        arr = np.broadcast_to(arr, (rows, cols))
    elif arr.shape != (rows, cols):
        want = f"[{cols}] or [{rows}, {cols}]" if hold else f"[{rows}, {cols}]"
        raise ValueError(f"{name} must be shaped {want}, got {arr.shape}")
    if finite:
        check_finite(**{name: arr})
    return arr


def check_finite(**arrays: np.ndarray) -> None:
    """Raise ValueError naming the first of ``arrays`` that holds NaN or inf."""
    for name, arr in arrays.items():
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} contains NaN or inf")


def difference(n_steps: int, width: int) -> np.ndarray:
    """D [n_steps*width, n_steps*width] with (D x)_k = x_k - x_{k-1}, x_0 taken as 0."""
    return np.eye(n_steps * width) - np.eye(n_steps * width, k=-width)


def terminal_selector(n_steps: int, width: int) -> np.ndarray:
    """E [width, n_steps*width] picking the last step's block of a stacked vector."""
    E = np.zeros((width, n_steps * width))
    E[:, -width:] = np.eye(width)
    return E


def check_horizons(n_ini: int, horizon: int) -> None:
    """Both must be positive integers."""
    if not (isinstance(n_ini, int) and n_ini >= 1 and isinstance(horizon, int) and horizon >= 1):
        raise ValueError(f"n_ini and horizon must be positive integers, got {n_ini}, {horizon}")


class HankelMPCBase(ABC):
    """Base of the Hankel-matrix MPCs: sizes, weights, the input box, the OSQP problem and
    the online :meth:`solve`.

    :meth:`_init_base` sets ``m``, ``c``, ``n_ini``, ``horizon``, ``weights`` (an
    :class:`MPCWeights`), the weight matrices ``Q``, ``R``, ``S``, ``F``, ``P``, ``u_min``,
    ``u_max`` [m] and the safe command ``_safe_u`` [horizon, m] (zero clipped to the box);
    :meth:`_setup_solver` sets up OSQP on ``_q``, ``_l``, ``_u``. A subclass provides
    ``_past`` (the shape-checked past window), ``_set_vectors`` (``_q``, ``_l``, ``_u`` for a
    window and its targets, after checking that they are finite: :meth:`solve` checks only
    the targets' shapes) and ``_answer`` (the plan from OSQP's solution or the fallback).

    Per step only OSQP's vectors change: ``q`` always, ``l`` and ``u`` unless the subclass
    set them up as fixed (``fixed_bounds`` of :meth:`_setup_solver`).
    """

    slack_tol: float = 1e-4
    """A slack above this [unit(y)] counts as active (DeePC has no output slacks)."""

    def _init_base(
        self,
        m: int,
        c: int,
        n_ini: int,
        horizon: int,
        weights: MPCWeights,
        u_min: float | np.ndarray | None,
        u_max: float | np.ndarray | None,
    ) -> None:
        """Sizes, ``weights`` (SI) and the hard input box ``u_min``, ``u_max`` ([m] or
        scalar; None is unbounded)."""
        check_horizons(n_ini, horizon)
        if not isinstance(weights, MPCWeights):
            raise TypeError(f"weights must be an MPCWeights, got {type(weights).__name__}")
        self.m, self.c, self.n_ini, self.horizon = m, c, n_ini, horizon
        self.weights = weights
        mats = weights.matrices(m, c)
        self.Q, self.R, self.S, self.F, self.P = (mats[k] for k in ("Q", "R", "S", "F", "P"))
        self.u_min, self.u_max = bound_pair(u_min, u_max, m, "u")
        self._safe_u = np.tile(np.clip(0.0, self.u_min, self.u_max), (horizon, 1))
        self._rest_u = np.zeros((horizon, m))
        self._rest_u.setflags(write=False)

    @property
    def q_max(self) -> float:
        """``max(lambda_max(Q), 1)``: the scale of the slack and ridge weights."""
        return max(float(np.linalg.eigvalsh(self.Q)[-1]), 1.0)

    def _setup_solver(
        self, P_qp: sp.spmatrix, A_qp: sp.spmatrix, settings: dict, fixed_bounds: bool = False
    ) -> None:
        """OSQP on ``min x^T P_qp x / 2 + _q^T x`` s.t. ``_l <= A_qp x <= _u`` (only the upper
        triangle of ``P_qp`` is passed); ``_l``, ``_u`` are clipped to +-:data:`OSQP_INFTY`
        in place. ``fixed_bounds``: ``_l`` and ``_u`` never change, only ``_q`` is updated.

        :meth:`solve` goes through OSQP's public interface only: ``update`` of the vectors,
        ``solve`` (warm-started from the last solution) and ``warm_start`` after a failure.
        """
        np.clip(self._l, -OSQP_INFTY, OSQP_INFTY, out=self._l)
        np.clip(self._u, -OSQP_INFTY, OSQP_INFTY, out=self._u)
        self._solver = osqp.OSQP()
        self._solver.setup(sp.triu(P_qp, format="csc"), self._q, A_qp, self._l, self._u, **settings)
        self._fixed_bounds = fixed_bounds

    def solve(
        self,
        u_past: np.ndarray,
        y_past: np.ndarray,
        y_ref: np.ndarray,
        u_ref: np.ndarray | None = None,
        y_terminal: np.ndarray | None = None,
    ) -> MPCResult:
        """Solve eq. (14) for the current past window.

        Args:
            u_past: last applied inputs [T, m], oldest first (DDMPC: T >= ``n_past``, the
                last used; DeePC: T = ``n_ini``).
            y_past: last measured outputs [T, c], oldest first (the same T).
            y_ref: output targets y_tar, [c] (held) or [horizon, c].
            u_ref: input targets u_tar, [m] or [horizon, m]; None is zero (rest).
            y_terminal: terminal target y_ter [c]; None is ``y_ref``'s last row.

        Returns:
            The plan; the safe command (zero clipped to the box) unless OSQP's status is
            usable (:data:`USABLE_STATUSES`) and its solution finite.
        """
        t0 = time.perf_counter()
        l, m, c = self.horizon, self.m, self.c
        past = self._past(u_past, y_past)
        y_tar = window_rows(y_ref, l, c, "y_ref", hold=True, finite=False)
        u_tar = (
            self._rest_u
            if u_ref is None
            else window_rows(u_ref, l, m, "u_ref", hold=True, finite=False)
        )
        y_ter = y_tar[-1] if y_terminal is None else _terminal(y_terminal, c)
        self._set_vectors(past, y_tar, u_tar, y_ter)
        if self._fixed_bounds:
            self._solver.update(q=self._q)
        else:
            self._solver.update(q=self._q, l=self._l, u=self._u)
        result = self._solver.solve(raise_error=False)
        info, x = result.info, result.x
        usable = info.status in USABLE_STATUSES and bool(np.isfinite(x).all())
        if not usable:
            self._solver.warm_start(x=np.zeros_like(self._q))
        u, slack_max, details = self._answer(x, info, usable, past, y_tar, u_tar, y_ter)
        return MPCResult(
            u=u,
            status=info.status,
            solve_time=time.perf_counter() - t0,
            slack_active=slack_max > self.slack_tol,
            slack_max=slack_max,
            iterations=info.iter,
            details=details,
        )

    @abstractmethod
    def _past(self, u_past: np.ndarray, y_past: np.ndarray) -> Any:
        """The shape-checked past window in the subclass's form."""

    @abstractmethod
    def _set_vectors(self, past: Any, y_tar, u_tar, y_ter) -> None:
        """``_q``, ``_l``, ``_u`` of the QP for the window ``past`` and the targets; raises
        ValueError (:func:`check_finite`) if any of them holds NaN or inf."""

    @abstractmethod
    def _answer(
        self, x: np.ndarray, info: Any, usable: bool, past: Any, y_tar, u_tar, y_ter
    ) -> tuple[np.ndarray, float, Callable[[], tuple[np.ndarray, float]]]:
        """``(u [horizon, m], slack_max, details)`` from OSQP's solution ``x`` and its info
        (``usable``: ``x`` is used; otherwise the safe command ``_safe_u``); ``details()``
        gives the predicted outputs y [horizon, c] and the cost of eq. (14) for ``u``."""


def _terminal(y_terminal, c: int) -> np.ndarray:
    """``y_terminal`` as [c] (given as [c] or [1, c])."""
    arr = np.asarray(y_terminal, dtype=float)
    if arr.shape == (1, c):
        return arr[0]
    if arr.shape != (c,):
        raise ValueError(f"y_terminal must be shaped [{c}] or [1, {c}], got {arr.shape}")
    return arr
