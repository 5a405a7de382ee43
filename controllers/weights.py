"""The weights of the MPC cost (paper eq. 14) as one validated value.

Eq. (14) weighs output tracking ``Q``, input tracking ``R``, the terminal output ``S``, input
moves ``F`` and output moves ``P``. Each weight is a scalar (``w * I``), a vector (diagonal) or
a symmetric positive semidefinite matrix, in SI units: the output weights ``Q``, ``S``, ``P``
in [1/rad^2] when the outputs are joint angles in rad, the input weights ``R``, ``F`` in
[1/(rad/s)^2] for motor velocities in rad/s.

The paper states its numbers (Q = 1e4, R = 70, S = 0.01, F = 0.01, P = 0.1) with the joint
angles in degrees, as the encoders report them. :meth:`MPCWeights.paper` converts them to SI
(output weights times ``(180/pi)^2``): read in radians instead, the R term would outweigh the
tracking term by four orders of magnitude and the arm would barely move.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TypedDict, Unpack

import numpy as np

__all__ = ["MPCWeights", "WeightTerms", "weight_matrix"]

_DEG2 = (180.0 / np.pi) ** 2
VELOCITY_FORM_R = 14.0
"""R of :meth:`MPCWeights.velocity_form` [1/(rad/s)^2] (the paper's 70 / 5)."""
_OUTPUT_TERMS = ("Q", "S", "P")
_INPUT_TERMS = ("R", "F")

Weight = float | np.ndarray
"""A weight: a scalar (``w * I``), a vector (diagonal) or a symmetric PSD matrix."""


class WeightTerms(TypedDict, total=False):
    """Single terms of :class:`MPCWeights` given by keyword (SI units), e.g. ``Q=1e4``."""

    Q: Weight
    R: Weight
    S: Weight
    F: Weight
    P: Weight


def weight_matrix(W, n: int, name: str) -> np.ndarray:
    """Scalar, vector (diagonal) or matrix weight as a symmetric PSD matrix [n, n].

    Raises:
        ValueError: wrong shape, NaN/inf, asymmetric or indefinite (message names ``name``).
    """
    arr = np.asarray(W, dtype=float)
    if arr.ndim == 0:
        arr = arr * np.eye(n)
    elif arr.ndim == 1:
        if arr.shape != (n,):
            raise ValueError(f"weight {name} as a vector must have {n} entries, got {arr.shape}")
        arr = np.diag(arr)
    elif arr.shape != (n, n):
        raise ValueError(f"weight {name} must be a scalar, [{n}] or [{n}, {n}], got {arr.shape}")
    _check_psd(arr, name)
    return arr


def _check_psd(arr: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"weight {name} contains NaN or inf")
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-12):
        raise ValueError(f"weight {name} must be symmetric")
    lowest = np.linalg.eigvalsh(arr).min()
    if lowest < -1e-10 * max(1.0, np.abs(arr).max()):
        raise ValueError(
            f"weight {name} must be positive semidefinite, got {arr.tolist()} "
            f"(smallest eigenvalue {lowest:.3g})"
        )


def _frozen(value, name: str) -> float | np.ndarray:
    """A scalar as float, a vector or matrix as a read-only array; checked for sign/PSD."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim > 2:
        raise ValueError(f"weight {name} must be a scalar, vector or matrix, got {arr.shape}")
    if arr.ndim == 2 and arr.shape[0] != arr.shape[1]:
        raise ValueError(f"weight {name} as a matrix must be square, got {arr.shape}")
    _check_psd(np.diag(arr) if arr.ndim == 1 else np.atleast_2d(arr), name)
    if arr.ndim == 0:
        return float(arr)
    out = arr.copy()
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class MPCWeights:
    """Weights of eq. (14) in SI units (see the module docstring).

    Attributes:
        Q: output tracking ``||y_k - y_tar_k||_Q^2`` [1/unit(y)^2].
        R: input tracking ``||u_k - u_tar_k||_R^2`` [1/unit(u)^2].
        S: terminal output ``||y_l - y_ter||_S^2`` [1/unit(y)^2].
        F: input moves ``||u_k - u_{k-1}||_F^2`` [1/unit(u)^2].
        P: output moves ``||y_k - y_{k-1}||_P^2`` [1/unit(y)^2].

    Each is a scalar, a vector (diagonal) or a square symmetric PSD matrix; the constructor
    checks sign and symmetry, :meth:`matrices` the sizes against the plant's ``m`` and ``c``.
    """

    Q: Weight
    R: Weight
    S: Weight
    F: Weight
    P: Weight

    def __post_init__(self) -> None:
        for name in _OUTPUT_TERMS + _INPUT_TERMS:
            object.__setattr__(self, name, _frozen(getattr(self, name), name))

    @classmethod
    def paper(cls) -> MPCWeights:
        """The paper's weights (Q = 1e4, R = 70, S = 0.01, F = 0.01, P = 0.1, joint angles
        in degrees) converted to SI: outputs in rad, inputs in rad/s."""
        return cls.from_degrees(Q=1e4, R=70.0, S=0.01, F=0.01, P=0.1)

    @classmethod
    def velocity_form(cls) -> MPCWeights:
        """The default of DDMPC's offset-free velocity form: the paper's weights (output
        weights stated with the joint angles in degrees, converted to SI) with R a fifth of
        its value, 14 instead of 70 [1/(rad/s)^2].

        R pulls the inputs toward the feed-forward ``u_tar``; the paper's 70 keeps the
        feedback so timid that the inverse model's errors decide the tracking. Chosen from
        ``fcra compare`` on the twin (README, "DDMPC vs PID over the payload range"): a fifth
        halves the error at every payload with every dataset's predictor and keeps each one
        stable, while a tenth lets the predictors of far-off loads ring.
        """
        return cls.from_degrees(Q=1e4, R=VELOCITY_FORM_R, S=0.01, F=0.01, P=0.1)

    @classmethod
    def from_degrees(cls, *, Q, R, S, F, P) -> MPCWeights:
        """Weights stated with the outputs in degrees (inputs in SI) converted to SI: the
        output weights Q, S, P [1/deg^2] become [1/rad^2] (times ``(180/pi)^2``)."""
        return cls(
            Q=np.asarray(Q, float) * _DEG2,
            R=R,
            S=np.asarray(S, float) * _DEG2,
            F=F,
            P=np.asarray(P, float) * _DEG2,
        )

    def replace(self, **changes: Unpack[WeightTerms]) -> MPCWeights:
        """A copy with some terms replaced (SI units, validated again)."""
        unknown = set(changes) - set(_OUTPUT_TERMS + _INPUT_TERMS)
        if unknown:
            raise ValueError(f"unknown weight(s) {sorted(unknown)}; the terms are Q, R, S, F, P")
        return dataclasses.replace(self, **changes)

    def matrices(self, m: int, c: int) -> dict[str, np.ndarray]:
        """``{"Q", "S", "P"}`` as [c, c] and ``{"R", "F"}`` as [m, m] matrices.

        Raises:
            ValueError: a vector or matrix term of the wrong size for ``m`` inputs and
                ``c`` outputs.
        """
        sizes = dict.fromkeys(_OUTPUT_TERMS, c) | dict.fromkeys(_INPUT_TERMS, m)
        return {k: weight_matrix(getattr(self, k), n, k) for k, n in sizes.items()}

    def as_dict(self) -> dict[str, float | np.ndarray]:
        """``{"Q": ..., "R": ..., "S": ..., "F": ..., "P": ...}`` (SI), e.g. for a report."""
        return {k: getattr(self, k) for k in ("Q", "R", "S", "F", "P")}
