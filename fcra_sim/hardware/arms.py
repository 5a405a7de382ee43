"""The arm a command asked for: ``--arm sim|can|MODULE:FACTORY`` of ``fcra run``, ``fcra
collect`` and ``fcra transfer``.

Any :class:`~fcra_sim.arm.Arm` a user writes joins through a factory named
``MODULE:FACTORY`` (``FACTORY`` may be dotted, e.g. ``mylab.arm:MyArm.make``) or
``FILE.py:FACTORY``, or through an installed entry point of the group :data:`ENTRY_POINT_GROUP`
named by itself (:mod:`fcra_sim.references` resolves all three). The factory's
signature is :data:`ArmFactory`::

    def factory(payload: float, seed: int) -> Arm: ...

called with keywords: ``payload`` is the mass on the end effector, kg (the factory's arm
carries it; on a real arm the factory is told what hangs on it), ``seed`` seeds its random
draws (sensor noise). It returns the arm unconnected; the command connects it (``with arm``).
"""

from __future__ import annotations

import argparse
import inspect
from collections.abc import Callable
from pathlib import Path

from fcra_sim.arm import Arm
from fcra_sim.config import ArmConfig
from fcra_sim.hardware.can_arm import CanArm
from fcra_sim.hardware.hw_config import HwConfig, as_hw_config, load_hw_config
from fcra_sim.hardware.twin_on_bus import TwinCanArm
from fcra_sim.references import BadReference, ReferenceKind, resolve
from fcra_sim.twin.sim_arm import SimArm

ARM_KINDS = ("sim", "can", "MODULE:FACTORY")
"""What ``--arm`` of ``fcra run`` / ``fcra collect`` / ``fcra transfer`` accepts."""
ENTRY_POINT_GROUP = "fcra_sim.arms"
"""Entry-point group of installed arm factories, ``--arm NAME`` (``[project.entry-points]``)."""
ArmFactory = Callable[..., Arm]
"""``factory(payload: float, seed: int) -> Arm``, called with keywords, returning it unconnected."""


class ArmSourceError(BadReference):
    """A ``--arm MODULE:FACTORY`` that cannot give an arm; the message names it and why."""


def twin_answers(kind: str, config: HwConfig | str | Path | None = None) -> bool:
    """Whether :func:`make_arm` builds the twin for this choice: ``"sim"``, or ``"can"`` on
    python-can's in-process ``virtual`` bus, where nobody but the twin can answer.

    Raises:
        HwConfigError: a bad hardware config (``"can"``).
    """
    return kind == "sim" or (kind == "can" and as_hw_config(config).bus.interface == "virtual")


def payload_known(kind: str, config: HwConfig | str | Path | None = None) -> bool:
    """Whether the payload a command gave is the one on the arm: on the twin
    (:func:`twin_answers`) and on a factory's arm (the factory was given it); on the real
    CAN arm it is whatever hangs on it."""
    return kind != "can" or twin_answers(kind, config)


ARM_REFERENCE = ReferenceKind(
    "--arm", ENTRY_POINT_GROUP, ArmSourceError,
    forms="MODULE:FACTORY, e.g. mylab.arm:make (one colon), or FILE.py:FACTORY",
    unknown="not sim, can, MODULE:FACTORY or an installed arm",
)  # fmt: skip
"""How ``--arm`` references resolve (:func:`fcra_sim.references.resolve`) and their errors read."""


def make_factory_arm(spec: str, payload: float = 0.0, seed: int = 0) -> Arm:
    """``factory(payload=payload, seed=seed)`` of the factory ``spec`` names, checked to be an
    Arm.

    Raises:
        ArmSourceError: a reference that names no callable (the reason in the message,
            :func:`fcra_sim.references.resolve`), a factory whose signature does not take
            ``payload`` and ``seed``, or one that does not return an unconnected Arm.
    """
    factory = resolve(spec, ARM_REFERENCE)
    kwargs = {"payload": float(payload), "seed": int(seed)}
    try:
        inspect.signature(factory).bind(**kwargs)
    except TypeError as exc:
        raise ArmSourceError(
            f"--arm {spec!r}: its signature does not take factory(payload: float, seed: int) "
            f"as keywords ({exc})"
        ) from None
    except ValueError:  # a builtin without a signature: let the call say
        pass
    arm = factory(**kwargs)
    if not isinstance(arm, Arm):
        raise ArmSourceError(
            f"--arm {spec!r}: the factory returned a {type(arm).__name__}, not an "
            "fcra_sim.Arm (subclass fcra_sim.arm.Arm)"
        )
    if arm.connected:
        raise ArmSourceError(f"--arm {spec!r}: the factory returned a connected arm")
    return arm


