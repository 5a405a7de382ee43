"""One job runner for every sweep of the project: a local process pool or a Ray cluster.

Collection (:mod:`fcra_sim.datasets.collection`), the hyper-parameter sweep
(:mod:`fcra_sim.experiments.sweep`), ``fcra reproduce``, PID tuning and the compare campaign
hand their independent runs to :func:`run_jobs`::

    for job, result in run_jobs(fn, jobs, backend="ray", address="auto"):
        ...

* ``backend="process"`` (default): spawned worker processes on this machine
  (:class:`concurrent.futures.ProcessPoolExecutor`, ``spawn`` context, so MuJoCo and torch
  start clean in every worker); ``workers=1`` runs the jobs one after another in this process.
* ``backend="ray"``: one Ray task per job (``ray.remote``) on the cluster that
  ``ray.init(address=address)`` connects to (``None``: a local Ray instance; ``"auto"`` or
  ``"ray://host:10001"``: a running cluster). A Ray session already initialised by the caller
  is used as it is. Needs the optional extra ``fcra-sim[ray]``.

No worker outlives the process that runs :func:`run_jobs`: each spawned worker asks the kernel
for ``SIGKILL`` when its parent dies (Linux ``prctl(PR_SET_PDEATHSIG)``; the parent is the
thread that iterates :func:`run_jobs`, so iterate it from one thread) and watches the pipe its
parent holds open (``multiprocessing.parent_process().sentinel``, every platform), so after a
``kill -9`` of the command its workers are gone within a second or two. A local Ray instance
started here is fate-shared with this process by Ray itself (its processes get the same kernel
signal, or Ray's reaper kills them). Each worker, and each Ray task, limits its BLAS/OpenMP
pools (:func:`limit_threads`, threadpoolctl; numba's too) to its share of the cores, so the
pool never runs more threads than cores.

Both backends call the same top-level ``fn`` on the same jobs, so a job that carries its own
seed gives the same result on either (tested in ``tests/test_parallel.py``). ``fn`` and the
jobs must be picklable (a module-level function, frozen dataclasses); what a job reads from
disk must be reachable on the node that runs it, so large inputs go through ``shared``
(sent once per worker process or once into Ray's object store) instead of file paths.

:func:`add_backend_arguments` gives every command the same ``--backend``, ``--address`` and
``--jobs`` flags and :func:`backend_options` turns them into :func:`run_jobs` keywords.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import multiprocessing as mp
import multiprocessing.connection
import os
import platform
import queue
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Literal, TypedDict, TypeVar, Unpack

from threadpoolctl import threadpool_limits

J = TypeVar("J")
R = TypeVar("R")
Backend = Literal["process", "ray"]
BACKENDS: tuple[str, ...] = ("process", "ray")
_POLL_S = 0.2
"""How often the progress queue is read while jobs run, s."""


class ParallelError(RuntimeError):
    """A backend could not start (unknown name, Ray not installed, bad worker count)."""


class JobOptions(TypedDict, total=False):
    """The keywords of :func:`run_jobs` and :func:`map_jobs`, each optional (the defaults:
    ``backend="process"``, the rest None or False)."""

    backend: Backend
    address: str | None
    workers: int | None
    shared: Any
    progress: Callable[[Any], None] | None
    return_exceptions: bool


def run_jobs(
    fn: Callable[..., R], jobs: Sequence[J], **options: Unpack[JobOptions]
) -> Iterator[tuple[J, R | BaseException]]:
    """Run ``fn`` on every job in parallel and yield ``(job, result)`` as each finishes.

    Args:
        fn: a module-level function, called ``fn(job)``; ``fn(job, shared=shared)`` when
            ``shared`` is given, and with ``progress=report`` too when ``progress`` is given
            (``report(x)``, from inside the job, hands ``x`` to ``progress``: e.g. ``n`` units
            of work done, or any picklable event).
        jobs: the work items (picklable).
        backend: ``"process"`` (local spawned processes) or ``"ray"``.
        address: Ray cluster address for ``ray.init`` (``None``: start a local instance;
            ``"auto"``: the cluster this node belongs to); ignored by ``"process"``.
        workers: at most this many jobs run at a time (default: this machine's CPU count for
            ``"process"``, the cluster's CPUs for ``"ray"``). With ``"process"``, 1 runs the jobs
            in this process, in order. Jobs are handed out only as workers free up, so after
            Ctrl-C no queued job starts.
        shared: one read-only object every job needs (e.g. a dataset), sent once per worker
            process (``"process"``) or put once into Ray's object store.
        progress: called in this process with what each job reports.
        return_exceptions: yield a failed job's exception as its result instead of raising
            it (the other jobs go on either way until the generator is closed).

    Yields:
        ``(job, result)`` in the order the jobs finish.

    Raises:
        ParallelError: unknown backend, ``workers < 1``, or Ray is not installed.
    """
    jobs = list(jobs)
    for i, result in _dispatch(fn, jobs, **options):
        yield jobs[i], result


def map_jobs(
    fn: Callable[..., R], jobs: Sequence[J], **options: Unpack[JobOptions]
) -> list[R | BaseException]:
    """``[fn(job) for job in jobs]`` through :func:`run_jobs` (same keyword ``options``),
    results in job order."""
    jobs = list(jobs)
    results: list[Any] = [None] * len(jobs)
    for i, result in _dispatch(fn, jobs, **options):
        results[i] = result
    return results


def _dispatch(
    fn: Callable[..., Any],
    jobs: list[Any],
    backend: Backend = "process",
    address: str | None = None,
    workers: int | None = None,
    shared: Any = None,
    progress: Callable[[Any], None] | None = None,
    return_exceptions: bool = False,
) -> Iterator[tuple[int, Any]]:
    """:func:`run_jobs` with the job's index in place of the job."""
    if backend not in BACKENDS:
        raise ParallelError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if workers is not None and workers < 1:
        raise ParallelError(f"workers (--jobs) must be >= 1, got {workers}")
    if not jobs:
        return iter(())
    if backend == "ray":
        return _run_ray(fn, jobs, address, workers, shared, progress, return_exceptions)
    n = min(workers or available_cpus(), len(jobs))
    if n == 1:
        return _run_here(fn, jobs, shared, progress, return_exceptions)
    return _run_processes(fn, jobs, n, shared, progress, return_exceptions)


def _kwargs(shared: Any, report: Callable[[Any], None] | None) -> dict[str, Any]:
    kwargs: dict[str, Any] = {}
    if shared is not None:
        kwargs["shared"] = shared
    if report is not None:
        kwargs["progress"] = report
    return kwargs


def _run_here(fn, jobs, shared, progress, return_exceptions) -> Iterator[tuple[int, Any]]:
    """The jobs one after another in this process."""
    for i, job in enumerate(jobs):
        try:
            result = fn(job, **_kwargs(shared, progress))
        except Exception as exc:
            if not return_exceptions:
                raise
            result = exc
        yield i, result


# -- local processes ------------------------------------------------------------------------
_worker_state: dict[str, Any] = {}


def _init_process(shared: Any, progress_queue: Any, parent_pid: int, threads: int) -> None:
    """Each worker's start: die with the parent, limit the thread pools, keep ``shared``."""
    die_with_parent(parent_pid)
    limit_threads(threads)
    _worker_state["shared"] = shared
    _worker_state["queue"] = progress_queue


def _call_in_process(fn: Callable[..., Any], job: Any) -> Any:
    q = _worker_state["queue"]
    return fn(job, **_kwargs(_worker_state["shared"], None if q is None else q.put))


def _run_processes(
    fn, jobs, workers, shared, progress, return_exceptions
) -> Iterator[tuple[int, Any]]:
    """The jobs in ``workers`` spawned processes, at most ``workers`` submitted at a time."""
    ctx = mp.get_context("spawn")
    progress_queue = ctx.Queue() if progress is not None else None

    def drain() -> None:
        if progress_queue is None:
            return
        while True:
            try:
                progress(progress_queue.get_nowait())
            except queue.Empty:
                return

    with ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_init_process,
        initargs=(shared, progress_queue, os.getpid(), threads_per_worker(workers)),
    ) as pool:
        waiting = list(range(len(jobs)))[::-1]
        running: dict[Future[Any], int] = {}
        try:
            while waiting or running:
                while waiting and len(running) < workers:
                    i = waiting.pop()
                    running[pool.submit(_call_in_process, fn, jobs[i])] = i
                finished, _ = wait(running, timeout=_POLL_S, return_when=FIRST_COMPLETED)
                drain()
                for f in finished:
                    i = running.pop(f)
                    exc = f.exception()
                    if exc is not None and not return_exceptions:
                        raise exc
                    yield i, exc if exc is not None else f.result()
        finally:
            for f in running:
                f.cancel()
    drain()  # the workers have exited: their queue feeders have flushed


