"""The PID gains shipped with the package, so ``fcra run --controller pid`` runs on a fresh
clone before any ``fcra tune-pid``, and the check that gains fit the arm they drive.

:data:`DEFAULT_PID_GAINS` was made by ``fcra tune-pid`` on the default twin (``ArmConfig()``):
the worst case over 0, 1.25 and 2.5 kg, stability-checked at 1.25 x the gains, the
joint-to-motor map identified on a 1 kg dataset; the file records that twin as
``arm_config``, the command as ``made_by``.
"""

from __future__ import annotations

import json
from pathlib import Path

from fcra_sim.config import ArmConfig

DEFAULT_PID_GAINS = Path(__file__).with_name("default_pid_gains.json")
"""The shipped gains file (package data)."""


def gains_arm_mismatch(path: Path, cfg: ArmConfig) -> str | None:
    """Why the gains of ``path`` may not suit the arm ``cfg`` (the fields in which the arm
    they were tuned on, recorded as ``arm_config``, differs; the payload aside), or None when
    they match or the file records no arm."""
    try:
        tuned = json.loads(Path(path).read_text()).get("arm_config")
    except (OSError, json.JSONDecodeError, AttributeError):
        return None
    if not isinstance(tuned, dict):
        return None
    theirs = ArmConfig.from_dict(tuned, str(path)).replace(payload=cfg.payload).to_dict()
    differ = [k for k, v in cfg.to_dict().items() if theirs.get(k) != v]
    if not differ:
        return None
    return (
        f"the PID gains {path} were tuned on another arm (it differs in {', '.join(differ)}); "
        "tune them on this one: `fcra tune-pid --arm-config FILE`"
    )
