"""The settings of a :class:`~controllers.ddmpc.DDMPC` as one validated value.

:class:`DDMPCSettings` holds everything about a DDMPC but its data and horizons: the
predictor's form (eq. 12 as written, or the offset-free velocity form), the weights of
eq. (14), the input box and the soft output bounds, the predictor's regularization, the
excitation check's state count, the slack penalty and OSQP's settings. It is checked once,
when made, and passed whole: a wrong type, a negative or non-finite number, or an unknown
setting raises an error naming the field and the value.

``DDMPCSettings()`` is the offset-free velocity form (:meth:`MPCWeights.velocity_form`), the
default of the closed-loop controllers; :meth:`DDMPCSettings.paper` is the paper's controller
(eq. 12 on ``(u, y)`` with the paper's weights, :meth:`MPCWeights.paper`), the default of a
bare :class:`~controllers.ddmpc.DDMPC`. Units follow the data (for the FCRA: u motor velocities
[rad/s], y joint angles [rad]).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from numbers import Integral, Real
from types import MappingProxyType
from typing import Any, Unpack

import numpy as np

from controllers.weights import MPCWeights, WeightTerms

__all__ = [
    "BOUND_FIELDS",
    "DEFAULT_SETTINGS",
    "PAPER_SETTINGS",
    "DDMPCSettings",
    "Overrides",
    "Regularization",
    "checked",
]

Regularization = tuple[str, float] | None
"""None, ``("rank", k)`` or ``("ridge", lam)``: see :mod:`controllers.ddmpc`."""

BOUND_FIELDS = ("u_min", "u_max", "y_min", "y_max", "dy_min", "dy_max")
"""The bound fields: a scalar (every channel) or a vector [m] (inputs) or [c] (outputs);
None is unbounded."""

Bound = float | np.ndarray | None


class Overrides(WeightTerms, total=False):
    """What a DDMPC takes by keyword over its settings: single weight terms ``Q`` .. ``P``
    (SI, replacing those of ``settings.weights``) and the bound fields (see
    :data:`BOUND_FIELDS`), e.g. ``DDMPC(u, y, Q=1e4, R=70, u_min=-1, u_max=1)``."""

    u_min: Bound
    u_max: Bound
    y_min: Bound
    y_max: Bound
    dy_min: Bound
    dy_max: Bound


@dataclass(frozen=True, eq=False)
class DDMPCSettings:
    """Everything about a DDMPC but its data and horizons (see the module docstring).

    Attributes:
        eq12: True: the paper's predictor on ``(u, y)`` (eq. 12), past window ``n_ini``;
            False: the offset-free velocity form on ``(u, dy)``, past window ``n_ini + 1``.
        weights: the weights of eq. (14) in SI units.
        u_min, u_max: hard input box, scalar or [m] [unit(u)].
        y_min, y_max: soft output box, scalar or [c] [unit(y)].
        dy_min, dy_max: soft bounds on ``y_k - y_{k-1}`` per step, scalar or [c] [unit(y)].
        regularization: None, ``("rank", k)`` (k >= 1 an integer) or ``("ridge", lam)``
            (lam > 0, dimensionless).
        n_states: if given (h >= 1), the data must be persistently exciting of order
            ``n_ini + horizon + h``.
        slack_weight: quadratic penalty of the soft bounds' slacks [1/unit(y)^2], > 0; None
            is ``1e3 * lambda_max(Q)``.
        slack_tol: a slack above this [unit(y)] counts as active, >= 0.
        osqp: OSQP settings over the DDMPC's defaults (read-only once made; OSQP rejects
            names it does not know when the DDMPC is built).
    """

    eq12: bool = False
    weights: MPCWeights = field(default_factory=MPCWeights.velocity_form)
    u_min: Bound = None
    u_max: Bound = None
    y_min: Bound = None
    y_max: Bound = None
    dy_min: Bound = None
    dy_max: Bound = None
    regularization: Regularization = None
    n_states: int | None = None
    slack_weight: float | None = None
    slack_tol: float = 1e-4
    osqp: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.eq12, bool):
            raise TypeError(f"DDMPCSettings.eq12 must be a bool, got {self.eq12!r}")
        if not isinstance(self.weights, MPCWeights):
            raise TypeError(
                f"DDMPCSettings.weights must be an MPCWeights, got {type(self.weights).__name__}"
            )
        for name in BOUND_FIELDS:
            self._set(name, _bound(getattr(self, name), name))
        for lo, hi in zip(BOUND_FIELDS[::2], BOUND_FIELDS[1::2], strict=True):
            _check_order(getattr(self, lo), getattr(self, hi), lo, hi)
        self._set("regularization", _regularization(self.regularization))
        if self.n_states is not None:
            _check_integer(self.n_states, "n_states", minimum=1)
        if self.slack_weight is not None:
            self._set("slack_weight", _number(self.slack_weight, "slack_weight", positive=True))
        self._set("slack_tol", _number(self.slack_tol, "slack_tol", positive=False))
        if not isinstance(self.osqp, Mapping) or not all(isinstance(k, str) for k in self.osqp):
            raise TypeError(
                f"DDMPCSettings.osqp must be a mapping of OSQP setting names, got {self.osqp!r}"
            )
        self._set("osqp", MappingProxyType(dict(self.osqp)))

    def _set(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)

    @classmethod
    def paper(cls, **changes: Any) -> DDMPCSettings:
        """The paper's DDMPC: eq. (12) on ``(u, y)`` with its weights in SI
        (:meth:`MPCWeights.paper`), with ``changes`` (fields) on top."""
        return cls(eq12=True, weights=MPCWeights.paper()).replace(**changes)

    def replace(self, **changes: Any) -> DDMPCSettings:
        """A copy with some fields changed, validated again.

        Raises:
            ValueError: a name that is no field (the message lists the fields).
        """
        names = [f.name for f in dataclasses.fields(self)]
        unknown = sorted(set(changes) - set(names))
        if unknown:
            raise ValueError(f"unknown DDMPC setting(s) {unknown}; the settings are {names}")
        return dataclasses.replace(self, **changes)

    def overridden(self, **overrides: Unpack[Overrides]) -> DDMPCSettings:
        """A copy with single weight terms and bounds given by keyword (see
        :class:`Overrides`); no keyword returns ``self``.

        Raises:
            TypeError: a keyword that is neither a weight term nor a bound.
        """
        unknown = sorted(set(overrides) - set(Overrides.__annotations__))
        if unknown:
            raise TypeError(
                f"unknown DDMPC keyword(s) {unknown}; over the settings a DDMPC takes "
                f"{list(Overrides.__annotations__)} (the rest goes in settings=DDMPCSettings(...))"
            )
        if not overrides:
            return self
        terms = {k: v for k, v in overrides.items() if k not in BOUND_FIELDS}
        bounds = {k: v for k, v in overrides.items() if k in BOUND_FIELDS}
        return self.replace(weights=self.weights.replace(**terms), **bounds)

    def box(self, u_max: np.ndarray | float) -> DDMPCSettings:
        """A copy with the symmetric input box ``-u_max <= u <= u_max`` ([m] or scalar)."""
        u_max = np.asarray(u_max, dtype=float)
        return self.replace(u_min=-u_max, u_max=u_max)


def checked(settings: Any) -> DDMPCSettings:
    """``settings`` if it is a :class:`DDMPCSettings`, else TypeError naming its type."""
    if not isinstance(settings, DDMPCSettings):
        raise TypeError(f"settings must be a DDMPCSettings, got {type(settings).__name__}")
    return settings


def _bound(value: Any, name: str) -> float | np.ndarray | None:
    """None, a float, or a read-only float vector; no NaN."""
    if value is None:
        return None
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(
            f"DDMPCSettings.{name} must be None, a number or a vector, got {value!r}"
        ) from None
    if arr.ndim > 1:
        raise ValueError(f"DDMPCSettings.{name} must be a scalar or a vector, got {arr.shape}")
    if np.isnan(arr).any():
        raise ValueError(f"DDMPCSettings.{name} contains NaN: {value!r}")
    if arr.ndim == 0:
        return float(arr)
    arr.setflags(write=False)
    return arr


def _check_order(lo, hi, lo_name: str, hi_name: str) -> None:
    """``lo <= hi`` wherever both are given and their shapes broadcast (the DDMPC checks the
    sizes against the plant's when it is built)."""
    if lo is None or hi is None:
        return
    try:
        lo_arr, hi_arr = np.broadcast_arrays(np.atleast_1d(lo), np.atleast_1d(hi))
    except ValueError:
        raise ValueError(
            f"DDMPCSettings.{lo_name} {np.shape(lo)} and {hi_name} {np.shape(hi)} differ in size"
        ) from None
    bad = lo_arr > hi_arr
    if np.any(bad):
        j = int(np.argmax(bad))
        raise ValueError(
            f"DDMPCSettings.{lo_name} > {hi_name} at channel {j}: {lo_arr[j]} > {hi_arr[j]}"
        )


def _regularization(value: Any) -> Regularization:
    """None, ``("rank", k)`` with an integer k >= 1, or ``("ridge", lam)`` with lam > 0."""
    if value is None:
        return None
    if not (isinstance(value, tuple | list) and len(value) == 2):
        raise ValueError(
            "DDMPCSettings.regularization must be None, ('rank', k) or ('ridge', lam), "
            f"got {value!r}"
        )
    kind, amount = value
    if kind == "rank":
        _check_integer(amount, "regularization ('rank', k)", minimum=1)
        return ("rank", amount)
    if kind == "ridge":
        return ("ridge", _number(amount, "regularization ('ridge', lam)", positive=True))
    raise ValueError(
        f"DDMPCSettings.regularization must be None, ('rank', k) or ('ridge', lam), got {kind!r}"
    )


def _check_integer(value: Any, name: str, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise TypeError(f"DDMPCSettings.{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"DDMPCSettings.{name} must be >= {minimum}, got {value!r}")


def _number(value: Any, name: str, positive: bool) -> float:
    """``value`` as a finite float, > 0 (``positive``) or >= 0."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TypeError(f"DDMPCSettings.{name} must be a number, got {value!r}")
    number = float(value)
    if not np.isfinite(number) or number < 0 or (positive and number == 0):
        raise ValueError(
            f"DDMPCSettings.{name} must be {'>' if positive else '>='} 0, got {value!r}"
        )
    return number


DEFAULT_SETTINGS = DDMPCSettings()
"""``DDMPCSettings()``: the velocity form, no bounds; the closed-loop controllers' default
(:class:`~controllers.selection.SelectingController` and fcra_sim's policies)."""

PAPER_SETTINGS = DDMPCSettings.paper()
"""The settings of a :class:`~controllers.ddmpc.DDMPC` made without any: eq. (12) with the
paper's weights, no bounds (past windows of ``n_ini`` samples)."""
