"""A ``kill -9`` of each long command leaves none of its processes after 10 s: ``fcra collect``,
``compare``, ``tune-pid``, ``train`` and ``calibrate`` all run their workers through
:mod:`fcra_sim.parallel` (spawned processes that die with their parent)."""

from __future__ import annotations

import sys
from pathlib import Path

import psutil
import pytest

from fcra_sim.datasets.collection import collect_payloads

sys.path.insert(0, str(Path(__file__).parent))
import process_tree


def spawned_workers(members: set[int]) -> int:
    """How many of ``members`` are multiprocessing's spawned workers."""
    n = 0
    for p in members:
        try:
            n += "spawn_main" in " ".join(psutil.Process(p).cmdline())
        except psutil.NoSuchProcess:
            continue
    return n


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("data")
    collect_payloads((0.0, 2.5), 1500, folder, jobs=1, show_progress=False, log=lambda _: None)
    return folder


COMMANDS = {
    "collect": lambda d, o: ["collect", "--payloads", "0", "2.5", "--samples", "500000",
                             "--out", str(o)],
    "compare": lambda d, o: ["compare", "--data", str(d), "--out", str(o), "--payloads", "0",
                             "--seeds", "0", "--tasks", "letters", "--no-load-changes",
                             "--controllers", "ddmpc-0kg", "ddmpc-2.5kg", "--quiet"],
    "tune-pid": lambda d, o: ["tune-pid", "--data", str(d), "--payloads", "0", "2.5",
                              "--evaluations", "400", "--out", str(o / "pid.json")],
    "train": lambda d, o: ["train", "--data", str(d), "--out", str(o), "--epochs", "100000"],
    "calibrate": lambda d, o: ["calibrate", str(d), "--out", str(o), "--iterations", "50",
                               "--quiet"],
}  # fmt: skip


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_kill_9_of_a_command_leaves_no_process(command: str, data: Path, tmp_path: Path) -> None:
    argv = [sys.executable, "-m", "fcra_sim.cli", *COMMANDS[command](data, tmp_path), "--jobs", "2"]
    proc = process_tree.start(argv)
    members = process_tree.wait_for_workers(proc, lambda m: spawned_workers(m) >= 2, 120)
    assert process_tree.kill_and_survivors(proc, members) == {}
