"""Recordings from other stacks into the dataset format: ``fcra import`` of CSV and Parquet.

One table (a ``.csv`` file with a header row, or a ``.parquet`` file) is one uninterrupted
recording of one arm at one payload, one row per control period, and becomes one dataset
(:mod:`fcra_sim.datasets.dataset`, ``data/README.md``). Columns, by name, in any order (other
columns are ignored, and listed in the dataset's metadata):

====================  ==========  ============================================================
column                unit        meaning
====================  ==========  ============================================================
``time``              s           time of the measurement of the row, strictly increasing in
                                  steps of the control period ``dt``
``u_1`` .. ``u_m``    rad/s       motor velocity command *actually sent* (after the drives'
                                  limits) during ``[time, time + dt)``
``theta_1`` ..        rad         measured motor (shaft) angles, at ``time``
``theta_m``
``y_1`` .. ``y_c``    rad         measured joint (hinge) angles beta_1..beta_c, at ``time``
``payload``           kg          optional, constant: the payload (else ``--payload``)
====================  ==========  ============================================================

with ``m = 3n`` motors and ``c = 2n`` joint angles for an arm of ``n`` segments. A row holds
what was measured at ``time`` and the command sent *after* that measurement (so ``u`` of a row
first shows in the angles of the next row): log the command with the measurement it answered.

Units. A column name may carry its unit in brackets, converted on import: ``time [ms]``
(``s``, ``ms``, ``us``); angles ``[rad]``, ``[deg]`` or ``[rev]``; velocities ``[rad/s]``,
``[deg/s]``, ``[rev/s]`` or ``[rpm]``; ``payload [kg]`` or ``[g]``. A name without a unit is
SI. Values that cannot be in the stated unit are refused (a joint angle beyond
:data:`JOINT_LIMIT`, a command beyond the motor limit, a period that is not the control
period), with the row and the column, so a column in degrees named as radians is found.

Signs and zeros, as the twin's (``docs/architecture.md``): motors ``3k..3k+2`` (1-based
``3k+1..3k+3``) pull the three cables of joint ``k``; a positive motor velocity turns its
angle positive; ``y_{2k+1}`` and ``y_{2k+2}`` are the two hinge angles of joint ``k``, zero on
the straight pose, positive as the twin's hinge axes. Motor angles are best zero on the
straight home pose (they need not be exactly).

Row numbers in errors count data rows from 1 (the header is not a row; in a CSV, row ``r`` is
line ``r + 1``).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fcra_sim.config import ArmConfig
from fcra_sim.datasets.dataset import Dataset, DatasetError, save

SUFFIXES = (".csv", ".parquet", ".pq")
"""File types :func:`read_table` reads."""
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
ANGLE_UNITS = {"rad": 1.0, "deg": np.pi / 180.0, "rev": 2.0 * np.pi}
RATE_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0, "rev/s": 2.0 * np.pi, "rpm": np.pi / 30.0}
MASS_UNITS = {"kg": 1.0, "g": 1e-3}
JOINT_LIMIT = np.pi / 2
"""Largest plausible joint angle, rad (90 deg: beyond any universal joint of the arm)."""
DT_TOLERANCE = 1e-3
"""Largest relative deviation of a sample interval from ``dt`` (non-uniform time beyond)."""
_NAME = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:\[\s*([^\]]*?)\s*\])?\s*$")


class RecordingImportError(ValueError):
    """A table that is not a recording in the documented format; the message names the file,
    and the row and the column where there is one."""


@dataclass(frozen=True)
class Column:
    """One column of a table: its name as written, its base name and unit, its values as
    written (``raw``) and in SI (``values``)."""

    header: str
    name: str
    unit: str | None
    raw: np.ndarray
    values: np.ndarray


def read_table(path: Path) -> dict[str, np.ndarray]:
    """The columns of a CSV or Parquet file by header, as float64 arrays (nulls as NaN).

    Raises:
        RecordingImportError: an unknown suffix, an unreadable file, a non-numeric column
            (naming its first bad row).
    """
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    if path.suffix.lower() not in SUFFIXES:
        raise RecordingImportError(f"{path}: not a .csv or .parquet file")
    try:
        table = pcsv.read_csv(path) if path.suffix.lower() == ".csv" else pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as err:
        raise RecordingImportError(f"{path}: cannot read it: {err}") from None
    out = {}
    for header, column in zip(table.column_names, table.columns, strict=True):
        if pa.types.is_integer(column.type) or pa.types.is_floating(column.type):
            out[header] = column.cast(pa.float64()).to_numpy(zero_copy_only=False)
            continue
        if pa.types.is_null(column.type):
            out[header] = np.full(len(column), np.nan)
            continue
        strings = pc.cast(column, pa.string()).to_pylist()
        values = np.full(len(strings), np.nan)
        for row, text in enumerate(strings):
            if text is None:
                continue
            try:
                values[row] = float(text)
            except ValueError:
                raise RecordingImportError(
                    f"{path}: row {row + 1}, column {header!r}: {text!r} is not a number"
                ) from None
        out[header] = values
    return out


def _columns(path: Path, table: dict[str, np.ndarray]) -> dict[str, Column]:
    """The table's columns by base name, with units parsed and values converted to SI."""
    found: dict[str, Column] = {}
    for header, values in table.items():
        match = _NAME.match(header)
        if match is None:
            continue  # not a name of the format (e.g. "Unnamed: 0"); ignored
        name, unit = match.group(1), match.group(2) or None
        if name in found:
            raise RecordingImportError(
                f"{path}: columns {found[name].header!r} and {header!r} are both {name!r}"
            )
        found[name] = Column(header, name, unit, values, _to_si(path, name, header, unit, values))
    return found


