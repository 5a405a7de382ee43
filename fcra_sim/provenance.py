"""What a result was computed from, as one digest: the code, the libraries, the inputs.

:func:`fingerprint` derives it; nothing is listed by hand:

* **code**: the source of every *first-party* module the named modules import, transitively.
  Imports are read from the sources (``ast``: module-level, inside functions and under
  ``TYPE_CHECKING`` alike, relative ones resolved), parent packages' ``__init__`` included,
  and located with the import system (``importlib.util.find_spec`` for top-level names,
  ``PathFinder`` below them), so nothing is imported or executed to find them. First-party is
  every module whose file lies outside the interpreter's standard library and
  ``site-packages`` folders: this project's ``fcra_sim`` and ``controllers`` (an editable
  install) and any user module such as a plug-in controller;
* **libraries**: the version of the distribution of every third-party top-level module the
  first-party modules import, and always of :data:`ALWAYS_VERSIONED` (mujoco, numpy, scipy,
  osqp, numba), plus the Python version; a library upgrade changes the digest;
* **files**: the bytes of the given files (the arm file, a dataset, the package's MJCF);
* **data**: any JSON-serialisable value (settings, a data digest).

:class:`Fingerprint` keeps one digest per part, so :meth:`Fingerprint.changed` can say *what*
differs between two. Used by the resume of :mod:`fcra_sim.experiments.compare` (with
:func:`fcra_sim.storage.fresh_result`).
"""

from __future__ import annotations

import ast
import hashlib
import importlib.metadata
import importlib.util
import json
import os
import sys
import sysconfig
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache
from importlib.machinery import ModuleSpec, PathFinder
from pathlib import Path
from typing import Any

ALWAYS_VERSIONED: tuple[str, ...] = ("mujoco", "numpy", "scipy", "osqp", "numba")
"""Distributions whose version is in every fingerprint (the twin and the controllers' maths),
whether or not the named modules import them directly."""


class ProvenanceError(ValueError):
    """A named module or file cannot be found."""


@dataclass(frozen=True)
class Fingerprint:
    """A fingerprint: ``digest`` (hex, 16 characters) over ``parts``.

    ``parts`` maps ``"module:<name>"``, ``"version:<distribution>"``, ``"python"``,
    ``"file:<name>"`` (the full path where two files share a name) and ``"data"`` to the
    digest (or version) of that part.
    """

    digest: str
    parts: dict[str, str]

    def changed(self, other: Fingerprint) -> list[str]:
        """The part names that differ from ``other`` (added, removed or changed), sorted."""
        keys = set(self.parts) | set(other.parts)
        return sorted(k for k in keys if self.parts.get(k) != other.parts.get(k))

    def __str__(self) -> str:
        return self.digest


def fingerprint(
    modules: Iterable[str], files: Iterable[str | os.PathLike[str]] = (), data: Any = None
) -> Fingerprint:
    """The fingerprint of the named modules' first-party code, the libraries they use, the
    ``files`` and ``data`` (see the module docstring).

    Args:
        modules: dotted module names (``"fcra_sim.experiments.compare"``, ``"my_plugin"``).
        files: files whose bytes the result depends on (missing ones raise).
        data: a JSON-serialisable value (settings), or None.

    Raises:
        ProvenanceError: a named module is not importable, or a file is missing.
    """
    names = sorted(set(modules))
    for name in names:
        if _locate(name) is None:
            raise ProvenanceError(f"fingerprint: no module named {name!r}")
    first_party, third_party = _closure(tuple(names))
    parts: dict[str, str] = {}
    for name, path in sorted(first_party.items()):
        parts[f"module:{name}"] = _file_digest(path)
    for dist in sorted(_distributions(third_party) | set(ALWAYS_VERSIONED)):
        parts[f"version:{dist}"] = _version(dist)
    parts["python"] = sys.version.split()[0]
    paths = sorted({Path(f).resolve() for f in files})
    for f in paths:
        if not f.is_file():
            raise ProvenanceError(f"fingerprint: file {f} does not exist")
        unique = sum(g.name == f.name for g in paths) == 1
        parts[f"file:{f.name if unique else f}"] = _file_digest(f)
    if data is not None:
        parts["data"] = _digest(json.dumps(data, sort_keys=True, default=str).encode())
    whole = _digest(json.dumps(parts, sort_keys=True).encode())
    return Fingerprint(whole, parts)


def module_files(modules: Iterable[str]) -> dict[str, Path]:
    """The first-party modules the named modules import, transitively: name -> source."""
    return _closure(tuple(sorted(set(modules))))[0]


# -- the import closure ----------------------------------------------------------------------
def _closure(roots: tuple[str, ...]) -> tuple[dict[str, Path], set[str]]:
    """First-party modules (name -> file) reached from ``roots``, and the third-party
    top-level names they import."""
    first: dict[str, Path] = {}
    third: set[str] = set()
    todo = list(roots)
    while todo:
        name = todo.pop()
        if name in first:
            continue
        spec = _locate(name)
        if spec is None or spec.origin is None or not spec.has_location:
            continue  # a name that is an attribute (``from pkg import func``), or built-in
        origin = Path(spec.origin)
        if not _is_first_party(origin):
            third.add(name.partition(".")[0])
            continue
        first[name] = origin
        parents = name.split(".")
        todo += [".".join(parents[:k]) for k in range(1, len(parents))]
        if origin.suffix == ".py":
            is_package = spec.submodule_search_locations is not None
            todo += _imports(origin, name if is_package else name.rpartition(".")[0])
    return first, third


def _imports(path: Path, package: str) -> list[str]:
    """Every module name ``path`` imports (with ``from a import b``: both ``a`` and ``a.b``,
    which :func:`_closure` drops when ``b`` is not a module)."""
    tree = ast.parse(path.read_bytes(), filename=str(path))
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*parent, base] if base else parent)
            if base:
                names.append(base)
                names += [f"{base}.{alias.name}" for alias in node.names if alias.name != "*"]
    return names


def _locate(name: str) -> ModuleSpec | None:
    """The spec of module ``name`` without importing it (or its parents), None if absent."""
    top, *rest = name.split(".")
    if top in sys.builtin_module_names:
        return None
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        return None
    prefix = top
    for part in rest:
        if spec is None or spec.submodule_search_locations is None:
            return None
        prefix = f"{prefix}.{part}"
        spec = PathFinder.find_spec(prefix, list(spec.submodule_search_locations))
    return spec


@cache
def _library_dirs() -> tuple[Path, ...]:
    keys = ("stdlib", "platstdlib", "purelib", "platlib")
    dirs = {Path(sysconfig.get_paths()[k]).resolve() for k in keys}
    dirs |= {
        Path(p).resolve() for p in sys.path if Path(p).name in ("site-packages", "dist-packages")
    }
    return tuple(sorted(dirs))


def _is_first_party(path: Path) -> bool:
    path = path.resolve()
    return not any(path.is_relative_to(d) for d in _library_dirs())


def _distributions(tops: Iterable[str]) -> set[str]:
    """The installed distributions that provide the top-level modules ``tops`` (stdlib and
    unknown names give none)."""
    providers = importlib.metadata.packages_distributions()
    return {dist for top in tops for dist in providers.get(top, ())}


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def _file_digest(path: Path) -> str:
    return _digest(path.read_bytes())


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]
