"""Stage `performance` (full run only): how estimation cost grows (length, parameters,
experiments, workers) and the baselines a user would otherwise run, measured now on the
fast path (deltabench.benchmarks.bench)."""

from __future__ import annotations

from deltabench.engines.registry import exact_engine
from deltabench.reports.report import Section


def run(ctx):
    from deltabench.benchmarks import bench

    out = ctx.out / "performance"
    with ctx.progress.task("performance: scaling") as cb:
        sc = bench.scaling(True, ctx.progress)
        cb(1.0)
    wk = bench.workers(True, out, ctx.progress)
    with ctx.progress.task("performance: baselines (1 s window)") as cb:
        base = bench.baselines(exact_engine(), window_s=1.0, minimize_iter=150)
        cb(1.0)
    text = [bench.workers_text(wk),
            "Baselines: scipy least_squares with 2-point finite differences around engine.run, and "
            "exudyn.processing.Minimize (Nelder-Mead) on the same cost; `deltabench bench` and "
            "benchmarks/bench_estimation.py run them on the other engines."]
    tables = bench.scaling_tables(sc) + [bench.baselines_table(base)]
    figs = [bench.scaling_figure(sc, wk, out), bench.baselines_figure(base, out)]
    title = "Performance: estimation cost and baselines" + ("" if ctx.description.is_d3s800 else
                                                             " (measured on the D3S-800)")
    return Section(title, text, tables, figs), \
        {"scaling": sc, "workers": wk, "baselines": base}


def headline(res) -> str:
    rows = [r for r in res.get("baselines", {}).get("rows", []) if r.get("ratio") and r["ratio"] != 1.0]
    return "baselines on the same data: " + "; ".join(f"{r['method']} {r['ratio']:.2g} x ours" for r in rows)
