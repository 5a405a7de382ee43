"""The policies of the closed loop (:func:`fcra_sim.loop.run`) and the ways to build them from
stored datasets, trained inverse MLPs and tuned PID gains files.

* :class:`MPCPolicy`: a DDMPC (or DeePC, or the online-selecting controller) with its past
  window and the feed-forward ``u_tar``; :func:`selecting_mpc` and :func:`fixed_mpc`
  build it from datasets, so ``fcra run``, ``fcra demo``, ``fcra compare``
  and ``fcra reproduce`` build the controllers the same way.
* :class:`PIDPolicy`, :class:`ScheduledPIDPolicy`: the joint-space PID baseline, from the
  gains files of ``fcra tune-pid`` (:func:`pid_policy`, :func:`scheduled_pid_policy`).

Alignment. Datasets store ``y[t]`` measured before ``u[t]`` (see :mod:`fcra_sim.datasets`).
DDMPC is built on the pairs ``(u[t], y[t + 1])``, the output *after* each input
(:func:`io_pairs`), so its past window ends with the measurement just taken and its
prediction ``y_1..y_l`` is the outputs after ``u_1..u_l``.

Weights. :class:`controllers.MPCWeights` holds them; the paper's numbers are stated with the
joint angles in degrees, and :meth:`~controllers.MPCWeights.paper` (the weights of
:meth:`~controllers.DDMPCSettings.paper`) converts them to SI, so a DDMPC on the datasets'
radians is right as built.

The R term tracks ``u_tar``: the inverse model maps the joint reference over the horizon to
motor angles, and ``u_tar`` is their finite difference along the reference (a feed-forward
velocity, zero once the reference is still). It is not a feedback on the measured motor
angles: with hysteresis and payload sag the inverse model's angles are off by degrees, and
pulling the motors toward them would fight the Q term and leave a steady-state error.
Outside the paper's method (:meth:`controllers.DDMPCSettings.paper`, eq. 12) the inverse
model's motor angles are projected onto the motions that move joints
(:func:`feedforward_inverse`): a fit on loaded data also learns how the cables'
tension changes with the pose, and fed forward that part retensions the cables along the
path. With it every dataset's DDMPC tracks within about 20 % of the best at every payload;
without it the matching-load data never tracked best above 0.5 kg.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controllers.ddmpc import DDMPC
from controllers.ddmpc_settings import DEFAULT_SETTINGS, DDMPCSettings
from controllers.deepc import DeePC
from controllers.mlp import load_models
from controllers.pid import PID, GainSchedule, PIDGains
from controllers.selection import InverseModel, SelectingController, feedforward_velocity
from controllers.weights import MPCWeights
from fcra_sim import storage
from fcra_sim.arm import Arm, Observation
from fcra_sim.config import ArmConfig
from fcra_sim.datasets.dataset import Dataset
from fcra_sim.loop import StepInfo
from fcra_sim.twin.model import motor_joint_map


def paper_weights() -> dict[str, float | np.ndarray]:
    """The paper's DDMPC weights in SI as keywords ``{"Q", "R", "S", "F", "P"}``
    (:meth:`controllers.MPCWeights.paper`)."""
    return MPCWeights.paper().as_dict()


def io_pairs(u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dataset arrays -> DDMPC data: ``(u[:-1], y[1:])``, each output after its input."""
    return u[:-1], y[1:]


# -- policies --------------------------------------------------------------------------------
@dataclass
class LinearInverse:
    """Affine inverse model ``theta = [beta, 1] @ coef`` fitted on a dataset.

    A baseline for (and fallback without) the inverse MLP: the least-squares fit of measured
    motor angles [N, 3n] on joint angles [N, 2n].
    """

    coef: np.ndarray  # [2n + 1, 3n]

    @classmethod
    def fit(cls, joint_angles: np.ndarray, motor_angles: np.ndarray) -> LinearInverse:
        X = np.column_stack([joint_angles, np.ones(len(joint_angles))])
        coef, *_ = np.linalg.lstsq(X, motor_angles, rcond=None)
        return cls(coef)

    def __call__(self, beta: np.ndarray) -> np.ndarray:
        """Joint angles [B, 2n] (or [2n]) -> motor angles [B, 3n], rad."""
        beta = np.asarray(beta, dtype=float)
        out = np.dot(beta.reshape(-1, beta.shape[-1]), self.coef[:-1])
        out += self.coef[-1]
        return out


