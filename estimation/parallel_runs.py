"""Kinematically driven engine runs of several descriptions along one prepared motion, on
local worker processes: the regressor-free IDIM design (base_model.design_from_runs) is a
set of independent runs that differ only in the bodies, so it parallelises without changing
a number (each worker builds the engine once, with the same settings, and runs each
description as the serial path does; the results are bitwise the serial path's).

Workers are spawned, not forked: a forked engine (pybullet's physics client, Exudyn's
system, numba's threads) is not safe to share, and a spawned worker starts from the
compiled kernels' cache."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed

_ENGINE = None  # the worker's engine, built once by _build


def local_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _build(engine: str, settings: dict, description) -> None:
    global _ENGINE
    os.environ.setdefault("MPLBACKEND", "Agg")
    from deltabench.engines.registry import create

    _ENGINE = create(engine, description, **settings)


def _torques(description, prep):
    from .prepared import engine_torques

    assert _ENGINE is not None, "worker used before its engine was built"
    _ENGINE.set_description(description)
    return engine_torques(_ENGINE, prep)


def engine_runs(engine: str, settings: dict, prior, prep, descriptions, workers: int, progress=None) -> list:
    """The drive torques (S, 3) of each description along ``prep`` (prepared.Prepared), in
    their order, on ``workers`` processes. ``progress(fraction)`` as runs finish."""
    ctx = multiprocessing.get_context("spawn")
    out: list = [None] * len(descriptions)
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_build,
                             initargs=(engine, dict(settings), prior)) as pool:
        futures = {pool.submit(_torques, d, prep): k for k, d in enumerate(descriptions)}
        try:
            done = 0
            for fut in as_completed(futures):
                out[futures[fut]] = fut.result()
                done += 1
                if progress is not None:
                    progress(done / len(descriptions))
        except BaseException:  # an interrupt or a failed run: no worker goes on with the rest
            for f in futures:
                f.cancel()
            raise
    return out

