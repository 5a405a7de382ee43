"""Timed trajectories from files (CSV, JSON) and from task-space shapes, as joint references.

A trajectory is a list of timed waypoints (:class:`Waypoints`), in one of two spaces:

* task space: the tool point (the end effector) in the base frame, columns ``t, x, y, z``
  (s, mm; x along the straight arm, z up);
* joint space: ``t`` plus one column per joint angle, ``beta_1 .. beta_c`` (s, rad; c = 2n,
  numbered as docs/architecture.md numbers them: ``beta_{2k-1}``, ``beta_{2k}`` are the two
  hinges of joint k = 1..n).

CSV: a header row naming the columns, one waypoint per row (``#`` starts a comment line;
``,``, ``;`` or tab between values). JSON: the same columns as an object of lists
(``{"t": [...], "x": [...], ...}``) or a list of row objects (``[{"t": 0, "x": 370, ...}]``,
also under one key: ``{"waypoints": [...]}``). Columns are matched by name, in any order, case
aside, with a unit in brackets ignored (``x [mm]``); ``time`` is ``t``, ``beta1`` is
``beta_1``.

Shapes (:func:`shape_waypoints`), in the plane facing the arm (y-z) around
:data:`SHAPE_CENTRE_MM`: ``circle:radius=40,period=8``, ``line:length=80,period=4`` (along y,
there and back), ``figure8:width=80,height=40,period=10``; every shape also takes ``cycles``,
the centre ``cx``, ``cy``, ``cz`` (mm) and ``ramp`` (s, default :data:`SHAPE_RAMP_S`): the
shape's speed rises smoothly from rest over the first ``ramp`` seconds and falls back to rest
over the last, so it starts and ends still (``ramp=0``: at speed throughout).

:func:`waypoints_reference` turns waypoints into the loop's :class:`~fcra_sim.reference.Reference`:
an approach from the arm's current pose to the first waypoint (a quintic of
:data:`APPROACH_S`, then :data:`APPROACH_HOLD_S` still), then the waypoints at the times of
their ``t`` (shifted to start after the approach), linearly interpolated every control period,
task-space points through the inverse kinematics. Every error (a malformed file, time that
does not increase, an angle outside the joint range, an unreachable point) is a
:class:`TrajectoryError` naming the row and the value.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from fcra_sim import storage
from fcra_sim.config import ArmConfig
from fcra_sim.reference import Reference
from fcra_sim.twin.kinematics import Kinematics, OutOfReachError

APPROACH_S = 3.0
"""The move from the arm's pose to the first waypoint, s."""
APPROACH_HOLD_S = 1.0
"""Still at the first waypoint before the trajectory's clock starts, s."""
TASK_COLUMNS = ("t", "x", "y", "z")
SHAPE_CENTRE_MM = (375.0, 20.0, -25.0)
"""Default centre of the shapes, mm: in the middle of the five points' workspace."""
SHAPES = {
    "circle": {"radius": 40.0, "period": 8.0},
    "line": {"length": 80.0, "period": 4.0},
    "figure8": {"width": 80.0, "height": 40.0, "period": 10.0},
}
"""The shapes and their parameters' defaults (mm, s); each also takes cycles, cx, cy, cz and
ramp."""
SHAPE_RAMP_S = 1.0
"""Default speed ramp at a shape's start and end, s (each ramp covers half its time's travel,
so a shape of ``cycles * period`` at speed takes ``ramp`` longer)."""


class TrajectoryError(ValueError):
    """A trajectory that cannot be followed (the message names the source, row and value)."""


@dataclass(frozen=True)
class Waypoints:
    """Timed waypoints.

    Attributes:
        t: [K] times, s, strictly increasing.
        points: [K, 3] tool positions, m (``space == "task"``), or [K, c] joint angles, rad
            (``space == "joint"``).
        space: ``"task"`` or ``"joint"``.
        source: where they come from (a file name, a shape), for messages.
    """

    t: np.ndarray
    points: np.ndarray
    space: Literal["task", "joint"]
    source: str

    @property
    def duration(self) -> float:
        """Time from the first waypoint to the last, s."""
        return float(self.t[-1] - self.t[0])


