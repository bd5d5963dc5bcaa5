"""The bench's budget table: every budget scaled by this machine's yardstick time, compared
with what the run measured (the timed runs themselves are `deltabench bench`, not tests)."""

import pytest

from deltabench.benchmarks.bench import BUDGETS, base_estimation, budgets, yardstick
from deltabench.engines.registry import installed, trait


def test_budgets_scale_with_the_yardstick_and_compare_what_was_measured():
    ys = yardstick()
    if ys is None:
        pytest.skip("no yardstick engine installed")
    name, there = ys
    dae = next(n for n in installed() if trait(n, "s_per_simulated_s_budget") is not None)
    eres = {name: {"paper": there / 2}, "s_per_simulated_s": {dae: {"paper": 2.0, "paper_pd": 1.0}}}
    bud = budgets(eres, {"idim_base_8s": 0.4, "output_error_base_8s": 100.0})
    assert bud["scale"] == pytest.approx(0.5) and bud["yardstick_engine"] == name
    rows = {r["budget"]: r for r in bud["rows"]}
    slow = rows[f"{dae}, wall s per simulated s"]  # the slower of its two paths counts
    assert slow["measured"] == 2.0 and slow["scaled_here"] == pytest.approx(
        0.5 * trait(dae, "s_per_simulated_s_budget"))
    assert slow["met"] is (2.0 <= slow["scaled_here"])
    assert rows["IDIM, base parameters, 8 s of data"]["met"] is (0.4 <= 0.5 * BUDGETS[
        "IDIM, base parameters, 8 s of data"][0])
    assert rows["output error, base parameters, 8 s of data"]["met"] is False
    run = rows["deltabench run"]  # measured outside the bench: scaled, not judged
    assert run["measured"] is None and run["met"] is None
    assert run["scaled_here"] == pytest.approx(0.5 * BUDGETS["deltabench run"][0])
    quick = budgets(eres, {}, full=False)  # quick mode times no full paper path: nothing scaled
    assert quick["scale"] is None and all(r["scaled_here"] is None for r in quick["rows"])


def test_base_estimation_times_both_methods_and_counts_output_errors_evaluations():
    """The bench's estimation step on a short file: IDIM has no replays to count (its fit
    summary has none), output error at least one; this step once ended `deltabench bench`
    with an AttributeError that no test reached."""
    from deltabench.progress import Progress

    out = base_estimation(True, Progress(), duration=1.0)
    assert out["data_s"] == 1.0
    assert out["idim_evaluations"] is None
    assert out["output_error_evaluations"] >= 1
    assert out["idim_base_1s"] > 0 and out["output_error_base_1s"] > 0
