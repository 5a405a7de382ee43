"""Atomic file writes and resumable per-item results: the one way the project saves.

Every output a command writes (datasets, campaign cells, PID gains, trained models, calibrated
configs, reports, figures) goes through :func:`atomic_file` or one of its shorthands: the bytes
go to a hidden temporary file in the target's folder (``.NAME.XXXXXXXX.tmp``), are fsynced,
and replace the target in one ``os.replace``; the folder is then fsynced, so the rename is
durable. A reader, a crash or a ``kill -9`` sees the old file or the new one, never half of
one; an exception while writing (bad input, a full disk) leaves the old file as it was.

* :func:`atomic_file` (a context manager giving the open temporary file), :func:`write_bytes`,
  :func:`write_text`, :func:`write_json`, :func:`write_npz`, :func:`save_figure`;
* :func:`remove_temporaries`: delete what a killed writer left in a folder;
* :func:`read_document`: the one way a JSON or TOML input is read, with errors naming the file.

Resume (:func:`save_result`, :func:`load_result`, :func:`fresh_result`): one JSON file per item
holding ``{"fingerprint": ..., "checksum": ..., "value": ...}``. The fingerprint says what the
value was computed from (:func:`fcra_sim.provenance.fingerprint`: code, library versions,
inputs), the checksum (SHA-256 of the value's canonical JSON) that the file is whole. A file
that is missing, not JSON, lacks a field or fails its checksum is *not a result*
(:func:`load_result` returns None) and the item is computed again; one with another
fingerprint is a result of other code or inputs (:func:`fresh_result` returns None).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np

TEMP_SUFFIX = ".tmp"
"""Suffix of the temporary files :func:`atomic_file` writes (``.NAME.XXXXXXXX.tmp``)."""


@contextlib.contextmanager
def atomic_file(
    path: str | os.PathLike[str], mode: Literal["w", "wb"] = "wb", file_mode: int = 0o644
) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on a clean exit it replaces ``path`` atomically.

    Args:
        path: the file to write (its folder is created).
        mode: ``"wb"`` (bytes) or ``"w"`` (UTF-8 text).
        file_mode: permission bits of the result (``mkstemp`` alone would give 0o600).

    Yields:
        The open temporary file. On an exception inside the block it is deleted and ``path``
        is left untouched.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_file: mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMP_SUFFIX, dir=path.parent)
    try:
        os.fchmod(fd, file_mode)
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "w" else {})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_file(path, "wb") as f:
        f.write(data)
    return Path(path)


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    with atomic_file(path, "w") as f:
        f.write(text)
    return Path(path)


def write_json(
    path: str | os.PathLike[str], obj: Any, indent: int | None = 2, allow_nan: bool = False
) -> Path:
    """Write ``obj`` as JSON (and a final newline) to ``path`` atomically.

    The JSON is made before the file is opened, so an object that cannot be serialised
    raises ``TypeError``/``ValueError`` and leaves ``path`` as it was. NaN and infinities
    are refused (``ValueError``: they are not JSON) unless ``allow_nan`` (Python's dialect,
    which :func:`json.loads` reads back).
    """
    text = json.dumps(obj, indent=indent, allow_nan=allow_nan) + "\n"
    return write_text(path, text)


def write_npz(path: str | os.PathLike[str], **arrays: np.ndarray) -> Path:
    """Write ``arrays`` into an uncompressed ``.npz`` at ``path`` atomically.

    Raises:
        ValueError: ``path`` does not end in ``.npz`` (``numpy.savez`` would append it).
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"{path}: an .npz file name must end in .npz")
    with atomic_file(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def save_figure(fig: Any, path: str | os.PathLike[str], **savefig: Any) -> Path:
    """``fig.savefig`` (a matplotlib figure) to ``path`` atomically; the format comes from
    the suffix of ``path`` unless ``format=`` is given, other ``savefig`` keywords pass on."""
    path = Path(path)
    savefig.setdefault("format", path.suffix.lstrip(".") or None)
    with atomic_file(path, "wb") as f:
        fig.savefig(f, **savefig)
    return path


def remove_temporaries(folder: str | os.PathLike[str], name_glob: str = "*") -> list[str]:
    """Delete the temporary files that writers of ``folder/<name_glob>`` killed mid-write
    left (``.NAME.XXXXXXXX.tmp``); returns their names, sorted.

    Only call this while no other process writes there.
    """
    folder = Path(folder)
    stale = sorted(folder.glob(f".{name_glob}.*{TEMP_SUFFIX}"))
    for p in stale:
        p.unlink(missing_ok=True)
    return [p.name for p in stale]


# -- resumable results -----------------------------------------------------------------------
@dataclass(frozen=True)
class StoredResult:
    """A whole result file: what it was computed from and the value (any JSON value)."""

    fingerprint: str
    value: Any


def _checksum(value: Any) -> str:
    canonical = json.dumps(value, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


def save_result(path: str | os.PathLike[str], value: Any, fingerprint: str) -> Path:
    """Store ``value`` (JSON-serialisable; NaN allowed, e.g. the error of a diverged run)
    computed from ``fingerprint`` at ``path``, atomically, with the checksum
    :func:`load_result` checks."""
    return write_json(
        path,
        {"fingerprint": fingerprint, "checksum": _checksum(value), "value": value},
        indent=None,
        allow_nan=True,
    )


def load_result(path: str | os.PathLike[str]) -> StoredResult | None:
    """The result stored at ``path``, or None when there is none to trust: the file is
    missing or unreadable, not JSON, lacks ``fingerprint``/``checksum``/``value``, or its
    value does not match its checksum (a partial or edited file)."""
    try:
        stored = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(stored, dict) or not {"fingerprint", "checksum", "value"} <= set(stored):
        return None
    if _checksum(stored["value"]) != stored["checksum"] or not isinstance(
        stored["fingerprint"], str
    ):
        return None
    return StoredResult(stored["fingerprint"], stored["value"])


def fresh_result(path: str | os.PathLike[str], fingerprint: str) -> Any | None:
    """The value stored at ``path`` if it is whole and was computed from ``fingerprint``,
    else None (compute it again)."""
    stored = load_result(path)
    if stored is None or stored.fingerprint != fingerprint:
        return None
    return stored.value


def _fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (a no-op where directories cannot be opened)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def read_document(
    path: str | os.PathLike[str], what: str = "file", error: type[Exception] = ValueError
) -> Any:
    """The parsed document at ``path``: TOML for a ``.toml`` file, JSON (UTF-8, a byte-order
    mark allowed) otherwise.

    Args:
        path: the file.
        what: what the file is, for the messages (``"arm file"``).
        error: the exception raised (a subclass of the caller's own).

    Raises:
        error: ``PATH: WHAT not found``, ``PATH: cannot read WHAT (...)`` or ``PATH: not valid
            JSON|TOML (...)``.
    """
    path = Path(path)
    toml = path.suffix.lower() == ".toml"
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise error(f"{path}: cannot read {what} ({err})") from None
    try:
        return tomllib.loads(text) if toml else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as err:
        raise error(f"{path}: not valid {'TOML' if toml else 'JSON'} ({err})") from None
