"""The data selection algorithm (DSA, paper Sec. IV-D, eq. 15) and a controller that uses it.

For each stored dataset j (inputs u_j [N_j, m], outputs y_j [N_j, c]) and the last ``L``
samples of the running system (``u_win`` [L, m], ``y_win`` [L, c]), eq. (15) with its output
slack ``sigma`` is solved as::

    min_{K, sigma} ||K||^2 + lam ||sigma||^2   s.t.  [H_L(u_j); H_L(y_j)] K = [u_win; y_win + sigma]

whose solution is ``K_j = H_j^T (H_j H_j^T + D)^{-1} b`` with ``b = [u_win; y_win]`` and
``D = diag(0 on the L*m input rows, 1/lam on the L*c output rows)``. The score is ``||K_j||``
and the dataset with the smallest score is selected.

With ``H_j^T = Q_j R_j`` (:func:`controllers.hankel.hankel_r_factor`), ``H_j H_j^T = R_j^T R_j``
and ``||K_j|| = ||R_j (R_j^T R_j + D)^{-1} b||``. The ``[L(m+c), L(m+c)]`` matrix
``T_j = R_j (R_j^T R_j + D)^{-1}`` is precomputed, so a call is one batched mat-vec over the
M datasets and costs the same for N = 1e3 and N = 1.2e5.

Slack weight ``lam`` [1/unit(y)^2]. ``1/lam`` is added to the output part of the Gram matrix
``H H^T``. Sensor noise of standard deviation ``s`` [unit(y)] on a dataset of N samples adds
about ``(N - L + 1) s^2`` to the same diagonal, so ``lam = 1 / ((N - L + 1) s^2)``
(:func:`slack_weight_for_noise`) lets the slack absorb mismatches at the noise level of the
data and no more; a larger ``lam`` demands an exact fit (pure eq. 15 without slack), a smaller
one lets the slack explain away real differences between datasets and the scores flatten.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import scipy.linalg

from controllers.ddmpc import DDMPC, MPCResult, model_segments
from controllers.ddmpc_settings import DEFAULT_SETTINGS, DDMPCSettings, checked
from controllers.hankel import hankel_r_factor, on_factor_threads

__all__ = [
    "CRITERIA",
    "DataSelector",
    "SelectingController",
    "Vote",
    "feedforward_velocity",
    "slack_weight_for_noise",
]

InverseModel = Callable[[np.ndarray], np.ndarray]
"""Joint angles [B, c] (rad) -> motor angles [B, m] (rad)."""


def slack_weight_for_noise(noise_std: float, n_samples: int, window: int = 8) -> float:
    """Slack weight ``1 / ((N - L + 1) s^2)`` for output noise std ``s`` on N-sample datasets."""
    if not noise_std > 0:
        raise ValueError(f"noise_std must be > 0, got {noise_std!r}")
    return 1.0 / ((n_samples - window + 1) * noise_std**2)


def feedforward_velocity(
    inverse: InverseModel,
    y_ref_now: np.ndarray,
    y_ref: np.ndarray,
    dt: float,
    u_min: np.ndarray,
    u_max: np.ndarray,
) -> np.ndarray:
    """u_tar [l, m]: finite differences of the inverse model along the reference, clipped.

    Args:
        inverse: joint angles [B, c] -> motor angles [B, m].
        y_ref_now: [c] reference of the current step (the start of the first difference).
        y_ref: [l, c] references of the next steps.
        dt: control period [s].
        u_min, u_max: [m] input box.
    """
    refs = np.empty((len(y_ref) + 1, np.shape(y_ref)[-1]))
    refs[0] = y_ref_now
    refs[1:] = y_ref
    motor = np.asarray(inverse(refs))
    if motor.shape[0] != len(refs):
        raise ValueError(f"inverse model returned {motor.shape}, expected [{len(refs)}, m]")
    u = motor[1:] - motor[:-1]
    u /= dt
    return np.minimum(np.maximum(u, u_min, out=u), u_max, out=u)


class DataSelector:
    """Scores stored datasets against the recent behaviour with eq. (15).

    Args:
        datasets: M pairs ``(u [N_j, m], y [N_j, c])``, same m and c; each must be
            persistently exciting of order ``window``.
        window: L, the number of recent samples compared.
        slack_weight: ``lam`` of the output slack [1/unit(y)^2]; see the module docstring. The
            default 1e4 matches, by :func:`slack_weight_for_noise`, a noise of 2.9e-5 rad on
            N = 120000 samples (1e-3 rad on N ~ 100); pass the value for your sensors.
    """

    def __init__(
        self,
        datasets: Sequence[tuple[np.ndarray, np.ndarray]],
        window: int = 8,
        slack_weight: float = 1e4,
    ) -> None:
        if len(datasets) == 0:
            raise ValueError("DataSelector needs at least one dataset")
        factors = []
        for j, (u, y) in enumerate(datasets):
            try:
                factors.append(hankel_r_factor([(u, y)], window))
            except ValueError as err:
                raise ValueError(f"dataset {j}: {err}") from None
        m, c = np.shape(datasets[0][0])[-1], np.shape(datasets[0][1])[-1]
        self._init_from_factors(factors, m, c, window, slack_weight)

    @classmethod
    def from_factors(
        cls,
        factors: Sequence[np.ndarray],
        m: int,
        c: int,
        window: int = 8,
        slack_weight: float = 1e4,
    ) -> DataSelector:
        """A selector from per-dataset Gram factors of depth ``window`` (``hankel_r_factor``)."""
        obj = cls.__new__(cls)
        obj._init_from_factors(list(factors), m, c, window, slack_weight)
        return obj

    @on_factor_threads
    def _init_from_factors(self, factors, m: int, c: int, window: int, slack_weight) -> None:
        if not slack_weight > 0:
            raise ValueError(f"slack_weight must be > 0, got {slack_weight!r}")
        k = window * (m + c)
        sqrt_d = np.r_[np.zeros(window * m), np.full(window * c, slack_weight**-0.5)]
        T = np.zeros((len(factors), k, k))
        W = np.zeros((len(factors), k, k))
        for j, R in enumerate(factors):
            if R.shape[1] != k:
                raise ValueError(
                    f"dataset {j}: factor has {R.shape[1]} columns, expected L(m+c) = {k}"
                )
            T[j, : R.shape[0]], W[j] = _score_matrices(R, sqrt_d, j)
        self.m, self.c, self.window = m, c, window
        self.slack_weight = float(slack_weight)
        # Stacked [M k, k]: one mat-vec serves all datasets.
        self._T, self._W = T.reshape(-1, k), W.reshape(-1, k)
        self._n = len(factors)
        self._b = np.empty(k)

    @property
    def n_datasets(self) -> int:
        return self._n

    def scores(self, u_window: np.ndarray, y_window: np.ndarray) -> np.ndarray:
        """``||K_j||`` for every dataset, [M], for the last ``window`` inputs [L, m] and
        outputs [L, c] (oldest first, paired as in the datasets)."""
        return np.sqrt(self._squared_norms(self._T, u_window, y_window))

    def objectives(self, u_window: np.ndarray, y_window: np.ndarray) -> np.ndarray:
        """The optimal value of the eq. (15) objective, ``||K_j||^2 + lam ||sigma_j||^2 =
        b^T (H_j H_j^T + D)^{-1} b``, for every dataset [M] (arguments as :meth:`scores`)."""
        return self._squared_norms(self._W, u_window, y_window)

    def _squared_norms(self, stacked: np.ndarray, u_window, y_window) -> np.ndarray:
        """``||A_j b||^2`` [M] for the stacked ``A_j`` [M k, k] and the window b."""
        v = np.dot(stacked, self._window(u_window, y_window))
        v *= v
        return np.add.reduce(v.reshape(self._n, -1), axis=1)

    def _window(self, u_window: np.ndarray, y_window: np.ndarray) -> np.ndarray:
        """b = [u_window; y_window] flattened, checked."""
        u = np.asarray(u_window, dtype=float)
        y = np.asarray(y_window, dtype=float)
        L, m, c = self.window, self.m, self.c
        if u.shape != (L, m) or y.shape != (L, c):
            raise ValueError(
                f"windows must be shaped u [{L}, {m}] and y [{L}, {c}], got {u.shape}, {y.shape}"
            )
        b = self._b
        b[: L * m] = u.ravel()
        b[L * m :] = y.ravel()
        if not np.isfinite(b).all():
            raise ValueError("u_window or y_window contains NaN or inf")
        return b

    def select(self, u_window: np.ndarray, y_window: np.ndarray) -> int:
        """Index of the dataset with the smallest ``||K_j||``."""
        return int(np.argmin(self.scores(u_window, y_window)))


def _score_matrices(R: np.ndarray, sqrt_d: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
    """``T = R (R^T R + D)^{-1}`` [r, k] (``K = Q T b``) and ``W = R_W^{-T}`` [k, k] with
    ``b^T (R^T R + D)^{-1} b = ||W b||^2``, for ``D = diag(sqrt_d^2)``, without forming R^T R.

    ``[R; D^(1/2)] = [Q_1; Q_2] R_W`` gives ``R^T R + D = R_W^T R_W`` and ``R = Q_1 R_W``, so
    ``T = Q_1 R_W^{-T}``: the conditioning is that of R_W, the square root of the Gram's.
    """
    Q, R_w = scipy.linalg.qr(np.vstack([R, np.diag(sqrt_d)]), mode="economic")
    diag = np.abs(np.diag(R_w))
    if diag.min() <= diag.max() * R_w.shape[0] * np.finfo(float).eps:
        raise ValueError(
            f"dataset {j}: inputs are not persistently exciting of order L (the input part of "
            "its Hankel Gram matrix is singular)"
        )
    W = scipy.linalg.solve_triangular(R_w, np.eye(len(R_w)), trans="T")
    return Q[: R.shape[0]] @ W, W


CRITERIA = ("prediction", "objective", "k_norm")
"""Online selection criteria (see :class:`SelectingController`):

