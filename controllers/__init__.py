"""Data-driven controllers for cable-driven arms: plain arrays in, motor velocities out.

This package never imports ``mujoco`` or ``fcra_sim``: it runs on the robot PC against the
real arm. Dependencies: numpy, scipy, osqp, threadpoolctl (one BLAS thread for its builds).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "hankel": ("controllers.hankel", None),
    "block_hankel": ("controllers.hankel", "block_hankel"),
    "check_persistently_exciting": ("controllers.hankel", "check_persistently_exciting"),
    "DDMPC": ("controllers.ddmpc", "DDMPC"),
    "DDMPCSettings": ("controllers.ddmpc_settings", "DDMPCSettings"),
    "MPCResult": ("controllers.ddmpc", "MPCResult"),
    "MPCWeights": ("controllers.weights", "MPCWeights"),
    "DeePC": ("controllers.deepc", "DeePC"),
    "CRITERIA": ("controllers.selection", "CRITERIA"),
    "DataSelector": ("controllers.selection", "DataSelector"),
    "SelectingController": ("controllers.selection", "SelectingController"),
    "PID": ("controllers.pid", "PID"),
    "PIDGains": ("controllers.pid", "PIDGains"),
    "identify_joint_to_motor_map": ("controllers.pid", "identify_joint_to_motor_map"),
    "quintic": ("controllers.trajectory", "quintic"),
    "quintic_via": ("controllers.trajectory", "quintic_via"),
    "MLPModel": ("controllers.mlp", "MLPModel"),
}

__all__ = list(_LAZY)


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'controllers' has no attribute {name!r}")
    module, attr = _LAZY[name]
    value = importlib.import_module(module)
    if attr is not None:
        value = getattr(value, attr)
    globals()[name] = value
    return value
