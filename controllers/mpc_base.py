"""What the Hankel-matrix MPCs (:class:`~controllers.ddmpc.DDMPC`, :class:`~controllers.deepc.
DeePC`) share: the constructor base (horizons, data segments, weights, input box), the result
type, the OSQP defaults and the argument checks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controllers.weights import MPCWeights

__all__ = [
    "DEFAULT_OSQP",
    "USABLE_STATUSES",
    "HankelMPCBase",
    "MPCResult",
    "bound_pair",
    "difference",
    "segments",
    "window_rows",
]

#: OSQP statuses whose solution is used; any other status gives the safe command.
USABLE_STATUSES = frozenset({"solved", "solved inaccurate"})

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
        y: predicted outputs [horizon, c] for ``u``.
        status: OSQP status string ("solved", ...); ``u`` is the safe command (zero
            velocity clipped to the box) unless it is "solved" or "solved inaccurate".
        solve_time: wall time of the whole ``solve`` call [s].
        slack_active: whether an output or output-rate bound was relaxed by more than
            ``slack_tol`` (the prediction leaves the soft bounds).
        slack_max: largest slack [units of y].
        cost: value of eq. (14) (without slack penalties) at ``u``, ``y``.
        iterations: OSQP iterations.
    """

    u: np.ndarray
    y: np.ndarray
    status: str
    solve_time: float
    slack_active: bool
    slack_max: float
    cost: float
    iterations: int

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


def window_rows(x, rows: int, cols: int, name: str, hold: bool = False) -> np.ndarray:
    """Check ``x`` is [rows, cols] (or [cols] when ``hold``: repeated over rows) and finite."""
    arr = np.asarray(x, dtype=float)
    if hold and arr.shape == (cols,):
        arr = np.broadcast_to(arr, (rows, cols))
    elif arr.shape != (rows, cols):
        want = f"[{cols}] or [{rows}, {cols}]" if hold else f"[{rows}, {cols}]"
        raise ValueError(f"{name} must be shaped {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def difference(n_steps: int, width: int) -> np.ndarray:
    """D [n_steps*width, n_steps*width] with (D x)_k = x_k - x_{k-1}, x_0 taken as 0."""
    return np.eye(n_steps * width) - np.eye(n_steps * width, k=-width)


def check_horizons(n_ini: int, horizon: int) -> None:
    """Both must be positive integers."""
    if not (isinstance(n_ini, int) and n_ini >= 1 and isinstance(horizon, int) and horizon >= 1):
        raise ValueError(f"n_ini and horizon must be positive integers, got {n_ini}, {horizon}")


class HankelMPCBase:
    """Constructor base of the Hankel-matrix MPCs: sizes, weights, the input box.

    ``weights`` None is :meth:`MPCWeights.paper` (SI); ``terms`` are single terms
    (``{"Q": ..., ...}``, None = keep) replacing those of ``weights``.
    Sets ``m``, ``c``, ``n_ini``, ``horizon``, ``weights`` (an :class:`MPCWeights`), the
    weight matrices ``Q``, ``R``, ``S``, ``F``, ``P``, ``u_min``, ``u_max`` [m] and the safe
    command ``_safe_u`` [horizon, m] (zero clipped to the box).
    """

    def _init_base(
        self,
        m: int,
        c: int,
        n_ini: int,
        horizon: int,
        weights: MPCWeights | None,
        terms: dict,
        u_min,
        u_max,
    ) -> None:
        check_horizons(n_ini, horizon)
        if weights is None:
            weights = MPCWeights.paper()
        elif not isinstance(weights, MPCWeights):
            raise TypeError(f"weights must be an MPCWeights, got {type(weights).__name__}")
        given = {k: v for k, v in terms.items() if v is not None}
        if given:
            weights = weights.replace(**given)
        self.m, self.c, self.n_ini, self.horizon = m, c, n_ini, horizon
        self.weights = weights
        mats = weights.matrices(m, c)
        self.Q, self.R, self.S, self.F, self.P = (mats[k] for k in ("Q", "R", "S", "F", "P"))
        self.u_min, self.u_max = bound_pair(u_min, u_max, m, "u")
        self._safe_u = np.tile(np.clip(0.0, self.u_min, self.u_max), (horizon, 1))

    @property
    def q_max(self) -> float:
        """``max(lambda_max(Q), 1)``: the scale of the slack and ridge weights."""
        return max(float(np.linalg.eigvalsh(self.Q)[-1]), 1.0)