def make_arm(
    kind: str,
    config_path: str | Path | None = None,
    payload: float | None = None,
    seed: int | None = None,
    dry_run: bool = False,
    reset_faults: bool = False,
    cfg: ArmConfig | None = None,
) -> Arm:
    """The arm a command asked for, unconnected.

    Args:
        kind: ``"sim"``: the MuJoCo twin (:class:`~fcra_sim.SimArm`). ``"can"``: the arm on
            the CAN bus of the hardware config (:class:`~fcra_sim.CanArm`); when that bus is
            python-can's in-process ``virtual`` interface nobody else can be on it, so the
            twin answers there in this process (:class:`~fcra_sim.hardware.twin_on_bus.TwinCanArm`).
            ``"MODULE:FACTORY"`` (or an installed entry point's name): the arm a user's
            factory makes (module docstring).
        config_path: the hardware config TOML for ``"can"`` (the shipped twin config when
            None); not allowed otherwise.
        payload: the payload, kg (the twin's, or given to a factory; 0 when None); on the
            real arm the payload is whatever hangs on it.
        seed: the twin's (or the factory's) sensor-noise seed (0 when None).
        dry_run: ``"can"`` only: read the sensors, leave the drives disabled.
        reset_faults: ``"can"`` only: reset drives found in FAULT at connect (reported).
        cfg: the twin's physics (``"sim"``, or ``"can"`` on ``virtual``; ``--arm-config``);
            ``ArmConfig()`` when None. Not allowed for a factory (its arm is its own).

    Raises:
        ValueError: an option that does not apply to the kind.
        ArmSourceError: a factory that cannot give an arm (:func:`make_factory_arm`).
        HwConfigError: a bad hardware config (the message names the file and the field).
    """
    if kind != "can" and (config_path is not None or dry_run or reset_faults):
        raise ValueError(
            f"make_arm: --config, --dry-run and --reset-faults are for --arm can, not {kind}"
        )
    if kind == "sim":
        return SimArm(cfg, payload=payload, seed=seed)
    if kind == "can":
        hw = load_hw_config(config_path)
        if twin_answers(kind, hw):
            return TwinCanArm(
                hw, payload=payload, seed=seed, cfg=cfg, dry_run=dry_run, reset_faults=reset_faults
            )
        return CanArm(hw, dry_run=dry_run, reset_faults=reset_faults)
    if cfg is not None:
        raise ValueError(
            f"make_arm: --arm-config is the twin's; the arm of --arm {kind} is its factory's own"
        )
    return make_factory_arm(kind, 0.0 if payload is None else payload, 0 if seed is None else seed)


# -- command-line flags ---------------------------------------------------------------------
def add_arm_arguments(parser: argparse.ArgumentParser, arm_help: str, dry_run_help: str) -> None:
    """Add ``--arm sim|can|MODULE:FACTORY`` (help ``arm_help``) and, for ``--arm can``,
    ``--config TOML``, ``--dry-run`` (help ``dry_run_help``) and ``--reset-faults``: the
    flags of :func:`arm_from_args`."""
    group = parser.add_argument_group("the arm")
    group.add_argument("--arm", default="sim", metavar="|".join(ARM_KINDS), help=arm_help)
    group.add_argument(
        "--config", type=Path, default=None, metavar="TOML",
        help="hardware config for --arm can (default: the shipped twin on `virtual`)",
    )  # fmt: skip
    group.add_argument("--dry-run", action="store_true", help=dry_run_help)
    group.add_argument(
        "--reset-faults", action="store_true",
        help="--arm can: reset drives found in FAULT at connect (after reporting why)",
    )  # fmt: skip


def arm_from_args(
    args: argparse.Namespace, payload: float | None, seed: int | None, cfg: ArmConfig | None
) -> Arm:
    """:func:`make_arm` of :func:`add_arm_arguments`'s flags, with ``payload``, ``seed`` and
    the twin's physics ``cfg``."""
    return make_arm(
        args.arm, args.config, payload=payload, seed=seed, dry_run=args.dry_run,
        reset_faults=args.reset_faults, cfg=cfg,
    )  # fmt: skip
