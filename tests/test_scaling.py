"""deltabench scaling's measurements: each verb in a process of its own, its exit code, wall
time and peak memory recorded; a verb past its longest log is not run and says why; a fleet
timed against its workers; the figure drawn from the record."""

from __future__ import annotations

from deltabench.benchmarks import long_logs
from deltabench.reports.fleet_plots import scaling_figure

MB = 2**20


def test_verbs_are_timed_in_their_own_processes_and_a_fleet_against_its_workers(tmp_path, monkeypatch):
    monkeypatch.setattr(long_logs, "VERBS", (long_logs.VERBS[0], (*long_logs.VERBS[3][:2], 1.0)))
    table = long_logs.lengths_table(tmp_path, (3.0,))
    row = table["3"]
    for what in ("experiment", "estimate (IDIM)"):
        r = row[what]
        assert r["rc"] == 0 and r["wall_s"] > 0 and 50 * MB < r["peak_bytes"] < 4096 * MB, (what, r)
        # the verb's own high-water mark, not this test process's that ru_maxrss carries over
        # (at most ru_maxrss: 1 % for the two counters' page accounting, 0.07 % apart measured)
        assert r["peak_bytes"] <= 1.01 * r["ru_maxrss_bytes"], (what, r)
        assert r["peak_tree_bytes"] <= 1.1 * r["peak_bytes"], (what, r)
    assert "whole replay" in row["output error, one whole replay"]["skipped"]
    assert (tmp_path / "runs" / "log3s-estimate" / "estimate.json").exists()
    workers = long_logs.workers_table(tmp_path, {"robots": 1, "days": 1, "duration": 3.0})
    assert workers["fleet"]["make"]["rc"] == 0
    assert all(workers[str(w)]["rc"] == 0 for w in long_logs.WORKERS)
    assert (tmp_path / "monitor-w2" / "fleet.json").exists()
    rec = {"lengths": table, "workers": workers, "memory_budget_gib": 2.0}
    assert long_logs.failures(rec) == []
    assert (tmp_path / scaling_figure(rec, tmp_path).name).stat().st_size > 10_000
    rec["lengths"]["3"]["estimate (IDIM)"]["rc"] = 2
    assert long_logs.failures(rec) == ["3 s: estimate (IDIM): exit 2"]
