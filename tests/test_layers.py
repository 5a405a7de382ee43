"""`fcra_sim` is built in layers, each a folder; imports run one way, down the layers.

A module may import its own folder and any lower layer, never a higher one or a sibling of
its own rank. Every ``import`` statement counts, at module level or inside a function (a
function-local import is how a cycle hides), and so does ``TYPE_CHECKING``. The package's
``__init__`` is the public facade: it loads the public names lazily, by name, and is not a
layer. ``docs/architecture.md`` explains the cut.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import fcra_sim

PACKAGE = Path(fcra_sim.__file__).parent
LAYERS: dict[str, int] = {
    "": 0,  # fcra_sim/arm.py, config.py, parallel.py: the contract every layer shares
    "twin": 1,
    "hardware": 2,
    "telemetry": 2,
    "datasets": 3,
    "control": 4,
    "experiments": 5,
    "identification": 6,
    "cli": 7,
}


def folder_of(module: str) -> str:
    """``fcra_sim.twin.model`` -> ``twin``; ``fcra_sim.arm`` -> ``""`` (the root)."""
    parts = module.split(".")[1:]
    if parts and parts[0] in LAYERS:
        return parts[0]
    return ""


def modules() -> dict[str, Path]:
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(rel.parts).removesuffix(".__init__")
        found[name] = path
    return found


def project_imports(path: Path) -> list[tuple[int, str, bool]]:
    """Every import of an ``fcra_sim`` module in a file: (line, module, inside a function)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found: list[tuple[int, str, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            local = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import):
                found.extend((child.lineno, a.name, in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                found.append((child.lineno, child.module, in_function))
                if child.module == "fcra_sim":  # from fcra_sim import twin: a module by name
                    found.extend(
                        (child.lineno, f"fcra_sim.{a.name}", in_function) for a in child.names
                    )
            visit(child, local)

    visit(tree, False)
    return [(line, m, f) for line, m, f in found if m.split(".")[0] == "fcra_sim"]


LAYERED = {name: path for name, path in modules().items() if name != "fcra_sim"}


def test_every_folder_is_a_layer() -> None:
    folders = {p.parent.name for p in PACKAGE.rglob("*.py") if p.parent != PACKAGE}
    assert folders == set(LAYERS) - {""}


@pytest.mark.parametrize("name", sorted(LAYERED))
def test_imports_run_down_the_layers(name: str) -> None:
    here = folder_of(name)
    wrong = []
    for line, target, _ in project_imports(LAYERED[name]):
        there = folder_of(target) if target != "fcra_sim" else ""
        if there != here and LAYERS[there] >= LAYERS[here]:
            wrong.append(f"{LAYERED[name].name}:{line} imports {target} ({there or 'root'})")
    assert not wrong, f"{name} ({here or 'root'}, layer {LAYERS[here]}) imports up: {wrong}"


NEEDS_AN_EXTRA = {"fcra_sim.control.training"}
"""Modules that import an optional dependency (torch, the ``[train]`` extra): a command may
import them when it runs, so that the core install runs the others."""


@pytest.mark.parametrize("name", sorted(LAYERED))
def test_no_function_local_project_imports(name: str) -> None:
    """A project import inside a function hides a dependency (and so a cycle) from the reader.

    The CLI too: ``fcra`` imports only the module of the command it runs, so ``fcra --help``
    loads no MuJoCo or torch with each command module importing at its top.
    """
    local = [
        f"line {line}: {m}"
        for line, m, inside in project_imports(LAYERED[name])
        if inside and m not in NEEDS_AN_EXTRA
    ]
    assert not local, f"{name} imports project modules inside functions: {local}"


def test_root_facade_names_resolve() -> None:
    for name in fcra_sim.__all__:
        getattr(fcra_sim, name)
    assert callable(fcra_sim.datasets.load) and callable(fcra_sim.datasets.load_all)
    assert fcra_sim.hardware.TwinOnBus.__name__ == "TwinOnBus"
