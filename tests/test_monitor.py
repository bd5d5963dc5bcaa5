"""A monitored fleet: each log diagnosed against its robot's baseline, the change named on the
robot and day that has it and nothing on the others, a rerun doing only new logs, unusable
logs listed without stopping the rest, and a real dask cluster (scheduler and workers as
separate processes) losing no log when a worker is killed mid-run."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from deltabench.benchmarks import monitor, virtual_fleet
from deltabench.benchmarks.executors import SerialExecutor

DURATION = 4.0  # s per log: a 0.3 kg payload moves the torques by many times the noise in it
CHANGE = {"robot-2": ("payload_mass", 2)}


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    root = tmp_path_factory.mktemp("fleet")
    truth = virtual_fleet.make_fleet(root, robots=2, days=2, duration=DURATION, changes=CHANGE)
    return root, truth


def _monitor(root, out, executor=None):
    return monitor.monitor(root / "logs", root / "baselines", out, executor or SerialExecutor())


@pytest.fixture(scope="module")
def serial(fleet, tmp_path_factory):
    root, _ = fleet
    out = tmp_path_factory.mktemp("monitor")
    return out, _monitor(root, out)


def test_the_change_is_named_on_its_robot_and_day_and_nothing_elsewhere(fleet, serial):
    _, truth = fleet
    _, rec = serial
    assert rec["diagnosed"] == 4 and not rec["bad_logs"] and not rec["failed_logs"]
    assert rec["robots"]["robot-1"]["changes"] == []
    (c,) = rec["robots"]["robot-2"]["changes"]
    want = truth["robots"]["robot-2"]["change"]
    assert c["effect"] == "payload_mass" and c["first_date"][:10] == want["from_date"]
    m = c["first"]["m_payload"]
    # the payload's own size, within 3 sigma and 10 %
    assert abs(m["value"] - want["parameters"]["m_payload"]) <= max(3 * m["std"], 0.0)
    assert abs(m["value"] / want["parameters"]["m_payload"] - 1) < 0.1
    # the baseline's own uncertainty, carried through the fit (tests/test_baseline_uncertainty.py
    # checks its sensitivity against refits), only adds to the log's std
    assert m["std"] < m["std_with_baseline"] < 1.0
    # the day before, the same quantity sits in its noise band
    before = rec["robots"]["robot-2"]["series"]["payload_mass"]["m_payload"][0]
    assert not before["named"] and abs(before["value"]) < 3 * before["std"]
    assert all(x["status"] == "explained" for r in rec["robots"].values() for x in r["logs"])


def test_a_rerun_does_only_new_logs(fleet, serial, tmp_path):
    root, _ = fleet
    out, first = serial
    again = _monitor(root, out)
    assert again["from_cache"] == 4 and again["run_now"] == 0
    for rid, r in first["robots"].items():
        assert [x.pop("new") for x in again["robots"][rid]["logs"]] == [False] * len(r["logs"])
        assert again["robots"][rid] == {**r, "logs": [{k: v for k, v in x.items() if k != "new"} for x in r["logs"]]}
    # a new day's log: the only one diagnosed
    logs = root / "logs" / "robot-1"
    shutil.copy(logs / "2026-03-04.csv", logs / "2026-03-05.csv")
    side = json.loads((logs / "2026-03-04.json").read_text())
    (logs / "2026-03-05.json").write_text(json.dumps({**side, "start_time": "2026-03-05T08:00:00Z"}))
    try:
        third = _monitor(root, out)
    finally:
        (logs / "2026-03-05.csv").unlink()
        (logs / "2026-03-05.json").unlink()
    assert third["from_cache"] == 4 and third["run_now"] == 1
    assert [x["date"][:10] for x in third["robots"]["robot-1"]["logs"]][-1] == "2026-03-05"


def test_unusable_logs_are_listed_and_the_rest_goes_on(fleet, tmp_path):
    root, _ = fleet
    logs = tmp_path / "logs"
    shutil.copytree(root / "logs", logs)
    src = logs / "robot-1" / "2026-03-03"
    side = json.loads(src.with_suffix(".json").read_text())
    for name, meta in (("no-id", {k: v for k, v in side.items() if k != "robot_id"}),
                       ("stranger", {**side, "robot_id": "robot-9"}),
                       ("no-date", {k: v for k, v in side.items() if k != "start_time"}),
                       ("bad-date", {**side, "start_time": "Monday"}),
                       ("no-zone", {**side, "start_time": "2026-03-03T08:00:00"})):
        shutil.copy(src.with_suffix(".csv"), logs / f"{name}.csv")
        (logs / f"{name}.json").write_text(json.dumps(meta))
    lines = src.with_suffix(".csv").read_text().splitlines()
    lines[5] = ",".join(["nan"] * len(lines[5].split(",")))
    (logs / "broken.csv").write_text("\n".join(lines) + "\n")
    (logs / "broken.json").write_text(json.dumps(side))
    shutil.copy(src.with_suffix(".csv"), logs / "zz-copy.csv")  # a backup: the same bytes, diagnosed once
    shutil.copy(src.with_suffix(".json"), logs / "zz-copy.json")
    rec = monitor.monitor(logs, root / "baselines", tmp_path / "out", SerialExecutor())
    reasons = {Path(b["log"]).stem: b["reason"] for b in rec["bad_logs"]}
    assert set(reasons) == {"no-id", "stranger", "no-date", "bad-date", "no-zone", "broken", "zz-copy"}
    assert "no time zone" in reasons["no-zone"] and "2026-03-03.csv: a copy" in reasons["zz-copy"]
    assert "no field 'robot_id'" in reasons["no-id"] and "no-id.json" in reasons["no-id"]
    assert "no baseline for robot 'robot-9'" in reasons["stranger"]
    assert "no date" in reasons["no-date"] and "field 'start_time'" in reasons["bad-date"]
    assert "broken.csv" in reasons["broken"] and "line" in reasons["broken"]
    assert rec["diagnosed"] == 4 and not rec["failed_logs"]
    assert rec["logs"] == 11 and rec["run_now"] == 8 and rec["from_cache"] == 0  # no-id, stranger, copy never ran


def test_a_robot_with_two_baselines_is_named_and_the_others_go_on(fleet, tmp_path):
    root, _ = fleet
    shutil.copytree(root / "baselines", tmp_path / "b")
    shutil.copytree(root / "baselines" / "robot-2", tmp_path / "b" / "robot-2-again")
    baselines, _, twice = monitor.baselines_in(tmp_path / "b")
    tasks, bad = monitor.tasks_of(root / "logs", baselines, twice=twice)
    assert {t["robot_id"] for t in tasks} == {"robot-1"}
    assert len(bad) == 2 and all("robot 'robot-2' has 2 baselines" in b["bad"] for b in bad)


def test_monitor_verb_refuses_what_it_cannot_run(fleet, tmp_path):
    root, _ = fleet
    for argv, words in (([str(tmp_path / "none"), "--baselines", str(root / "baselines")], "not a folder"),
                        ([str(root / "logs"), "--baselines", str(tmp_path)], "no estimate.json"),
                        ([str(root / "logs"), "--baselines", str(root / "baselines"), "--candidates", "gremlins"],
                         "unknown effect")):
        p = subprocess.run([sys.executable, "-m", "deltabench", "monitor", *argv, "--out", str(tmp_path / "o")],
                           capture_output=True, text=True)
        assert p.returncode == 1 and words in p.stderr and "Traceback" not in p.stderr, p.stderr


def _start(argv, log):
    # a session of its own: killed as a group, as a user's terminal would
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _wait_for(cond, timeout, what):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


def _close(a, b, where="") -> None:
    """Equal, floats to round-off (a worker's BLAS may sum in another order)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{where}[{k}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert abs(a - b) <= 1e-9 * max(abs(a), abs(b), 1e-12), (where, a, b)
    else:
        assert a == b, (where, a, b)


def test_a_real_dask_cluster_loses_nothing_when_a_worker_is_killed(fleet, serial, tmp_path):
    distributed = pytest.importorskip("distributed")
    root, _ = fleet
    _, want = serial
    dask = shutil.which("dask", path=os.path.dirname(sys.executable)) or shutil.which("dask")
    assert dask, "the dask command line (dask.distributed) is not installed"
    sched_file = tmp_path / "scheduler.json"
    log = open(tmp_path / "cluster.log", "w")
    cluster = [_start([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                       "--scheduler-file", str(sched_file)], log)]
    run = None
    try:
        _wait_for(sched_file.exists, 60, "the scheduler")
        address = json.loads(sched_file.read_text())["address"]
        workers = {f"w{k}": _start([dask, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                    "--name", f"w{k}"], log) for k in range(2)}
        cluster += list(workers.values())
        out = tmp_path / "out"
        with distributed.Client(address, timeout=60) as client:
            _wait_for(lambda: len(client.scheduler_info()["workers"]) == 2, 60, "two workers")
            run = subprocess.Popen([sys.executable, "-m", "deltabench", "monitor", str(root / "logs"), "--baselines",
                                    str(root / "baselines"), "--scheduler", address, "--out", str(out)],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

            def busy():
                return {a: ks for a, ks in client.processing().items() if ks}

            _wait_for(lambda: len(busy()) == 2, 240, "both workers running a log")
            addr, keys = next(iter(busy().items()))
            name = client.scheduler_info()["workers"][addr]["name"]
            os.killpg(workers[name].pid, signal.SIGKILL)  # mid-log: its log must be run again elsewhere
        in_flight = str(keys[0]).removeprefix("deltabench-")
        assert workers[name].wait(10) != 0
        _, err = run.communicate(timeout=300)
        assert run.returncode == 0, err
        got = json.loads((out / "fleet.json").read_text())
        assert got["executor"] == "dask" and got["diagnosed"] == 4 and got["run_now"] == 4 and not got["failed_logs"]
        assert (out / "cache" / f"{in_flight}.json").exists(), "the killed worker's log was not redone"
        assert {p.name for p in out.glob("fleet_*.png")} == {"fleet_robot-1.png", "fleet_robot-2.png"}
        # the same numbers as the serial run
        for rid, r in want["robots"].items():
            _close(got["robots"][rid]["changes"], r["changes"], rid)
            _close(got["robots"][rid]["series"], r["series"], rid)
    finally:
        if run is not None and run.poll() is None:
            run.kill()
        for p in cluster:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in cluster:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        log.close()


def test_a_task_that_raises_is_that_tasks_result_on_every_executor():
    from deltabench.benchmarks.executors import DaskExecutor

    def fn(t):
        if t["n"] == 1:
            raise RuntimeError("boom")
        return {"n": t["n"]}

    tasks = [{"n": k} for k in range(3)]
    for ex in (SerialExecutor(), DaskExecutor(None, workers=1)):
        try:
            got = dict((t["n"], r) for t, r in ex.map(fn, tasks, on_error=lambda t, e: {"error": str(e)}))
        finally:
            ex.close()
        assert got == {0: {"n": 0}, 1: {"error": "boom"}, 2: {"n": 2}}, ex.name
    with pytest.raises(RuntimeError, match="boom"):
        list(SerialExecutor().map(fn, tasks))


def test_estimate_records_its_robot_and_refuses_two(fleet, tmp_path):
    root, _ = fleet
    a, b = root / "commissioning" / "robot-1.csv", root / "commissioning" / "robot-2.csv"
    p = subprocess.run([sys.executable, "-m", "deltabench", "estimate", str(a), "--out", str(tmp_path / "e")],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert json.loads((tmp_path / "e" / "estimate.json").read_text())["robot_id"] == "robot-1"
    p = subprocess.run([sys.executable, "-m", "deltabench", "estimate", str(a), str(b), "--out", str(tmp_path / "f")],
                       capture_output=True, text=True)
    assert p.returncode == 1 and "different robots" in p.stderr and "robot-2.json" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
