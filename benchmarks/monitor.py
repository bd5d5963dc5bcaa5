"""A fleet monitored: every log in a folder diagnosed against its robot's baseline on an
executor (benchmarks/executors.py: a process pool, or dask with ``--scheduler``), each
log's result cached by the hash of the log and its baseline, so a rerun does only new logs,
and one report: per robot, each effect named over time with its std and the date it first
left its noise band, and the logs that could not be used with their reasons.

A robot's baseline is an estimate.json (``deltabench estimate`` on a clean run) whose
``robot_id`` its data's sidecars gave. An effect "leaves its noise band" on the first log
whose diagnosis names it: the search's own test (HAC Wald below the family-wise level and a
decisive BIC), against the baseline, on that log alone.
"""

from __future__ import annotations

import json
import time
from contextlib import closing
from pathlib import Path

from deltabench.engines.model.effects import EFFECTS
from deltabench.estimation.fleet import ROBOT_ID, diagnose_log, failed_log, file_hash
from deltabench.estimation.measurement import MeasurementError, read_sidecar
from deltabench.files import atomic_write_json
from deltabench.formats import format_id, kind

from .executors import SerialExecutor, TaskCache, task_key

LOG_FORMAT = format_id("fleet_log")  # in every task, so in its cache key


class FleetError(ValueError):
    """A fleet that cannot be run at all (no baseline, no logs): one line."""


def baselines_in(folder) -> tuple[dict, list, dict]:
    """robot id -> its baseline estimate.json; the estimates that name no robot; and the
    robots with more than one baseline (their logs are not diagnosed: which one is meant?)."""
    found: dict[str, list] = {}
    unnamed = []
    for p in sorted(Path(folder).rglob("*.json")):
        try:
            rec = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if kind(rec) != "estimate":
            continue
        rid = rec.get(ROBOT_ID)
        if rid is None:
            unnamed.append({"baseline": str(p), "reason": f"{p}: no field 'robot_id' (its data's sidecars name no "
                                                          "robot): it cannot be matched to a robot's logs"})
        else:
            found.setdefault(rid, []).append(str(p))
    twice = {r: ps for r, ps in found.items() if len(ps) > 1}
    return {r: ps[0] for r, ps in found.items() if r not in twice}, unnamed, twice


def _skipped(csv: Path, skip) -> bool:
    full = csv.resolve()
    return any(full.is_relative_to(s) for s in skip)


def _match(csv: Path, baselines: dict, twice: dict):
    """(robot id, None) for a log whose robot has one baseline, else (robot id or None, why not)."""
    try:
        meta = read_sidecar(csv)
    except MeasurementError as exc:
        return None, str(exc)
    rid = meta.get(ROBOT_ID)
    if rid is None:
        return None, f"{csv.with_suffix('.json')}: no field 'robot_id': the log cannot be matched to a robot"
    if rid in twice:
        return rid, f"robot {rid!r} has {len(twice[rid])} baselines ({', '.join(twice[rid])}): keep one"
    if rid not in baselines:
        return rid, f"no baseline for robot {rid!r} (an estimate.json whose field 'robot_id' names it)"
    return rid, None


READING = {"angle_unit": "rad", "torque_unit": "Nm", "columns": {}, "force": False}  # the contract's own


def tasks_of(logs_folder, baselines: dict, candidates=tuple(EFFECTS), skip=(), twice=None,
             reading: dict | None = None) -> tuple[list, list]:
    """One task per log whose robot has a baseline, and the logs that cannot be matched, with
    why. ``skip``: folders not to search (the output folder, the baselines' unless the logs
    are in it); ``reading``: how to read the logs (READING's keys: units, renamed columns, and
    whether to go on past a failed plausibility check).

    A task's key hashes what its result depends on: the log's place under the folder (not
    the folder's: a moved fleet keeps its cache), its CSV's and sidecar's bytes, its
    baseline's bytes, the effects searched for, the reading and this release."""
    from deltabench import __version__

    logs_folder = Path(logs_folder)
    skip = [Path(s).resolve() for s in skip]
    reading = {**READING, **(reading or {})}
    tasks: list = []
    bad: list = []
    hashes: dict[str, str] = {}
    seen: dict[str, str] = {}  # a log's bytes -> its first path
    for csv in sorted(logs_folder.rglob("*.csv")):
        if _skipped(csv, skip):
            continue
        rid, why = _match(csv, baselines, twice or {})
        if why is None:
            try:
                base = baselines[rid]
                hashes.setdefault(base, file_hash(base))
                mine = file_hash(csv, csv.with_suffix(".json"))
                ident = {"format": LOG_FORMAT, "release": __version__, "log": csv.relative_to(logs_folder).as_posix(),
                         "log_sha256": mine, "robot_id": rid,
                         "baseline_sha256": hashes[base], "candidates": list(candidates), "reading": reading}
            except OSError as exc:
                why = f"{exc.filename or csv}: cannot read: {exc.strerror or exc}"
            else:
                if mine in seen:  # a backup copy would count one day's change twice
                    why = f"{csv}: the same bytes (CSV and sidecar) as {seen[mine]}: a copy, diagnosed once"
                seen.setdefault(mine, str(csv))
            if why is None:
                tasks.append({"log": str(csv), "robot_id": rid, "baseline": base, "candidates": list(candidates),
                              "reading": reading, "key": task_key(ident)})
        if why is not None:
            bad.append({"log": str(csv), "robot_id": rid, "bad": why})
    return tasks, bad


