"""Compile engines' kernels ahead of their first run, in parallel processes.

numba compiles a kernel on its first call and, with ``cache=True``, keeps the machine code in
the kernel's ``__pycache__``; a later process loads it instead of compiling. The engines'
kernel groups are independent (the fast path's, the reference DAE's), so ``precompile``
warms each engine in a process of its own: the groups compile side by side on the on-disk
cache they share, and the caller's own warm-up then only loads from it.

Each group is an engine name; its worker builds the engine and runs registry.warm on it
(restricted to ``uses`` where the engine's warm_up takes them). Before the workers start,
this process imports every engine module named: the import refreshes the kernel groups'
source stamps (model.compiled_cache), so no worker clears a cache another is writing.
"""

from __future__ import annotations

import multiprocessing
import time

from deltabench.interrupt import sigint_ignored

from . import registry


def compiles(names) -> list[str]:
    """Of ``names``, the installed engines whose kernels compile on first use (trait
    ``compiles``): the ones worth a precompile."""
    return [n for n in registry.installed(list(names)) if registry.trait(n, "compiles")]


def cold(names) -> list[str]:
    """Of ``names``, the engines worth a precompile whose kernel cache is not warm yet
    (model.compiled_cache.is_warm): on a warm cache the workers would only load it again."""
    from .model.compiled_cache import is_warm

    out = []
    for n in compiles(names):
        cache = registry.trait(n, "kernel_cache")
        if cache is None or not is_warm(*cache):
            out.append(n)
    return out


def warm_engine(name: str, uses=None) -> float:
    """Build engine ``name`` and run its warm-up (registry.warm), in this process; returns
    the seconds it took. The unit of work of precompile's workers."""
    t0 = time.perf_counter()
    registry.warm(registry.create(name), uses=uses)
    return time.perf_counter() - t0


def one_thread_per_worker():
    """Pool initializer of the campaign's, precompile's and the test workers' processes: the
    workers already use every core; numba's thread pool and BLAS in each would oversubscribe
    them (a diagnosis task ran several times slower on 2 workers with a thread per core each:
    docs/performance.md)."""
    import numba
    from threadpoolctl import threadpool_limits

    numba.set_num_threads(1)
    threadpool_limits(1)


def precompile(names, workers: int = 2, uses=None) -> dict[str, float]:
    """Compile (or load) the kernels of engines ``names`` in up to ``workers`` spawned
    processes, one engine each, before this process uses them; returns each engine's warm-up
    seconds in its worker. ``uses`` restricts the warm-ups to those paths (engine.Warmable).
    An engine that fails to build or warm here is left to the caller's own warm-up, which
    reports the failure where it happens: precompiling is only an optimisation."""
    names = list(dict.fromkeys(names))
    if not names:
        return {}
    for n in names:  # the source stamps, refreshed once here (see the module's docstring)
        registry.engine_class(n)
    if workers <= 1 or len(names) == 1:
        return {n: _try(warm_engine, n, uses) for n in names}
    # spawned, not forked: a parent that has run numba's parallel kernels must not fork
    ctx = multiprocessing.get_context("spawn")
    # the workers start with Ctrl-C ignored (the caller reports it); leaving the block, also on
    # Ctrl-C, terminates them: a compile is only an optimisation, not worth waiting for
    with sigint_ignored():
        pool = ctx.Pool(min(workers, len(names)), initializer=one_thread_per_worker)
    with pool:
        jobs = {n: pool.apply_async(warm_engine, (n, uses)) for n in names}
        return {n: _result(j) for n, j in jobs.items()}


def _try(fn, *args) -> float:
    try:
        return fn(*args)
    except Exception:  # noqa: BLE001 - the caller's warm-up meets and reports it
        return float("nan")


def _result(job) -> float:
    try:
        return job.get()
    except Exception:  # noqa: BLE001 - as in _try
        return float("nan")
