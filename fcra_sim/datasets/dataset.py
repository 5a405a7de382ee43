"""Input-output datasets of the arm: what was commanded, what was measured, and how.

One :class:`Dataset` is one uninterrupted trajectory of one arm at one payload, sampled at the
control period ``dt``. It is stored as one ``.npz`` file (see ``data/README.md``): four
float64 arrays and a JSON header with the payload, ``dt``, a format version and the metadata.

Sample alignment (what the Hankel matrices of the paper's eq. (3) need): sample ``t`` is the
pair ``(u[t], y[t])`` of one trajectory of ``x_{t+1} = A x_t + B u_t, y_t = C x_t + D u_t``.
``y[t]``, ``motor_angles[t]`` and ``time[t]`` were measured at ``time[t]``, *before* ``u[t]``
was sent; ``u[t]`` then acted during ``[time[t], time[t] + dt)``. So ``u[t]`` first shows in
``y[t + 1]``, and ``y[t]`` depends only on ``u[:t]``.

Files are written atomically (a temporary file in the same folder, fsync, ``os.replace``), so
a file under its final name is always complete. :func:`load` checks everything it reads and
raises :class:`DatasetError` naming the file and the problem.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fcra_sim import storage
from fcra_sim.config import ArmConfig

FORMAT = "fcra-dataset"
FORMAT_VERSION = 1
ARRAYS = ("u", "y", "motor_angles", "time")
_HEADER = "header"


class DatasetError(ValueError):
    """A dataset (in memory or on disk) is missing, unreadable or inconsistent."""


@dataclass(eq=False)
class Dataset:
    """One input-output trajectory of the arm at one payload.

    Attributes:
        u: [N, 3n] motor velocity commands actually sent (after clipping), rad/s.
        y: [N, 2n] measured joint angles, rad; ``y[t]`` was measured before ``u[t]`` was sent.
        motor_angles: [N, 3n] measured motor angles, rad, at the same instants as ``y``.
        time: [N] time of each measurement, s, strictly increasing.
        payload: end-effector payload during the run, kg.
        dt: control period, s.
        meta: plain-JSON metadata: ``seed``, ``excitation`` (its parameters), ``arm_config``
            (``ArmConfig.to_dict()``), ``source`` ("sim" or "can"), ``created`` (ISO 8601),
            ``version`` (fcra_sim), and whatever else the collector adds (``fcra collect``:
            ``payload_seed``, ``n_samples``, ``guard``, ``persistency``; see data/README.md).

    Arrays are converted to float64; bad shapes or values raise :class:`DatasetError`.
    """

    u: np.ndarray
    y: np.ndarray
    motor_angles: np.ndarray
    time: np.ndarray
    payload: float
    dt: float
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ARRAYS:
            value = getattr(self, name)
            try:
                setattr(self, name, np.asarray(value, dtype=np.float64))
            except (TypeError, ValueError) as exc:
                raise DatasetError(f"Dataset: {name} is not a numeric array ({exc})") from None
        self.payload = float(self.payload)
        self.dt = float(self.dt)
        problems = _problems(self)
        if problems:
            raise DatasetError("Dataset: " + "; ".join(problems))

    @property
    def n_samples(self) -> int:
        """N, the number of (u, y) pairs."""
        return self.u.shape[0]

    @property
    def n_motors(self) -> int:
        """m = 3n, the input dimension."""
        return self.u.shape[1]

    @property
    def n_joints(self) -> int:
        """c = 2n, the output dimension."""
        return self.y.shape[1]

    @property
    def arm_config(self) -> ArmConfig | None:
        """The ArmConfig recorded in ``meta["arm_config"]``, or None if there is none (a
        ``latency`` in seconds, as files written before ``latency_steps`` hold, converts:
        :meth:`ArmConfig.from_dict`)."""
        d = self.meta.get("arm_config")
        return None if d is None else ArmConfig.from_dict(d, source="dataset meta arm_config")

    def segment(self, start: int | None = None, stop: int | None = None) -> Dataset:
        """Samples ``start:stop`` (Python slice rules) as a Dataset sharing this one's arrays.

        ``meta["segment"]`` records ``[first, stop)`` in the indices of the original file.
        """
        first, last, _ = slice(start, stop).indices(self.n_samples)
        if last <= first:
            raise DatasetError(
                f"Dataset.segment({start}, {stop}) of {self.n_samples} samples is empty"
            )
        offset = self.meta.get("segment", [0, 0])[0]
        meta = {**self.meta, "segment": [offset + first, offset + last]}
        s = slice(first, last)
        return Dataset(
            self.u[s], self.y[s], self.motor_angles[s], self.time[s], self.payload, self.dt, meta
        )

    def __getitem__(self, index: slice) -> Dataset:
        """``ds[a:b]`` is ``ds.segment(a, b)``; only contiguous slices are allowed."""
        if not isinstance(index, slice) or index.step not in (None, 1):
            raise TypeError("a Dataset takes only contiguous slices, e.g. ds[100:500]")
        return self.segment(index.start, index.stop)

    def __len__(self) -> int:
        return self.n_samples


def _problems(ds: Dataset) -> list[str]:
    """Every inconsistency in ``ds`` as a readable phrase (empty when it is valid)."""
    problems = []
    for name, ndim in (("u", 2), ("y", 2), ("motor_angles", 2), ("time", 1)):
        a = getattr(ds, name)
        if a.ndim != ndim:
            problems.append(f"{name} must be {ndim}-D, got shape {a.shape}")
        elif not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a))
            problems.append(f"{name} has {len(bad)} NaN/inf values, first at {bad[0].tolist()}")
    if problems:
        return problems
    n = ds.u.shape[0]
    if n == 0:
        problems.append("no samples (N = 0)")
    for name in ("y", "motor_angles", "time"):
        if getattr(ds, name).shape[0] != n:
            problems.append(f"{name} has {getattr(ds, name).shape[0]} samples but u has {n}")
    if ds.motor_angles.ndim == 2 and ds.motor_angles.shape[1] != ds.u.shape[1]:
        problems.append(
            f"motor_angles has {ds.motor_angles.shape[1]} columns but u has {ds.u.shape[1]}"
        )
    if not (np.isfinite(ds.dt) and ds.dt > 0):
        problems.append(f"dt must be a positive number of seconds, got {ds.dt}")
    if not (np.isfinite(ds.payload) and ds.payload >= 0):
        problems.append(f"payload must be a finite mass >= 0 kg, got {ds.payload}")
    if ds.time.shape[0] == n and n > 1 and np.any(np.diff(ds.time) <= 0):
        k = int(np.flatnonzero(np.diff(ds.time) <= 0)[0])
        problems.append(f"time must increase strictly; time[{k + 1}] <= time[{k}]")
    if not isinstance(ds.meta, dict):
        problems.append(f"meta must be a dict, got {type(ds.meta).__name__}")
    return problems


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def _header(ds: Dataset) -> str:
    try:
        return json.dumps(
            {
                "format": FORMAT,
                "format_version": FORMAT_VERSION,
                "payload": ds.payload,
                "dt": ds.dt,
                "meta": ds.meta,
            },
            default=_json_default,
            allow_nan=False,
            sort_keys=True,
        )
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"Dataset: meta is not plain JSON ({exc})") from None


def save(ds: Dataset, path: str | os.PathLike[str]) -> Path:
    """Write ``ds`` to ``path`` (a ``.npz``) atomically; the folder is created if needed.

    Through :func:`fcra_sim.storage.write_npz`: the data goes to a hidden temporary file
    beside ``path`` (``.NAME.XXXX.tmp``), is fsynced, and replaces ``path`` in one step, so a
    reader or a crash never sees half a file, and a dataset that fails its checks is refused
    before anything is written.

    Returns:
        The path written.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise DatasetError(f"{path}: a dataset file name must end in .npz")
    problems = _problems(ds)
    if problems:
        raise DatasetError(f"{path}: not saved: " + "; ".join(problems))
    storage.write_npz(
        path,
        u=ds.u,
        y=ds.y,
        motor_angles=ds.motor_angles,
        time=ds.time,
        **{_HEADER: np.array(_header(ds))},
    )
    return path


