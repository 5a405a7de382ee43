"""Task-space experiments of the paper: position repeatability (Sec. V-C, Table III; ``fcra
run --task repeatability`` on any arm) and the letters "SMC" (Sec. V-D, Fig. 10; any text of
the stroke font with ``fcra run --task letters --text ...``), both with the controller
tracking IK joint targets. Positions come from the forward kinematics of the measured joint
angles, as the paper computes them (any arm), and on the twin also from its end effector
(``SimArm.end_effector_position``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fcra_sim.config import ArmConfig
from fcra_sim.control.tasks import (  # noqa: F401 (the test's reference and timing, re-exported)
    DWELL_S,
    MOVE_S,
    LetterPath,
    letters,
    repeatability_reference,
)
from fcra_sim.loop import RunResult
from fcra_sim.reference import Reference
from fcra_sim.twin.kinematics import Kinematics


def reached_positions(result: RunResult, ends: np.ndarray, cfg: ArmConfig) -> dict:
    """Positions [cycles, P, 3] (m) reached at the samples ``ends`` [cycles, P] of ``result``:
    ``"encoders"`` through the forward kinematics of the measured joint angles (the paper's
    way, on any arm), and ``"end_effector"`` the twin's own end effector (simulated arms)."""
    reached = {"encoders": Kinematics(cfg).forward(result.y[ends])}
    if result.ee is not None:
        reached["end_effector"] = result.ee[ends]
    return reached


def repeatability(reached: np.ndarray) -> dict:
    """Table III from reached positions [cycles, P, 3] (m).

    Per point: the distances of its reached positions to their mean, their mean, standard
    deviation and ``3-sigma = mean + 3 std`` (the paper's: 2.820 + 3 * 2.132 = 9.216), in mm;
    the same three averaged over the points; and ``per_cycle_mm``, each cycle's distance
    averaged over the points (whether the error grows with the cycles).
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
        "per_cycle_mm": dist.mean(axis=1).tolist(),
        "reached_mm": (reached * 1e3).tolist(),
    }


def letters_reference(
    cfg: ArmConfig, start: np.ndarray, text: str = "SMC"
) -> tuple[Reference, LetterPath, int]:
    """Writing ``text`` from the joint angles ``start`` [c] (rad): 3 s to the first stroke's
    start, 1 s still, then the strokes and moves at 10 mm/s through the IK (for "SMC" the
    ``letters`` task of :func:`fcra_sim.control.policies.task_reference`).

    Returns:
        The joint reference, the task-space path (points [T, 3] m, drawing mask, letter
        index), and the index of the reference sample of the path's first point.
    """
    dt = cfg.control_dt
    path = letters(text, dt=dt)
    joints = Kinematics(cfg).inverse_path(path.points)
    lead = Reference.via_points(np.vstack([start, joints[0]]), 3.0, dt, dwell_time=1.0)
    ref = Reference.path(np.vstack([lead.y, joints[1:]]), dt)
    return ref, path, len(ref.y) - len(path.points)


def letter_errors(result: RunResult, path: LetterPath, first: int) -> dict:
    """Path errors of the drawn strokes, mm, over all letters and per letter.

    ``path``: distance of each end-effector position on a stroke to the nearest reference
    point of the strokes (of every letter for the whole text, of its own in ``per_letter``;
    the reference is sampled every 0.2 mm);
    ``tracking``: distance to the reference point of the same time step. RMS and max of
    both; ``per_letter``: each character of ``path.text`` (spaces skipped).
    """
    from scipy.spatial import cKDTree

    ee = result.ee[first : first + len(path.points)]

    def errors(mask: np.ndarray) -> dict:
        drawn, strokes = ee[mask], path.points[mask]
        nearest = cKDTree(strokes).query(drawn)[0] * 1e3
        timed = np.linalg.norm(drawn - strokes, axis=1) * 1e3
        return {
            "path_rms_mm": float(np.sqrt(np.mean(nearest**2))),
            "path_max_mm": float(nearest.max()),
            "tracking_rms_mm": float(np.sqrt(np.mean(timed**2))),
            "tracking_max_mm": float(timed.max()),
            "stroke_samples": int(mask.sum()),
        }

    per_letter = [
        {"letter": ch, "index": i, **errors(path.letter == i)}
        for i, ch in enumerate(path.text)
        if ch != " "
    ]
    whole = errors(path.drawing)  # nearest over every letter's strokes
    return {**whole, "text": path.text, "letter_height_mm": path.height * 1e3,
            "per_letter": per_letter}  # fmt: skip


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


def plot_letters(result: RunResult, path: LetterPath, first: int, out: Path) -> None:
    """The drawn letters over the reference, in the letter plane (y-z, mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ee = result.ee[first : first + len(path.points)] * 1e3
    ref = np.where(path.drawing[:, None], path.points * 1e3, np.nan)
    drawn = np.where(path.drawing[:, None], ee, np.nan)
    fig, ax = plt.subplots(figsize=(9, 3.6))
    ax.plot(ref[:, 1], ref[:, 2], "g-", lw=2.5, alpha=0.5, label="reference")
    ax.plot(drawn[:, 1], drawn[:, 2], "r-", lw=1, label="DDMPC (twin end effector)")
    ax.set(
        xlabel="y [mm]",
        ylabel="z [mm]",
        aspect="equal",
        title=f"{path.text} in the plane x = const",
    )
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
