"""What an install needs: torch for training only (the ``[train]`` extra), every range of
pyproject.toml pinned inside it by requirements.lock, and no dependency's private attribute
used by the project's code."""

from __future__ import annotations

import ast
import importlib.util
import json
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version
from without_torch import run_without_torch

ROOT = Path(__file__).parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
GROUPS = {"core": PROJECT["dependencies"], **PROJECT["optional-dependencies"]}
SELF = canonicalize_name(PROJECT["name"])


def _requirements(group: str) -> list[Requirement]:
    return [Requirement(line) for line in GROUPS[group]]


def _lock() -> dict[str, Version]:
    pins = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if line and not line.startswith("#"):
            name, _, version = line.partition("==")
            pins[canonicalize_name(name)] = Version(version)
    return pins


def test_torch_is_the_train_extra_and_dev_includes_it() -> None:
    assert "torch" not in {canonicalize_name(r.name) for r in _requirements("core")}
    assert [canonicalize_name(r.name) for r in _requirements("train")] == ["torch"]
    dev = _requirements("dev")
    assert any(canonicalize_name(r.name) == SELF and "train" in r.extras for r in dev)


def test_core_ranges_have_an_upper_bound() -> None:
    """Each core dependency stops below its next breaking release (rerun-sdk: next minor)."""
    for r in _requirements("core"):
        assert any(s.operator in ("<", "<=", "~=", "==") for s in r.specifier), (
            f"pyproject.toml: dependency {r} has no upper bound"
        )
    rerun = next(r for r in _requirements("core") if r.name == "rerun-sdk")
    locked = _lock()["rerun-sdk"]
    assert not rerun.specifier.contains(f"{locked.major}.{locked.minor + 1}.0")


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_lock_pins_every_requirement_inside_its_range(group: str) -> None:
    lock = _lock()
    for r in _requirements(group):
        name = canonicalize_name(r.name)
        if name == SELF:
            continue
        assert name in lock, f"requirements.lock: no pin of {r.name} ({group} of pyproject.toml)"
        assert r.specifier.contains(lock[name], prereleases=True), (
            f"requirements.lock: {r.name}=={lock[name]} is outside {r} ({group})"
        )


NO_TORCH_USES = """
import contextlib, io, json, tempfile
import gymnasium, numpy as np
import fcra_sim
from controllers import MLPModel
from fcra_sim.cli import main

report = {}
try:
    import torch
except ModuleNotFoundError as exc:
    report["torch"] = str(exc)
for version in ("FCRA-v0", "FCRA-v1", "FCRA-v2"):
    env = gymnasium.make(version)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, reward, *_ = env.step(env.action_space.sample())
    env.close()
    report[version] = bool(np.isfinite(obs).all() and np.isfinite(reward))
rng = np.random.default_rng(0)
widths = [9, 16, 6]
forward = MLPModel(
    [rng.standard_normal((o, i)) * 0.1 for i, o in zip(widths, widths[1:])],
    [np.zeros(o) for o in widths[1:]],
    np.zeros(9), np.ones(9), np.zeros(6), np.ones(6),
    kind="forward", n_segments=3, payload=1.0,
)
with fcra_sim.MLPArm(forward) as arm:
    arm.send_action(np.full(9, 10.0))
    report["mlp_arm"] = arm.get_observation().joint_angles.tolist()
    report["mlp"] = forward(arm.get_observation().motor_angles).tolist()
try:
    import fcra_sim.control.training
except ModuleNotFoundError as exc:
    report["training"] = str(exc)
out = io.StringIO()
with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stderr(out):
    report["fcra train"] = main(["train", "--data", tmp, "--out", tmp])
report["fcra train says"] = out.getvalue()
print(json.dumps(report))
"""


def test_env_mlp_arm_and_cli_run_without_torch_and_training_names_the_extra() -> None:
    """The core install (no torch): the three envs step, the MLP arm and numpy inference
    agree, and training (module and command) fails naming ``pip install 'fcra-sim[train]'``.
    The demo's own run without torch is in test_cli.py."""
    report = json.loads(run_without_torch(NO_TORCH_USES).stdout.splitlines()[-1])
    hint = "pip install 'fcra-sim[train]'"
    assert report["torch"] == "No module named 'torch'"
    assert report["FCRA-v0"] and report["FCRA-v1"] and report["FCRA-v2"]
    assert report["mlp_arm"] == report["mlp"] and len(report["mlp"]) == 6
    assert hint in report["training"]
    assert report["fcra train"] == 2 and hint in report["fcra train says"]
    assert report["fcra train says"].startswith("fcra train: error: ")


DEPENDENCIES = ("osqp", "rerun", "gymnasium", "canopen", "can", "tqdm", "threadpoolctl")
"""Import names of the dependencies whose private attributes are looked for."""


def _private_names(package: str) -> set[str]:
    """``_name`` (not dunder) attributes a package's classes define: class-level names,
    methods and ``self._name = ...`` assignments in its Python source."""
    spec = importlib.util.find_spec(package)
    assert spec is not None and spec.origin is not None, package
    files = (
        Path(spec.origin).parent.rglob("*.py")
        if spec.submodule_search_locations
        else [Path(spec.origin)]
    )
    names: set[str] = set()
    for path in files:
        for node in ast.walk(ast.parse(path.read_bytes())):
            if isinstance(node, ast.ClassDef):
                for item in node.body:
                    if isinstance(item, ast.FunctionDef | ast.AsyncFunctionDef):
                        names.add(item.name)
                    elif isinstance(item, ast.Assign):
                        names.update(t.id for t in item.targets if isinstance(t, ast.Name))
                    elif isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                        names.add(item.target.id)
            elif (
                isinstance(node, ast.Attribute)
                and isinstance(node.ctx, ast.Store)
                and isinstance(node.value, ast.Name)
                and node.value.id == "self"
            ):
                names.add(node.attr)
    return {n for n in names if n.startswith("_") and not n.startswith("__")}


def private_reads(source: str, private: set[str]) -> list[str]:
    """``line: .name`` for each read in ``source`` of a name in ``private`` on anything but
    ``self``, ``cls`` or ``super()`` (those are the project's own classes)."""
    hits = []
    for node in ast.walk(ast.parse(source)):
        if not (isinstance(node, ast.Attribute) and node.attr in private):
            continue
        owner = node.value
        if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
            continue
        if isinstance(owner, ast.Call) and getattr(owner.func, "id", None) == "super":
            continue
        hits.append(f"{node.lineno}: .{node.attr}")
    return hits


def test_no_private_attribute_of_a_dependency_is_used() -> None:
    private = set().union(*(_private_names(p) for p in DEPENDENCIES))
    assert {"_solver", "_ARROW_DATATYPE"} <= private  # what OSQP and Rerun keep to themselves
    caught = private_reads(
        "x = self._solver._solver\ny = LineStrip3DBatch._ARROW_DATATYPE", private
    )
    assert caught == ["1: ._solver", "2: ._ARROW_DATATYPE"]  # the code this project once had
    hits = [
        f"{path.relative_to(ROOT)}:{hit}"
        for folder in ("fcra_sim", "controllers", "benchmarks")
        for path in sorted((ROOT / folder).rglob("*.py"))
        for hit in private_reads(path.read_text(), private)
    ]
    assert hits == []