def load(path: str | os.PathLike[str]) -> Dataset:
    """Read and check one dataset file.

    Raises:
        DatasetError: the file is missing, truncated or corrupt, lacks a field, has the wrong
            format version, holds NaN/inf, has shapes that disagree or ``dt <= 0``; the message
            starts with the file name.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such dataset file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in (*ARRAYS, _HEADER) if k not in npz.files]
            if missing:
                raise DatasetError(f"{path}: missing fields {missing} (has {sorted(npz.files)})")
            header = _parse_header(path, npz[_HEADER])
            arrays = {k: npz[k] for k in ARRAYS}
    except DatasetError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError) as exc:
        raise DatasetError(f"{path}: not a readable .npz (truncated or corrupt): {exc}") from None
    for name, a in arrays.items():
        if not np.issubdtype(a.dtype, np.number) or np.iscomplexobj(a):
            raise DatasetError(f"{path}: field {name} has dtype {a.dtype}, expected float64")
    try:
        return Dataset(**arrays, payload=header["payload"], dt=header["dt"], meta=header["meta"])
    except DatasetError as exc:
        raise DatasetError(f"{path}: {str(exc).removeprefix('Dataset: ')}") from None


def _parse_header(path: Path, raw: np.ndarray) -> dict[str, Any]:
    if raw.shape != () or raw.dtype.kind != "U":
        raise DatasetError(f"{path}: header must be one JSON string, got {raw.dtype} {raw.shape}")
    try:
        header = json.loads(str(raw))
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: header is not valid JSON ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise DatasetError(f"{path}: not an {FORMAT} file (header format is missing or wrong)")
    version = header.get("format_version")
    if version != FORMAT_VERSION:
        raise DatasetError(
            f"{path}: format version {version!r}; this fcra_sim reads version {FORMAT_VERSION}"
        )
    missing = [k for k in ("payload", "dt", "meta") if k not in header]
    if missing:
        raise DatasetError(f"{path}: header lacks {missing}")
    for name in ("payload", "dt"):
        if not isinstance(header[name], int | float) or isinstance(header[name], bool):
            raise DatasetError(f"{path}: header {name} must be a number, got {header[name]!r}")
    return header


def load_all(folder: str | os.PathLike[str]) -> list[Dataset]:
    """Every ``*.npz`` dataset in ``folder`` (not recursive), sorted by payload, then name.

    Raises:
        DatasetError: the folder does not exist or holds no ``.npz`` file, or one file is bad.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such dataset folder")
    paths = sorted(folder.glob("*.npz"))
    if not paths:
        raise DatasetError(f"{folder}: no .npz dataset files")
    loaded = [(load(p), p.name) for p in paths]
    loaded.sort(key=lambda pair: (pair[0].payload, pair[1]))
    return [ds for ds, _ in loaded]
