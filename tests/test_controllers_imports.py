"""`controllers` runs on the robot PC: none of its modules may import mujoco or fcra_sim."""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys

import controllers

CHECK = """
import importlib, json, pkgutil, sys
import controllers
names = sorted(m.name for m in pkgutil.iter_modules(controllers.__path__, "controllers."))
for name in names:
    importlib.import_module(name)
for attr in controllers.__all__:
    getattr(controllers, attr)
print(json.dumps({"modules": names, "bad": sorted(
    m for m in sys.modules if m.split(".")[0] in ("mujoco", "fcra_sim"))}))
"""


def test_controllers_import_neither_mujoco_nor_fcra_sim() -> None:
    out = subprocess.run(
        [sys.executable, "-c", CHECK], capture_output=True, text=True, timeout=120, check=True
    )
    report = json.loads(out.stdout.strip().splitlines()[-1])
    expected = {m.name for m in pkgutil.iter_modules(controllers.__path__, "controllers.")}
    assert set(report["modules"]) == expected
    assert {"controllers.ddmpc", "controllers.hankel", "controllers.selection"} <= expected
    assert report["bad"] == []
