"""Campaigns: the same results from every executor, and an interrupted campaign resumed
gives what an uninterrupted one gives."""

import json

import pytest

from deltabench.benchmarks import campaign

TASKS = campaign.tasks_of(seeds=[0, 1, 2], methods=["idim"], effects=["none"], duration=2.0)


def _values(rec):
    return [(r["key"], r["values"]) for r in rec["results"]]


def test_interrupted_campaign_resumes_to_the_same_results(tmp_path):
    full = campaign.run_campaign(TASKS, tmp_path / "full", campaign.SerialExecutor())
    with pytest.raises(campaign.Interrupted):
        campaign.run_campaign(TASKS, tmp_path / "cut", campaign.SerialExecutor(), stop_after=2)
    assert len(list((tmp_path / "cut" / "cache").glob("*.json"))) == 2
    resumed = campaign.run_campaign(TASKS, tmp_path / "cut", campaign.SerialExecutor())
    assert resumed["from_cache"] == 2 and resumed["run_now"] == 1
    assert _values(resumed) == _values(full)  # seeded: bit-identical
    assert json.loads((tmp_path / "cut" / "campaign.json").read_text())["tasks"] == 3


def test_dask_local_cluster_gives_the_same_results(tmp_path):
    pytest.importorskip("dask.distributed")
    serial = campaign.run_campaign(TASKS[:2], tmp_path / "s", campaign.SerialExecutor())
    ex = campaign.DaskExecutor(None, workers=2)
    try:
        dask = campaign.run_campaign(TASKS[:2], tmp_path / "d", ex)
    finally:
        ex.close()
    assert dask["executor"] == "dask" and _values(dask) == _values(serial)


def test_cli_campaign_refuses_bad_names_before_work(tmp_path):
    from deltabench.app.main import main

    with pytest.raises(SystemExit, match="unknown engine, method or effect"):
        main(["campaign", "--engines", "no-such-engine", "--out", str(tmp_path)])


def test_process_pool_after_parallel_kernels(tmp_path):
    """The default executor, from a parent that has already run numba's parallel kernels
    (a forked child of such a parent dies; the pool spawns)."""
    from deltabench.engines.fastpath import FastPath
    from deltabench.engines.model.scenario import paper_scenario

    FastPath().run(paper_scenario(0.1))  # the parallel inverse-dynamics kernel runs here
    serial = campaign.run_campaign(TASKS[:2], tmp_path / "s", campaign.SerialExecutor())
    ex = campaign.ProcessExecutor(2)
    try:
        pooled = campaign.run_campaign(TASKS[:2], tmp_path / "p", ex)
    finally:
        ex.close()
    assert _values(pooled) == _values(serial)
