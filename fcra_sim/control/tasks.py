"""The standard tasks of the paper's experiments (Sec. V): their task-space targets (five
points, text in a plane) and their joint references (:func:`task_reference`).

All positions are metres in the base frame (x along the straight arm, z up). The five points
sit around the paper's E_s / E_e workspace; the letters (the paper's "SMC", or any capitals
and digits of :mod:`fcra_sim.control.stroke_font`) are drawn in the vertical plane
``x = LETTER_PLANE_X`` facing the arm.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fcra_sim.config import ArmConfig
from fcra_sim.control.stroke_font import ADVANCE, CHARACTERS, GLYPHS, WIDTH
from fcra_sim.control.trajectory_files import (
    SHAPES,
    TrajectoryError,
    parse_shape,
    read_waypoints,
    shape_waypoints,
    waypoints_reference,
)
from fcra_sim.reference import Reference
from fcra_sim.twin.kinematics import E_E, E_S, Kinematics

TASKS = ("es-ee", "five", "letters", "repeatability")
"""The standard tasks of :func:`task_reference` (``fcra run --task``); beside them a task is
a shape (``circle:radius=40,period=8``) or a trajectory file (``.csv``, ``.json``), see
:mod:`fcra_sim.control.trajectory_files`."""
TRAJECTORY_SUFFIXES = (".csv", ".json")
_SHAPE_EXAMPLES = ", ".join(
    f"{k}:" + ",".join(f"{p}={v:g}" for p, v in d.items()) for k, d in SHAPES.items()
)
TASK_HELP = (
    f"{', '.join(TASKS)}; a shape {_SHAPE_EXAMPLES} "
    "(mm, s; also cycles, cx, cy, cz); or a trajectory file .csv/.json with columns t,x,y,z "
    "(s, mm) or t,beta_1..beta_c (s, rad)"
)
"""What a task can be, for command-line help."""

MOVE_S, DWELL_S = 2.0, 2.0
"""Five points and repeatability: each move to the next point takes MOVE_S, then the arm
rests DWELL_S, s."""
REPEATABILITY_CYCLES = 30
"""Visits of P1..P5 in the repeatability test (the paper's Table III)."""

FIVE_POINTS = np.array(
    [
        [0.370, 0.060, -0.050],
        [0.340, 0.150, -0.040],
        [0.360, 0.020, -0.090],
        [0.380, -0.070, -0.030],
        [0.380, 0.020, 0.040],
    ]
)
"""P1..P5 (also TT1..TT5): a centre point, the paper's E_s and E_e, and two more, m."""

LETTER_PLANE_X = 0.40
LETTER_ORIGIN = np.array([LETTER_PLANE_X, -0.075, -0.06])
"""Bottom-left corner of the first letter, m."""
LETTER_HEIGHT = 0.05
"""Letter height, m (letters are 0.6 of it wide, 0.3 of it apart)."""
LETTER_SPAN = 0.12
"""Widest text, m ("SMC" at ``LETTER_HEIGHT``); longer texts are written smaller, centred on
the same line, so they stay in the workspace."""


@dataclass(frozen=True)
class LetterPath:
    """A sampled drawing path.

    Attributes:
        points: [T, 3] positions, m, one per control step.
        drawing: [T] True on letter strokes, False on the moves between strokes and letters.
        letter: [T] index into ``text`` of the character each stroke sample draws, -1 on moves.
        text: what is written (upper case).
        height: letter height, m.
    """

    points: np.ndarray
    drawing: np.ndarray
    letter: np.ndarray
    text: str
    height: float


def _resample(polyline: np.ndarray, spacing: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(np.ceil(s[-1] / spacing)), 1) + 1
    grid = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(grid, s, polyline[:, k]) for k in range(polyline.shape[1])])


def letters(
    text: str = "SMC",
    speed: float = 0.01,
    dt: float = 0.02,
    origin: np.ndarray = LETTER_ORIGIN,
    height: float = LETTER_HEIGHT,
    span: float = LETTER_SPAN,
) -> LetterPath:
    """The path that writes ``text`` (capitals, digits, spaces) at ``speed`` m/s, sampled
    every ``dt`` s: the strokes of the stroke font, joined by straight moves.

    Args:
        text: what to write; lower-case letters are written as capitals.
        speed: pen speed along strokes and moves, m/s.
        dt: sampling period, s.
        origin: bottom-left corner of the first letter at full ``height``, m.
        height: letter height, m, reduced so the text is at most ``span`` wide (m).

    Raises:
        ValueError: nothing to draw, or a character without a glyph (the message lists them).
    """
    text = text.upper()
    missing = sorted(set(text) - set(GLYPHS) - {" "})
    if missing or not text.strip():
        raise ValueError(
            f"letters: cannot write {text!r}"
            + (f": no glyph for {missing}" if missing else ": nothing to draw")
            + f"; available: {CHARACTERS} and space"
        )
    full_width = ((len(text) - 1) * ADVANCE + WIDTH) * height
    h = min(height, height * span / full_width)
    corner = np.asarray(origin, dtype=float) + np.array([0.0, 0.0, (height - h) / 2])
    spacing = speed * dt
    pieces: list[np.ndarray] = []
    index: list[np.ndarray] = []
    last = None
    for i, ch in enumerate(text):
        for glyph_stroke in GLYPHS.get(ch, ()):
            stroke2d = (glyph_stroke + np.array([ADVANCE * i, 0.0])) * h
            stroke = corner + np.column_stack([np.zeros(len(stroke2d)), stroke2d])
            if last is not None:
                move = _resample(np.vstack([last, stroke[0]]), spacing)[1:-1]
                pieces.append(move)
                index.append(np.full(len(move), -1))
            path = _resample(stroke, spacing)
            pieces.append(path)
            index.append(np.full(len(path), i))
            last = stroke[-1]
    letter = np.concatenate(index)
    return LetterPath(np.vstack(pieces), letter >= 0, letter, text, h)


