"""The job runner: the same results on this process, spawned processes and a local Ray
instance (started here, 2 CPUs); progress, failures, the command-line flags; no worker
outlives a ``kill -9`` of its parent; workers run on their share of the BLAS threads."""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from fcra_sim import datasets
from fcra_sim.datasets.collection import collect_payloads
from fcra_sim.parallel import (
    ParallelError,
    add_backend_arguments,
    backend_options,
    map_jobs,
    run_jobs,
    threads_per_worker,
)

sys.path.insert(0, str(Path(__file__).parent))
import process_tree

HAS_RAY = importlib.util.find_spec("ray") is not None
N_SMALL = 300


def noisy_sum(job: tuple[int, int], shared: np.ndarray, progress=None) -> float:
    """A seeded draw on ``shared`` (reports its two halves as progress); fails on seed 13."""
    seed, n = job
    if seed == 13:
        raise ValueError(f"bad seed {seed}")
    if progress is not None:
        progress(n // 2)
        progress(n - n // 2)
    return float(np.random.default_rng(seed).normal(size=n) @ shared[:n])


def blas_threads(_job: int) -> tuple[int, int]:
    """(the worker's pid, the most threads any of its BLAS/OpenMP pools may use)."""
    from threadpoolctl import threadpool_info

    return os.getpid(), max(pool["num_threads"] for pool in threadpool_info())


def sleep_forever(_job: int) -> None:
    """A job that never ends by itself (its process must end with its parent)."""
    import time

    while True:
        time.sleep(0.05)


JOBS = [(seed, 50) for seed in range(5)]
SHARED = np.linspace(0.0, 1.0, 50)
EXPECTED = [noisy_sum(job, SHARED) for job in JOBS]


@pytest.fixture(scope="module")
def ray_local():
    if not HAS_RAY:
        pytest.skip("ray is not installed (pip install 'fcra-sim[ray]')")
    import ray

    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        object_store_memory=10**8,
        # the workers import this module (noisy_sum) by name, as pytest does
        runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).parent)}},
    )
    yield ray
    ray.shutdown()


@pytest.mark.parametrize("workers", [1, 2])
def test_processes_give_the_serial_results_with_progress(workers: int) -> None:
    done: list[int] = []
    results = map_jobs(noisy_sum, JOBS, workers=workers, shared=SHARED, progress=done.append)
    assert results == EXPECTED
    assert sum(done) == 50 * len(JOBS) and len(done) == 2 * len(JOBS)


def test_failures_are_returned_or_raised() -> None:
    jobs = [(1, 50), (13, 50), (2, 50)]
    out = dict(run_jobs(noisy_sum, jobs, workers=2, shared=SHARED, return_exceptions=True))
    assert isinstance(out[(13, 50)], ValueError) and "bad seed 13" in str(out[(13, 50)])
    assert out[(1, 50)] == EXPECTED[1] and out[(2, 50)] == EXPECTED[2]
    with pytest.raises(ValueError, match="bad seed 13"):
        list(run_jobs(noisy_sum, jobs, workers=1, shared=SHARED))


def test_bad_options_are_refused() -> None:
    with pytest.raises(ParallelError, match="backend must be one of"):
        list(run_jobs(noisy_sum, JOBS, backend="dask", shared=SHARED))  # type: ignore[arg-type]
    with pytest.raises(ParallelError, match="must be >= 1, got 0"):
        list(run_jobs(noisy_sum, JOBS, workers=0, shared=SHARED))


def test_flags_parse_into_run_jobs_options() -> None:
    parser = argparse.ArgumentParser()
    add_backend_arguments(parser)
    assert backend_options(parser.parse_args([])) == {
        "backend": "process", "address": None, "workers": None,
    }  # fmt: skip
    args = parser.parse_args(["--backend", "ray", "--address", "auto", "--jobs", "64"])
    assert backend_options(args) == {"backend": "ray", "address": "auto", "workers": 64}
    with pytest.raises(ParallelError, match=r"--address .* --backend ray"):
        backend_options(parser.parse_args(["--address", "auto"]))
    with pytest.raises(ParallelError, match="--jobs must be >= 1"):
        backend_options(parser.parse_args(["--jobs", "0"]))
    with pytest.raises(SystemExit):
        parser.parse_args(["--backend", "dask"])


