"""Work handed to a worker process while the main job computes on: figures, and any
picklable job (the main job's CAD regeneration).

Drawing a figure to PNG (text layout, rasterising, compressing) is two thirds of its cost and
needs nothing from the caller once the figure is built, so inside :func:`in_background` every
:func:`deltabench.reports.plots.save` pickles the built figure and a spawned worker draws it;
the caller gets the path at once. On 2 cores this takes the drawing of the quick main job's 38
figures off its main process (docs/performance.md).

Workers are spawned (a parent that ran numba's parallel kernels must not fork), run at a
lower priority than the main process (WORKER_NICENESS) and ignore Ctrl-C: an interrupted run
still gets the figures of the stages it finished, and the interruption is reported once, by
the main process.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable

from deltabench.interrupt import sigint_ignored
from deltabench.reports.figures import atomic_savefig

_current: FigureQueue | None = None
_SPAWN = multiprocessing.get_context("spawn")


# Workers run at a lower priority: their work only has to be done by the end, the main process
# is the critical path (the quick main job ran faster so, measured: docs/performance.md).
WORKER_NICENESS = 10


def _lower_priority() -> None:
    if hasattr(os, "nice"):  # POSIX
        os.nice(WORKER_NICENESS)


def _draw(blob: bytes, path: str, kw: dict) -> str:
    import matplotlib

    matplotlib.use("Agg")
    return _draw_figure(blob, path, kw)


def _draw_figure(blob: bytes, path: str, kw: dict) -> str:
    import matplotlib.pyplot as plt

    fig = pickle.loads(blob)
    try:
        atomic_savefig(fig, path, **kw)
    finally:
        plt.close(fig)
    return path


def _ready() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401 - the worker's imports, done while the caller computes


class FigureQueue:
    """Figures drawn, in order, by one worker process, started (and its matplotlib imported)
    at once; at the end, the caller waiting in wait() draws those the worker has not been
    handed yet. A worker that dies fails the figures it still had, with the pool's error; the
    figures saved after that are drawn in this process."""

    def __init__(self) -> None:
        with sigint_ignored():
            self._pool = ProcessPoolExecutor(1, mp_context=_SPAWN, initializer=_lower_priority)
            self._pool.submit(_ready)  # spawns the worker now, with Ctrl-C ignored
        self._jobs: dict[Path, Future] = {}  # the latest of each path
        self._order: list[tuple[Path, Future]] = []  # every one, as submitted
        self._blobs: dict[Future, tuple[bytes, dict]] = {}  # those not drawn yet

    def submit(self, fig, path, **kw) -> Path:
        path = Path(path)
        blob = pickle.dumps(fig)
        try:
            job = self._pool.submit(_draw, blob, str(path), kw)
        except (BrokenProcessPool, RuntimeError):  # the worker died earlier: draw here
            atomic_savefig(fig, path, **kw)
            self._jobs.pop(path, None)
            return path
        self._jobs[path] = job
        self._order.append((path, job))
        self._blobs[job] = (blob, kw)
        job.add_done_callback(self._forget)
        return path

    def _forget(self, job: Future) -> None:
        self._blobs.pop(job, None)  # in the pool's thread: a dict pop is atomic

    def _draw_rest_here(self) -> None:
        """The caller has nothing left to do but wait: it draws, from the end of the queue, the
        figures the pool has not handed to the worker (it hands them over in order, so the
        first one handed over ends the search; a path saved twice is left to the worker, which
        keeps their order). The quick main job's final wait is shorter so (docs/performance.md)."""
        saved = Counter(p for p, _ in self._order)
        for path, job in reversed(self._order):
            todo = self._blobs.get(job)
            if saved[path] > 1 or todo is None or not job.cancel():
                break
            here: Future = Future()
            self._jobs[path] = here
            try:
                here.set_result(_draw_figure(todo[0], str(path), todo[1]))
            except BaseException as exc:  # reported by failed(), as the worker's are; Ctrl-C goes on
                here.set_exception(exc)
                if not isinstance(exc, Exception):
                    raise

    def pending(self) -> set[Path]:
        return {p for p, job in self._jobs.items() if not job.done()}

    def failed(self) -> dict[Path, str]:
        """The figures whose drawing has failed so far, with the error."""
        return {p: f"{type(job.exception()).__name__}: {job.exception()}" for p, job in self._jobs.items()
                if job.done() and not job.cancelled() and job.exception() is not None}

    def wait(self) -> list[str]:
        """Block until every figure is drawn; the ones that failed, as 'path: error'."""
        self._draw_rest_here()
        for job in self._jobs.values():  # the worker draws in order: a path's latest job done, all are
            try:
                job.result()
            except Exception:  # noqa: BLE001 - reported by failed(), the rest still drawn
                pass
        return [f"{p}: {msg}" for p, msg in self.failed().items()]

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def current() -> FigureQueue | None:
    return _current


@contextmanager
def in_background() -> Iterator[FigureQueue]:
    """Figures saved inside this block are drawn by a worker; ``wait()`` before reading them."""
    global _current
    previous, _current = _current, FigureQueue()
    queue = _current
    try:
        yield queue
    finally:
        _current = previous
        queue.close()


def _run_job(send, fn, args) -> None:
    _lower_priority()
    try:
        out = (True, fn(*args))
    except BaseException as exc:  # noqa: BLE001 - handed to the caller, which raises it
        out = (False, f"{type(exc).__name__}: {exc}")
    try:
        send.send(out)
    except Exception as exc:  # noqa: BLE001 - a result that cannot be pickled, said as such
        send.send((False, f"its result could not be sent back: {type(exc).__name__}: {exc}"))
    send.close()


class Job:
    """One function run in its own worker process from now on; ``result()`` waits for it and
    raises what it raised (as RuntimeError with its type and message); ``close()`` ends it."""

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        self._recv, send = _SPAWN.Pipe(duplex=False)
        self._proc = _SPAWN.Process(target=_run_job, args=(send, fn, args), daemon=True)
        with sigint_ignored():
            self._proc.start()
        send.close()  # the worker holds the only sending end: its death reads as EOF
    def result(self) -> Any:
        try:
            ok, value = self._recv.recv()
        except EOFError:
            self._proc.join()
            raise RuntimeError(f"the worker process ended without a result (exit code {self._proc.exitcode})") \
                from None
        if not ok:
            raise RuntimeError(f"in the worker process: {value}")
        return value

    def close(self) -> None:
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join()
        self._recv.close()