# -- Ray ------------------------------------------------------------------------------------
def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise ParallelError(
            f"--backend ray needs Ray: pip install 'fcra-sim[ray]' ({exc})"
        ) from exc
    return ray


def _ray_call(fn: Callable[..., Any], job: Any, shared: Any, progress_queue: Any) -> Any:
    """The body of every Ray task (``shared`` arrives dereferenced from the object store),
    on one BLAS/OpenMP thread: the task holds one of the node's CPUs."""
    report = None if progress_queue is None else progress_queue.put
    with threadpool_limits(limits=1):
        return fn(job, **_kwargs(shared, report))


def _run_ray(
    fn, jobs, address, workers, shared, progress, return_exceptions
) -> Iterator[tuple[int, Any]]:
    """One Ray task per job, at most ``workers`` in flight."""
    ray = _import_ray()
    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False)
        if address is None:
            _local_ray_reaper().watch()
    if workers is None:
        workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
    task = ray.remote(_ray_call)
    shared_ref = ray.put(shared) if shared is not None else None
    progress_queue = None
    if progress is not None:
        from ray.util.queue import Queue

        progress_queue = Queue()

    def drain() -> None:
        if progress_queue is None:
            return
        while not progress_queue.empty():
            for n in progress_queue.get_nowait_batch(progress_queue.qsize()):
                progress(n)

    waiting = list(range(len(jobs)))[::-1]
    running: dict[Any, int] = {}
    try:
        while waiting or running:
            while waiting and len(running) < workers:
                i = waiting.pop()
                running[task.remote(fn, jobs[i], shared_ref, progress_queue)] = i
            finished, _ = ray.wait(list(running), num_returns=1, timeout=_POLL_S)
            if _ray_reaper is not None:
                _ray_reaper.watch()
            drain()
            for ref in finished:
                i = running.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    cause = exc.as_instanceof_cause()
                    if not return_exceptions:
                        raise cause from None
                    result = cause
                yield i, result
        drain()
    finally:
        for ref in running:
            ray.cancel(ref)
        if progress_queue is not None:
            progress_queue.shutdown()