def _units_of(name: str) -> tuple[dict[str, float], str] | None:
    if name == "time":
        return TIME_UNITS, "s"
    if name == "payload":
        return MASS_UNITS, "kg"
    if re.fullmatch(r"u_\d+", name):
        return RATE_UNITS, "rad/s"
    if re.fullmatch(r"(theta|y)_\d+", name):
        return ANGLE_UNITS, "rad"
    return None


def _to_si(path: Path, name: str, header: str, unit: str | None, values: np.ndarray):
    units = _units_of(name)
    if units is None:
        return values
    table, si = units
    factor = table.get(si if unit is None else unit)
    if factor is None:
        raise RecordingImportError(
            f"{path}: column {header!r}: unknown unit {unit!r} for {name}; use one of "
            f"{sorted(table)}"
        )
    return values * factor


def _numbered(path: Path, columns: dict[str, Column], prefix: str) -> list[Column]:
    """Columns ``prefix_1..prefix_k``, checked to run from 1 without a gap."""
    numbers = sorted(
        int(n[len(prefix) + 1 :]) for n in columns if re.fullmatch(rf"{prefix}_\d+", n)
    )
    if numbers != list(range(1, len(numbers) + 1)):
        missing = sorted(set(range(1, max(numbers, default=0) + 1)) - set(numbers))
        what = f"missing {[f'{prefix}_{k}' for k in missing]}" if missing else "none found"
        raise RecordingImportError(
            f"{path}: columns {prefix}_1..{prefix}_k must run from 1 without a gap: {what} "
            f"(columns: {sorted(c.header for c in columns.values())})"
        )
    return [columns[f"{prefix}_{k}"] for k in numbers]


def _first(bad: np.ndarray) -> int:
    """Index of the first True of ``bad``."""
    return int(np.flatnonzero(bad)[0])


def _check_finite(path: Path, cols: Sequence[Column]) -> None:
    for col in cols:
        bad = ~np.isfinite(col.values)
        if bad.any():
            row = _first(bad)
            raise RecordingImportError(
                f"{path}: row {row + 1}, column {col.header!r}: empty, NaN or infinite "
                f"({int(bad.sum())} such rows in the column)"
            )


