"""The main job's first and last sections: the summary (a headline per stage, read from its
results) and the timing of every timed step (read from the results, nothing pasted)."""

from __future__ import annotations

from deltabench.engines.registry import exact_engine
from deltabench.reports.report import Section, Table


def pct(x) -> str:
    """A relative difference as the headlines print it."""
    return f"{100 * x:.3g} %"


def timing_section(results) -> Section:
    """Wall time of every timed step of this run (nothing pasted: read from the results)."""
    rows = []
    for key in ("paper", "paper_pd", "free_swing"):
        for eng, e in (results.get(key, {}).get("engines") or {}).items():
            wall = e.get("wall_time_s")
            dur = results[key]["scenario"]["duration"]
            rows.append([f"{key} ({dur:g} s)", eng, wall, dur / wall if wall else None])
    for run in (results.get("estimation") or {}).get("runs", []):
        rows.append([f"{run['method']} ({run['data_s']:g} s of data)", run["engine"], run["wall_time_s"], None])
    diag = results.get("diagnosis") or {}
    if diag.get("wall_time_s"):
        rows.append(["diagnosis (whole library)", exact_engine(), diag["wall_time_s"], None])
    for eng, w in (results.get("warm_up_s") or {}).items():
        rows.insert(0, ["build and first runs (compilation, caches; not in the rows below)", eng, w, None])
    return Section("Timing", ["Wall time of each step of this run on this machine (see the provenance below); "
                              "each engine's build and first runs are timed apart from the steady-state runs."],
                   [Table(["step", "engine", "wall s", "real-time factor"], rows)])


def summary_section(done, results, headlines) -> Section:
    """``done``: (key, section) of the finished stages in report order; ``headlines``: key ->
    the stage's headline function (a failed stage's headline is its error)."""
    rows = []
    for key, sec in done:
        res = results.get(key, {})
        rows.append([sec.title, sec.status, res["error"][:160] if "error" in res else headlines[key](res)])
    n_bad = sum(r[1] != "ok" for r in rows)
    return Section("Summary", [f"{len(rows) - n_bad} of {len(rows)} stages ok; each stage's figures below."],
                   [Table(["stage", "verdict", "headline"], rows)])