def joint_columns(n_joints: int) -> tuple[str, ...]:
    """The joint-space column names: ``t, beta_1 .. beta_c``."""
    return ("t", *(f"beta_{i}" for i in range(1, n_joints + 1)))


def read_waypoints(path: str | Path, n_joints: int) -> Waypoints:
    """The waypoints of a CSV or JSON file (see the module docstring).

    Args:
        path: ``.csv`` or ``.json`` file.
        n_joints: c, the arm's joint angles (the joint-space columns it needs).

    Raises:
        TrajectoryError: unreadable, malformed, too short, non-numeric or non-increasing.
    """
    path = Path(path)
    if not path.is_file():
        raise TrajectoryError(f"{path}: no such trajectory file")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        header, rows = _csv_rows(path)
    elif suffix == ".json":
        header, rows = _json_rows(path)
    else:
        raise TrajectoryError(f"{path}: a trajectory file is .csv or .json, not {suffix!r}")
    joints = joint_columns(n_joints)
    names = [_column_name(h) for h in header]
    if sorted(names) == sorted(TASK_COLUMNS):
        space: Literal["task", "joint"] = "task"
        order = [names.index(c) for c in TASK_COLUMNS]
    elif sorted(names) == sorted(joints):
        space = "joint"
        order = [names.index(c) for c in joints]
    else:
        raise TrajectoryError(
            f"{path}: columns {', '.join(map(str, header))}; expected "
            f"{', '.join(TASK_COLUMNS)} (s, mm) or {', '.join(joints)} (s, rad)"
        )
    values = np.empty((len(rows), len(header)))
    for i, (label, row) in enumerate(rows):
        if len(row) != len(header):
            raise TrajectoryError(
                f"{path}: {label} has {len(row)} values, the header {len(header)}"
            )
        for j, (name, text) in enumerate(zip(header, row, strict=True)):
            try:
                values[i, j] = float(text)
            except (TypeError, ValueError):
                raise TrajectoryError(
                    f"{path}: {label}, {name} = {text!r} is not a number"
                ) from None
            if not np.isfinite(values[i, j]):
                raise TrajectoryError(f"{path}: {label}, {name} = {text!r} is not finite")
    values = values[:, order]
    if len(values) < 2:
        raise TrajectoryError(f"{path}: needs at least 2 waypoints, has {len(values)}")
    for i in range(1, len(values)):
        if values[i, 0] <= values[i - 1, 0]:
            raise TrajectoryError(
                f"{path}: {rows[i][0]}, t = {values[i, 0]:g} s does not increase (the "
                f"previous row has t = {values[i - 1, 0]:g} s)"
            )
    points = values[:, 1:] * 1e-3 if space == "task" else values[:, 1:]
    return Waypoints(values[:, 0], points, space, str(path))


def _column_name(header: object) -> str:
    """``" X [mm]"`` -> ``"x"``, ``"Time (s)"`` -> ``"t"``, ``"beta1"`` -> ``"beta_1"``."""
    name = re.sub(r"[\[(].*?[\])]", "", str(header)).strip().lower().replace(" ", "")
    name = {"time": "t"}.get(name, name)
    return re.sub(r"^beta_?(\d+)$", r"beta_\1", name)