def _check_range(path: Path, cols: Sequence[Column], limit: float, what: str, hint: str) -> None:
    for col in cols:
        bad = np.abs(col.values) > limit
        if bad.any():
            row = _first(bad)
            raise RecordingImportError(
                f"{path}: row {row + 1}, column {col.header!r}: {col.raw[row]:.6g} is beyond "
                f"{what} ({limit:.4g}); {hint}"
            )


def _check_time(path: Path, time: Column, dt: float) -> None:
    steps = np.diff(time.values)
    if len(steps) == 0:
        return
    off = np.abs(steps - dt) > DT_TOLERANCE * dt
    if not off.any():
        return
    k = _first(off)
    step, median = float(steps[k]), float(np.median(steps))
    where = f"{path}: rows {k + 1}-{k + 2}, column {time.header!r}"
    if abs(median - dt) > DT_TOLERANCE * dt:
        hint = (
            f"its median step is {median:.6g} s; name the unit (e.g. 'time [ms]') or give the "
            "recording's control period (--dt)"
        )
        raise RecordingImportError(
            f"{where}: time steps by {step:.6g} s, not dt = {dt:g} s; {hint}"
        )
    if step <= 0:
        raise RecordingImportError(f"{where}: time goes back or stands still ({step:.6g} s)")
    if step > 1.5 * dt:
        missing = round(step / dt) - 1
        raise RecordingImportError(
            f"{where}: a gap of {step:.6g} s (about {missing} missing rows): a dataset is one "
            "uninterrupted recording; split the file at the gap"
        )
    raise RecordingImportError(
        f"{where}: non-uniform time, a step of {step:.6g} s where dt = {dt:g} s (tolerance "
        f"{DT_TOLERANCE:.0e} relative): resample at the control period first"
    )


def import_table(
    path: Path | str,
    payload: float | None = None,
    dt: float | None = None,
    cfg: ArmConfig | None = None,
) -> Dataset:
    """One recording table (module docstring) as a checked :class:`Dataset`.

    Args:
        path: a ``.csv`` or ``.parquet`` file.
        payload: the payload, kg; required unless the table has a ``payload`` column.
        dt: the control period, s (default: ``cfg.control_dt``).
        cfg: the arm it must fit: ``3 n_segments`` motors, ``2 n_segments`` joints, the motor
            limit of its commands (default ``ArmConfig()``).

    Raises:
        RecordingImportError: naming the file and, where there is one, the row and the column:
            a missing or unnumbered column, wrong motor or joint counts, an unknown unit, NaN
            or an empty cell, a value beyond its physical range, non-uniform time, a gap, a
            payload that is missing, not constant or negative.
    """
    path = Path(path)
    cfg = cfg or ArmConfig()
    dt = cfg.control_dt if dt is None else float(dt)
    if not dt > 0:
        raise RecordingImportError(f"{path}: dt must be positive, got {dt}")
    raw = read_table(path)
    columns = _columns(path, raw)
    if "time" not in columns:
        raise RecordingImportError(
            f"{path}: no 'time' column (columns: {sorted(raw)}); see `fcra import --help`"
        )
    u, theta, y = (_numbered(path, columns, p) for p in ("u", "theta", "y"))
    m, c = cfg.n_motors, cfg.n_joints
    counts = {"u": len(u), "theta": len(theta), "y": len(y)}
    if counts != {"u": m, "theta": m, "y": c}:
        raise RecordingImportError(
            f"{path}: {counts['u']} u, {counts['theta']} theta and {counts['y']} y columns; an "
            f"arm of {cfg.n_segments} segments has {m} motors (u_1..u_{m}, theta_1..theta_{m}) "
            f"and {c} joint angles (y_1..y_{c}) (--segments)"
        )
    rows = len(columns["time"].values)
    if rows < 2:
        raise RecordingImportError(f"{path}: {rows} data rows; a recording needs at least 2")
    _check_finite(path, [columns["time"], *u, *theta, *y])
    _check_time(path, columns["time"], dt)
    _check_range(
        path, y, JOINT_LIMIT, "any joint's reach, rad",
        "is the column in degrees? name it e.g. 'y_1 [deg]'",
    )  # fmt: skip
    limit = 1.001 * cfg.motor_max_velocity
    _check_range(
        path, u, limit, "the motor limit, rad/s (motor_max_velocity)",
        "is the column in deg/s or rpm? name it e.g. 'u_1 [deg/s]'; commands are logged as sent",
    )  # fmt: skip
    payload = _payload(path, columns, payload)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    meta = {
        "source": "import",
        "imported_from": path.name,
        "sha256": digest,
        "units": {col.header: col.unit or "SI" for col in [columns["time"], *u, *theta, *y]},
        "ignored_columns": sorted(h for h in raw if _base(h) not in _used(columns, u, theta, y)),
        "arm_config": cfg.replace(payload=payload).to_dict(),
    }
    try:
        return Dataset(
            u=np.column_stack([col.values for col in u]),
            y=np.column_stack([col.values for col in y]),
            motor_angles=np.column_stack([col.values for col in theta]),
            time=columns["time"].values,
            payload=payload,
            dt=dt,
            meta=meta,
        )
    except DatasetError as err:
        raise RecordingImportError(f"{path}: {str(err).removeprefix('Dataset: ')}") from None


