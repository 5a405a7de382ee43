"""The data selection algorithm on the twin (paper Sec. IV-D, V-A, Table II).

As in the paper, the arm at an unknown payload is excited for a while and its samples are
scored against every stored dataset with eq. (15); the dataset with the smallest ``||K_j||``
is the one that best explains the behaviour. Scores are averaged over sliding windows of the
probe (each window is one eq. (15) problem).

:func:`fcra_sim.control.probe.identify` is the paper's probe before a task (production code,
in ``control``); :func:`dsa_table` is Table II, :func:`payload_switch` measures how fast
the selection follows a payload that changes during excitation. During a task the controllers
select online from the closed loop instead (:class:`controllers.SelectingController`; its
default criterion scores each dataset's prediction error, what the MPC needs, rather than the
load). :func:`predictor_fit`, :func:`tracking_by_dataset` and :func:`feedforward_ablation`
measure why the dataset of the matching load is not always the one that tracks best.
"""

from __future__ import annotations

import itertools

import numpy as np

from controllers.ddmpc import DDMPC
from controllers.ddmpc_settings import DEFAULT_SETTINGS, DDMPCSettings
from controllers.weights import MPCWeights
from fcra_sim.config import ArmConfig
from fcra_sim.control.episode import episode
from fcra_sim.control.policies import (
    fixed_mpc,
    io_pairs,
)
from fcra_sim.control.probe import guard_for, probe, selector_for, window_scores
from fcra_sim.control.tasks import task_reference
from fcra_sim.datasets.dataset import Dataset
from fcra_sim.twin.sim_arm import SimArm

PAPER_PAYLOADS = (0.032, 1.092, 2.088)
"""The payloads of the paper's Table II runs, kg."""


def dsa_table(
    datasets: list[Dataset],
    payloads=PAPER_PAYLOADS,
    seconds: float = 20.0,
    seed: int = 100,
    cfg: ArmConfig | None = None,
) -> dict:
    """Paper Table II on the twin: mean ``||K_j||`` of a probe at each payload, and the pick.

    Returns:
        ``{"loads_kg": [...], "runs": [{"payload_kg", "scores", "selected",
        "selected_load_kg", "window_accuracy"}]}``; ``window_accuracy`` is the share of single
        windows whose own argmin is the dataset nearest the true payload.
    """
    cfg = cfg or ArmConfig()
    loads = [d.payload for d in datasets]
    selector = selector_for(datasets)
    runs = []
    for i, payload in enumerate(payloads):
        with SimArm(cfg, payload=payload, seed=seed + i) as arm:
            u, y = probe(arm, round(seconds / arm.dt), seed + i, guard_for(datasets[0]))
        scores = window_scores(selector, u, y)
        mean = scores.mean(axis=0)
        nearest = int(np.argmin(np.abs(np.array(loads) - payload)))
        runs.append(
            {
                "payload_kg": payload,
                "scores": mean.tolist(),
                "selected": int(np.argmin(mean)),
                "selected_load_kg": loads[int(np.argmin(mean))],
                "nearest_load_kg": loads[nearest],
                "window_accuracy": float(np.mean(scores.argmin(axis=1) == nearest)),
            }
        )
    return {"loads_kg": loads, "window": selector.window, "runs": runs}


def payload_switch(
    datasets: list[Dataset],
    before: float = 0.0,
    after: float = 2.0,
    switch_time: float = 10.0,
    total_time: float = 20.0,
    vote_time: float = 0.2,
    seed: int = 7,
    cfg: ArmConfig | None = None,
) -> dict:
    """Excite the twin, change the payload at ``switch_time``: how fast the selection follows.

    The running choice is the dataset with the smallest ``||K_j||`` summed over the windows of
    the last ``vote_time`` s (windows one sample apart). Returns the choice per step and, from
    the switch on: ``delay_s``, until the choice first is the dataset nearest ``after`` (None
    if never); ``settle_s``, until it stays within 0.5 kg of ``after``; ``accuracy_after_2s``,
    the share of choices on target from 2 s after the switch. The sudden load makes the arm
    ring for about a second (see ``fcra twin-report``), which no stored dataset explains.
    """
    cfg = cfg or ArmConfig()
    selector = selector_for(datasets)
    loads = np.array([d.payload for d in datasets])
    with SimArm(cfg, payload=before, seed=seed) as arm:
        n1 = round(switch_time / arm.dt)
        guard = guard_for(datasets[0])
        u1, y1 = probe(arm, n1 + 1, seed, guard)
        arm.set_payload(after)
        u2, y2 = probe(arm, round((total_time - switch_time) / arm.dt) + 1, seed + 1, guard)
    u, y = np.vstack([u1, u2]), np.vstack([y1, y2])
    scores = window_scores(selector, u, y, stride=1)  # [W, M]
    votes = max(round(vote_time / cfg.control_dt), 1)
    sums = np.cumsum(np.vstack([np.zeros(len(loads)), scores]), axis=0)
    first = np.maximum(np.arange(len(scores)) - votes + 1, 0)
    choice = (sums[1:] - sums[first]).argmin(axis=1)
    target = int(np.argmin(np.abs(loads - after)))
    end_of_window = np.arange(len(scores)) + selector.window  # last sample of each window
    after_switch = end_of_window > n1

    def since_switch(k: int) -> float:
        return float((end_of_window[k] - n1) * cfg.control_dt)

    hits = np.flatnonzero(after_switch & (choice == target))
    off = np.flatnonzero(after_switch & (np.abs(loads[choice] - after) > 0.5))
    stays = int(np.flatnonzero(after_switch)[0]) if not off.size else off[-1] + 1
    settled = end_of_window > n1 + round(2.0 / cfg.control_dt)
    return {
        "delay_s": since_switch(hits[0]) if hits.size else None,
        "settle_s": since_switch(stays) if stays < len(choice) else None,
        "accuracy_after_2s": float(np.mean(choice[settled] == target)),
        "accuracy_before": float(
            np.mean(choice[end_of_window <= n1] == int(np.argmin(np.abs(loads - before))))
        ),
        "before_kg": before,
        "after_kg": after,
        "target_index": target,
        "choice": choice.tolist(),
        "time_s": (end_of_window * cfg.control_dt).tolist(),
    }


