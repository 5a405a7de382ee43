"""The real arm's hardware side: its config file, the arm over CANopen, and the twin
answering on the CAN bus.

``load_hw_config`` reads a hardware TOML (:mod:`fcra_sim.hardware.hw_config`); the
object-dictionary entries by name are in :mod:`fcra_sim.hardware.od`; ``CanArm`` is the arm
on the bus (:mod:`fcra_sim.hardware.can_arm`); ``TwinOnBus`` serves the MuJoCo twin as the
arm's CANopen nodes (CiA 301 devices, :mod:`fcra_sim.hardware.cia301_device`, and CiA 402
drives, :mod:`fcra_sim.hardware.cia402_drive`) and ``TwinCanArm`` is a ``CanArm`` with that
twin in the same process (:mod:`fcra_sim.hardware.twin_on_bus`); ``make_arm`` builds the
arm a command asked for (:mod:`fcra_sim.hardware.arms`). Imports run one way: this facade
imports its modules, they import each other (config and bus first, then the arm, then the
twin on the bus, then ``arms``) and never this file's names.
"""

from __future__ import annotations

from fcra_sim.hardware.arms import (
    ARM_KINDS,
    ArmSourceError,
    add_arm_arguments,
    arm_from_args,
    make_arm,
    make_factory_arm,
    payload_known,
    twin_answers,
)
from fcra_sim.hardware.can_arm import CanArm
from fcra_sim.hardware.hw_config import DEFAULT_CONFIG, HwConfig, HwConfigError, load_hw_config
from fcra_sim.hardware.twin_on_bus import TwinCanArm, TwinOnBus

__all__ = [
    "ARM_KINDS", "DEFAULT_CONFIG", "ArmSourceError", "CanArm", "HwConfig", "HwConfigError",
    "TwinCanArm", "TwinOnBus", "add_arm_arguments", "arm_from_args", "load_hw_config",
    "make_arm", "make_factory_arm", "payload_known", "twin_answers",
]  # fmt: skip