def _base(header: str) -> str | None:
    match = _NAME.match(header)
    return None if match is None else match.group(1)


def _used(columns: dict[str, Column], *groups: Sequence[Column]) -> set[str]:
    used = {"time", *(col.name for group in groups for col in group)}
    return used | ({"payload"} if "payload" in columns else set())


def _payload(path: Path, columns: dict[str, Column], given: float | None) -> float:
    col = columns.get("payload")
    if col is None:
        if given is None:
            raise RecordingImportError(
                f"{path}: no payload: give --payload KG or a constant 'payload [kg]' column"
            )
        value = float(given)
    else:
        _check_finite(path, [col])
        changed = np.flatnonzero(col.values != col.values[0])
        if changed.size:
            row = int(changed[0])
            raise RecordingImportError(
                f"{path}: row {row + 1}, column {col.header!r}: the payload changes "
                f"({col.values[0]:g} -> {col.values[row]:g} kg); a dataset holds one payload"
            )
        value = float(col.values[0])
        if given is not None and abs(given - value) > 1e-9:
            raise RecordingImportError(
                f"{path}: --payload {given:g} kg but column {col.header!r} says {value:g} kg"
            )
    if not (np.isfinite(value) and value >= 0):
        raise RecordingImportError(f"{path}: the payload must be a mass >= 0 kg, got {value}")
    return value


def import_tables(
    paths: Sequence[Path | str],
    out: Path | str,
    payload: float | None = None,
    dt: float | None = None,
    cfg: ArmConfig | None = None,
    overwrite: bool = False,
) -> list[Path]:
    """Import every table of ``paths`` into ``out/<stem>.npz``; all are read and checked
    before the first is written, each is written atomically, and an existing file is replaced
    only with ``overwrite``. So a bad table, or a crash, loses nothing already written.

    Returns:
        The dataset files written, in the order of ``paths``.

    Raises:
        RecordingImportError: a bad table (:func:`import_table`), two tables of the same
            stem, or an existing dataset without ``overwrite``; nothing is written then.
    """
    out = Path(out)
    targets = [out / f"{Path(p).stem}.npz" for p in paths]
    seen: dict[Path, Path] = {}
    for source, target in zip(paths, targets, strict=True):
        if target in seen:
            raise RecordingImportError(
                f"{source} and {seen[target]} would both become {target}; rename one"
            )
        seen[target] = Path(source)
        if target.exists() and not overwrite:
            raise RecordingImportError(
                f"{target} exists; pass --overwrite to replace it (nothing was written)"
            )
    loaded = [import_table(p, payload, dt, cfg) for p in paths]
    return [save(ds, target) for ds, target in zip(loaded, targets, strict=True)]
