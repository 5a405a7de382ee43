"""Block Hankel matrices, persistency of excitation and data-length bounds (paper Sec. IV-B).

A signal ``w`` is a time series shaped ``[T, d]`` (time first). Its block Hankel matrix of
depth ``L`` is the paper's eq. (3)::

    H_L(w) = [[w_0,     w_1, ..., w_{T-L}  ],
              [w_1,     w_2, ..., w_{T-L+1}],
              ...
              [w_{L-1},  w_L, ..., w_{T-1}  ]]        shape [L*d, T-L+1]

so row block ``i`` (rows ``i*d : (i+1)*d``) holds ``w[i : i+T-L+1].T``.

Definition 1 of the paper: ``u`` is persistently exciting (PE) of order ``L`` when
``H_L(u)`` has full row rank ``L*m``. Willems' lemma (Theorem 1) needs PE of order
``L + h`` (``h`` the state dimension), which needs ``N >= (m+1)(L+h) - 1`` samples; the
paper's eq. (17) asks for the larger ``max{(m+1)(n_ini+l+h), (m+c+1)(n_ini+l)}``.

``hankel_r_factor`` gives the small triangular factor ``R`` with ``R^T R = H H^T`` for the
stacked ``H = [H_L(u); H_L(y)]`` of one or several experiments, without ever holding the
whole Hankel matrix: the DDMPC predictor and the data selector are both built from it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np
import scipy.linalg
from numpy.lib.stride_tricks import as_strided
from threadpoolctl import ThreadpoolController

__all__ = [
    "block_hankel",
    "check_persistently_exciting",
    "hankel_r_factor",
    "is_persistently_exciting",
    "min_samples",
    "paper_min_samples",
    "persistency_rank",
]

#: Hankel columns handled per QR block in :func:`hankel_r_factor` (bounds peak memory).
_CHUNK_COLUMNS = 16384

FACTOR_THREADS = 1
"""BLAS threads of the factorisations that build predictors and selectors
(:func:`hankel_r_factor`, the selector's score matrices). Their matrices are tall and thin
(blocks of 16384 x L(m+c)), where more threads gain little, and a BLAS pool of one thread
per core spins against any other busy process: with the other of 2 cores busy, building the
selector of ``fcra run`` took 24-33 s instead of about 3 s. One thread keeps the build's
time whatever else runs (``benchmarks/bench_threads.py``)."""

_BLAS = ThreadpoolController()  # the BLAS libraries of numpy and scipy, loaded above
_F = TypeVar("_F", bound=Callable[..., Any])


def on_factor_threads(fn: _F) -> _F:
    """Decorator: ``fn`` runs with the BLAS pools limited to :data:`FACTOR_THREADS`
    (threadpoolctl; the limits are restored when it returns)."""
    return _BLAS.wrap(limits=FACTOR_THREADS, user_api="blas")(fn)


def _as_signal(w: np.ndarray, name: str = "w") -> np.ndarray:
    """Return ``w`` as a C-contiguous float array ``[T, d]`` (a 1-D ``w`` becomes ``[T, 1]``)."""
    arr = np.asarray(w, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{name} must be shaped [T, d] (time first), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} contains NaN or inf (first at sample {bad[0]}, channel {bad[1]})")
    return np.ascontiguousarray(arr)


def _check_depth(T: int, L: int, name: str = "w") -> None:
    if not isinstance(L, int | np.integer) or L < 1:
        raise ValueError(f"Hankel depth L must be a positive integer, got {L!r}")
    if T < L:
        raise ValueError(f"{name} has {T} samples, fewer than the Hankel depth L={L}")


def _hankel_transpose_view(w: np.ndarray, L: int) -> np.ndarray:
    """Read-only view ``H_L(w)^T`` shaped [T-L+1, L*d] on a C-contiguous ``w`` [T, d].

    Row ``j`` of the view is ``w[j : j+L].ravel()``: consecutive rows start ``d`` elements
    apart in memory, so no data is copied.
    """
    T, d = w.shape
    s = w.itemsize  # C-contiguous: one element apart (strides of size-1 axes are arbitrary)
    return as_strided(w, shape=(T - L + 1, L * d), strides=(d * s, s), writeable=False)


def block_hankel(w: np.ndarray, L: int) -> np.ndarray:
    """Block Hankel matrix of depth ``L`` (paper eq. (3)).

    Args:
        w: signal [T, d] (or [T], treated as d = 1), any unit.
        L: depth (number of block rows), 1 <= L <= T.

    Returns:
        ``H`` [L*d, T-L+1], a new C-contiguous array; ``H[i*d:(i+1)*d, j] == w[i+j]``.
    """
    arr = _as_signal(w)
    _check_depth(arr.shape[0], L)
    return np.array(_hankel_transpose_view(arr, L).T, order="C")


def persistency_rank(u: np.ndarray, L: int, tol: float | None = None) -> int:
    """Numerical rank of ``H_L(u)``; full rank (PE of order ``L``) is ``L*m``.

    Args:
        u: input signal [N, m] (or [N]).
        L: order (Hankel depth).
        tol: singular-value threshold (units of ``u``); ``None`` uses numpy's
            ``matrix_rank`` default ``s_max * max(shape) * eps``.
    """
    arr = _as_signal(u, "u")
    _check_depth(arr.shape[0], L, "u")
    return int(np.linalg.matrix_rank(_hankel_transpose_view(arr, L), tol=tol))


def is_persistently_exciting(u: np.ndarray, L: int, tol: float | None = None) -> bool:
    """Whether ``u`` [N, m] is persistently exciting of order ``L`` (Definition 1)."""
    arr = _as_signal(u, "u")
    return persistency_rank(arr, L, tol) == L * arr.shape[1]


def check_persistently_exciting(u: np.ndarray, L: int, tol: float | None = None) -> None:
    """Raise ``ValueError`` unless ``u`` [N, m] is persistently exciting of order ``L``.

    The message gives the rank found, the rank needed (``L*m``) and the shortfall.
    """
    arr = _as_signal(u, "u")
    rank = persistency_rank(arr, L, tol)
    n, m = arr.shape
    needed = L * m
    if rank < needed:
        raise ValueError(
            f"input is not persistently exciting of order L={L}: rank H_L(u) = {rank}, "
            f"needed L*m = {needed} (m={m}, N={n} samples), short by {needed - rank}"
        )


def min_samples(m: int, L: int, h: int) -> int:
    """Fewest samples for PE of order ``L + h`` with ``m`` inputs: ``(m+1)(L+h) - 1``."""
    return (m + 1) * (L + h) - 1


def paper_min_samples(m: int, c: int, n_ini: int, l: int, h: int) -> int:
    """The paper's eq. (17): ``max{(m+1)(n_ini+l+h), (m+c+1)(n_ini+l)}``."""
    L = n_ini + l
    return max((m + 1) * (L + h), (m + c + 1) * L)


@on_factor_threads
def hankel_r_factor(segments: Sequence[tuple[np.ndarray, np.ndarray]], L: int) -> np.ndarray:
    """Triangular factor of the Gram matrix of the stacked Hankel matrix of several experiments.

    For experiments ``(u_s [N_s, m], y_s [N_s, c])``, let ``H = [H_1, H_2, ...]`` be the
    horizontal concatenation of ``H_s = [H_L(u_s); H_L(y_s)]`` ([L(m+c), N_s-L+1] each).
    Returns ``R`` [r, L(m+c)] with ``R^T R = H H^T`` (``r = min(L(m+c), columns)``), i.e. the
    R of a QR factorization ``H^T = Q R``. It is computed blockwise (a QR per block of
    columns, then a QR of the stacked R's), so peak memory stays near one block, whatever N,
    on :data:`FACTOR_THREADS` BLAS threads.

    Rows of ``R``'s column space follow ``H``'s rows: columns ``0 : L*m`` belong to
    ``H_L(u)`` (block row i at ``i*m``), columns ``L*m :`` to ``H_L(y)``.
    """
    if len(segments) == 0:
        raise ValueError("no data: need at least one (u, y) segment")
    factors: list[np.ndarray] = []
    widths: tuple[int, int] | None = None
    for s, (u_raw, y_raw) in enumerate(segments):
        u = _as_signal(u_raw, f"u (segment {s})")
        y = _as_signal(y_raw, f"y (segment {s})")
        if u.shape[0] != y.shape[0]:
            raise ValueError(f"segment {s}: u has {u.shape[0]} samples but y has {y.shape[0]}")
        if widths is None:
            widths = (u.shape[1], y.shape[1])
        elif widths != (u.shape[1], y.shape[1]):
            raise ValueError(
                f"segment {s}: u, y have {u.shape[1]}, {y.shape[1]} channels, "
                f"segment 0 has {widths[0]}, {widths[1]}"
            )
        _check_depth(u.shape[0], L, f"segment {s}")
        factors.extend(_segment_r_factors(u, y, L))
    if len(factors) == 1:
        return factors[0]
    return _r_factor(np.vstack(factors))


def _r_factor(a: np.ndarray) -> np.ndarray:
    """Economic R [min(rows, cols), cols] of a QR factorization of ``a`` (Q not formed)."""
    r = scipy.linalg.qr(a, mode="r", overwrite_a=True, check_finite=False)[0]
    return np.array(r[: min(a.shape)], order="C")


def _segment_r_factors(u: np.ndarray, y: np.ndarray, L: int) -> list[np.ndarray]:
    """R factors of ``[H_L(u); H_L(y)]^T`` for one segment, one per block of columns."""
    hu = _hankel_transpose_view(u, L)
    hy = _hankel_transpose_view(y, L)
    n_cols, ku = hu.shape
    k = ku + hy.shape[1]
    chunk = max(_CHUNK_COLUMNS, 2 * k)
    out: list[np.ndarray] = []
    block = np.empty((min(chunk, n_cols), k))
    for start in range(0, n_cols, chunk):
        stop = min(start + chunk, n_cols)
        b = block[: stop - start]
        b[:, :ku] = hu[start:stop]
        b[:, ku:] = hy[start:stop]
        out.append(_r_factor(b))
    return out