def predictor_fit(
    datasets: list[Dataset],
    n_ini: int = 2,
    horizon: int = 6,
    holdout: float = 0.25,
    rest_points: int = 200,
) -> list[dict]:
    """How well a linear predictor explains each dataset, in both DDMPC formulations.

    Each dataset's DDMPC predictor is fitted on its first ``1 - holdout`` share and scored
    on the rest (windows one sample apart, the inputs that were applied):

    * ``rms_mdeg``: RMS error of the ``horizon``-step prediction, millidegrees, per form
      (``"paper"``: eq. 12 on (u, y); ``"velocity"``: on (u, dy));
    * ``rest_drift_mdeg``: the paper form's predicted motion at rest, ``|y_l - y_0|`` for
      ``u = 0`` and the outputs held at ``rest_points`` positions of the dataset (mean over
      joints and positions, millidegrees): a real arm at rest stays put, so this is the part
      of the fit that follows the output *level* (the velocity form's is 0 by construction).

    Returns one dict per dataset: ``payload_kg``, ``rms_mdeg`` {form: value},
    ``rest_drift_mdeg``.
    """
    out = []
    for d in datasets:
        u, y = io_pairs(d.u, d.y)
        split = round(len(u) * (1 - holdout))
        row: dict = {"payload_kg": d.payload, "rms_mdeg": {}}
        for form, settings in (("paper", DDMPCSettings.paper()), ("velocity", DDMPCSettings())):
            mpc = DDMPC(u[:split], y[:split], n_ini, horizon, settings=settings)
            n = mpc.n_past
            errs = [
                mpc.predict(u[t - n : t], y[t - n : t], u[t : t + horizon]) - y[t : t + horizon]
                for t in range(split + n, len(u) - horizon + 1)
            ]
            row["rms_mdeg"][form] = float(np.degrees(np.sqrt(np.mean(np.square(errs)))) * 1e3)
            if settings.eq12:
                rng = np.random.default_rng(0)
                still = y[rng.choice(split, rest_points, replace=False)]
                zero_u, zero_f = np.zeros((n, u.shape[1])), np.zeros((horizon, u.shape[1]))
                drift = [mpc.predict(zero_u, np.tile(y0, (n, 1)), zero_f)[-1] - y0 for y0 in still]
                row["rest_drift_mdeg"] = float(np.degrees(np.mean(np.abs(drift))) * 1e3)
        out.append(row)
    return out


def tracking_by_dataset(
    datasets: list[Dataset],
    payload: float,
    task: str = "five",
    n_ini: int = 2,
    settings: DDMPCSettings = DEFAULT_SETTINGS,
    seed: int = 5,
    cfg: ArmConfig | None = None,
    *,
    tension_free: bool | None = None,
) -> list[dict]:
    """DDMPC on each single dataset tracking ``task`` on the twin at ``payload``: which data
    track best (the oracle an online selection is measured against), with ``settings``
    (:meth:`~controllers.DDMPCSettings.paper`: the paper's method) and the feed-forward
    tension-free as ``tension_free`` says (None: unless ``settings.eq12``; see
    :func:`~fcra_sim.control.policies.fixed_mpc`).

    Returns one dict per dataset: ``data_kg`` and the run's
    :meth:`~fcra_sim.loop.RunResult.metrics`.
    """
    cfg = cfg or ArmConfig()
    out = []
    for d in datasets:
        result = episode(
            SimArm(cfg, payload=payload, seed=seed),
            lambda arm, d=d: fixed_mpc(
                d, arm.u_max, arm.dt, n_ini=n_ini, settings=settings, tension_free=tension_free
            ),
            lambda start: task_reference(task, cfg, start),
        )
        out.append({"data_kg": d.payload, **result.metrics()})
    return out


def feedforward_ablation(
    datasets: list[Dataset],
    payload: float,
    task: str = "five",
    seed: int = 5,
    cfg: ArmConfig | None = None,
) -> list[dict]:
    """What the feed-forward and the R weight do to each dataset's DDMPC at ``payload``.

    For every dataset, the velocity-form DDMPC on it alone tracks ``task`` four ways
    (:func:`tracking_by_dataset`): the inverse model's least-squares fit as is (the paper's
    feed-forward) or tension-free (:func:`~fcra_sim.control.policies.feedforward_inverse`,
    the default), each with the paper's weights (R = 70) and with
    :meth:`~controllers.weights.MPCWeights.velocity_form` (R = 14, the default).

    Returns one dict per variant and dataset: ``feedforward`` ("fit" or "tension-free"),
    ``R``, ``data_kg`` and the run's :meth:`~fcra_sim.loop.RunResult.metrics`.
    """
    out = []
    for tension_free, weights in itertools.product(
        (False, True), (MPCWeights.paper(), MPCWeights.velocity_form())
    ):
        runs = tracking_by_dataset(
            datasets, payload, task, settings=DDMPCSettings(weights=weights), seed=seed,
            cfg=cfg, tension_free=tension_free,
        )  # fmt: skip
        feedforward = "tension-free" if tension_free else "fit"
        out += [{"feedforward": feedforward, "R": float(weights.R), **run} for run in runs]
    return out
