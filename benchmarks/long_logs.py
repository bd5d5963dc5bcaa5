"""Long logs and many of them: each verb's wall time and peak memory against the log's length
(8 s to an hour of 1 kHz data) and a fleet's wall time against its workers, measured in one
run, each verb as the user runs it (its own process: its peak resident memory is its own).

The experiment files come from `deltabench experiment` (the fast path, Table 3's robot, seed
0); the fleet from `deltabench virtual-fleet`. A verb whose memory is known to grow past the
machine with the log (output error replays the whole log at once) is run only up to
``max_length_s`` of its row, and the record says why.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

LENGTHS_S = (8.0, 60.0, 300.0, 3600.0)
QUICK_LENGTHS_S = (8.0, 30.0)
# (verb label, argv after the file, longest log it is run on: None for every length)
VERBS = (("estimate (IDIM)", ["estimate"], None),
         ("diagnose", ["diagnose"], None),
         ("estimate --method output_error", ["estimate", "--method", "output_error"], 300.0))
WHY_NOT = {"estimate --method output_error": "output error replays the whole log at once (about 6.7 KB a sample: "
                                             "24 GB for an hour) until its replays are split into segments"}
FLEET = {"robots": 2, "days": 2, "duration": 60.0}  # the fleet timed against its workers
QUICK_FLEET = {"robots": 2, "days": 1, "duration": 8.0}
WORKERS = (1, 2)


def yardstick_time() -> dict:
    """The yardstick engine's 3 s paper path on this machine, now (its second run: the first
    builds and warms it), beside which every time here is read."""
    from deltabench.engines.model.description import RobotDescription
    from deltabench.engines.model.scenario import paper_scenario
    from deltabench.engines.registry import create

    from .bench import yardstick

    ys = yardstick()
    if ys is None:
        return {"engine": None, "paper_s": None}
    eng = create(ys[0], RobotDescription.default())
    eng.run(paper_scenario())
    t0 = time.perf_counter()
    eng.run(paper_scenario())
    return {"engine": ys[0], "paper_s": time.perf_counter() - t0}


def run_verb(argv: list[str], cwd: Path) -> dict:
    """One `deltabench` command in a process of its own: exit code, wall time, peak memory."""
    t0 = time.perf_counter()
    with open(cwd / "verbs.log", "a") as log:
        log.write(f"$ deltabench {' '.join(argv)}\n")
        log.flush()
        p = subprocess.Popen([sys.executable, "-m", "deltabench", *argv], cwd=cwd, stdout=log, stderr=log)
        _, status, usage = os.wait4(p.pid, 0)
    peak = usage.ru_maxrss * (1 if sys.platform == "darwin" else 1024)
    return {"argv": argv, "rc": os.waitstatus_to_exitcode(status), "wall_s": time.perf_counter() - t0,
            "peak_bytes": int(peak)}


def lengths_table(out: Path, lengths, progress=None) -> dict:
    """Per length: the experiment, then each verb on its file."""
    rows: dict = {}
    steps = len(lengths) * (1 + len(VERBS))
    done = 0
    for L in lengths:
        name = f"log{L:g}s"
        row = {"experiment": run_verb(["experiment", "--duration", f"{L:g}", "--name", name, "--out", "data"], out)}
        done += 1
        for label, argv, longest in VERBS:
            if longest is not None and L > longest:
                row[label] = {"skipped": WHY_NOT[label]}
            else:
                row[label] = run_verb([*argv, f"data/{name}.csv", "--out", f"runs/{name}-{argv[-1]}"], out)
            done += 1
            if progress is not None:
                progress(done / steps)
        rows[f"{L:g}"] = row
    return rows


def workers_table(out: Path, fleet: dict = FLEET, progress=None) -> dict:
    """A small fleet monitored on a local pool of 1, then 2 workers (each into a folder of
    its own: no cache)."""
    made = run_verb(["virtual-fleet", *(f"--{k}={v:g}" for k, v in fleet.items()), "--changes", "none",
                     "--executor", "process", "--out", "fleet"], out)
    res = {"fleet": {**fleet, "make": made}}
    for w in WORKERS:
        res[str(w)] = run_verb(["monitor", "fleet/logs", "--baselines", "fleet/baselines", "--workers", str(w),
                                "--out", f"monitor-w{w}"], out)
        if progress is not None:
            progress(w / len(WORKERS))
    return res


def failures(record: dict) -> list[str]:
    bad = [f"{L} s: {v}: exit {r['rc']}" for L, row in record["lengths"].items() for v, r in row.items()
           if "rc" in r and r["rc"] != 0]
    return bad + [f"monitor with {w} worker(s): exit {r['rc']}" for w, r in record["workers"].items()
                  if w != "fleet" and r["rc"] != 0]
