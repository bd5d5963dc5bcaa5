"""Campaigns: Monte Carlo and sweep studies (seeds x engines x methods x hidden effects)
mapped over a pluggable executor, every task's result cached so an interrupted campaign
resumes where it stopped.

Executors (``map(fn, tasks)`` yields (task, result) as tasks finish):
    serial    in this process
    process   a local process pool (concurrent.futures), the default
    dask      dask.distributed: a scheduler address, or an in-process LocalCluster
The cache is one JSON file per task under ``out/cache``, named by the hash of the task's
canonical JSON and written atomically; a task found there is not run again.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from deltabench import interrupt
from deltabench.engines.compile import one_thread_per_worker
from deltabench.engines.registry import estimation_engine
from deltabench.files import atomic_write_json
from deltabench.formats import check_format, format_id

TASK_FORMAT = format_id("campaign_task")  # in every task, so in its cache key


SCHEDULER_TIMEOUT_S = 10.0  # an unreachable dask scheduler is reported after this long


def task_key(task: dict) -> str:
    return hashlib.sha256(json.dumps(task, sort_keys=True).encode()).hexdigest()[:20]


BASELINE_SEED_OFFSET = 10_000  # seed of a diagnosis task's clean baseline run


def run_task(task: dict) -> dict:
    """One virtual experiment and its estimation or diagnosis; plain data in and out (so
    any executor can ship it)."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    from deltabench.engines.model.description import ParameterView, RobotDescription
    from deltabench.estimation.diagnosis import Diagnosis
    from deltabench.estimation.estimate import EstimationError
    from deltabench.estimation.virtual import MASSES, hidden_effect_experiment
    from deltabench.estimation.workflow import make_estimator

    t0 = time.perf_counter()
    nominal = RobotDescription.from_dict(task["robot"], "campaign task: robot") if "robot" in task \
        else RobotDescription.paper()
    effects = [e for e in task["effects"] if e != "none"]
    exp = hidden_effect_experiment(effects, engine=task["data_engine"], duration=task["duration"], seed=task["seed"],
                                   masses_differ=True, nominal=nominal)
    meas, truth = exp.run()
    meas.path = f"seed{task['seed']}"
    out: dict[str, Any] = {"task": task, "key": task_key(task)}
    if task["method"] == "diagnose":
        # the workflow a user runs: a baseline estimated on a clean run of the same robot
        # (another seed), then the run with the hidden effects diagnosed against it
        clean = hidden_effect_experiment([], engine=task["data_engine"], duration=task["duration"],
                                         seed=task["seed"] + BASELINE_SEED_OFFSET, masses_differ=True, nominal=nominal)
        cmeas, _ = clean.run()
        cmeas.path = f"seed{task['seed'] + BASELINE_SEED_OFFSET} (clean baseline)"
        baseline = make_estimator("idim", None, task["engine"], nominal).fit([cmeas]).model()
        r = Diagnosis(description=baseline, rigid="held",
                      nominal={"kind": "baseline", "source": cmeas.path}).fit([meas])
        out["found"] = [e["id"] for e in r.effects]
        out["parameters"] = {e["id"]: e["parameters"] for e in r.effects}
        out["gap"] = r.gap
    else:
        masses = nominal.own(MASSES)  # no m_rod for a robot without rods
        names = [n for n in masses if n != "m_platform"] if effects else list(masses)
        est = make_estimator(task["method"], names, task["engine"], nominal)
        try:
            e = est.fit([meas])
            out["converged"] = True
        except EstimationError as exc:
            e, out["converged"] = exc.partial, False
        truth_v = ParameterView(names).get(exp.truth)
        out["values"] = dict(zip(names, e.values.tolist()))
        out["std"] = dict(zip(names, e.std))
        out["truth"] = dict(zip(names, truth_v.tolist()))
        out["inside_95"] = {n: (s is not None and abs(v - t) <= 1.96 * s)
                            for n, v, s, t in zip(names, e.values, e.std, truth_v)}
    out["wall_s"] = time.perf_counter() - t0
    return out


def run_task_safe(task: dict) -> dict:
    """run_task, with a failure recorded as the task's result (the campaign goes on; a failed
    task is not cached, so a rerun tries it again)."""
    try:
        return run_task(task)
    except Exception as exc:  # noqa: BLE001 - one task's failure is that task's result
        interrupt.reraise_if_requested(exc)
        return {"task": task, "key": task_key(task), "error": f"{type(exc).__name__}: {exc}"}


class SerialExecutor:
    name = "serial"

    def map(self, fn, tasks):
        for t in tasks:
            yield t, fn(t)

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

    def map(self, fn, tasks):
        futs = {self.pool.submit(fn, t): t for t in tasks}
        try:
            for f in as_completed(futs):
                yield futs[f], f.result()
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

    def map(self, fn, tasks):
        from dask.distributed import as_completed as dask_completed

        futs = {}
        for t in tasks:
            f = self.client.submit(fn, t, key=f"deltabench-{task_key(t)}", pure=False)
            futs[f.key] = (f, t)
        try:
            for f in dask_completed([v[0] for v in futs.values()]):
                yield futs[f.key][1], f.result()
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


