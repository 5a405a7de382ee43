"""Fingerprints are derived from what the code imports: a change to any first-party module a
campaign cell imports (``twin/kernels.py``, ``control/stroke_font.py``, a user's plug-in)
changes it, and a resumed campaign then runs its cells again. Checked on a copy of the
source tree, in subprocesses that import the copy."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from fcra_sim import provenance
from fcra_sim.datasets.collection import collect_payloads

ROOT = Path(__file__).resolve().parents[1]

FINGERPRINT = """
import json, sys
from fcra_sim.experiments import compare
from fcra_sim.provenance import fingerprint
fp = fingerprint(sys.argv[1:], files=compare.MODEL_FILES)
print(json.dumps({"digest": fp.digest, "parts": fp.parts, "file": compare.__file__}))
"""

CAMPAIGN = """
import json, sys
from fcra_sim import datasets
from fcra_sim.experiments import compare as cp
spec = cp.Spec(payloads=(0.0,), seeds=(0,), tasks=("es-ee",), load_changes=(),
               controllers=("ddmpc-0kg",), controllers_pid=())
camp = cp.compare(spec, datasets.load_all(sys.argv[1]), sys.argv[2], backend={"workers": 1},
                  progress=False)
print(json.dumps({"run": camp.timing["cells_run"], "cells": len(camp.records),
                  "file": cp.__file__}))
"""


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    """A copy of ``fcra_sim`` and ``controllers`` (numba's caches and file times kept)."""
    copy = tmp_path_factory.mktemp("tree")
    for package in ("fcra_sim", "controllers"):
        shutil.copytree(ROOT / package, copy / package)
    return copy


def _in_copy(tree: Path, script: str, *args: str) -> dict:
    result = subprocess.run(
        [sys.executable, "-c", script, *args],
        cwd=tree,
        env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin", "HOME": str(tree)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert Path(out["file"]).is_relative_to(tree), out["file"]  # the copy ran, not /work
    return out


def _edit(path: Path) -> None:
    path.write_text(path.read_text() + "\n# an edit\n")


def test_a_change_to_any_imported_module_changes_the_fingerprint(tree: Path) -> None:
    before = _in_copy(tree, FINGERPRINT, "fcra_sim.experiments.compare")
    parts = before["parts"]
    for module in ("fcra_sim.twin.kernels", "fcra_sim.control.stroke_font",
                   "controllers.selection", "fcra_sim.control.policies"):  # fmt: skip
        assert f"module:{module}" in parts
    for library in provenance.ALWAYS_VERSIONED:
        assert parts[f"version:{library}"] not in ("", "not installed")
    assert {"file:arm.xml", "file:scene.xml"} <= set(parts)
    _edit(tree / "fcra_sim" / "twin" / "kernels.py")
    after = _in_copy(tree, FINGERPRINT, "fcra_sim.experiments.compare")
    changed = provenance.Fingerprint(after["digest"], after["parts"]).changed(
        provenance.Fingerprint(before["digest"], parts)
    )
    assert after["digest"] != before["digest"] and changed == ["module:fcra_sim.twin.kernels"]


def test_a_plug_in_module_and_what_it_imports_are_in_its_fingerprint(tmp_path: Path) -> None:
    plugin = tmp_path / "my_controller.py"
    plugin.write_text("from fcra_sim.control.stroke_font import GLYPHS\nimport numpy\n")
    sys.path.insert(0, str(tmp_path))
    try:
        first = provenance.fingerprint(["my_controller"])
        assert {"module:my_controller", "module:fcra_sim.control.stroke_font"} <= set(first.parts)
        assert "module:fcra_sim.twin.kernels" not in first.parts  # only what it imports
        plugin.write_text(plugin.read_text() + "GAIN = 2\n")
        assert provenance.fingerprint(["my_controller"]).changed(first) == ["module:my_controller"]
    finally:
        sys.path.remove(str(tmp_path))
    with pytest.raises(provenance.ProvenanceError, match="no module named 'my_controller'"):
        provenance.fingerprint(["my_controller"])


def test_data_and_files_are_parts_of_their_own(tmp_path: Path) -> None:
    arm = tmp_path / "arm.toml"
    arm.write_text("[arm]\n")
    a = provenance.fingerprint(["fcra_sim.config"], files=[arm], data={"samples": 100})
    assert provenance.fingerprint(["fcra_sim.config"], [arm], {"samples": 200}).changed(a) == [
        "data"
    ]
    arm.write_text("[arm]\npayload = 1.0\n")
    assert provenance.fingerprint(["fcra_sim.config"], [arm], {"samples": 100}).changed(a) == [
        "file:arm.toml"
    ]
    with pytest.raises(provenance.ProvenanceError, match="does not exist"):
        provenance.fingerprint(["fcra_sim.config"], files=[tmp_path / "missing.toml"])


def test_resumed_campaign_reruns_its_cells_after_a_change_to_an_imported_module(
    tree: Path, tmp_path: Path
) -> None:
    """The stroke font was not in compare's hand-written list: its change left old cells."""
    data, out = tmp_path / "data", tmp_path / "campaign"
    collect_payloads((0.0,), 1200, data, jobs=1, show_progress=False, log=lambda _: None)
    assert _in_copy(tree, CAMPAIGN, str(data), str(out))["run"] == 1
    assert _in_copy(tree, CAMPAIGN, str(data), str(out))["run"] == 0  # resumed: reused
    _edit(tree / "fcra_sim" / "control" / "stroke_font.py")
    again = _in_copy(tree, CAMPAIGN, str(data), str(out))
    assert again == again | {"run": 1, "cells": 1}


def test_module_files_follow_relative_and_lazy_imports(tmp_path: Path) -> None:
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from . import b\nfrom .c import thing\n")
    (package / "b.py").write_text("def f():\n    from pkg.d import x\n")
    (package / "c.py").write_text("thing = 1\n")
    (package / "d.py").write_text("x = 1\n")
    (package / "unused.py").write_text("")
    sys.path.insert(0, str(tmp_path))
    try:
        found = provenance.module_files(["pkg.a"])
    finally:
        sys.path.remove(str(tmp_path))
    assert set(found) == {"pkg", "pkg.a", "pkg.b", "pkg.c", "pkg.d"}
    assert textwrap.dedent(found["pkg.d"].read_text()) == "x = 1\n"