@dataclass
class MPCPolicy:
    """DDMPC on the arm: keeps the past window and the feed-forward reference.

    Args:
        controller: one :class:`~controllers.DDMPC` (or :class:`~controllers.deepc.DeePC`),
            or a :class:`~controllers.selection.SelectingController` (online selection over
            several datasets, with its own inverse models; its choice and voted scores are
            recorded in every :class:`StepInfo`).
        dt: control period, s.
        u_max: [m] motor limits, rad/s.
        inverse: joint angles -> motor angles for u_tar of a plain DDMPC; None gives
            u_tar = 0 (ignored for a SelectingController, which holds one per dataset).
    """

    controller: DDMPC | DeePC | SelectingController
    dt: float
    u_max: np.ndarray
    inverse: InverseModel | None = None
    _u_hist: np.ndarray = field(init=False, repr=False)
    _y_hist: np.ndarray = field(init=False, repr=False)
    _y_ref_now: np.ndarray = field(init=False, repr=False)

    @property
    def _selecting(self) -> bool:
        return isinstance(self.controller, SelectingController)

    @property
    def horizon(self) -> int:
        return self.controller.mpc.horizon if self._selecting else self.controller.horizon

    def reset(self, obs: Observation) -> None:
        n_past = self.controller.n_past
        m = len(self.u_max)
        self._u_hist = np.zeros((n_past, m))
        self._y_hist = np.repeat(obs.joint_angles[None], n_past, axis=0)
        self._y_ref_now = obs.joint_angles.copy()

    def act(
        self, obs: Observation, u_last: np.ndarray, y_ref: np.ndarray, y_ter: np.ndarray
    ) -> StepInfo:
        self._u_hist[:-1] = self._u_hist[1:]  # shift the past window in place
        self._y_hist[:-1] = self._y_hist[1:]
        self._u_hist[-1] = u_last
        self._y_hist[-1] = obs.joint_angles
        y_ref_now, self._y_ref_now = self._y_ref_now, y_ref[0]
        if self._selecting:
            ctrl = self.controller
            res = ctrl.solve(
                self._u_hist, self._y_hist, y_ref, y_terminal=y_ter, y_ref_now=y_ref_now
            )
            return StepInfo(
                u=res.command,
                solve_time=res.solve_time,
                status=res.status,
                choice=ctrl.index,
                scores=ctrl.scores,  # a new array at every scoring, never changed in place
            )
        u_ref = None
        if self.inverse is not None:
            u_ref = feedforward_velocity(
                self.inverse, y_ref_now, y_ref, self.dt, -self.u_max, self.u_max
            )
        res = self.controller.solve(
            self._u_hist, self._y_hist, y_ref, u_ref=u_ref, y_terminal=y_ter
        )
        return StepInfo(
            u=res.command,
            u_ref=None if u_ref is None else u_ref[0],
            solve_time=res.solve_time,
            status=res.status,
        )


@dataclass
class PIDPolicy:
    """The joint-space PID baseline on the arm, with the reference velocity as feed-forward.

    It sees the same reference as the MPC: the target of the next observation, and the
    reference's rate towards it.
    """

    pid: PID
    dt: float
    horizon: int = 1
    _y_ref_now: np.ndarray = field(init=False, repr=False)

    def reset(self, obs: Observation) -> None:
        self.pid.reset()
        self._y_ref_now = obs.joint_angles.copy()

    def act(
        self, obs: Observation, u_last: np.ndarray, y_ref: np.ndarray, y_ter: np.ndarray
    ) -> StepInfo:
        rate = (y_ref[0] - self._y_ref_now) / self.dt
        self._y_ref_now = y_ref[0]
        return StepInfo(u=self.pid.step(obs.joint_angles, y_ref[0], rate))


@functools.lru_cache(maxsize=8)
def tension_free_projector(cfg: ArmConfig) -> np.ndarray:
    """[3n, 3n] orthogonal projector of motor angles onto the range of the arm's kinematic
    map (:func:`~fcra_sim.twin.model.motor_joint_map`): the motor motions that move joints.
    Its complement (one direction per joint: its three cables pulled together) changes only
    the cables' tension. Read-only, kept per config."""
    basis, _ = np.linalg.qr(motor_joint_map(cfg))
    projector = basis @ basis.T
    projector.setflags(write=False)
    return projector