def repeatability_reference(
    kin: Kinematics, start: np.ndarray, cycles: int, dt: float
) -> tuple[Reference, np.ndarray]:
    """P1 -> P2 -> ... -> P5, ``cycles`` times, from the joint angles ``start`` [c] (rad), on
    IK joint targets; moves of ``MOVE_S`` and dwells of ``DWELL_S``.

    Returns:
        The reference, and [cycles, 5] indices of its samples at the end of each dwell (where
        the reached position is measured).
    """
    if cycles < 1:
        raise ValueError(f"repeatability: cycles must be >= 1, got {cycles}")
    goals = np.vstack([kin.inverse(p).joint_angles for p in FIVE_POINTS])
    ref = Reference.via_points(
        np.vstack([start, np.tile(goals, (cycles, 1))]), MOVE_S, dt, dwell_time=DWELL_S
    )
    per_visit = round((MOVE_S + DWELL_S) / dt)
    ends = per_visit * np.arange(1, cycles * len(FIVE_POINTS) + 1)
    return ref, ends.reshape(cycles, len(FIVE_POINTS))


def task_file(task: str) -> Path | None:
    """The trajectory file a task names, or None for a standard task or a shape."""
    return Path(task) if task.lower().endswith(TRAJECTORY_SUFFIXES) else None


def check_task(task: str, n_joints: int) -> None:
    """Raise :class:`TrajectoryError` (naming the problem) unless ``task`` is a standard task,
    a shape with valid parameters, or a readable trajectory file for ``n_joints`` joints. It
    does not solve the kinematics: reachability is checked when the reference is made."""
    if task in TASKS:
        return
    if task_file(task) is not None:
        read_waypoints(task, n_joints)
    elif task.partition(":")[0] in SHAPES:
        parse_shape(task)
    else:
        raise TrajectoryError(f"unknown task {task!r}; a task is one of: {TASK_HELP}")


def task_reference(
    task: str,
    cfg: ArmConfig,
    start: np.ndarray,
    cycles: int = REPEATABILITY_CYCLES,
    text: str = "SMC",
) -> Reference:
    """The joint reference of a task, from the arm's current joint angles ``start`` [c].

    ``es-ee``: to E_s in 4 s, held 8 s, then to E_e in 4 s, held 8 s (1200 steps, the
    paper's T_a). ``five``: P1..P5 in turn, 2 s moves and 2 s dwells (TT1..TT5). ``letters``:
    to the start of ``text`` (default "SMC") in 3 s, then the letters at 10 mm/s.
    ``repeatability``: ``five`` ``cycles`` times (:func:`repeatability_reference`, which also
    says where to measure). A shape or a trajectory file: an approach from ``start``, then
    the trajectory on its clock (:func:`fcra_sim.control.trajectory_files.waypoints_reference`).

    Raises:
        TrajectoryError: an unknown task, a bad file, or an unreachable point (named).
    """
    kin = Kinematics(cfg)
    dt = cfg.control_dt
    if task == "es-ee":
        goals = [kin.inverse(E_S).joint_angles, kin.inverse(E_E).joint_angles]
        return Reference.via_points(np.vstack([start, *goals]), 4.0, dt, dwell_time=8.0)
    if task == "five":
        goals = [kin.inverse(p).joint_angles for p in FIVE_POINTS]
        return Reference.via_points(np.vstack([start, *goals]), MOVE_S, dt, dwell_time=DWELL_S)
    if task == "repeatability":
        return repeatability_reference(kin, start, cycles, dt)[0]
    if task == "letters":
        path = kin.inverse_path(letters(text, dt=dt).points)
        lead = Reference.via_points(np.vstack([start, path[0]]), 3.0, dt, dwell_time=1.0)
        return Reference.path(np.vstack([lead.y, path[1:]]), dt)
    check_task(task, kin.n_joints)
    file = task_file(task)
    waypoints = read_waypoints(file, kin.n_joints) if file else shape_waypoints(task, dt)
    return waypoints_reference(waypoints, cfg, start, kin)
