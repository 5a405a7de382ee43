"""Task-space targets of the paper's experiments (Sec. V): five points, and "SMC" in a plane.

All positions are metres in the base frame (x along the straight arm, z up). The five points
sit around the paper's E_s / E_e workspace; the letters are drawn in the vertical plane
``x = LETTER_PLANE_X`` facing the arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


def _arc(cx: float, cy: float, rx: float, ry: float, a0: float, a1: float, n: int = 60):
    a = np.deg2rad(np.linspace(a0, a1, n))
    return np.column_stack([cx + rx * np.cos(a), cy + ry * np.sin(a)])


_GLYPHS = {
    # strokes in a unit box: width 0.6, height 1, origin bottom-left
    "S": np.vstack([_arc(0.3, 0.75, 0.27, 0.25, 20, 270), _arc(0.3, 0.25, 0.3, 0.25, 90, -160)]),
    "M": np.array([[0.0, 0.0], [0.0, 1.0], [0.3, 0.45], [0.6, 1.0], [0.6, 0.0]]),
    "C": _arc(0.3, 0.5, 0.3, 0.5, 45, 315),
}


@dataclass(frozen=True)
class LetterPath:
    """A sampled drawing path.

    Attributes:
        points: [T, 3] positions, m, one per control step.
        drawing: [T] True on letter strokes, False on the moves between letters.
    """

    points: np.ndarray
    drawing: np.ndarray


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
) -> LetterPath:
    """The path that writes ``text`` at ``speed`` m/s, sampled every ``dt`` s.

    Raises:
        ValueError: a character without a glyph (S, M, C exist).
    """
    missing = sorted(set(text) - set(_GLYPHS))
    if missing:
        raise ValueError(f"letters: no glyph for {missing}; available: {sorted(_GLYPHS)}")
    spacing = speed * dt
    pieces, flags = [], []
    last = None
    for i, ch in enumerate(text):
        stroke2d = (_GLYPHS[ch] + [0.9 * i, 0.0]) * height
        stroke = origin + np.column_stack([np.zeros(len(stroke2d)), stroke2d])
        if last is not None:
            move = _resample(np.vstack([last, stroke[0]]), spacing)[1:-1]
            pieces.append(move)
            flags.append(np.zeros(len(move), bool))
        path = _resample(stroke, spacing)
        pieces.append(path)
        flags.append(np.ones(len(path), bool))
        last = stroke[-1]
    return LetterPath(np.vstack(pieces), np.concatenate(flags))
