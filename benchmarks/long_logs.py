"""Long logs and many of them: each verb's wall time and peak memory against the log's length
(8 s to an hour of 1 kHz data) and a fleet's wall time against its workers, measured in one
run, each verb as the user runs it (its own process: its peak resident memory is its own).

The experiment files come from `deltabench experiment` (the fast path, Table 3's robot, seed
0); the fleet from `deltabench virtual-fleet`. Output error replays a log longer than 120 s in
segments on every core; on the lengths of WHOLE_REPLAY_S it is also run as one whole replay
in memory (`--segment 0`), and the largest difference of their base parameters, in sigma,
is recorded. Peak memory is the verb's own high-water mark (VmHWM, sampled every
TREE_SAMPLE_S: ru_maxrss would carry over this process's) and, beside it, the largest sum
over its process tree (its worker processes included).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from deltabench.resources import vm_hwm_bytes

LENGTHS_S = (8.0, 60.0, 300.0, 3600.0)
QUICK_LENGTHS_S = (8.0, 30.0)
# (verb label, argv after the file, longest log it is run on: None for every length)
VERBS = (("estimate (IDIM)", ["estimate"], None),
         ("diagnose", ["diagnose"], None),
         ("estimate --method output_error", ["estimate", "--method", "output_error"], None),
         ("output error, one whole replay", ["estimate", "--method", "output_error", "--segment", "0"], 300.0))
WHY_NOT = {"output error, one whole replay": "the whole replay in memory is the comparison on the shorter logs "
                                             "(about 6.7 KB a sample: 24 GB for an hour)"}
WHOLE_REPLAY_S = (300.0,)  # lengths where the segmented and the whole replay's estimates are compared
TREE_SAMPLE_S = 0.5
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
        tree = TreeMemory(p.pid)
        tree.start()
        _, status, usage = os.wait4(p.pid, 0)
        tree.stop()
    # ru_maxrss carries over the parent's high-water mark (vfork, exec): an upper bound only
    ru = usage.ru_maxrss * (1 if sys.platform == "darwin" else 1024)
    return {"argv": argv, "rc": os.waitstatus_to_exitcode(status), "wall_s": time.perf_counter() - t0,
            "peak_bytes": tree.own or int(ru), "peak_tree_bytes": tree.peak or None, "ru_maxrss_bytes": int(ru)}


class TreeMemory(threading.Thread):
    """Sampled every TREE_SAMPLE_S: the process's own high-water mark (VmHWM, which misses
    only a peak in the last interval) and the largest sum of resident memory over the process
    and its descendants."""

    def __init__(self, pid: int):
        super().__init__(daemon=True)
        self.pid, self.peak, self.own, self._done = pid, 0, 0, threading.Event()

    def run(self) -> None:
        import psutil

        try:
            root = psutil.Process(self.pid)
        except psutil.Error:
            return
        while not self._done.wait(TREE_SAMPLE_S):
            total = 0
            self.own = max(self.own, vm_hwm_bytes(self.pid) or 0)
            try:
                for proc in [root, *root.children(recursive=True)]:
                    try:
                        total += proc.memory_info().rss
                    except psutil.Error:
                        pass
            except psutil.Error:
                return
            self.peak = max(self.peak, total)

    def stop(self) -> None:
        self._done.set()
        self.join()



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
                row[label] = run_verb([*argv, f"data/{name}.csv", "--out", f"runs/{name}-{run_name(argv)}"], out)
            done += 1
            if progress is not None:
                progress(done / steps)
        if L in WHOLE_REPLAY_S:
            row["output error, segmented against whole"] = compare_estimates(
                out / f"runs/{name}-output_error", out / f"runs/{name}-output_error-whole")
        rows[f"{L:g}"] = row
    return rows


def run_name(argv: list[str]) -> str:
    return ("output_error" if "output_error" in argv else argv[0]) + ("-whole" if "--segment" in argv else "")


def compare_estimates(a: Path, b: Path) -> dict:
    """The largest difference of two estimates' base parameters, in the second one's sigma."""
    import json

    try:
        x, y = (json.loads((p / "estimate.json").read_text())["base_parameters"]["items"] for p in (a, b))
    except (OSError, ValueError, KeyError) as exc:
        return {"error": f"cannot compare {a} and {b}: {exc}"}
    dev = [abs(u["value"] - v["value"]) / v["std"] for u, v in zip(x, y) if v["std"]]
    return {"largest_difference_sigma": max(dev), "parameters": len(dev)}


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
