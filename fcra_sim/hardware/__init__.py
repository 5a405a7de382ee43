"""The real arm's hardware side: its config file, and the twin answering on the CAN bus.

``load_hw_config`` reads a hardware TOML (:mod:`fcra_sim.hardware.hw_config`);
``TwinOnBus`` serves the MuJoCo twin as the arm's CANopen nodes
(:mod:`fcra_sim.hardware.twin_on_bus`); ``make_arm`` builds the arm a command asked for.
"""

from __future__ import annotations

from fcra_sim.hardware.hw_config import DEFAULT_CONFIG, HwConfig, HwConfigError, load_hw_config

__all__ = ["DEFAULT_CONFIG", "HwConfig", "HwConfigError", "TwinOnBus", "load_hw_config"]


def __getattr__(name: str):
    if name == "TwinOnBus":
        from fcra_sim.hardware.twin_on_bus import TwinOnBus

        return TwinOnBus
    raise AttributeError(f"module 'fcra_sim.hardware' has no attribute {name!r}")
