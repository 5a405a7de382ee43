"""The data selection algorithm's probe before a task (paper Sec. IV-D): excite the arm for a
few seconds, score every stored dataset on the probe with eq. (15), pick the best.

The arm at an unknown payload is excited (PRBS with the range guard) and its samples are
scored against every dataset; the dataset with the smallest ``||K_j||`` is the one that best
explains the behaviour. Scores are averaged over sliding windows of the probe (each window is
one eq. (15) problem). ``fcra run`` and ``fcra reproduce`` start the DDMPC on this pick;
:mod:`fcra_sim.experiments.dsa` measures it (the paper's Table II, a payload change).
"""

from __future__ import annotations

import numpy as np

from controllers.selection import DataSelector
from fcra_sim.arm import Arm
from fcra_sim.config import ArmConfig
from fcra_sim.control.policies import io_pairs
from fcra_sim.datasets.collection import collect_dataset
from fcra_sim.datasets.dataset import Dataset
from fcra_sim.datasets.excitation import RangeGuard, make_excitation


def selector_for(
    datasets: list[Dataset], window: int = 16, slack_weight: float = 1e4
) -> DataSelector:
    """A DataSelector over the datasets' DDMPC pairs (see
    :func:`fcra_sim.control.policies.io_pairs`)."""
    return DataSelector([io_pairs(d.u, d.y) for d in datasets], window, slack_weight)


def guard_for(dataset: Dataset) -> RangeGuard:
    """A range guard whose joint map is fitted on a stored dataset of the same arm, so a probe
    excites from its first sample instead of calibrating (the joint range of the dataset's
    ``arm_config``; of the default arm of its size without one, as recordings of other arms)."""
    cfg = dataset.arm_config or ArmConfig(n_segments=dataset.n_motors // 3)
    guard = RangeGuard(cfg.joint_range)
    guard.fit(dataset.motor_angles, dataset.y)
    return guard


def probe(
    arm: Arm, samples: int, seed: int, guard: RangeGuard, amplitude: float = 40.0
) -> tuple[np.ndarray, np.ndarray]:
    """Excite a connected arm (PRBS with the range guard) for ``samples`` periods.

    Returns:
        (u [samples - 1, m], y [samples - 1, c]): DDMPC-aligned pairs.
    """
    sim = arm.simulation()
    ds = collect_dataset(
        arm,
        make_excitation("prbs", amplitude=amplitude),
        samples,
        payload=0.0 if sim is None else float(sim.payload),
        rng=np.random.default_rng(seed),
        guard=guard,
    )
    return io_pairs(ds.u, ds.y)


def window_scores(
    selector: DataSelector, u: np.ndarray, y: np.ndarray, stride: int = 4
) -> np.ndarray:
    """[W, M] scores of sliding windows (stride samples apart) of pairs u [T, m], y [T, c]."""
    L = selector.window
    starts = range(0, len(u) - L + 1, stride)
    return np.array([selector.scores(u[s : s + L], y[s : s + L]) for s in starts])


def identify(
    arm: Arm, selector: DataSelector, guard: RangeGuard, seconds: float = 4.0, seed: int = 0
) -> tuple[int, np.ndarray]:
    """Probe the arm for ``seconds`` s and pick the dataset: (index, mean scores [M])."""
    u, y = probe(arm, round(seconds / arm.dt), seed, guard)
    scores = window_scores(selector, u, y).mean(axis=0)
    return int(np.argmin(scores)), scores
