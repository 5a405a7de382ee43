"""fcra-sim: a MuJoCo digital twin of a flexible cable-driven robotic arm (FCRA).

Importing the package registers the Gymnasium environments ``FCRA-v0`` and ``FCRA-v1``.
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
    "build_model": ("fcra_sim.model", "build_model"),
    "SimArm": ("fcra_sim.sim_arm", "SimArm"),
    "CanArm": ("fcra_sim.can_arm", "CanArm"),
    "MLPArm": ("fcra_sim.mlp_arm", "MLPArm"),
    "FCRAEnv": ("fcra_sim.env", "FCRAEnv"),
}
_SUBMODULES = {
    "datasets",
    "excitation",
    "kinematics",
    "hardware",
    "experiments",
    "model",
    "sim_arm",
    "env",
    "training",
    "closed_loop",
    "recording",
    "collect",
    "policies",
    "twin_report",
    "parallel",
    "calibration",
    "stress",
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


if "FCRA-v0" not in gymnasium.registry:
    gymnasium.register(id="FCRA-v0", entry_point="fcra_sim.env:FCRAEnv", max_episode_steps=500)
if "FCRA-v1" not in gymnasium.registry:
    gymnasium.register(id="FCRA-v1", entry_point="fcra_sim.env:FCRAEnvV1", max_episode_steps=250)
