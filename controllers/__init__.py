"""Data-driven controllers for cable-driven arms: plain arrays in, motor velocities out.

This package never imports ``mujoco`` or ``fcra_sim``: it runs on the robot PC against the
real arm. Dependencies: numpy, scipy, osqp.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "hankel": ("controllers.hankel", None),
    "block_hankel": ("controllers.hankel", "block_hankel"),
    "DDMPC": ("controllers.ddmpc", "DDMPC"),
    "MPCResult": ("controllers.ddmpc", "MPCResult"),
    "DataSelector": ("controllers.selection", "DataSelector"),
    "PID": ("controllers.pid", "PID"),
    "quintic": ("controllers.trajectory", "quintic"),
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
