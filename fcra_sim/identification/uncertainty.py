"""How far to trust a fit: standard errors that allow for correlated residuals, parameters
the data cannot tell apart, and residuals with structure the model does not explain.

Replay residuals are correlated in time (a model error lasts as long as the motion that shows
it), so the Gauss-Newton covariance ``s^2 (J^T J)^-1`` is far too small. :func:`hac_covariance`
is the sandwich ``(J^T J)^-1 S (J^T J)^-1`` with ``S`` the Newey-West (Bartlett kernel)
estimate of the covariance of the score ``J^T r`` from the per-sample scores of each segment,
lags up to :func:`bandwidth`: it holds whatever the residuals' correlation, and it grows when
the model misses something that lasts.

:func:`residual_structure` regresses the fitted joint residuals on what a missing piece of
model would follow (velocity, direction reversals, payload, time) and names the likely
missing piece where one explains more than :data:`STRUCTURE_R2` of their variance.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypedDict

import numpy as np

CORRELATED = 0.95
"""Pairs of parameters with |correlation| above this are flagged: the data cannot tell them
apart."""
AT_BOUND = 1e-3
"""A log-parameter within this of its bound is flagged as at the bound."""
UNDETERMINED = 0.25
"""A parameter whose standard error exceeds this fraction of its value is not determined by
the data."""
STRUCTURE_R2 = 0.1
"""A feature explaining more than this fraction of the residual variance is structure."""
REVERSAL_SAMPLES = 5
"""Samples after a joint's velocity changes sign that count as a direction reversal."""

LIKELY_MISSING = {
    "velocity": "damping or friction that is off or missing (joint_damping, cable_damping, "
    "joint_friction, guide_friction), or a drive gain or delay that is wrong",
    "reversal": "play at direction reversals (motor_backlash) or a stick-slip friction the "
    "model lacks",
    "payload": "a payload-dependent term: a payload mass other than the one named, link_mass, "
    "or a stiffness that sags differently under load (cable_ea, cable_pretension)",
    "time": "a slow drift: cable creep (creep_recoverable, creep_permanent_rate), an encoder "
    "drifting, or the arm warming up",
}
"""What a structured residual is likely missing, by the feature it follows."""


def bandwidth(n: int) -> int:
    """Newey-West lags for a segment of ``n`` residual samples: ``ceil(sqrt(n))`` (replay
    errors last seconds, so more than the textbook ``n^(1/3)``)."""
    return max(1, int(np.ceil(np.sqrt(n))))


def hac_covariance(jac: np.ndarray, res: np.ndarray, rows: Sequence[tuple[int, int]]) -> np.ndarray:
    """Sandwich covariance of least-squares parameters with HAC (Newey-West) scores.

    Args:
        jac: [n, p] Jacobian of the residuals at the solution.
        res: [n] residuals.
        rows: for each segment, ``(samples, channels)``: its residuals are the next
            ``samples * channels`` entries, one sample's channels together.

    Returns:
        [p, p] covariance of the parameters (in the units of ``jac``'s columns).
    """
    p = jac.shape[1]
    bread = np.linalg.pinv(jac.T @ jac)
    meat = np.zeros((p, p))
    k = 0
    for samples, channels in rows:
        size = samples * channels
        j = jac[k : k + size].reshape(samples, channels, p)
        g = np.einsum("tcp,tc->tp", j, res[k : k + size].reshape(samples, channels))
        k += size
        meat += g.T @ g
        for lag in range(1, min(bandwidth(samples), samples - 1) + 1):
            w = 1.0 - lag / (bandwidth(samples) + 1.0)
            gamma = g[lag:].T @ g[:-lag]
            meat += w * (gamma + gamma.T)
    return bread @ meat @ bread


def correlation(cov: np.ndarray) -> np.ndarray:
    """[p, p] correlation matrix of a covariance (0 where a variance is 0)."""
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    scale = np.outer(sd, sd)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(scale > 0, cov / scale, 0.0)


def correlated_pairs(names: Sequence[str], corr: np.ndarray) -> list[dict]:
    """Every pair with ``|correlation| > CORRELATED``: ``{"a", "b", "correlation"}``."""
    out = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if abs(corr[i, j]) > CORRELATED:
                out.append({"a": names[i], "b": names[j], "correlation": float(corr[i, j])})
    return out


