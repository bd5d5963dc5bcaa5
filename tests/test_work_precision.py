"""The work-precision study `deltabench bench` draws: each engine's points over its settings,
the jobs table read off them, and the figure (two engines, a short path; the full study is the
bench's)."""

import pytest

from deltabench.benchmarks import work_precision
from deltabench.engines.registry import exact_engine, installed, trait


def test_points_jobs_and_figure(tmp_path):
    others = [n for n in installed() if n != exact_engine() and trait(n, "accuracy_sweeps")]
    if not others:
        pytest.skip("no engine but the exact one is installed")
    foreign = others[-1]
    res = work_precision.measure(0.05, engines=[exact_engine(), foreign])
    assert not res["failures"], res["failures"]
    cases = {p["case"] for p in res["points"]}
    assert cases == set(work_precision.CASES)
    mine = [p for p in res["points"] if p["engine"] == foreign]
    assert len(mine) >= 2 * 2 and all(p["wall_s_per_s"] > 0 for p in mine)  # >= 2 settings x 2 cases
    # the exact engine against itself in closed form (kinematic): nothing to see but round-off
    exact = [p for p in res["points"] if p["engine"] == exact_engine() and p["case"] == "kinematic"]
    assert exact and all(e <= 1e-12 for p in exact for e in p["errors"].values())
    rows = work_precision.jobs(res)
    assert len(rows) == 2 * len(work_precision.JOBS)
    foreign_rows = [r for r in rows if r[2] == "of the other engines"]
    assert all(r[3] == "none measured meets it" or r[3].startswith(foreign) for r in foreign_rows)
    work_precision.figure(res, tmp_path)
    assert (tmp_path / "work_precision.png").stat().st_size > 10_000
