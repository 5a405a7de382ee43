"""What the comparison campaign runs: its controllers, payload grid, tasks and load changes
(:class:`Spec`), and its cells (:class:`Cell`, :func:`cells_of`).

A grid of *cells*: every controller on every (task, payload, seed), plus mid-task load changes
(a pick-up 0 -> 2 kg and a drop 2 -> 0 kg halfway through "five", at the start of its third
dwell, t = 10 s). The controllers (:data:`CONTROLLERS` and one per dataset):

* ``ddmpc-online``: DDMPC with the data selection running online during the task
  (:func:`fcra_sim.control.policies.selecting_mpc`);
* ``ddmpc-<kg>``: DDMPC on each single dataset; their best per payload is the *oracle* the
  online selection is measured against;
* ``ddmpc-pooled``: DDMPC on all datasets pooled into one predictor;
* ``pid-nominal``: PID tuned at the nominal load; ``pid-range``: tuned for the worst case over
  the range; ``pid-scheduled``: gains tuned at several loads, interpolated on the known
  payload (all from :mod:`fcra_sim.experiments.pid_tuning`, each validated for stability);
* plug-ins: any controller factory (:mod:`fcra_sim.control.plugins`), named in
  ``Spec.controllers`` by its reference (``module:factory``, ``file.py:factory``, an entry
  point) or given to :func:`fcra_sim.experiments.compare.compare` as
  ``controllers={"name": factory}``; built anew for every cell with the cell's
  :class:`~fcra_sim.control.plugins.ControllerContext`.

A task is a standard task, a shape or a trajectory file (:func:`fcra_sim.control.tasks.
task_reference`).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

from fcra_sim.control import plugins
from fcra_sim.datasets.dataset import Dataset

MPC_CONTROLLERS = ("ddmpc-online", "ddmpc-pooled")
PID_CONTROLLERS = ("pid-nominal", "pid-range", "pid-scheduled")
CONTROLLERS = MPC_CONTROLLERS + PID_CONTROLLERS
"""The named controllers; ``ddmpc-<kg>`` (one per dataset, e.g. ``ddmpc-0.5kg``) join them."""
GRID_PAYLOADS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5)
"""The dataset loads 0..2.5 kg and the held-out ones between them, kg."""
HELD_OUT = (0.25, 0.75, 1.25, 1.75, 2.25)
LOAD_CHANGES = ((0.0, 2.0), (2.0, 0.0))
"""(before, after) payloads of the mid-task load changes, kg: a pick-up and a drop."""
CHANGE_TASK = "five"
CHANGE_TIME = 10.0
"""When the load changes, s: the end of the third move of "five" (its dwell lasts 2 s)."""
DWELL = 2.0
RECOVERY_DEG = 0.5


@dataclass(frozen=True)
class Spec:
    """What the campaign runs (every field is in the fingerprint of the cells it affects).

    Attributes:
        payloads: payloads of the grid, kg.
        seeds: sensor-noise seeds (one run per seed and cell).
        tasks: tasks of :func:`fcra_sim.control.tasks.task_reference`: standard ones, shapes
            (``circle:radius=40``) or trajectory files (whose content enters the fingerprint).
        load_changes: (before, after) payloads, kg, of load changes on :data:`CHANGE_TASK`.
        controllers: controller names (:data:`CONTROLLERS`, ``ddmpc-<kg>``, or
            ``ddmpc-single`` for one per dataset) and plug-in references
            (:func:`fcra_sim.control.plugins.resolve`).
        samples: samples per dataset the controllers use (None: all).
        n_ini, horizon: DDMPC past window and horizon.
        paper: the paper's DDMPC (:meth:`controllers.DDMPCSettings.paper`: eq. 12, its weights,
            its feed-forward) instead of the builders' default.
        criterion: the online selection's criterion (None: the builder's default).
        nominal_payload: the load the nominal PID is tuned at, kg.
        range_payloads: the loads the range PID takes its worst case over, kg.
        schedule_loads: the loads the scheduled PID is tuned at, kg.
        pid_evaluations: candidates per PID tuning (12: the coarse grid alone).
        tuning_seeds: noise seeds of the tuning runs (kept apart from ``seeds``).
    """

    payloads: tuple[float, ...] = GRID_PAYLOADS
    seeds: tuple[int, ...] = (0, 1, 2)
    tasks: tuple[str, ...] = ("es-ee", "five", "letters")
    load_changes: tuple[tuple[float, float], ...] = LOAD_CHANGES
    controllers: tuple[str, ...] = ("ddmpc-online", "ddmpc-single", "ddmpc-pooled")
    controllers_pid: tuple[str, ...] = PID_CONTROLLERS
    samples: int | None = None
    n_ini: int = 2
    horizon: int = 6
    paper: bool = False
    criterion: str | None = None
    nominal_payload: float = 1.0
    range_payloads: tuple[float, ...] = (0.0, 1.25, 2.5)
    schedule_loads: tuple[float, ...] = (0.0, 1.25, 2.5)
    pid_evaluations: int = 30
    tuning_seeds: tuple[int, ...] = (100,)

    @classmethod
    def quick(cls) -> Spec:
        """A few minutes on 2 cores: three payloads (one held out), one seed, "five", both
        load changes, every controller; PID tuning on its coarse grid only."""
        return cls(payloads=(0.0, 1.25, 2.5), seeds=(0,), tasks=("five",), pid_evaluations=12)


@dataclass(frozen=True)
class Cell:
    """One run: ``controller`` on ``task`` at ``payload`` (or a load change) with ``seed``."""

    controller: str
    task: str
    payload: float
    seed: int
    change_to: float | None = None

    @property
    def load(self) -> str:
        """The load label: ``1.25`` or ``0->2`` (kg)."""
        if self.change_to is None:
            return f"{self.payload:g}"
        return f"{self.payload:g}->{self.change_to:g}"

    @property
    def key(self) -> str:
        """The cell's file name stem (characters other than letters, digits, ``._=-`` of a
        plug-in reference or a task file's path become ``-``)."""
        load = self.load.replace("->", "-to-")
        controller, task = (_safe(x) for x in (self.controller, self.task))
        return f"{controller}__{task}__{load}kg__s{self.seed}"


