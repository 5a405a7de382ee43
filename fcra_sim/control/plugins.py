"""Controllers from outside the package: one context every controller factory receives, and the
registry that turns a name on a command line into a factory.

A *controller factory* is any callable ``factory(ctx: ControllerContext) -> Policy`` (a
function, or a class whose constructor takes the context): it gets what the built-in
controllers are built from (the arm's sizes, limits and period, the datasets, the payload
where it is known) and returns a :class:`fcra_sim.loop.Policy`. Wherever a controller is named
(``fcra run --controller``, ``fcra compare --controllers``, ``fcra demo --controllers``,
``compare(..., controllers={"mine": factory})``) a *reference* to a factory is accepted:

* ``package.module:factory``: imported by name; the current folder is on the import path
  (as ``python -m`` has it), so ``my_ctrl:make`` finds ``./my_ctrl.py``;
* ``path/to/file.py:factory``: loaded from that file;
* ``name``: an entry point of the group :data:`ENTRY_POINT_GROUP` of an installed package
  (``[project.entry-points."fcra_sim.controllers"] mine = "my_pkg.ctrl:make"``).

The reference is what travels to worker processes and Ray tasks (:func:`reference_of` names a
factory object by its module and qualified name), so a plug-in campaign resumes and runs in
parallel like the built-in one.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import sys
import sysconfig
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fcra_sim import references
from fcra_sim.arm import Arm
from fcra_sim.config import ArmConfig
from fcra_sim.datasets.dataset import Dataset
from fcra_sim.loop import Policy
from fcra_sim.references import FILE_MODULE_PREFIX, BadReference, ReferenceKind

ENTRY_POINT_GROUP = "fcra_sim.controllers"
"""The entry-point group where installed packages register controller factories."""


class PluginError(BadReference):
    """A controller reference that names nothing loadable (the message says what and why)."""


@dataclass(frozen=True)
class ControllerContext:
    """What a controller factory is built from (the same the built-in controllers get).

    Attributes:
        n_joints: c = 2n joint angles (numbering: docs/architecture.md).
        n_motors: m = 3n motors.
        dt: control period, s (``Policy.act`` is called once per period).
        u_max: [m] motor velocity limit, rad/s (the arm clips commands to it).
        joint_range: symmetric range of every hinge, rad (|beta| <= joint_range).
        cfg: the arm's parameters: the twin's own, else the arm the datasets were recorded on,
            else the defaults.
        datasets: the stored datasets (sorted by payload; may be empty), as
            :class:`fcra_sim.datasets.Dataset`: ``u`` [N, m] rad/s, ``y`` [N, c] rad,
            ``motor_angles`` [N, m] rad, ``payload`` kg.
        payload: the payload, kg, where it is known (the twin), else None. In a load-change
            cell it is the payload at the start.
        seed: the run's noise seed where there is one, else None.
    """

    n_joints: int
    n_motors: int
    dt: float
    u_max: np.ndarray
    joint_range: float
    cfg: ArmConfig
    datasets: tuple[Dataset, ...] = ()
    payload: float | None = None
    seed: int | None = None

    @classmethod
    def of(
        cls,
        arm: Arm,
        cfg: ArmConfig,
        datasets: tuple[Dataset, ...] | list[Dataset] = (),
        payload: float | None = None,
        seed: int | None = None,
    ) -> ControllerContext:
        """The context of the connected ``arm`` described by ``cfg``."""
        return cls(
            n_joints=arm.n_joints,
            n_motors=arm.n_motors,
            dt=arm.dt,
            u_max=np.array(arm.u_max, dtype=float),
            joint_range=cfg.joint_range,
            cfg=cfg,
            datasets=tuple(datasets),
            payload=payload,
            seed=seed,
        )


ControllerFactory = Callable[[ControllerContext], Policy]
"""``factory(ctx) -> Policy``: builds one controller for one episode's arm."""


PLUGIN = ReferenceKind(
    "controller", ENTRY_POINT_GROUP, PluginError,
    forms="module:factory or file.py:factory",
    unknown="not a built-in name, module:factory or file.py:factory",
)  # fmt: skip
"""How controller references resolve and how their errors read."""


def is_reference(name: str) -> bool:
    """Whether ``name`` is a plug-in reference (``module:attr``, ``file.py:attr``, or an
    installed entry point) rather than a built-in controller's name."""
    return ":" in name or name in entry_points()


def entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    """The installed controller factories, by entry-point name."""
    return references.entry_points(ENTRY_POINT_GROUP)


def resolve(reference: str) -> ControllerFactory:
    """The factory a reference names (the module docstring, :func:`fcra_sim.references.resolve`).

    Raises:
        PluginError: no such module, file, attribute or entry point, or not callable.
    """
    return references.resolve(reference, PLUGIN)


def reference_of(factory: ControllerFactory | str) -> str | None:
    """The reference a worker process can load ``factory`` by (``module:qualname``, or
    ``file.py:qualname`` for a module loaded from a file), or None where there is none: a
    lambda, a closure, a factory defined in the ``__main__`` script or in code run by
    ``exec`` (those run in the calling process)."""
    if isinstance(factory, str):
        return factory
    module_name = getattr(factory, "__module__", None)
    qualname = getattr(factory, "__qualname__", "")
    file = getattr(sys.modules.get(module_name or ""), "__file__", None)
    if module_name in ("__main__", "__mp_main__") or file is None or "<" in qualname:
        return None  # also a module made by exec, which a worker could not import
    if module_name.startswith(FILE_MODULE_PREFIX) or _loose(module_name, file):
        return f"{file}:{qualname}"
    return f"{module_name}:{qualname}"


def _loose(module_name: str, file: str) -> bool:
    """Whether a module is a single file outside any installation (e.g. one in the current
    folder): named by its file, so a worker whose folder and import path differ (a Ray task)
    finds it too."""
    if "." in module_name:
        return False
    paths = sysconfig.get_paths()
    path = Path(file).resolve()
    return not any(
        path.is_relative_to(Path(paths[k]).resolve())
        for k in ("purelib", "platlib", "stdlib")
        if k in paths
    )


def sources(factory: ControllerFactory | str) -> tuple[list[str], list[Path], str | None]:
    """What a plug-in's results depend on, for a resume fingerprint
    (:func:`fcra_sim.provenance.fingerprint`): ``(modules, files, code)``: the module it is
    defined in, by name (its first-party imports follow from it); or, for one loaded from a
    file or the ``__main__`` script, that file; or, where neither locates it (a factory made
    by ``exec``), ``code``: a digest of its bytecode.

    Raises:
        PluginError: a reference that cannot be loaded.
    """
    obj = resolve(factory) if isinstance(factory, str) else factory
    module_name = getattr(obj, "__module__", None) or type(obj).__module__
    file = getattr(sys.modules.get(module_name), "__file__", None)
    if file is None:
        code = getattr(obj, "__code__", None)
        return [], [], _digest(code.co_code if code is not None else repr(obj).encode())
    if module_name.startswith(FILE_MODULE_PREFIX) or module_name in ("__main__", "__mp_main__"):
        return [], [Path(file)], None
    return [module_name], [], None


def _digest(data: bytes) -> str:
    return hashlib.sha1(data).hexdigest()[:16]