def _csv_rows(path: Path) -> tuple[list[str], list[tuple[str, list[str]]]]:
    lines = [
        (n, line)
        for n, line in enumerate(path.read_text(encoding="utf-8-sig").splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        raise TrajectoryError(f"{path}: empty file")
    try:
        dialect: type[csv.Dialect] | csv.Dialect = csv.Sniffer().sniff(lines[0][1], ",;\t")
    except csv.Error:
        dialect = csv.excel
    parsed = list(csv.reader((line for _, line in lines), dialect))
    header = [h.strip() for h in parsed[0]]
    rows = [
        (f"row {k} (line {n})", [v.strip() for v in values])
        for k, ((n, _), values) in enumerate(zip(lines[1:], parsed[1:], strict=True), start=1)
    ]
    return header, rows


def _json_rows(path: Path) -> tuple[list[str], list[tuple[str, list]]]:
    data = storage.read_document(path, "trajectory file", TrajectoryError)
    if isinstance(data, dict) and len(data) == 1 and isinstance(next(iter(data.values())), list):
        inner = next(iter(data.values()))
        if inner and all(isinstance(r, dict) for r in inner):  # {"waypoints": [rows]}
            data = inner
    if isinstance(data, dict):
        header = list(data)
        columns = [data[k] for k in header]
        if not all(isinstance(c, list) for c in columns) or len({len(c) for c in columns}) > 1:
            lengths = (f"{k}: {len(v) if isinstance(v, list) else 0}" for k, v in data.items())
            raise TrajectoryError(
                f"{path}: an object of columns needs lists of one length, got {', '.join(lengths)}"
            )
        n = len(columns[0]) if columns else 0
        return header, [(f"row {i + 1}", [c[i] for c in columns]) for i in range(n)]
    if isinstance(data, list) and data and all(isinstance(r, dict) for r in data):
        header = list(data[0])
        rows = []
        for i, r in enumerate(data, start=1):
            if set(r) != set(header):
                raise TrajectoryError(
                    f"{path}: row {i} has keys {', '.join(r)}, the first row {', '.join(header)}"
                )
            rows.append((f"row {i}", [r[k] for k in header]))
        return header, rows
    raise TrajectoryError(f"{path}: expected an object of columns or a list of row objects")


def parse_shape(spec: str) -> tuple[str, dict[str, float]]:
    """``"circle:radius=40,period=8"`` -> ``("circle", {"radius": 40.0, "period": 8.0, ...})``
    with every parameter's default filled in.

    Raises:
        TrajectoryError: unknown shape or parameter, or a value that is not a positive number
            (the centre may be any number).
    """
    name, _, text = spec.partition(":")
    if name not in SHAPES:
        raise TrajectoryError(f"unknown shape {name!r}; shapes: {', '.join(SHAPES)}")
    cx, cy, cz = SHAPE_CENTRE_MM
    params = {**SHAPES[name], "cycles": 1.0, "cx": cx, "cy": cy, "cz": cz, "ramp": SHAPE_RAMP_S}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, eq, value = item.partition("=")
        if not eq or key.strip() not in params:
            raise TrajectoryError(
                f"{spec}: {item!r} is not one of {', '.join(f'{k}=...' for k in params)}"
            )
        try:
            params[key.strip()] = float(value)
        except ValueError:
            raise TrajectoryError(f"{spec}: {key.strip()} = {value!r} is not a number") from None
        if key.strip() == "ramp" and params["ramp"] < 0:
            raise TrajectoryError(f"{spec}: ramp = {value} must be >= 0")
        if key.strip() not in ("cx", "cy", "cz", "ramp") and not params[key.strip()] > 0:
            raise TrajectoryError(f"{spec}: {key.strip()} = {value} must be > 0")
    return name, params


def shape_waypoints(spec: str, dt: float) -> Waypoints:
    """A shape (see the module docstring) sampled every ``dt`` s, in task space (m)."""
    name, p = parse_shape(spec)
    ramp = min(p["ramp"], p["cycles"] * p["period"])
    duration = p["cycles"] * p["period"] + ramp
    t = np.arange(round(duration / dt) + 1) * dt
    phase = 2 * np.pi / p["period"] * _ramped_time(t, ramp, duration)
    if name == "circle":
        dy, dz = p["radius"] * np.sin(phase), -p["radius"] * np.cos(phase)
    elif name == "line":
        dy, dz = p["length"] / 2 * np.sin(phase), np.zeros_like(t)
    else:
        dy, dz = p["width"] / 2 * np.sin(phase), p["height"] / 2 * np.sin(2 * phase)
    centre = np.array([p["cx"], p["cy"], p["cz"]])
    points = (centre + np.column_stack([np.zeros_like(t), dy, dz])) * 1e-3
    return Waypoints(t, points, "task", spec)


def _ramped_time(t: np.ndarray, ramp: float, duration: float) -> np.ndarray:
    """Time at full speed covered by ``t`` [K] s when the speed rises as the smoothstep
    ``3x^2 - 2x^3`` over the first ``ramp`` s and falls over the last (``duration``)."""
    if ramp <= 0:
        return t
    x_in = np.clip(t / ramp, 0.0, 1.0)
    x_out = np.clip((duration - t) / ramp, 0.0, 1.0)
    covered_in = ramp * (x_in**3 - x_in**4 / 2)  # integral of the smoothstep, s
    lost_out = ramp * (0.5 - x_out + x_out**3 - x_out**4 / 2)  # behind full speed, s
    full = np.clip(t - ramp, 0.0, None)
    return np.where(t < ramp, covered_in, ramp / 2 + full - lost_out)


def waypoints_reference(
    waypoints: Waypoints, cfg: ArmConfig, start: np.ndarray, kin: Kinematics | None = None
) -> Reference:
    """The joint reference that follows ``waypoints`` from the joint angles ``start`` [c]
    (rad): the approach, then the waypoints on their clock (module docstring).

    Raises:
        TrajectoryError: a joint angle outside the joint range, or an unreachable point
            (named by its row, or its time for a point between rows).
    """
    dt = cfg.control_dt
    src = waypoints.source
    t_rel = waypoints.t - waypoints.t[0]
    grid = np.arange(round(t_rel[-1] / dt) + 1) * dt
    if waypoints.space == "joint":
        if waypoints.points.shape[1] != len(start):
            raise TrajectoryError(
                f"{src}: {waypoints.points.shape[1]} joint angles per row, the arm has {len(start)}"
            )
        rows, cols = np.nonzero(np.abs(waypoints.points) > cfg.joint_range)
        if len(rows):
            i, j = rows[0], cols[0]
            raise TrajectoryError(
                f"{src}: row {i + 1}, beta_{j + 1} = {waypoints.points[i, j]:g} rad is outside "
                f"the joint range +-{cfg.joint_range:.4f} rad"
            )
        path = _interpolate(t_rel, waypoints.points, grid)
    else:
        kin = kin or Kinematics(cfg)
        targets = _interpolate(t_rel, waypoints.points, grid)
        path = np.empty((len(targets), kin.n_joints))
        beta = None
        for k, p in enumerate(targets):  # as Kinematics.inverse_path, naming what fails
            try:
                beta = kin.inverse(p, beta0=beta).joint_angles
            except OutOfReachError as err:
                raise _unreachable(waypoints, grid[k], p, kin, beta, err) from None
            path[k] = beta
    lead = Reference.via_points(
        np.vstack([start, path[0]]), APPROACH_S, dt, dwell_time=APPROACH_HOLD_S
    )
    return Reference.path(np.vstack([lead.y, path[1:]]), dt)


def _unreachable(
    waypoints: Waypoints,
    t: float,
    point: np.ndarray,
    kin: Kinematics,
    beta: np.ndarray | None,
    err: OutOfReachError,
) -> TrajectoryError:
    """The error for a path point at ``t`` s after the start that the IK cannot reach: the
    row the path heads to when that row itself is out of reach, else the time between rows."""
    row = int(np.searchsorted(waypoints.t - waypoints.t[0], t - 1e-9))  # 0-based, heading to
    try:
        kin.inverse(waypoints.points[row], beta0=beta)
    except OutOfReachError as row_err:
        return TrajectoryError(
            f"{waypoints.source}: row {row + 1}, t = {waypoints.t[row]:g} s, (x, y, z) = "
            f"{_mm(waypoints.points[row])} mm: {row_err}"
        )
    return TrajectoryError(
        f"{waypoints.source}: t = {waypoints.t[0] + t:g} s, between rows {row} and {row + 1}, "
        f"(x, y, z) = {_mm(point)} mm: {err}"
    )


def _mm(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v * 1e3:g}" for v in p) + ")"


def _interpolate(t: np.ndarray, points: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """[len(grid), d] ``points`` [K, d] linearly interpolated from times ``t`` onto ``grid``."""
    return np.column_stack([np.interp(grid, t, points[:, k]) for k in range(points.shape[1])])
