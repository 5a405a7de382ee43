"""Task-space experiments of the paper on the twin: position repeatability (Sec. V-C, Table
III) and the letters "SMC" (Sec. V-D, Fig. 10), both with DDMPC tracking IK joint targets and
the end effector measured on the twin (``SimArm.end_effector_position``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fcra_sim.closed_loop import Reference, RunResult
from fcra_sim.config import ArmConfig
from fcra_sim.experiments.tasks import FIVE_POINTS, letters
from fcra_sim.kinematics import Kinematics

MOVE_S, DWELL_S = 2.0, 2.0
"""Repeatability: each move to the next point takes MOVE_S, then the arm rests DWELL_S, s."""


def repeatability_reference(
    kin: Kinematics, start: np.ndarray, cycles: int, dt: float
) -> tuple[Reference, np.ndarray]:
    """P1 -> P2 -> ... -> P5, ``cycles`` times, from the joint angles ``start`` [c] (rad).

    Returns:
        The reference, and [cycles, 5] indices of its samples at the end of each dwell (where
        the reached position is measured).
    """
    goals = np.vstack([kin.inverse(p).joint_angles for p in FIVE_POINTS])
    ref = Reference.via_points(
        np.vstack([start, np.tile(goals, (cycles, 1))]), MOVE_S, dt, dwell_time=DWELL_S
    )
    per_visit = round((MOVE_S + DWELL_S) / dt)
    ends = per_visit * np.arange(1, cycles * len(FIVE_POINTS) + 1)
    return ref, ends.reshape(cycles, len(FIVE_POINTS))


def repeatability(reached: np.ndarray) -> dict:
    """Table III from reached positions [cycles, P, 3] (m).

    Per point: the distances of its reached positions to their mean, their mean, standard
    deviation and ``3-sigma = mean + 3 std`` (the paper's: 2.820 + 3 * 2.132 = 9.216), in mm;
    and the same three averaged over the points.
    """
    dist = np.linalg.norm(reached - reached.mean(axis=0), axis=2) * 1e3  # [cycles, P] mm
    mean, std = dist.mean(axis=0), dist.std(axis=0)
    rows = [
        {"point": f"P{k + 1}", "mean": float(a), "std": float(s), "three_sigma": float(a + 3 * s)}
        for k, (a, s) in enumerate(zip(mean, std, strict=True))
    ]
    average = {
        key: float(np.mean([r[key] for r in rows])) for key in ("mean", "std", "three_sigma")
    }
    return {
        "cycles": int(reached.shape[0]),
        "points": rows,
        "average": average,
        "reached_mm": (reached * 1e3).tolist(),
    }


def letters_reference(cfg: ArmConfig, start: np.ndarray):
    """The "letters" task of :func:`fcra_sim.policies.task_reference` from ``start`` [c] rad,
    with its task-space path [T, 3] m, drawing mask [T], and the index of the reference
    sample of the path's first point."""
    from fcra_sim.policies import task_reference

    ref = task_reference("letters", cfg, start)
    path = letters(dt=cfg.control_dt)
    return ref, path.points, path.drawing, len(ref.y) - len(path.points)


def letter_errors(result: RunResult, points: np.ndarray, drawing: np.ndarray, first: int) -> dict:
    """Path errors of the drawn strokes, mm.

    ``path``: distance of each end-effector position on a stroke to the nearest reference
    point (the reference is sampled every 0.2 mm); ``tracking``: distance to the reference
    point of the same time step. RMS and max of both.
    """
    ee = result.ee[first : first + len(points)]
    drawn = ee[drawing]
    strokes = points[drawing]
    nearest = np.array([np.min(np.linalg.norm(strokes - p, axis=1)) for p in drawn]) * 1e3
    timed = np.linalg.norm(drawn - strokes, axis=1) * 1e3
    return {
        "path_rms_mm": float(np.sqrt(np.mean(nearest**2))),
        "path_max_mm": float(nearest.max()),
        "tracking_rms_mm": float(np.sqrt(np.mean(timed**2))),
        "tracking_max_mm": float(timed.max()),
        "stroke_samples": int(drawing.sum()),
    }


def plot_repeatability(reached: np.ndarray, path: Path) -> None:
    """Reached positions of every point around their mean (y-z plane, mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = reached.shape[1]
    fig, axes = plt.subplots(1, n, figsize=(3 * n, 3), squeeze=False)
    for k, ax in enumerate(axes[0]):
        d = (reached[:, k] - reached[:, k].mean(axis=0)) * 1e3
        ax.scatter(d[:, 1], d[:, 2], s=12)
        ax.set(title=f"P{k + 1}", xlabel="y - mean [mm]", ylabel="z - mean [mm]", aspect="equal")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_letters(
    result: RunResult, points: np.ndarray, drawing: np.ndarray, first: int, path: Path
):
    """The drawn letters over the reference, in the letter plane (y-z, mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ee = result.ee[first : first + len(points)] * 1e3
    ref = np.where(drawing[:, None], points * 1e3, np.nan)
    drawn = np.where(drawing[:, None], ee, np.nan)
    fig, ax = plt.subplots(figsize=(9, 3.6))
    ax.plot(ref[:, 1], ref[:, 2], "g-", lw=2.5, alpha=0.5, label="reference")
    ax.plot(drawn[:, 1], drawn[:, 2], "r-", lw=1, label="DDMPC (twin end effector)")
    ax.set(xlabel="y [mm]", ylabel="z [mm]", aspect="equal", title="SMC in the plane x = const")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
