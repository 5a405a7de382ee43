"""The machine a benchmark ran on: every benchmark records :func:`fcra_sim.parallel.machine`
(CPU model, cores, platform) under ``machine``, and the docs render it as "CPU model, N cores"."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fcra_sim.experiments import docs_report
from fcra_sim.parallel import available_cpus, machine

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = sorted((ROOT / "benchmarks").glob("bench_*.py"))
OTHER_RESULTS = ("transfer.json", "transfer_truth.json", "can.json", "can_timing.json")
"""Results files other docs blocks name the machine of."""


def test_machine_names_the_cpu_model_and_the_cores_this_process_may_use():
    m = machine()
    assert m["cpus"] == available_cpus()
    assert isinstance(m["cpu_model"], str) and m["cpu_model"]
    assert docs_report._machine({"machine": m}) == f"{m['cpu_model']}, {m['cpus']} cores"


@given(
    model=st.text(st.characters(codec="ascii", exclude_characters=",\n|"), min_size=1)
    .map(str.strip)
    .filter(bool),
    cpus=st.integers(1, 512),
    nested=st.booleans(),
)
def test_machine_column_is_the_model_and_cores_at_the_top_or_in_a_part(model, cpus, nested):
    m = {"cpu_model": model, "cpus": cpus, "platform": "Linux-x86_64"}
    record = {"config": {"N": 5000, "machine": m}, "other": {}} if nested else {"machine": m}
    assert docs_report._machine(record) == f"{model}, {cpus} cores"


def test_machine_column_of_a_record_without_one():
    assert docs_report._machine({"summary": {"runs": 3}}) == "not recorded"
    assert docs_report._machine({"machine": {"cpu": "x86_64", "cpus": 2}}) == "x86_64, 2 cores"


@pytest.mark.parametrize("path", BENCHMARKS, ids=lambda p: p.name)
def test_every_benchmark_records_the_machine_through_parallel_machine(path):
    tree = ast.parse(path.read_text())
    imported = {
        alias.name
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and node.module == "fcra_sim.parallel"
        for alias in node.names
    }
    assert "machine" in imported, f"{path.name}: does not import fcra_sim.parallel.machine"
    own = [
        f"{node.value.id}.{node.attr}"
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
        and (node.value.id, node.attr) in {("platform", "processor"), ("platform", "machine")}
    ]  # fmt: skip
    assert own == [], f"{path.name}: records the machine its own way ({own})"


def _entries() -> list[tuple[str, str | None]]:
    rows = {(row.source, row.part) for row in docs_report.PERFORMANCE_ROWS}
    return sorted(rows | {(s, None) for s in OTHER_RESULTS}, key=str)


@pytest.mark.parametrize("source, part", _entries(), ids=str)
def test_the_docs_results_name_the_cpu_model_of_their_machine(source, part):
    record = json.loads((ROOT / docs_report.RESULTS / source).read_text())
    entry = record[part] if part else record
    parts = [entry, *(v for v in entry.values() if isinstance(v, dict))]
    m = next((p["machine"] for p in parts if "machine" in p), None)
    assert isinstance(m, dict), f"{source}: machine {m!r}, not fcra_sim.parallel.machine()'s"
    assert set(m) == {"cpu_model", "cpus", "platform"}, f"{source}: machine {m}"
    assert docs_report._machine(entry) == f"{m['cpu_model']}, {m['cpus']} cores"