* ``"k_norm"``: eq. (15) as written, ``||K_j||`` of the last ``window`` samples;
* ``"objective"``: the optimal value of the whole eq. (15) objective,
  ``||K_j||^2 + lam ||sigma_j||^2 = b^T (H_j H_j^T + D)^{-1} b``;
* ``"prediction"``: what the MPC needs, the squared error of each dataset's own
  ``horizon``-step prediction (its DDMPC predictor, fed the inputs that were then applied)
  against the outputs measured since, [unit(y)^2].
"""


class Vote:
    """Scores summed over the last ``steps`` calls, and a choice with hysteresis.

    Args:
        n_datasets: M.
        steps: how many recent per-step scores [M] are summed (the vote).
        switch_margin: switch only when the best sum is below ``(1 - switch_margin)`` times
            the current dataset's (a tie, e.g. at rest where every score is 0, keeps it).
        initial_index: the choice before any vote.
    """

    def __init__(self, n_datasets: int, steps: int, switch_margin: float, initial_index: int):
        if not (isinstance(steps, int) and steps >= 1):
            raise ValueError(f"vote steps must be a positive integer, got {steps!r}")
        if not 0.0 <= switch_margin < 1.0:
            raise ValueError(f"switch_margin must be in [0, 1), got {switch_margin!r}")
        if not 0 <= initial_index < n_datasets:
            raise ValueError(f"initial_index {initial_index} outside 0..{n_datasets - 1}")
        self.switch_margin = float(switch_margin)
        self.index = initial_index
        self.switches = 0
        self._ring = np.zeros((steps, n_datasets))
        self._k = 0
        self.sums = np.zeros(n_datasets)

    def update(self, scores: np.ndarray) -> int:
        """Add one step's scores [M]; returns the (possibly new) choice."""
        slot = self._k % len(self._ring)
        self.sums += scores - self._ring[slot]
        self._ring[slot] = scores
        self._k += 1
        if self._k % len(self._ring) == 0:  # re-sum now and then: no drift from round-off
            self.sums = self._ring.sum(axis=0)
        best = int(self.sums.argmin())
        if self.sums[best] < (1.0 - self.switch_margin) * self.sums[self.index]:
            self.index = best
            self.switches += 1
        return self.index