def _projector_of(dataset: Dataset) -> np.ndarray:
    """:func:`tension_free_projector` of the arm that recorded ``dataset`` (its
    ``arm_config``; the default arm of its size without one)."""
    cfg = dataset.arm_config or ArmConfig(n_segments=dataset.n_motors // 3)
    return tension_free_projector(cfg)


def feedforward_inverse(
    datasets: Dataset | Sequence[Dataset], tension_free: bool = True
) -> LinearInverse:
    """The affine inverse model of the feed-forward ``u_tar``, fitted on ``datasets`` (pooled).

    Without ``tension_free`` (the paper's) it is the least-squares fit as is. With it its motor
    angles are projected onto the motions that move joints (:func:`tension_free_projector`, the
    arm of the first dataset's ``arm_config``, the default arm without one): under a payload the
    cables' tension changes with the pose (gravity sag), the fit learns that part too, and fed
    forward it retensions the cables along the path, which the feedback must then undo. On the
    twin (``fcra compare``) this cuts the error of the matching-load data's DDMPC at heavy
    payloads; every dataset's DDMPC then tracks within about 20 % of the best.
    """
    used = [datasets] if isinstance(datasets, Dataset) else list(datasets)
    fit = LinearInverse.fit(
        np.vstack([d.y for d in used]), np.vstack([d.motor_angles for d in used])
    )
    if not tension_free:
        return fit
    return LinearInverse(fit.coef @ _projector_of(used[0]))


def make_mpc(
    u: np.ndarray | Sequence[tuple[np.ndarray, np.ndarray]],
    y: np.ndarray | None,
    u_max: np.ndarray,
    n_ini: int = 2,
    horizon: int = 6,
    y_limit: float | None = None,
    settings: DDMPCSettings = DEFAULT_SETTINGS,
) -> DDMPC:
    """A DDMPC with ``settings`` (:class:`controllers.DDMPCSettings`; the default is the
    offset-free velocity form, :meth:`~controllers.DDMPCSettings.paper` eq. 12 as written)
    and on top of them the motor box ``+-u_max`` and (optionally) a soft joint box of
    +-``y_limit`` rad."""
    settings = settings.box(u_max)
    if y_limit is not None:
        settings = settings.replace(y_min=-y_limit, y_max=y_limit)
    return DDMPC(u, y, n_ini=n_ini, horizon=horizon, settings=settings)


# -- PID gains files
def _read(path: Path) -> dict:
    data = storage.read_document(path, "PID gains file")
    if not isinstance(data, dict) or "joint_to_motor" not in data:
        raise ValueError(f"{path}: no joint_to_motor map; make it with `fcra tune-pid`")
    return data


def load_pid(path: Path, dt: float, u_max: np.ndarray) -> PID:
    """A fixed-gain PID from a gains file of ``fcra tune-pid``
    (:meth:`fcra_sim.experiments.pid_tuning.TuningResult.save`: the ``PIDGains`` fields and
    the map ``joint_to_motor`` M [m, c])."""
    data = _read(path)
    if "schedule" in data:
        raise ValueError(f"{path}: a gain schedule; load it with scheduled_pid_policy")
    return PID(PIDGains.load(path), np.array(data["joint_to_motor"]), dt, -u_max, u_max)


def load_schedule(path: Path) -> tuple[GainSchedule, np.ndarray]:
    """(schedule, M [m, c]) from a gain-schedule file of ``fcra tune-pid --schedule``
    (:meth:`fcra_sim.experiments.pid_tuning.ScheduleResult.save`)."""
    data = _read(path)
    return GainSchedule.from_dict(data, str(path)), np.array(data["joint_to_motor"])


@dataclass
class ScheduledPIDPolicy(PIDPolicy):
    """:class:`PIDPolicy` whose gains follow the known payload.

    Args:
        schedule: the gain schedule.
        payload: callable returning the current payload, kg (the payload is *known*: on the
            twin, ``lambda: arm.payload``); read every period, so a load change is followed
            from the next period on, bumplessly (:meth:`controllers.pid.PID.set_gains`).
    """

    schedule: GainSchedule | None = None
    payload: Callable[[], float] | None = None
    _current: float = field(default=float("nan"), init=False, repr=False)

    def __post_init__(self) -> None:
        if self.schedule is None or self.payload is None:
            raise ValueError("ScheduledPIDPolicy needs a schedule and a payload source")

    def reset(self, obs: Observation) -> None:
        self._current = float("nan")
        self._follow()
        super().reset(obs)

    def act(
        self, obs: Observation, u_last: np.ndarray, y_ref: np.ndarray, y_ter: np.ndarray
    ) -> StepInfo:
        self._follow()
        return super().act(obs, u_last, y_ref, y_ter)

    def _follow(self) -> None:
        mass = float(self.payload())
        if mass != self._current:
            self.pid.set_gains(self.schedule.at(mass))
            self._current = mass


def scheduled_pid_policy(path: Path, arm: Arm) -> ScheduledPIDPolicy:
    """The gain-scheduled PID of ``path`` on ``arm``, reading its payload every period (the
    payload must be known: ``arm.simulation()`` gives it, else ValueError)."""
    sim = arm.simulation()
    if sim is None:
        raise ValueError(
            f"{path}: a gain-scheduled PID needs the payload known; {type(arm).__name__} "
            "is not a simulation"
        )
    schedule, M = load_schedule(path)
    pid = PID(schedule.at(sim.payload), M, arm.dt, -arm.u_max, arm.u_max)
    return ScheduledPIDPolicy(pid, arm.dt, schedule=schedule, payload=lambda: sim.payload)


# -- from datasets
def inverse_models(
    datasets: list[Dataset], models_dir: Path | None = None, tension_free: bool = True
) -> list:
    """One inverse model per dataset for the feed-forward: the trained MLPs of
    ``models_dir`` (``fcra train``), or :func:`feedforward_inverse` of each dataset when no
    folder is given. With ``tension_free`` the MLPs' motor angles are projected onto the
    motions that move joints too (:func:`tension_free_projector`)."""
    if models_dir is None:
        return [feedforward_inverse(d, tension_free) for d in datasets]
    models = load_models(models_dir, "inverse")
    if len(models) != len(datasets):
        raise ValueError(
            f"{models_dir}: {len(models)} inverse models for {len(datasets)} datasets; "
            "train them with `fcra train --data <the datasets> --out <folder>`"
        )
    if not tension_free:
        return models
    projector = _projector_of(datasets[0])
    return [Projected(model, projector) for model in models]


@dataclass(frozen=True)
class Projected:
    """An inverse model whose motor angles [B, 3n] are multiplied by ``projector`` [3n, 3n]."""

    inverse: InverseModel
    projector: np.ndarray

    def __call__(self, beta: np.ndarray) -> np.ndarray:
        return np.asarray(self.inverse(beta)) @ self.projector


def limit(d: Dataset, samples: int | None) -> Dataset:
    """The first ``samples`` samples of ``d`` (all when None)."""
    return d if samples is None else d[:samples]


def selecting_mpc(
    datasets: list[Dataset],
    u_max: np.ndarray,
    dt: float,
    models_dir: Path | None = None,
    samples: int | None = None,
    n_ini: int = 2,
    horizon: int = 6,
    initial_index: int = 0,
    reselect_every: int | None = 1,
    *,
    criterion: str | None = None,
    vote_steps: int = 25,
    switch_margin: float = 0.3,
    window: int = 16,
    settings: DDMPCSettings = DEFAULT_SETTINGS,
) -> MPCPolicy:
    """DDMPC with online data selection: one G and one inverse model per dataset (paper
    Fig. 2), the dataset chosen during the task from the closed-loop samples.

    Args:
        datasets: the stored datasets (one per payload).
        u_max: [m] motor limits, rad/s.
        dt: control period, s.
        models_dir: trained inverse MLPs (``fcra train``); None: :func:`feedforward_inverse`
            of each dataset.
        samples: the first ``samples`` of each dataset (all when None).
        n_ini, horizon: DDMPC horizons.
        initial_index: the dataset to start with (e.g. from
            :func:`fcra_sim.control.probe.identify`).
        reselect_every: steps between scorings; None keeps ``initial_index`` for the whole
            task (the paper's use: a pick from a probe before the task).
        criterion: ``"prediction"`` (each dataset's ``horizon``-step prediction error on the
            recent closed loop), ``"objective"`` (the eq. (15) objective value) or
            ``"k_norm"`` (eq. (15) as written, ``||K_j||``); see
            :data:`controllers.selection.CRITERIA`. None: ``"k_norm"`` with
            ``settings.eq12``, else ``"prediction"`` (the best tracking of the three on the
            twin).
        vote_steps: scorings summed per choice (25 = 0.5 s at 50 Hz).
        switch_margin: hysteresis of a switch (see :class:`controllers.selection.Vote`):
            0.3, a switch needs a voted prediction error 30 % below the current one's. With
            the tension-free feed-forward every dataset's DDMPC tracks within about 20 % of
            the best, so a switch buys little, and one in the middle of a transient costs
            (after a 0 -> 2 kg pick-up 0.1 switched to a slower-recovering dataset and missed
            the 2 s recovery on one seed of three; ``fcra compare``).
        window: eq. (15) window for ``"objective"`` / ``"k_norm"``.
        settings: the DDMPCs' settings (the motor box ``+-u_max`` is set on top);
            :meth:`~controllers.DDMPCSettings.paper` is the paper's method: DDMPC on eq. (12)
            (``(u, y)``) instead of the offset-free velocity form, the inverse models' fit as
            is (not tension-free) and eq. (15)'s ``||K_j||`` as the default criterion.
    """
    if criterion is None:
        criterion = "k_norm" if settings.eq12 else "prediction"
    used = [limit(d, samples) for d in datasets]
    controller = SelectingController(
        [io_pairs(d.u, d.y) for d in used],
        n_ini=n_ini,
        horizon=horizon,
        criterion=criterion,
        window=window,
        vote_steps=vote_steps,
        switch_margin=switch_margin,
        reselect_every=reselect_every,
        inverse_models=inverse_models(used, models_dir, tension_free=not settings.eq12),
        dt=dt,
        initial_index=initial_index,
        settings=settings.box(u_max),
    )
    return MPCPolicy(controller, dt, u_max)


def fixed_mpc(
    data: Dataset | Sequence[Dataset],
    u_max: np.ndarray,
    dt: float,
    samples: int | None = None,
    n_ini: int = 2,
    horizon: int = 6,
    *,
    settings: DDMPCSettings = DEFAULT_SETTINGS,
    tension_free: bool | None = None,
) -> MPCPolicy:
    """DDMPC on fixed data, no selection: one dataset, or several pooled into one G (the
    paper's "all data" case, no window spanning two datasets). The feed-forward u_tar is
    :func:`feedforward_inverse` of the same data, tension-free as ``tension_free`` says (None:
    unless ``settings.eq12``). The other args as :func:`selecting_mpc`."""
    used = [limit(d, samples) for d in ([data] if isinstance(data, Dataset) else data)]
    pairs = [io_pairs(d.u, d.y) for d in used]
    mpc = make_mpc(pairs, None, u_max, n_ini, horizon, settings=settings)
    if tension_free is None:
        tension_free = not settings.eq12
    return MPCPolicy(mpc, dt, u_max, inverse=feedforward_inverse(used, tension_free))


def single_mpc(dataset: Dataset, *args, **kwargs) -> MPCPolicy:
    """Deprecated: :func:`fixed_mpc` of one dataset (the same arguments)."""
    warnings.warn("single_mpc is fixed_mpc(dataset, ...)", DeprecationWarning, stacklevel=2)
    return fixed_mpc(dataset, *args, **kwargs)


def pooled_mpc(datasets: Sequence[Dataset], *args, **kwargs) -> MPCPolicy:
    """Deprecated: :func:`fixed_mpc` of the datasets pooled (the same arguments)."""
    warnings.warn("pooled_mpc is fixed_mpc(datasets, ...)", DeprecationWarning, stacklevel=2)
    return fixed_mpc(datasets, *args, **kwargs)


def pid_policy(gains_file: Path, dt: float, u_max: np.ndarray) -> PIDPolicy:
    """The tuned PID of ``gains_file`` (``fcra tune-pid``)."""
    return PIDPolicy(load_pid(gains_file, dt, u_max), dt)


def nearest(datasets: list[Dataset], payload: float) -> int:
    """Index of the dataset whose payload is nearest ``payload``."""
    return int(np.argmin([abs(d.payload - payload) for d in datasets]))
