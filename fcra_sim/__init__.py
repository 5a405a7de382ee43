"""fcra-sim: a MuJoCo digital twin of a flexible cable-driven robotic arm (FCRA).

The package is built in layers, each a folder, and imports run one way (down the list;
``tests/test_layers.py`` keeps it so; ``docs/architecture.md`` argues the cut):

- the root: :mod:`fcra_sim.arm` (the Arm contract every arm implements),
  :mod:`fcra_sim.config` (:class:`ArmConfig`, every physical parameter),
  :mod:`fcra_sim.loop` and :mod:`fcra_sim.reference` (the one loop on any Arm, which
  collection and control share, and its references),
  :mod:`fcra_sim.parallel` (runs on worker processes or Ray);
- :mod:`fcra_sim.twin`: the MuJoCo model, the twin as an Arm, kinematics, the Gymnasium envs;
- :mod:`fcra_sim.hardware`: the real arm over CANopen, and the twin as CANopen nodes;
- :mod:`fcra_sim.telemetry`: Rerun recordings;
- :mod:`fcra_sim.datasets`: the dataset files, excitation signals, collection;
- :mod:`fcra_sim.control`: policies, tasks, the DSA's probe, the episode, model training;
- :mod:`fcra_sim.experiments`: the paper's experiments, the payload campaign, calibration;
- :mod:`fcra_sim.cli`: the ``fcra`` command.

Importing the package registers the Gymnasium environments ``FCRA-v0``, ``FCRA-v1`` and
``FCRA-v2``.
Heavier parts (the CAN arm, training) load on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium

from fcra_sim.arm import Arm, ArmError, Observation
from fcra_sim.config import ArmConfig

__version__ = "0.1.0"

_LAZY = {
    "build_model": ("fcra_sim.twin.model", "build_model"),
    "SimArm": ("fcra_sim.twin.sim_arm", "SimArm"),
    "CanArm": ("fcra_sim.hardware.can_arm", "CanArm"),
    "MLPArm": ("fcra_sim.twin.mlp_arm", "MLPArm"),
    "FCRAEnv": ("fcra_sim.twin.env", "FCRAEnv"),
}
_SUBMODULES = {
    "arm",
    "config",
    "parallel",
    "loop",
    "reference",
    "twin",
    "hardware",
    "telemetry",
    "datasets",
    "control",
    "experiments",
    "cli",
}

__all__ = ["Arm", "ArmConfig", "ArmError", "Observation", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"fcra_sim.{name}")
    else:
        raise AttributeError(f"module 'fcra_sim' has no attribute {name!r}")
    globals()[name] = value
    return value


for _env_id, _steps in (("FCRA-v0", 500), ("FCRA-v1", 250), ("FCRA-v2", 50)):
    if _env_id not in gymnasium.registry:  # one class; the id picks its parts (env_parts)
        gymnasium.register(
            id=_env_id,
            entry_point="fcra_sim.twin.env:FCRAEnv",
            kwargs={"version": _env_id},
            max_episode_steps=_steps,
        )
