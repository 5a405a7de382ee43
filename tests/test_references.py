"""One resolver for every ``MODULE:ATTR`` a command line names: an arm factory and a controller
resolve by module, by file and by entry point alike, and every failure names the reference and
its reason in the words of its kind."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim.control import plugins
from fcra_sim.hardware import ArmSourceError, make_arm
from fcra_sim.hardware.arms import ARM_REFERENCE
from fcra_sim.references import BadReference, ReferenceKind, resolve
from fcra_sim.twin.sim_arm import SimArm

FACTORY = """
from fcra_sim.twin.sim_arm import SimArm


def make(payload, seed):
    return SimArm(payload=payload, seed=seed)


def hold(ctx):
    return None
"""
KIND = ReferenceKind(
    "thing", "fcra_test.things", BadReference, forms="module:attr", unknown="no thing"
)


@pytest.fixture
def factory_file(tmp_path: Path) -> Path:
    path = tmp_path / "lab arm.py"  # a name that is no identifier
    path.write_text(FACTORY)
    return path


def test_an_arm_factory_loads_from_a_file(factory_file):
    arm = make_arm(f"{factory_file}:make", payload=1.5, seed=2)
    assert isinstance(arm, SimArm) and not arm.connected
    assert arm.simulation().payload == 1.5


def test_arm_and_controller_references_load_one_file_once(factory_file):
    make = resolve(f"{factory_file}:make", ARM_REFERENCE)
    hold = plugins.resolve(f"{factory_file}:hold")
    assert sys.modules[make.__module__] is sys.modules[hold.__module__]
    assert make.__module__.startswith("fcra_plugin_lab_arm_")
    assert plugins.reference_of(hold) == f"{factory_file.resolve()}:hold"


def test_an_entry_point_resolves_as_the_reference_it_names(tmp_path, monkeypatch):
    (tmp_path / "ep_arms.py").write_text(FACTORY)
    info = tmp_path / "ep_arms-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: ep-arms\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        "[fcra_sim.arms]\nlab = ep_arms:make\nbroken = ep_arms:nothing\nbare = ep_arms\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    assert make_arm("lab", payload=0.5).simulation().payload == 0.5
    with pytest.raises(ArmSourceError) as info:
        make_arm("broken")
    assert str(info.value).startswith("--arm 'broken': 'ep_arms' has no attribute 'nothing'")
    with pytest.raises(ArmSourceError, match="--arm 'bare': its entry point names a module"):
        make_arm("bare")


def test_a_file_that_raises_is_named_and_not_kept(tmp_path):
    path = tmp_path / "raises.py"
    path.write_text("raise RuntimeError('no drives found')\n")
    with pytest.raises(BadReference) as info:
        resolve(f"{path}:make", KIND)
    assert str(info.value) == f"thing '{path}:make': {path} raised RuntimeError: no drives found"
    assert not any(m.startswith("fcra_plugin_raises_") for m in sys.modules)


def test_a_missing_dependency_is_told_from_a_missing_module(tmp_path, monkeypatch):
    (tmp_path / "needs_dep.py").write_text("import no_such_dependency\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(BadReference) as info:
        resolve("needs_dep:make", KIND)
    assert str(info.value) == (
        "thing 'needs_dep:make': cannot import 'needs_dep': No module named 'no_such_dependency'"
    )


names = st.from_regex(r"[a-z][a-z0-9_]{0,8}", fullmatch=True)


@settings(max_examples=25, deadline=None)
@given(module=names, extra=names, attr=names)
def test_malformed_references_name_the_forms(module, extra, attr):
    for reference in (f"{module}:{extra}:{attr}", f":{attr}", f"{module}:"):
        with pytest.raises(BadReference) as info:
            resolve(reference, KIND)
        assert str(info.value) == f"thing {reference!r}: expected module:attr"


@settings(max_examples=25, deadline=None)
@given(name=names)
def test_an_unknown_name_lists_the_group(name):
    with pytest.raises(BadReference) as info:
        resolve(name, KIND)
    assert str(info.value) == (
        f"thing {name!r}: no thing (no installed entry point of group 'fcra_test.things' by "
        "that name; installed: none)"
    )