def test_ray_gives_the_process_results(ray_local) -> None:
    done: list[int] = []
    results = map_jobs(
        noisy_sum, JOBS, backend="ray", workers=2, shared=SHARED, progress=done.append
    )
    assert results == EXPECTED and sum(done) == 50 * len(JOBS)
    out = dict(
        run_jobs(noisy_sum, [(13, 50), (3, 50)], backend="ray", shared=SHARED,
                 return_exceptions=True)
    )  # fmt: skip
    assert isinstance(out[(13, 50)], ValueError) and out[(3, 50)] == EXPECTED[3]


def test_collection_on_ray_matches_the_process_pool(ray_local, tmp_path) -> None:
    """The twin's datasets of two payloads, bit for bit the same on both backends."""
    common = dict(seed=3, show_progress=False, log=lambda _: None)
    collect_payloads([0.0, 2.0], N_SMALL, tmp_path / "proc", jobs=2, **common)
    summary = collect_payloads([0.0, 2.0], N_SMALL, tmp_path / "ray", backend="ray", **common)
    assert summary["settings"]["backend"] == "ray"
    for a, b in zip(
        datasets.load_all(tmp_path / "proc"), datasets.load_all(tmp_path / "ray"), strict=True
    ):
        assert a.payload == b.payload
        for field in ("u", "y", "motor_angles", "time"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_workers_use_their_share_of_the_cores() -> None:
    """2 workers on this machine's cores: each on cores // 2 threads (at least 1), not all."""
    results = map_jobs(blas_threads, [0, 1, 2, 3], workers=2)
    assert {threads for _, threads in results} == {threads_per_worker(2)}
    assert len({pid for pid, _ in results}) >= 1 and all(pid != os.getpid() for pid, _ in results)
    assert threads_per_worker(1) == process_tree.psutil.Process().cpu_affinity().__len__()
    assert threads_per_worker(10**6) == 1


POOL_SCRIPT = """
import sys
from fcra_sim.parallel import map_jobs
from test_parallel import sleep_forever
map_jobs(sleep_forever, [0, 1], backend=sys.argv[1], workers=2)
"""


def _kill_the_parent(backend: str, ready, timeout: float) -> dict[int, str]:
    proc = process_tree.start(
        [sys.executable, "-c", POOL_SCRIPT, backend], env={"PYTHONPATH": str(Path(__file__).parent)}
    )
    members = process_tree.wait_for_workers(proc, ready, timeout)
    return process_tree.kill_and_survivors(proc, members)


def test_process_workers_die_with_their_parent() -> None:
    """``kill -9`` of the process running the pool: its 2 workers are gone within 10 s."""
    survivors = _kill_the_parent(
        "process", lambda members: len(process_tree.python_workers(members)) >= 2, 60
    )
    assert survivors == {}


def test_ray_processes_die_with_their_driver() -> None:
    """The local Ray instance ``run_jobs`` starts (raylet, GCS, workers running the tasks)
    ends with a ``kill -9`` of the driver."""
    if not HAS_RAY:
        pytest.skip("ray is not installed (pip install 'fcra-sim[ray]')")

    def tasks_running(members: set[int]) -> bool:
        names = []
        for p in members:
            try:
                names.append(" ".join(process_tree.psutil.Process(p).cmdline()))
            except process_tree.psutil.NoSuchProcess:
                continue
        return sum("ray::_ray_call" in n for n in names) >= 2

    assert _kill_the_parent("ray", tasks_running, 120) == {}