class SelectingController:
    """One DDMPC (and optionally one inverse model) per dataset, switched online.

    Every ``reselect_every`` calls of :meth:`solve` (None: never, ``initial_index`` stays,
    e.g. chosen beforehand from an excitation probe) each dataset gets a score by
    ``criterion`` (:data:`CRITERIA`) from the recent closed-loop samples; the scores of the
    last ``vote_steps`` scoring calls are summed (:class:`Vote`) and the smallest sum wins,
    with the hysteresis ``switch_margin``. From a switch on, the DDMPC (its G) and inverse
    model of the new dataset are used; each DDMPC keeps its own OSQP workspace, so a switch
    costs nothing.

    The data's factors are built once per dataset: the Gram factor of the DDMPC's data at
    depth ``n_ini + horizon`` gives its predictor, which the ``"prediction"`` criterion uses
    as is; the eq. (15) criteria need the factor of ``(u, y)`` at depth ``window``, which is
    the DDMPC's own when ``settings.eq12`` and ``window == n_ini + horizon``.

    Args:
        datasets: M pairs ``(u [N_j, m], y [N_j, c])`` (paired as the DDMPC expects).
        n_ini, horizon: DDMPC horizons.
        criterion: one of :data:`CRITERIA`.
        window: eq. (15) window L (``"k_norm"``, ``"objective"``).
        vote_steps: scoring calls summed per choice.
        reselect_every: calls between scorings (1 = every step; None = never).
        slack_weight: eq. (15) slack weight (see :class:`DataSelector`).
        inverse_models: optional M callables joint angles [B, c] -> motor angles [B, m]; with
            them and ``dt``, ``u_ref`` defaults to the finite difference of the motor angles
            along the reference (a feed-forward velocity), clipped to the input box.
        dt: control period [s], needed with ``inverse_models``.
        initial_index: dataset used before the first choice.
        switch_margin: hysteresis of the vote (see :class:`Vote`).
        settings: every DDMPC's settings (:class:`~controllers.ddmpc_settings.DDMPCSettings`:
            form, weights, bounds, regularization, slack and OSQP settings;
            ``settings.n_states`` is not used).
    """

    def __init__(
        self,
        datasets: Sequence[tuple[np.ndarray, np.ndarray]],
        *,
        n_ini: int = 2,
        horizon: int = 6,
        criterion: str = "prediction",
        window: int = 8,
        vote_steps: int = 1,
        reselect_every: int | None = 1,
        slack_weight: float = 1e4,
        inverse_models: Sequence[InverseModel] | None = None,
        dt: float | None = None,
        initial_index: int = 0,
        switch_margin: float = 0.0,
        settings: DDMPCSettings = DEFAULT_SETTINGS,
    ) -> None:
        if criterion not in CRITERIA:
            raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
        settings = checked(settings)
        if reselect_every is not None and not (
            isinstance(reselect_every, int) and reselect_every >= 1
        ):
            raise ValueError(
                f"reselect_every must be a positive integer or None, got {reselect_every!r}"
            )
        if inverse_models is not None:
            if len(inverse_models) != len(datasets):
                raise ValueError(
                    f"{len(inverse_models)} inverse models for {len(datasets)} datasets"
                )
            if dt is None or not dt > 0:
                raise ValueError("inverse_models need the control period dt > 0")
        if len(datasets) == 0:
            raise ValueError("SelectingController needs at least one dataset")
        self.vote = Vote(len(datasets), vote_steps, switch_margin, initial_index)
        L = n_ini + horizon
        m, c = np.shape(datasets[0][0])[-1], np.shape(datasets[0][1])[-1]
        self.mpcs: list[DDMPC] = []
        sel_factors = []
        for j, (u, y) in enumerate(datasets):
            try:
                (seg,) = model_segments(
                    [(np.asarray(u, float), np.asarray(y, float))], settings.eq12
                )
                factor = hankel_r_factor([seg], L)
                mpc = DDMPC.from_factor(
                    factor,
                    m,
                    c,
                    n_ini,
                    horizon,
                    n_columns=seg[0].shape[0] - L + 1,
                    settings=settings,
                )
                self.mpcs.append(mpc)
                if criterion != "prediction":
                    shared = settings.eq12 and window == L
                    sel_factors.append(factor if shared else hankel_r_factor([(u, y)], window))
            except ValueError as err:
                raise ValueError(f"dataset {j}: {err}") from None
        self.criterion = criterion
        self.selector = (
            DataSelector.from_factors(sel_factors, m, c, window, slack_weight)
            if sel_factors
            else None
        )
        n_past = self.mpcs[0].n_past
        if criterion == "prediction":
            # Every dataset's replay matrix stacked [M l c, .]: one mat-vec gives the errors
            # of all predictors on the last horizon steps.
            self._E = np.vstack([p.replay_matrix() for p in self.mpcs])
            self._z = np.empty(self._E.shape[1])
            self.n_past = n_past + horizon
        else:
            self.n_past = max(window, n_past)
        self.inverse_models = None if inverse_models is None else list(inverse_models)
        self.dt = dt
        self.reselect_every = reselect_every
        self.scores: np.ndarray | None = None  # voted sums [M] of the last scoring (a new array)
        self._calls = 0

    @property
    def n_datasets(self) -> int:
        """M."""
        return len(self.mpcs)

    @property
    def index(self) -> int:
        """The dataset in use."""
        return self.vote.index

    @property
    def switches(self) -> int:
        """Changes of dataset so far."""
        return self.vote.switches

    @property
    def mpc(self) -> DDMPC:
        """The DDMPC of the currently selected dataset."""
        return self.mpcs[self.index]

    def step_scores(self, u_past: np.ndarray, y_past: np.ndarray) -> np.ndarray:
        """This step's score of every dataset [M] by the criterion (smaller is better), from
        the last ``n_past`` inputs [T, m] and outputs [T, c] (oldest first)."""
        if self.criterion == "prediction":
            mpc, z = self.mpc, self._z
            u_win, y_win = u_past[-(mpc.n_ini + mpc.horizon) :], y_past[-self.n_past :]
            z[: u_win.size] = u_win.ravel()
            z[u_win.size :] = y_win.ravel()
            if not np.isfinite(z).all():
                raise ValueError("u_past or y_past contains NaN or inf")
            err = np.dot(self._E, z)  # [M l c]
            err *= err
            return np.add.reduce(err.reshape(self.n_datasets, -1), axis=1)
        L = self.selector.window
        if self.criterion == "objective":
            return self.selector.objectives(u_past[-L:], y_past[-L:])
        return self.selector.scores(u_past[-L:], y_past[-L:])

    def solve(
        self,
        u_past: np.ndarray,
        y_past: np.ndarray,
        y_ref: np.ndarray,
        u_ref: np.ndarray | None = None,
        y_terminal: np.ndarray | None = None,
        y_ref_now: np.ndarray | None = None,
    ) -> MPCResult:
        """Score and vote if due, then solve the selected DDMPC.

        Args:
            u_past, y_past: the last ``n_past`` (or more) input and output samples
                [T, m], [T, c], oldest first.
            y_ref, u_ref, y_terminal: as :meth:`DDMPC.solve`.
            y_ref_now: reference at the current step [c], the start of the finite difference
                that gives ``u_ref`` from the inverse model (default: ``y_ref``'s first row,
                i.e. no feed-forward on the first step).
        """
        u_past = np.asarray(u_past, dtype=float)
        y_past = np.asarray(y_past, dtype=float)
        if u_past.ndim != 2 or y_past.ndim != 2 or min(len(u_past), len(y_past)) < self.n_past:
            raise ValueError(
                f"u_past, y_past need at least {self.n_past} samples shaped [T, m], [T, c]; "
                f"got {u_past.shape}, {y_past.shape}"
            )
        u_past, y_past = u_past[-self.n_past :], y_past[-self.n_past :]
        if self.reselect_every is not None and self._calls % self.reselect_every == 0:
            self.vote.update(self.step_scores(u_past, y_past))
            self.scores = self.vote.sums.copy()
        self._calls += 1
        mpc = self.mpc
        if u_ref is None and self.inverse_models is not None:
            u_ref = self._feedforward(np.asarray(y_ref, dtype=float), y_ref_now)
        return mpc.solve(u_past, y_past, y_ref, u_ref, y_terminal)

    def _feedforward(self, y_ref: np.ndarray, y_ref_now: np.ndarray | None) -> np.ndarray:
        """Motor velocities [horizon, m] along the reference from the selected inverse model."""
        mpc = self.mpc
        refs = np.broadcast_to(y_ref, (mpc.horizon, mpc.c)) if y_ref.ndim == 1 else y_ref
        start = refs[0] if y_ref_now is None else y_ref_now
        return feedforward_velocity(
            self.inverse_models[self.index], start, refs, self.dt, mpc.u_min, mpc.u_max
        )
