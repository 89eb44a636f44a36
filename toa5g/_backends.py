"""Execution backends of a sweep: one task function, results yielded as each run finishes.

- ``serial``: in this process, in order (debugging, profiling).
- ``process``: a pool of local worker processes (default: one per core), started with ``spawn`` so no
  worker inherits the driver's threads or open files; each exits within ``PARENT_POLL_S`` of its driver's death.
- ``ray``: Ray tasks, on a local Ray instance or an existing cluster (``address``); an optional extra
  (``pip install "toa5g[ray]"``). Every node needs toa5g installed and the data at the same paths.

Workers run single-threaded BLAS (``OMP_NUM_THREADS=1`` etc., unless the caller set them): the runs
are small-matrix code, and N workers each starting N BLAS threads only contend.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

BACKENDS = ("serial", "process", "ray")
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

Task = Callable[[Any], Any]


class BackendError(RuntimeError):
    """A backend could not run the sweep (missing extra, dead worker, unreachable cluster)."""


def worker_environment() -> dict[str, str]:
    """The environment variables workers get: one BLAS thread each, unless already set."""
    return {name: os.environ.get(name, "1") for name in THREAD_VARIABLES}


@contextlib.contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def default_workers() -> int:
    """The cores this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def check_backend(backend: str, workers: int | None = None, address: str | None = None) -> None:
    """Raise a clear error for a backend, worker count or address that cannot work together."""
    if backend not in BACKENDS:
        from toa5g.radio._errors import unknown_name

        raise unknown_name("backend", backend, BACKENDS)
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be ≥ 1, got {workers}")
    if address is not None and backend != "ray":
        raise ValueError(f"--address is a Ray cluster address; it needs --backend ray (got --backend {backend})")


def execute(task: Task, items: Sequence[Any], backend: str = "process", workers: int | None = None,
            address: str | None = None) -> Iterator[tuple[int, Any]]:
    """Run ``task`` on every item; yield (index, result) in completion order.

    Args:
        task: a module-level function (it is pickled by name for the process and Ray backends).
        items: its arguments, one per run.
        backend: ``serial``, ``process`` or ``ray``.
        workers: parallel runs (default: the cores here; with Ray and an ``address``, the cluster's CPUs).
        address: Ray cluster address (``auto``, ``ray://host:10001``, ...); None starts a local instance.
    """
    check_backend(backend, workers, address)
    if not items:
        return iter(())
    if backend == "serial":
        return ((i, task(item)) for i, item in enumerate(items))
    if backend == "process":
        return _process(task, items, workers or default_workers())
    return _ray(task, items, workers, address)


PARENT_POLL_S = 0.5


def _exit_with_parent(parent: int) -> None:
    """A worker's initializer: a daemon thread that ends the worker once its driver is gone (killed with SIGKILL
    the driver cannot stop its pool, and the workers would otherwise run on, holding memory)."""
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)  # reparented: the driver died; nothing of this run can be recorded any more

    threading.Thread(target=watch, name="toa5g-parent-watch", daemon=True).start()


def _process(task: Task, items: Sequence[Any], workers: int) -> Iterator[tuple[int, Any]]:
    spawn = multiprocessing.get_context("spawn")
    with _environment(worker_environment()):  # the workers are all started by the submits below
        pool = ProcessPoolExecutor(max_workers=min(workers, len(items)), mp_context=spawn,
                                   initializer=_exit_with_parent, initargs=(os.getpid(),))
        futures = {pool.submit(task, item): i for i, item in enumerate(items)}
    try:
        while futures:
            done, _ = wait(futures, return_when=FIRST_COMPLETED)
            for future in done:
                i = futures.pop(future)
                try:
                    yield i, future.result()
                except BrokenProcessPool:
                    raise BackendError("a worker process died (out of memory, or a crash in native code); the runs "
                                       "finished so far are kept: rerun the same command to do the rest, or use "
                                       "--workers 1 / --backend serial to find the run") from None
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _ray(task: Task, items: Sequence[Any], workers: int | None, address: str | None) -> Iterator[tuple[int, Any]]:
    try:
        import ray
    except ImportError:
        raise BackendError('--backend ray needs Ray: pip install "toa5g[ray]"') from None
    started = not ray.is_initialized()
    if started:
        local = {} if address is not None else {"num_cpus": workers or default_workers()}
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": worker_environment()}, **local)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(task)
        refs = {remote.remote(item): i for i, item in enumerate(items)}
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            i = refs.pop(done[0])
            try:
                yield i, ray.get(done[0])
            except ray.exceptions.RayError as exc:
                raise BackendError(f"Ray lost a run ({type(exc).__name__}: {exc}); the runs finished so far are "
                                   "kept: rerun the same command to do the rest") from None
    finally:
        if started:
            ray.shutdown()
