"""Executors: where many independent tasks run. ``map(fn, tasks)`` yields (task, result) as
the tasks finish; ``key(task)`` names a task (dask's key, so a task is never run twice at once).

    serial    in this process
    process   a local process pool (concurrent.futures)
    dask      dask.distributed: a scheduler address, or an in-process LocalCluster

On a dask scheduler a task whose worker dies is run again on another worker (the scheduler's
``allowed-failures``), so a lost worker loses no result; the caller stores each result as it
arrives (the campaign's and the fleet's caches), so a lost client loses only what was running.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from deltabench.engines.compile import one_thread_per_worker
from deltabench.files import atomic_write_json
from deltabench.formats import check_format

SCHEDULER_TIMEOUT_S = 10.0  # an unreachable dask scheduler is reported after this long


def task_key(task: dict) -> str:
    """The hash of a task's canonical JSON: its cache file's name and its dask key."""
    return hashlib.sha256(json.dumps(task, sort_keys=True).encode()).hexdigest()[:20]


def _result(outcome, task, on_error):
    """A task's result, ``outcome()`` (its call, or its finished future's result); with
    ``on_error``, a task that raised (or whose worker or pool died) has on_error(task,
    exception) as its result, so the others go on."""
    try:
        return outcome()
    except Exception as exc:
        if on_error is None:
            raise
        return on_error(task, exc)


def one_thread_then(fn, task):
    """``fn(task)`` in a worker process limited to one thread (a dask worker a user started
    has numba's and BLAS's thread per core, which its neighbours on the machine also have)."""
    one_thread_per_worker()
    return fn(task)


class SerialExecutor:
    name = "serial"

    def map(self, fn, tasks, key=task_key, on_error=None):
        for t in tasks:
            yield t, _result(lambda t=t: fn(t), t, on_error)

    def close(self):
        pass


class ProcessExecutor:
    name = "process"

    def __init__(self, workers: int | None = None):
        self.workers = workers or max(1, (os.cpu_count() or 2))
        # spawn, not fork: a parent that has run numba's parallel kernels holds a GNU OpenMP
        # runtime, and forking it kills the children ("fork() called from a process already
        # using GNU OpenMP")
        self.pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=one_thread_per_worker)

    def map(self, fn, tasks, key=task_key, on_error=None):
        futs = {self.pool.submit(fn, t): t for t in tasks}
        try:
            for f in as_completed(futs):
                yield futs[f], _result(f.result, futs[f], on_error)
        finally:  # an interrupted campaign leaves no queued work behind to wait for
            for f in futs:
                f.cancel()

    def close(self):
        self.pool.shutdown(cancel_futures=True)


class DaskExecutor:
    """dask.distributed: ``address`` of a running scheduler, or None for an in-process
    LocalCluster (``workers`` threads)."""

    name = "dask"

    def __init__(self, address: str | None = None, workers: int = 2, processes: bool = False,
                 timeout_s: float = SCHEDULER_TIMEOUT_S):
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError as exc:  # an optional dependency
            raise ImportError(f"the dask executor needs dask[distributed] (pip install -e '.[scale]'): {exc}") from exc
        self._cluster = None
        if address:
            try:
                self.client = Client(address, timeout=timeout_s)
            except (OSError, TimeoutError) as exc:
                raise ConnectionError(f"dask scheduler {address} not reachable within {timeout_s:g} s "
                                      f"(--scheduler-timeout): {exc}") from None
        else:
            self._cluster = LocalCluster(n_workers=1 if not processes else workers,
                                         threads_per_worker=workers if not processes else 1,
                                         processes=processes, dashboard_address=None)
            self.client = Client(self._cluster)

    def map(self, fn, tasks, key=task_key, on_error=None):
        from dask.distributed import as_completed as dask_completed

        futs = {}
        for t in tasks:
            if self._cluster is None:  # the user's workers: processes of their own
                f = self.client.submit(one_thread_then, fn, t, key=f"deltabench-{key(t)}", pure=False)
            else:
                f = self.client.submit(fn, t, key=f"deltabench-{key(t)}", pure=False)
            futs[f.key] = (f, t)
        try:
            for f in dask_completed([v[0] for v in futs.values()]):
                t = futs.pop(f.key)[1]
                r = _result(f.result, t, on_error)
                # released once here: a result the cluster still held would be computed again
                # when its worker is lost (the scheduler keeps what a client references)
                f.release()
                yield t, r
        finally:
            self.client.cancel([v[0] for v in futs.values()])

    def close(self):
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()


def make_executor(kind: str = "process", address: str | None = None, workers: int | None = None,
                  timeout_s: float | None = None):
    if address or kind == "dask":
        return DaskExecutor(address, workers or 2, timeout_s=SCHEDULER_TIMEOUT_S if timeout_s is None else timeout_s)
    if kind == "serial":
        return SerialExecutor()
    if kind == "process":
        return ProcessExecutor(workers)
    raise ValueError(f"unknown executor {kind!r}; use serial, process or dask")


class TaskCache:
    """One JSON file of format ``fmt`` per finished task under ``folder``, named by
    ``key(task)`` and written atomically as the task arrives: a run that stops keeps what it
    finished, and a task found there is not run again."""

    def __init__(self, folder, fmt: str, key=task_key):
        self.folder, self.fmt, self.key = Path(folder), fmt, key
        self.folder.mkdir(parents=True, exist_ok=True)

    def get(self, task) -> dict | None:
        """A task's cached result, or None when there is none this release can read (another
        format version, a torn file from a disk that lied about fsync): the task is run again."""
        path = self.folder / f"{self.key(task)}.json"
        try:
            rec = json.loads(path.read_text())
            check_format(rec, self.fmt, str(path))
        except (OSError, ValueError):
            return None
        return {k: v for k, v in rec.items() if k != "format"}

    def run(self, tasks, fn, executor, keep=lambda r: True, on_error=None):
        """(task, result, fresh) for every task: first those found in the cache, then the
        others as they finish on ``executor``, each cached when ``keep(result)`` (a failure
        is not, so the next run tries it again)."""
        todo = []
        for t in tasks:
            hit = self.get(t)
            if hit is None:
                todo.append(t)
            else:
                yield t, hit, False
        stream = executor.map(fn, todo, key=self.key, on_error=on_error)
        try:
            for t, r in stream:
                if keep(r):
                    atomic_write_json(self.folder / f"{self.key(t)}.json", r, self.fmt)
                yield t, r, True
        finally:
            stream.close()
