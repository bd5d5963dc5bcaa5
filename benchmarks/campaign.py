"""Campaigns: Monte Carlo and sweep studies (seeds x engines x methods x hidden effects)
mapped over a pluggable executor (benchmarks/executors.py, a process pool by default), every
task's result cached so an interrupted campaign resumes where it stopped. The cache is one
JSON file per task under ``out/cache``, named by the hash of the task's canonical JSON and
written atomically; a task found there is not run again.
"""

from __future__ import annotations

import itertools
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from deltabench import interrupt
from deltabench.engines.registry import estimation_engine
from deltabench.files import atomic_write_json
from deltabench.formats import format_id

from .executors import (
    SCHEDULER_TIMEOUT_S,
    DaskExecutor,
    ProcessExecutor,
    SerialExecutor,
    TaskCache,
    make_executor,
    task_key,
)

__all__ = ["SCHEDULER_TIMEOUT_S", "DaskExecutor", "ProcessExecutor", "SerialExecutor", "make_executor", "task_key",
           "run_task", "run_campaign", "tasks_of", "summarise", "plot", "Interrupted"]

TASK_FORMAT = format_id("campaign_task")  # in every task, so in its cache key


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


def run_campaign(tasks, out, executor=None, progress=None, stop_after: int | None = None) -> dict:
    """Run the tasks not yet in the cache; returns every task's result in task order.
    ``stop_after`` simulates an interruption after that many newly finished tasks."""
    out = Path(out)
    ex = executor or ProcessExecutor()
    results, failed = {}, []
    n_cached = done = 0
    t0 = time.perf_counter()
    stream = TaskCache(out / "cache", "campaign_task").run(tasks, run_task_safe, ex, keep=lambda r: "error" not in r)
    try:
        for t, r, fresh in stream:
            results[task_key(t)] = r
            if not fresh:
                n_cached += 1
                continue
            if "error" in r:
                failed.append(r)
            done += 1
            if progress is not None:
                progress((n_cached + done) / max(len(tasks), 1))
            if stop_after is not None and done >= stop_after:
                raise Interrupted(f"stopped after {done} new tasks (simulated interruption)")
    finally:
        stream.close()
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
