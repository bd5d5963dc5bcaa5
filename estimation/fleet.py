"""One log of a fleet: which robot logged it, when, and its diagnosis against that robot's
baseline -- plain data in and out, so any executor (a process pool, a dask worker) runs it.

A robot is named by its sidecar's ``robot_id`` (deltabench's addition to the measurement
contract); a log's date is its sidecar's ``start_time`` (ISO 8601) or, without one, its first
Unix-epoch stamp. The diagnosis holds the baseline's rigid-body parameters (what changed on
the robot is named as an effect with its size: a payload, a friction) and records every
candidate's size with the whole library free, so the logs of one robot compare quantity by
quantity whether or not a log named the effect.
"""

from __future__ import annotations

import hashlib
import time
from datetime import datetime, timezone
from decimal import Decimal, InvalidOperation
from pathlib import Path

from deltabench import interrupt
from deltabench.resources import peak_memory_bytes

ROBOT_ID = "robot_id"  # the sidecar's field naming the robot of a fleet
START_TIME = "start_time"  # the sidecar's field dating a log
# a first stamp in this range (2001 to 2096) is a Unix-epoch time in seconds; below it a log's
# own clock (a controller's uptime), above it milliseconds or nanoseconds
EPOCH_RANGE_S = (1e9, 4e9)
HASH_CHUNK = 1 << 20  # bytes read at a time when hashing a log


class FleetLogError(ValueError):
    """A log the fleet cannot use (no robot id, no date, refused data): names the file and why."""


def file_hash(path, *more) -> str:
    """SHA-256 of the files' bytes (those of ``more`` that exist after ``path``): a log's
    identity in the cache, its sidecar's with it (a rewritten log or sidecar runs again)."""
    h = hashlib.sha256()
    for p in (path, *more):
        if p != path and not Path(p).exists():
            continue
        h.update(str(Path(p).suffix).encode())
        with open(p, "rb") as f:
            while block := f.read(HASH_CHUNK):
                h.update(block)
    return h.hexdigest()


def robot_id_of(measurements) -> str | None:
    """The robot the files were logged on, from their sidecars; None when none says; refused
    when they name different robots (one estimate, one robot)."""
    ids = {m.path: m.meta.get(ROBOT_ID) for m in measurements if m.meta.get(ROBOT_ID) is not None}
    if len(set(ids.values())) > 1:
        raise FleetLogError("the files come from different robots (field 'robot_id': "
                            + ", ".join(f"{v!r} in {Path(k).with_suffix('.json')}" for k, v in ids.items()) + ")")
    return next(iter(ids.values()), None)


def start_of(meta: dict, t0: str, side: str, csv: str) -> datetime:
    """When the log began (UTC): the sidecar's start_time, else an epoch first stamp."""
    text = meta.get(START_TIME)
    if text is not None:
        try:
            d = datetime.fromisoformat(str(text))
        except ValueError:
            raise FleetLogError(f"{side}: field 'start_time': {text!r} is not an ISO 8601 time "
                                "(e.g. 2026-03-09T08:00:00Z)") from None
        if d.tzinfo is None:  # a plant's local time without its zone would shift logs near midnight
            raise FleetLogError(f"{side}: field 'start_time': {text!r} has no time zone (add Z for UTC, or "
                                "+01:00 ...)")
        return d.astimezone(timezone.utc)
    try:
        first = Decimal(t0)
    except InvalidOperation:
        first = Decimal(0)
    lo, hi = EPOCH_RANGE_S
    if lo <= first <= hi:
        return datetime.fromtimestamp(float(first), timezone.utc)
    why = (f"its first stamp {t0} s is past 2096 (milliseconds or nanoseconds? the column t is in seconds)"
           if first > hi else "the time column t is not stamped in Unix-epoch seconds")
    raise FleetLogError(f"{csv}: column 't': no date: {why}, and {side} has no field 'start_time' (ISO 8601)")


def _effect_rows(effects) -> list[dict]:
    return [{k: e[k] for k in ("id", "joints", "parameters", "std", "std_with_baseline", "units") if k in e}
            for e in effects]


def diagnose_log(task: dict) -> dict:
    """The log of ``task`` diagnosed against its robot's baseline: its date, the effects named,
    every candidate's size, the gap. A log the fleet cannot use (refused data, no date) comes
    back with ``bad``, its reason (the rest of the fleet goes on); any other failure raises."""
    from deltabench.reports.estimation_report import data_warnings

    from .diagnosis import Diagnosis
    from .estimate import base_covariance_from_json, model_from_json
    from .measurement import MeasurementError, load
    from .plausibility import require
    from .workflow import read_estimate

    t_start = time.perf_counter()
    head = {"log": task["log"], "robot_id": task["robot_id"], "key": task["key"]}
    baseline = read_estimate(task["baseline"])
    desc = model_from_json(baseline, task["baseline"])
    try:
        reading = task["reading"]
        meas = load(task["log"], **{k: reading[k] for k in ("angle_unit", "torque_unit", "columns")})
        side = str(Path(task["log"]).with_suffix(".json"))
        if meas.meta.get(ROBOT_ID) != task["robot_id"]:
            raise FleetLogError(f"{side}: field 'robot_id': {meas.meta.get(ROBOT_ID)!r}, not the robot it was "
                                f"matched to ({task['robot_id']!r}): the log changed while the fleet ran")
        date = start_of(meas.meta, meas.t0, side, task["log"])
        warnings = require([meas], desc, "diagnose", force=reading["force"])
    except (FleetLogError, MeasurementError) as exc:
        return {**head, "bad": str(exc), "wall_s": time.perf_counter() - t_start}
    res = Diagnosis(description=desc, rigid="held", candidates=tuple(task["candidates"]),
                    nominal={"kind": "baseline", "source": task["baseline"]},
                    baseline_cov=base_covariance_from_json(baseline)).fit([meas])
    return {**head, "date": date.isoformat(), "duration_s": float(meas.t[-1] - meas.t[0]), "samples": meas.n,
            "status": res.status, "effects": _effect_rows(res.effects), "library": res.library or {},
            "gap": {k: res.gap[k] for k in ("before", "after", "noise_floor", "absolute_floor")},
            "warnings": data_warnings(warnings),
            "wall_s": time.perf_counter() - t_start, "worker_peak_bytes": peak_memory_bytes()}


def failed_log(task: dict, exc: BaseException) -> dict:
    """A log whose diagnosis failed for another reason than its data (a lost worker, a broken
    baseline, a bug): recorded, not cached, so a rerun tries it again."""
    interrupt.reraise_if_requested(exc)
    return {"log": task["log"], "robot_id": task["robot_id"], "key": task["key"],
            "failed": f"{type(exc).__name__}: {exc}"}