def _safe(name: str) -> str:
    return re.sub(r"[^\w.=-]+", "-", name).strip("-")


def single_name(d: Dataset) -> str:
    """Name of the DDMPC on dataset ``d`` alone, e.g. ``ddmpc-0.5kg``."""
    return f"ddmpc-{d.payload:g}kg"


def controller_names(
    spec: Spec, datasets: Sequence[Dataset], extra: Sequence[str] = ()
) -> tuple[str, ...]:
    """The spec's controllers with ``ddmpc-single`` expanded to one per dataset, then the
    ``extra`` names (plug-ins given as factories); plug-in references are kept as given.

    Raises:
        ValueError: a name that is neither built in nor a plug-in reference.
    """
    names: list[str] = []
    singles = [single_name(d) for d in datasets]
    for name in (*spec.controllers, *spec.controllers_pid):
        if name == "ddmpc-single":
            names += singles
        elif name in CONTROLLERS or name in singles or plugins.is_reference(name):
            names.append(name)
        else:
            raise ValueError(
                f"unknown controller {name!r}; choose from {CONTROLLERS}, ddmpc-single, "
                f"{singles}, or a plug-in module:factory / file.py:factory / entry point"
            )
    return tuple(dict.fromkeys([*names, *extra]))


def cells_of(spec: Spec, names: Sequence[str]) -> list[Cell]:
    """Every cell of the spec, for the controller ``names``."""
    cells = [
        Cell(name, task, float(p), int(s))
        for name in names
        for task in spec.tasks
        for s in spec.seeds
        for p in spec.payloads
    ]
    cells += [
        Cell(name, CHANGE_TASK, float(a), int(s), float(b))
        for name in names
        for s in spec.seeds
        for a, b in spec.load_changes
    ]
    return cells


def with_options(spec: Spec, **changes: Any) -> Spec:
    """``spec`` with the given (not None) fields replaced."""
    return replace(spec, **{k: v for k, v in changes.items() if v is not None})
