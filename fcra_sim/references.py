"""References to code outside the package, as a command line names them: the one resolver of
``--arm MODULE:FACTORY`` (:mod:`fcra_sim.hardware.arms`) and of controller plug-ins
(:mod:`fcra_sim.control.plugins`).

A reference is one of:

* ``package.module:attr``: imported by name; the current folder is on the import path (as
  ``python -m`` has it), so ``my_ctrl:make`` finds ``./my_ctrl.py``; ``attr`` may be dotted
  (``mylab.arm:MyArm.make``);
* ``path/to/file.py:attr``: loaded from that file, once per file, as a module named
  :data:`FILE_MODULE_PREFIX` + its stem + a digest of its path (so its classes pickle);
* ``name``: an entry point of the kind's group in an installed package
  (``[project.entry-points."fcra_sim.controllers"] mine = "my_pkg.ctrl:make"``), resolved as
  the ``module:attr`` it names.

A :class:`ReferenceKind` says how the errors of one kind of reference read; every error is a
:class:`BadReference` (or the kind's subclass of it) whose message starts with the kind's
label and the reference, then the reason.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import importlib.util
import os
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

FILE_MODULE_PREFIX = "fcra_plugin_"
"""Name prefix of the modules loaded from ``file.py:attr`` references."""


class BadReference(ValueError):
    """A reference that names nothing callable; the message names the reference and why."""


@dataclass(frozen=True)
class ReferenceKind:
    """One kind of reference: where its entry points are and how its errors read.

    Attributes:
        label: what the messages call a reference, before it (``"--arm"``, ``"controller"``).
        group: the entry-point group of installed ones (``"fcra_sim.arms"``).
        error: the exception raised, :class:`BadReference` or a subclass.
        forms: the forms a well-formed reference takes, as a malformed one's error says them
            (``"module:factory or file.py:factory"``).
        unknown: what an unknown bare name's error says it is not (``"not sim, can,
            MODULE:FACTORY or an installed arm"``).
    """

    label: str
    group: str
    error: type[BadReference]
    forms: str
    unknown: str

    def fail(self, reference: str, reason: str) -> BadReference:
        """The error for ``reference``: ``<label> '<reference>': <reason>``."""
        return self.error(f"{self.label} {reference!r}: {reason}")


def entry_points(group: str) -> dict[str, importlib.metadata.EntryPoint]:
    """The installed entry points of ``group``, by name."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=group)}


def resolve(reference: str, kind: ReferenceKind) -> Callable:
    """The callable ``reference`` names (module docstring).

    Raises:
        BadReference: (``kind.error``) an unknown name, a malformed reference, a module that
            cannot be imported, a file that is missing or fails to load, a missing attribute,
            or one that is not callable; the message names the reference and the reason.
    """
    where, attr = _split(reference, kind)
    load = _load_file if where.endswith(".py") else _import
    module = load(where, reference, kind)
    target: object = module
    for part in attr.split("."):
        if not hasattr(target, part):
            owner = getattr(target, "__name__", where)
            raise kind.fail(
                reference, f"{owner!r} has no attribute {part!r} (module file {module.__file__})"
            )
        target = getattr(target, part)
    if not callable(target):
        raise kind.fail(
            reference,
            f"{attr!r} is a {type(target).__name__}, not a callable factory ({target!r} is not "
            "callable)",
        )
    return target


def _split(reference: str, kind: ReferenceKind) -> tuple[str, str]:
    """``(module or file.py, attr)`` of a reference, a bare name through its entry point."""
    if ":" not in reference:
        installed = entry_points(kind.group)
        if reference not in installed:
            raise kind.fail(
                reference,
                f"{kind.unknown} (no installed entry point of group {kind.group!r} by that "
                f"name; installed: {', '.join(sorted(installed)) or 'none'})",
            )
        ep = installed[reference]
        if ep.attr is None:
            raise kind.fail(reference, f"its entry point names a module, {ep.value!r}, no attr")
        return ep.module, ep.attr
    where, _, attr = reference.rpartition(":")
    if not where or not attr or (":" in where and not where.endswith(".py")):
        raise kind.fail(reference, f"expected {kind.forms}")
    return where, attr


def _import(module: str, reference: str, kind: ReferenceKind) -> ModuleType:
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.append(cwd)
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is None or not (module == exc.name or module.startswith(exc.name + ".")):
            raise kind.fail(reference, f"cannot import {module!r}: {exc}") from exc
        raise kind.fail(
            reference,
            f"cannot import {module!r}: no module named {exc.name!r} (not installed, nor on "
            "the import path: run from the folder that holds it, install it, or name the file: "
            "path/to/file.py:attr)",
        ) from None
    except Exception as exc:
        raise kind.fail(
            reference, f"cannot import {module!r}: {type(exc).__name__}: {exc}"
        ) from exc


def _load_file(file: str, reference: str, kind: ReferenceKind) -> ModuleType:
    path = Path(file).resolve()
    if not path.is_file():
        raise kind.fail(reference, f"no such file {path}")
    digest = hashlib.sha1(str(path).encode()).hexdigest()[:8]
    name = FILE_MODULE_PREFIX + re.sub(r"\W", "_", path.stem) + "_" + digest
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise kind.fail(reference, f"{path} is not a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # so its classes pickle by reference
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[name]
        raise kind.fail(reference, f"{path} raised {type(exc).__name__}: {exc}") from exc
    return module