def tasks_of(seeds, engines=None, methods=("idim",), effects=("none",), duration=4.0,
             data_engine=None, robot=None) -> list[dict]:
    """The tasks of a campaign; ``engines`` and ``data_engine`` default to the estimators'
    engine (registry.estimation_engine). ``robot``: a description of another robot than the
    built-in D3S-800 (part of each task, so of its cache key)."""
    engines = engines or (estimation_engine(),)
    data_engine = data_engine or estimation_engine()
    extra = {} if robot is None else {"robot": robot.to_dict()}
    return [{"format": TASK_FORMAT, "seed": int(s), "engine": e, "method": m, "effects": [x] if x != "none" else [],
             "duration": float(duration), "data_engine": data_engine, **extra}
            for s, e, m, x in itertools.product(seeds, engines, methods, effects)]


class Interrupted(RuntimeError):
    pass


def _cached(path: Path) -> dict | None:
    """A task's cached result, or None when there is none this release can read (another
    format version, a torn file from a disk that lied about fsync): the task is run again."""
    try:
        rec = json.loads(path.read_text())
        check_format(rec, "campaign_task", str(path))
    except (OSError, ValueError):
        return None
    return {k: v for k, v in rec.items() if k != "format"}


def run_campaign(tasks, out, executor=None, progress=None, stop_after: int | None = None) -> dict:
    """Run the tasks not yet in the cache; returns every task's result in task order.
    ``stop_after`` simulates an interruption after that many newly finished tasks."""
    out = Path(out)
    cache = out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    results, todo = {}, []
    for t in tasks:
        cached = _cached(cache / f"{task_key(t)}.json")
        if cached is not None:
            results[task_key(t)] = cached
        else:
            todo.append(t)
    n_cached = len(results)
    ex = executor or ProcessExecutor()
    done = 0
    t0 = time.perf_counter()
    results_of = ex.map(run_task_safe, todo)
    failed = []
    try:
        for t, r in results_of:
            if "error" in r:
                failed.append(r)
            else:
                atomic_write_json(cache / f"{task_key(t)}.json", r, "campaign_task")
            results[task_key(t)] = r
            done += 1
            if progress is not None:
                progress((n_cached + done) / max(len(tasks), 1))
            if stop_after is not None and done >= stop_after:
                raise Interrupted(f"stopped after {done} new tasks (simulated interruption)")
    finally:
        results_of.close()
        if executor is None:
            ex.close()
    ordered = [results[task_key(t)] for t in tasks]
    summary = summarise([r for r in ordered if "error" not in r])
    record = {"executor": ex.name, "tasks": len(tasks), "from_cache": n_cached,
              "run_now": done, "failed": [{"key": r["key"], "task": r["task"], "error": r["error"]} for r in failed],
              "wall_s": time.perf_counter() - t0, "summary": summary, "results": ordered}
    atomic_write_json(out / "campaign.json", record, "campaign")
    return record


def _mean_or_none(values) -> float | None:
    """The mean of the stds a fit reported; None when one of them reported none (a mean with a
    hole is no mean, and NaN is not JSON)."""
    return None if any(v is None for v in values) else float(np.mean(values))


def summarise(results) -> dict:
    """Per (engine, method, effects): coverage of the 95 % intervals, bias and spread of the
    estimates, or how often the hidden effect was named."""
    groups: dict[tuple, list] = {}
    for r in results:
        t = r["task"]
        groups.setdefault((t["engine"], t["method"], ",".join(t["effects"]) or "none"), []).append(r)
    out: dict[str, Any] = {}
    for (eng, meth, eff), rs in groups.items():
        key = f"{meth} on {eng}, hidden {eff}"
        if meth == "diagnose":
            want = set(rs[0]["task"]["effects"])
            out[key] = {"runs": len(rs), "named_exactly": sum(set(r["found"]) == want for r in rs),
                        "false_alarms": sum(len(set(r["found"]) - want) for r in rs)}
        else:
            names = list(rs[0]["values"])
            out[key] = {"runs": len(rs), "inside_95": {n: int(sum(r["inside_95"][n] for r in rs)) for n in names},
                        "mean_error": {n: float(np.mean([r["values"][n] - r["truth"][n] for r in rs])) for n in names},
                        "std_of_estimates": {n: float(np.std([r["values"][n] for r in rs])) for n in names},
                        "mean_reported_std": {n: _mean_or_none([r["std"][n] for r in rs]) for n in names}}
    return out


def plot(record, out):
    from deltabench.reports.plots import plt, save

    fig, ax = plt.subplots(figsize=(7, 3.6))
    k = 0
    for key, s in record["summary"].items():
        if "inside_95" not in s:
            continue
        names = list(s["inside_95"])
        ax.bar(np.arange(len(names)) + 0.25 * k, [s["inside_95"][n] / s["runs"] for n in names], width=0.25, label=key)
        ax.set_xticks(np.arange(len(names)), names)
        k += 1
    ax.axhline(0.95, color="k", ls="--", lw=1, label="nominal 95 %")
    ax.set(ylim=(0, 1.05), ylabel="fraction of runs inside the 95 % interval", title="calibration of the intervals")
    ax.legend(fontsize=7)
    return save(fig, out, "campaign_coverage.png")