class Spread(TypedDict):
    """What the covariance of the fitted log-parameters says (:func:`spread`)."""

    log_std: np.ndarray
    """[p] standard error of each log-parameter: its relative standard error."""
    correlation: np.ndarray
    """[p, p] their correlations."""
    at_bound: list[str]
    """The free parameters within :data:`AT_BOUND` of a bound."""
    correlated: list[dict]
    """:func:`correlated_pairs`."""
    undetermined: list[str]
    """The free parameters with a standard error over :data:`UNDETERMINED`."""


def spread(
    names: Sequence[str],
    x: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    free: np.ndarray,
    cov: np.ndarray,
) -> Spread:
    """The standard errors and flags of the fitted log-parameters ``x`` [p] (bounds
    ``lower``, ``upper`` [p]; ``free`` [p] bool, the ones the fit moved) from their
    covariance ``cov`` [p, p] (:func:`hac_covariance`, zero for the fixed ones)."""
    log_std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    corr = correlation(cov)
    bounded = np.minimum(x - lower, upper - x) < AT_BOUND
    return {
        "log_std": log_std,
        "correlation": corr,
        "at_bound": [n for n, f, b in zip(names, free, bounded, strict=True) if f and b],
        "correlated": correlated_pairs(names, corr),
        "undetermined": [
            n for n, f, sd in zip(names, free, log_std, strict=True) if f and sd > UNDETERMINED
        ],
    }


@dataclass(frozen=True)
class Structure:
    """How much of the fitted joint residual one feature explains.

    Attributes:
        feature: ``velocity``, ``reversal``, ``payload`` or ``time``.
        r2: fraction of the residual variance its regression explains (pooled over joints).
        structured: ``r2 > STRUCTURE_R2``.
        likely_missing: what the model likely lacks (:data:`LIKELY_MISSING`).
    """

    feature: str
    r2: float
    structured: bool
    likely_missing: str

    def sentence(self) -> str:
        verdict = "STRUCTURED" if self.structured else "no structure"
        line = f"residual vs {self.feature}: R^2 = {self.r2:.2f} ({verdict})"
        return line + (f"; likely missing: {self.likely_missing}" if self.structured else "")


def residual_structure(
    residuals: Sequence[np.ndarray], velocities: Sequence[np.ndarray], payloads: Sequence[float]
) -> list[Structure]:
    """Regress the joint residuals on each feature, one joint at a time, pooled R^2.

    Args:
        residuals: per segment [n_k, 2n] joint residuals, rad.
        velocities: per segment [n_k, 2n] joint velocities, rad/s (of the fitted replay:
            noise-free).
        payloads: per segment its payload, kg.

    Returns:
        One :class:`Structure` per feature (``payload`` only with two or more payloads).
    """
    e = np.concatenate(residuals)
    v = np.concatenate(velocities)
    time = np.concatenate([np.linspace(-0.5, 0.5, len(r)) for r in residuals])
    reversal = np.concatenate([_reversals(w) for w in velocities])
    groups = np.concatenate([np.full(len(r), p) for r, p in zip(residuals, payloads, strict=True)])
    levels = np.unique(groups)
    features = {
        "velocity": lambda j: np.c_[v[:, j], np.sign(v[:, j])],
        "reversal": lambda j: reversal[:, j : j + 1],
        "time": lambda j: time[:, None],
    }
    if len(levels) > 1:
        onehot = (groups[:, None] == levels[None, 1:]).astype(float)
        features["payload"] = lambda j: onehot
    out = []
    for name, columns in features.items():
        ssr = sst = 0.0
        for j in range(e.shape[1]):
            x = np.c_[np.ones(len(e)), columns(j)]
            coef, *_ = np.linalg.lstsq(x, e[:, j], rcond=None)
            ssr += float(np.sum((e[:, j] - x @ coef) ** 2))
            sst += float(np.sum((e[:, j] - e[:, j].mean()) ** 2))
        r2 = 1.0 - ssr / sst if sst > 0 else 0.0
        out.append(Structure(name, r2, r2 > STRUCTURE_R2, LIKELY_MISSING[name]))
    return out


def _reversals(velocity: np.ndarray) -> np.ndarray:
    """[n, 2n] the sign of the new direction for :data:`REVERSAL_SAMPLES` samples after each
    sign change of a joint's velocity, 0 elsewhere."""
    s = np.sign(velocity)
    out = np.zeros_like(velocity)
    change = np.zeros_like(velocity, dtype=bool)
    change[1:] = (s[1:] != s[:-1]) & (s[1:] != 0)
    for lag in range(REVERSAL_SAMPLES):
        shifted = np.zeros_like(change)
        shifted[lag:] = change[: len(change) - lag]
        out = np.where(shifted, s, out)
    return out