class _Reaper:
    """A watchdog process that kills what this process started when this process dies.

    Ray fate-shares most of the local instance it starts with its driver (raylet, GCS and
    task workers get the kernel's ``SIGKILL`` or Ray's reaper), but after a ``kill -9`` of
    the driver its ``DashboardAgent`` and ``RuntimeEnvAgent`` stay (measured with Ray 2.61:
    still there minutes later). The reaper, in its own session so that Ctrl-C does not stop
    it first, is told every descendant of this process (pid and start time, so a reused pid
    is left alone); when its stdin, which only this process holds, closes (this process
    ended, however) it kills those still running, then exits.
    """

    def __init__(self) -> None:
        import subprocess

        self._proc = subprocess.Popen(
            [sys.executable, "-c", "from fcra_sim.parallel import _reap; _reap()"],
            stdin=subprocess.PIPE,
            start_new_session=True,
            close_fds=True,
        )
        self._told: set[tuple[int, float]] = set()

    def watch(self) -> None:
        """Tell the reaper this process's descendants it does not know yet."""
        import psutil

        for child in psutil.Process().children(recursive=True):
            try:
                entry = (child.pid, child.create_time())
            except psutil.NoSuchProcess:
                continue
            if child.pid != self._proc.pid and entry not in self._told:
                self._told.add(entry)
                self._proc.stdin.write(f"{entry[0]} {entry[1]!r}\n".encode())
        self._proc.stdin.flush()


_ray_reaper: _Reaper | None = None


def _local_ray_reaper() -> _Reaper:
    global _ray_reaper
    if _ray_reaper is None:
        _ray_reaper = _Reaper()
    return _ray_reaper


def _reap() -> None:
    """The reaper's body: read ``pid start_time`` lines until EOF, then kill those pids that
    still have that start time."""
    import psutil

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    watched = [line.split() for line in sys.stdin]
    for pid, created in watched:
        with contextlib.suppress(psutil.Error):
            process = psutil.Process(int(pid))
            if process.create_time() == float(created):
                process.kill()


# -- workers' life and threads --------------------------------------------------------------
_PR_SET_PDEATHSIG = 1
"""``prctl`` option: the signal the kernel sends this process when its parent dies (Linux)."""


def die_with_parent(parent_pid: int) -> None:
    """End this process as soon as ``parent_pid`` (its parent) dies, however it dies.

    Two guards: on Linux the kernel sends ``SIGKILL`` at the parent's death
    (``prctl(PR_SET_PDEATHSIG)``: it needs no Python thread, so it works while this process
    holds the GIL in a long C call); everywhere, a daemon thread waits on the pipe the parent
    holds open (``multiprocessing.parent_process().sentinel``, or polls ``os.getppid`` in a
    process not started by multiprocessing) and calls ``os._exit``. Exits at once if the
    parent is already gone.
    """
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent_pid:  # died before the guards were set
        os._exit(1)
    parent = mp.parent_process()
    threading.Thread(
        target=_exit_when_parent_dies,
        args=(None if parent is None else parent.sentinel, parent_pid),
        name="die-with-parent",
        daemon=True,
    ).start()


