"""Work handed to a worker process while the main job computes on: figures, and any
picklable job (the main job's CAD regeneration).

Drawing a figure to PNG (text layout, rasterising, compressing) is two thirds of its cost and
needs nothing from the caller once the figure is built, so inside :func:`in_background` every
:func:`deltabench.reports.plots.save` pickles the built figure and a spawned worker draws it;
the caller gets the path at once. On 2 cores this takes ~10 s of the quick main job's 44 s off
its critical path (measured: 38 figures, 0.13 s to build and 0.25 s to draw each).

Workers are spawned (a parent that ran numba's parallel kernels must not fork) and ignore
Ctrl-C: an interrupted run still gets the figures of the stages it finished, and the
interruption is reported once, by the main process.
"""

from __future__ import annotations

import multiprocessing
import pickle
import signal
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable

_current: FigureQueue | None = None
_SPAWN = multiprocessing.get_context("spawn")


def _quiet_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process reports an interruption


def _draw(blob: bytes, path: str, kw: dict) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from deltabench.engines.model.files import atomic_savefig

    fig = pickle.loads(blob)
    try:
        atomic_savefig(fig, path, **kw)
    finally:
        plt.close(fig)
    return path


class FigureQueue:
    """Figures drawn, in order, by one worker process (a worker that dies fails the figures
    it still had, with the pool's error, instead of leaving them waited for)."""

    def __init__(self) -> None:
        self._pool = ProcessPoolExecutor(1, mp_context=_SPAWN, initializer=_quiet_worker)
        self._jobs: dict[Path, Future] = {}

    def submit(self, fig, path, **kw) -> Path:
        path = Path(path)
        self._jobs[path] = self._pool.submit(_draw, pickle.dumps(fig), str(path), kw)
        return path

    def pending(self) -> set[Path]:
        return {p for p, job in self._jobs.items() if not job.done()}

    def wait(self) -> list[str]:
        """Block until every figure is drawn; the ones that failed, as 'path: error'."""
        failures = []
        for path, job in self._jobs.items():
            try:
                job.result()
            except Exception as exc:  # noqa: BLE001 - reported with its figure, the rest still drawn
                failures.append(f"{path}: {type(exc).__name__}: {exc}")
        return failures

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
    _quiet_worker()
    try:
        out = (True, fn(*args))
    except BaseException as exc:  # noqa: BLE001 - handed to the caller, which raises it
        out = (False, f"{type(exc).__name__}: {exc}")
    send.send(out)
    send.close()


class Job:
    """One function run in its own worker process from now on; ``result()`` waits for it and
    raises what it raised (as RuntimeError with its type and message); ``close()`` ends it."""

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        self._recv, send = _SPAWN.Pipe(duplex=False)
        self._proc = _SPAWN.Process(target=_run_job, args=(send, fn, args), daemon=True)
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
