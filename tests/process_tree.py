"""Kill a command with ``kill -9`` and check that none of its processes outlives it.

Used by ``tests/test_parallel.py`` (the pool, both backends) and
``tests/test_orphans.py`` (every long command). The command runs in its own session, so its
process group is findable; its processes are its descendants and its group, collected
while it runs (an orphan is re-parented and drops out of the tree, but keeps its group
unless it made its own, and keeps the pid we saw).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
GONE_WITHIN_S = 10.0
"""A worker whose parent died must be gone this long after the ``kill -9``, s."""


def start(argv: Sequence[str], env: dict[str, str] | None = None, cwd: Path = ROOT):
    """``argv`` in a new session (its own process group), output to a pipe."""
    return subprocess.Popen(
        list(argv),
        cwd=cwd,
        env={**os.environ, **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def family(pid: int) -> set[int]:
    """The live processes of ``pid``'s tree and of its process group (``pid`` excluded)."""
    found = set()
    try:
        found |= {p.pid for p in psutil.Process(pid).children(recursive=True)}
    except psutil.NoSuchProcess:
        pass
    for p in psutil.process_iter(["pid"]):
        try:
            if os.getpgid(p.pid) == pid:
                found.add(p.pid)
        except (ProcessLookupError, PermissionError):
            continue
    found.discard(pid)
    return {p for p in found if _alive(p)}


def wait_for_workers(proc: subprocess.Popen, ready: Callable[[set[int]], bool], timeout: float):
    """Wait until ``ready(family)`` holds for the running command; returns that family.

    Raises:
        AssertionError: the command ended first (with its output) or ``timeout`` passed.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            out = proc.stdout.read().decode(errors="replace") if proc.stdout else ""
            raise AssertionError(f"the command ended (rc {proc.returncode}) first:\n{out}")
        members = family(proc.pid)
        if ready(members):
            return members
        time.sleep(0.2)
    proc.kill()
    raise AssertionError(f"no workers after {timeout} s: {family(proc.pid)}")


def kill_and_survivors(proc: subprocess.Popen, members: set[int]) -> dict[int, str]:
    """``kill -9`` the command, then wait up to :data:`GONE_WITHIN_S` for ``members`` (and
    whatever else its group holds) to end; returns the survivors, pid -> command line,
    after killing them so that no test leaves processes behind."""
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + GONE_WITHIN_S
    alive = set(members)
    while time.monotonic() < deadline:
        alive = {p for p in alive | family(proc.pid) if _alive(p)}
        if not alive:
            return {}
        time.sleep(0.2)
    survivors = {}
    for p in alive:
        try:
            survivors[p] = " ".join(psutil.Process(p).cmdline())[:200]
            os.kill(p, signal.SIGKILL)
        except (psutil.NoSuchProcess, ProcessLookupError):
            continue
    return survivors


def python_workers(members: set[int]) -> set[int]:
    """The members that run this interpreter (the pool's workers, not helper binaries)."""
    out = set()
    for p in members:
        try:
            if Path(psutil.Process(p).exe()).name.startswith("python"):
                out.add(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return out


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


PYTHON = sys.executable