def _exit_when_parent_dies(sentinel: int | None, parent_pid: int) -> None:
    if sentinel is not None:
        mp.connection.wait([sentinel])
    else:
        while os.getppid() == parent_pid:
            threading.Event().wait(_POLL_S)
    os._exit(1)


def available_cpus() -> int:
    """The CPU cores this process may run on (its affinity mask where the OS has one)."""
    with contextlib.suppress(AttributeError):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def machine() -> dict[str, Any]:
    """This machine as results record it: ``cpu_model`` (``/proc/cpuinfo``'s model name where
    there is one, else what :mod:`platform` knows), ``cpus`` (:func:`available_cpus`) and
    ``platform``."""
    model = None
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            model = next(
                (ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), None
            )
    return {
        "cpu_model": model or platform.processor() or platform.machine(),
        "cpus": available_cpus(),
        "platform": platform.platform(),
    }


def machine_name(record: dict[str, Any]) -> str:
    """``"CPU model, N cores"`` of a :func:`machine` record (a record from before it, with
    ``cpu`` an architecture, gives that for the model)."""
    model = record.get("cpu_model") or record.get("cpu")
    cores = f"{record['cpus']} cores" if record.get("cpus") else None
    return ", ".join(p for p in (model, cores) if p)


def threads_per_worker(workers: int) -> int:
    """BLAS/OpenMP threads each of ``workers`` processes may use: its share of the cores,
    at least 1."""
    return max(1, available_cpus() // workers)


BLAS_VARIABLES: tuple[str, ...] = ("OPENBLAS_NUM_THREADS", "BLIS_NUM_THREADS")
"""Environment variables numpy's and scipy's BLAS read when they are loaded (not torch's)."""
THREAD_VARIABLES: tuple[str, ...] = (
    *BLAS_VARIABLES,
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMBA_NUM_THREADS",
)
"""Environment variables the BLAS, OpenMP and numba runtimes read when they are loaded."""


def limit_blas_threads(threads: int) -> None:
    """Limit this process's BLAS pools (numpy's, scipy's) to ``threads`` for the rest of its
    life: those loaded already (threadpoolctl) and those loaded later
    (:data:`BLAS_VARIABLES`). OpenMP (torch's intra-op threads) is left as it is."""
    if threads < 1:
        raise ParallelError(f"threads must be >= 1, got {threads}")
    for var in BLAS_VARIABLES:
        os.environ[var] = str(threads)
    threadpool_limits(limits=threads, user_api="blas")


def limit_threads(threads: int) -> None:
    """Limit this process's BLAS, OpenMP and numba thread pools to ``threads`` for the rest
    of its life (a worker's start): the pools already loaded through threadpoolctl (and
    ``numba.set_num_threads``), those loaded later through :data:`THREAD_VARIABLES`."""
    if threads < 1:
        raise ParallelError(f"threads must be >= 1, got {threads}")
    for var in THREAD_VARIABLES:
        os.environ[var] = str(threads)
    threadpool_limits(limits=threads)
    if "numba" in sys.modules:
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))


# -- command-line flags ---------------------------------------------------------------------
def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--backend {process,ray}``, ``--address ADDR`` and ``--jobs N`` to a command."""
    group = parser.add_argument_group("parallel runs")
    group.add_argument(
        "--backend",
        choices=BACKENDS,
        default="process",
        help="process: worker processes on this machine (default); ray: tasks on a Ray "
        "cluster (pip install 'fcra-sim[ray]')",
    )
    group.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="Ray cluster to join with --backend ray: 'auto' (the cluster of this node), "
        "'ray://HOST:10001', or HOST:6379 (default: start a local Ray instance)",
    )
    group.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help="at most N runs at a time (default: the CPU cores of this machine, or of the "
        "Ray cluster); 1 with --backend process runs in this process",
    )


def backend_options(args: argparse.Namespace) -> dict[str, Any]:
    """The :func:`run_jobs` keywords of :func:`add_backend_arguments`'s flags.

    Raises:
        ParallelError: ``--jobs`` below 1, or ``--address`` without ``--backend ray``.
    """
    if args.jobs is not None and args.jobs < 1:
        raise ParallelError(f"--jobs must be >= 1, got {args.jobs}")
    if args.address is not None and args.backend != "ray":
        raise ParallelError("--address is the Ray cluster's; give it with --backend ray")
    return {"backend": args.backend, "address": args.address, "workers": args.jobs}
