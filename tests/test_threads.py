"""BLAS threads: the factorisations that build predictors and selectors run on
``FACTOR_THREADS`` (one) BLAS thread whatever the process's pools hold, and give the same
numbers; the limits end with the build. A command's own process runs numpy's and scipy's BLAS
on one thread."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg
from threadpoolctl import threadpool_info, threadpool_limits

from controllers import DataSelector
from controllers.hankel import FACTOR_THREADS, block_hankel, hankel_r_factor
from fcra_sim.parallel import THREAD_VARIABLES, available_cpus


def _blas_threads() -> int:
    return max(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")


@pytest.fixture
def qr_threads(monkeypatch):
    """The BLAS thread count seen by every ``scipy.linalg.qr`` call."""
    seen: list[int] = []
    qr = scipy.linalg.qr

    def spy(*args, **kwargs):
        seen.append(_blas_threads())
        return qr(*args, **kwargs)

    monkeypatch.setattr(scipy.linalg, "qr", spy)
    return seen


def _data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    y = np.cumsum(u @ rng.normal(size=(3, 2)), axis=0) * 0.01
    return u, y


@pytest.mark.skipif(available_cpus() < 2, reason="one core: every pool has one thread")
def test_selector_and_factor_builds_run_on_one_blas_thread(qr_threads) -> None:
    with threadpool_limits(limits=available_cpus(), user_api="blas"):
        assert _blas_threads() == available_cpus() > FACTOR_THREADS
        R = hankel_r_factor([_data(20000, 0)], 6)
        selector = DataSelector([_data(3000, 1), _data(3000, 2)], window=6)
        assert _blas_threads() == available_cpus()  # restored after the builds
    assert qr_threads and set(qr_threads) == {FACTOR_THREADS}
    # the same factor as one QR on all threads: R^T R = H H^T
    u, y = _data(20000, 0)
    H = np.vstack([block_hankel(u, 6), block_hankel(y, 6)])
    np.testing.assert_allclose(R.T @ R, H @ H.T, rtol=1e-9, atol=1e-6)
    assert selector.n_datasets == 2


COMMAND = """
import json
import scipy.linalg
from threadpoolctl import threadpool_info
import fcra_sim.cli.run as command
from fcra_sim.cli import main

def report(args):
    print(json.dumps([p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]))

command.run = report
main(["run"])
"""


@pytest.mark.skipif(available_cpus() < 2, reason="one core: every pool has one thread")
def test_a_command_runs_its_own_blas_on_one_thread() -> None:
    """``fcra run`` (its own process: the loop, small matrices) sees numpy's and scipy's BLAS
    on one thread, not one per core."""
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}  # as a shell's
    out = subprocess.run(
        [sys.executable, "-c", COMMAND], env=env, capture_output=True, text=True, timeout=120,
        check=True,
    )  # fmt: skip
    threads = json.loads(out.stdout.strip().splitlines()[-1])
    assert len(threads) >= 2 and set(threads) == {1}  # numpy's and scipy's OpenBLAS