def run_logs(tasks, out, executor=None, progress=None) -> tuple[list, set]:
    """Every task's result, from the cache or run now (each cached as it arrives: a run that
    stops keeps what it finished), and the keys of those run now."""
    results, new = {}, set()
    cache = TaskCache(Path(out) / "cache", "fleet_log", key=lambda t: t["key"])
    with closing(cache.run(tasks, diagnose_log, executor or SerialExecutor(), keep=lambda r: "failed" not in r,
                           on_error=failed_log)) as stream:
        for t, r, fresh in stream:
            results[t["key"]] = r
            if fresh:
                new.add(t["key"])
                if progress is not None:
                    progress(len(results) / max(len(tasks), 1))
    return [results[t["key"]] for t in tasks], new


def _series(logs) -> dict:
    """effect id -> parameter -> [{date, value, std, named}] over the robot's logs."""
    out: dict = {}
    for r in logs:
        named = {e["id"] for e in r["effects"]}
        for eid, pars in r["library"].items():
            for n, v in pars.items():
                out.setdefault(eid, {}).setdefault(n, []).append(
                    {"date": r["date"], "value": v["value"], "std": v["std"], "unit": v["unit"], "named": eid in named})
    return out


def _changes(logs) -> list:
    """Each effect named on the robot: the first log that named it, its size there and on
    the latest log, and on how many of the logs since it was named."""
    out = []
    for eid in dict.fromkeys(e["id"] for r in logs for e in r["effects"]):
        hits = [(k, e) for k, r in enumerate(logs) for e in r["effects"] if e["id"] == eid]
        k0, first = hits[0]
        _, last = hits[-1]
        out.append({"effect": eid, "joints": first["joints"], "first_date": logs[k0]["date"],
                    "first_log": logs[k0]["log"], "named_on": len(hits), "logs_since": len(logs) - k0,
                    "sustained": len(hits) == len(logs) - k0,
                    "first": _sizes(first), "latest": _sizes(last)})
    return out


def _sizes(effect: dict) -> dict:
    """Each parameter of a named effect: value, the log's std, the std with the baseline's
    uncertainty (where the baseline gave its covariance) and unit."""
    wb = effect.get("std_with_baseline") or {}
    return {n: {"value": effect["parameters"][n], "std": effect["std"][n], "unit": effect["units"][n],
                **({"std_with_baseline": wb[n]} if n in wb else {})} for n in effect["parameters"]}


def summarise(results, baselines: dict, new: set) -> dict:
    """Per robot: its logs in date order, the changes named, the series of every candidate
    (``new``: the keys of the logs run now)."""
    robots = {}
    for rid in sorted(baselines):
        logs = sorted((r for r in results if r["robot_id"] == rid and "date" in r), key=lambda r: r["date"])
        robots[rid] = {"baseline": baselines[rid],
                       "logs": [{"log": r["log"], "date": r["date"], "status": r["status"], "new": r["key"] in new,
                                 "named": [e["id"] for e in r["effects"]], "gap_before": r["gap"]["before"],
                                 "gap_after": r["gap"]["after"],
                                 "absolute_floor": r["gap"]["absolute_floor"]} for r in logs],
                       "changes": _changes(logs), "series": _series(logs)}
    return robots


def monitor(logs_folder, baselines_folder, out, executor=None, candidates=tuple(EFFECTS), progress=None,
            reading: dict | None = None) -> dict:
    """Run the fleet and write fleet.json (its figures are the caller's: reports/fleet_plots)."""
    t0 = time.perf_counter()
    baselines, unnamed, twice = baselines_in(baselines_folder)
    if not baselines and not twice:
        raise FleetError(f"{baselines_folder}: no estimate.json with a field 'robot_id' (deltabench estimate on a log "
                         "whose sidecar names its robot_id)")
    logs_in_baselines = Path(logs_folder).resolve().is_relative_to(Path(baselines_folder).resolve())
    skip = (out,) if logs_in_baselines else (out, baselines_folder)
    tasks, bad = tasks_of(logs_folder, baselines, candidates, skip, twice, reading)
    if not tasks and not bad:
        raise FleetError(f"{logs_folder}: no measurement CSV files (outside {out}"
                         + ("" if logs_in_baselines else f" and {baselines_folder}") + ")")
    results, new = run_logs(tasks, out, executor, progress)
    unusable = bad + [r for r in results if "bad" in r]
    failed = [r for r in results if "failed" in r]
    peaks = [r["worker_peak_bytes"] for r in results if "worker_peak_bytes" in r and r["key"] in new]
    record = {"logs": len(tasks) + len(bad), "diagnosed": sum("date" in r for r in results),
              "from_cache": len(tasks) - len(new), "run_now": len(new),
              "executor": getattr(executor, "name", "serial"), "wall_s": time.perf_counter() - t0,
              "worker_peak_bytes": max(peaks) if peaks else None, "candidates": list(candidates),
              "robots": summarise(results, baselines, new),
              "bad_logs": [{"log": r["log"], "robot_id": r["robot_id"], "reason": r["bad"]} for r in unusable],
              "failed_logs": [{"log": r["log"], "robot_id": r["robot_id"], "error": r["failed"]} for r in failed],
              "unmatched_baselines": unnamed}
    atomic_write_json(Path(out) / "fleet.json", record, "fleet")
    return record
