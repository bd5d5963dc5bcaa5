"""Stage `estimation`: paper Table 3 reproduced on a virtual D3S-800, by every method on every
engine (deltabench.estimation.table3), with the calibration over seeds."""

from __future__ import annotations

from deltabench.engines.registry import is_exact
from deltabench.reports.report import Section, Table

from ..summary import pct


def _estimate_row(run, names) -> list:
    """A run's row: its masses +- std, its fit and status (read from the estimate's JSON record)."""
    est = run["estimate"]
    vals = []
    for n in names:
        p = est["parameters"][n]
        vals.append(f"{p['value']:.4f} +- {p['std']:.4f}" if p["std"] is not None else f"{p['value']:.4f} (n.i.)")
    return [f"{run['method']} on {run['engine']}", run["data_s"], run["wall_time_s"]] + vals + \
        [est["fit"].get("initial"), est["fit"].get("final"), "ok" if est["converged"] else est["message"][:60]]


def _rows_and_figures(res, out):
    """The table's rows (paper, truth, every run), the exact engine's figures, the failed runs."""
    from deltabench.reports import estimation_plots

    names = list(res["truth"])
    paper = res.get("paper")
    rows = [["paper Table 2 (initial)" if paper else f"{res['robot']} (initial)", "", ""]
            + [res["initial"][n] for n in names] + ["", "", ""]]
    if paper:
        rows.append(["paper Table 3 (estimated)", "", ""] + [paper[n][1] for n in names] + ["", "", ""])
    rows += [["truth of this virtual experiment", res["data_s"], ""] + [res["truth"][n] for n in names] + ["", "", ""]]
    figs, failures = [], []
    for run in res["runs"]:
        est = run.get("estimate")
        label = f"{run['method']} on {run['engine']}"
        if est is None:
            rows.append([label, run["data_s"], run["wall_time_s"]] + ["-"] * len(names) + ["", "", run["error"][:80]])
            failures.append(label)
            continue
        rows.append(_estimate_row(run, names))
        if is_exact(run["engine"]):
            sub = out / run["method"]
            sub.mkdir(exist_ok=True)
            figs += estimation_plots.estimate_figures(est, sub)
    return rows, figs, failures


def _text(res) -> list[str]:
    from deltabench.estimation.virtual import DEFAULT_COUNTS, DEFAULT_TORQUE_NOISE

    start = "Table 2" if res.get("paper") else f"{res['robot']}'s description"
    text = [
        f"A virtual {'D3S-800' if res.get('paper') else res['robot']} (fast path, sampled PD drive at 1 kHz, encoder "
        f"{DEFAULT_COUNTS} counts/rev, torque noise {DEFAULT_TORQUE_NOISE:g} N m, seed {res['seed']}) whose true "
        + ("masses are the paper's Table 3 estimates" if res.get("paper") else
           "masses are its own moved by the paper's Table 3 / Table 2 ratios (+6 %, -18 %, "
           + ("+50 %, " if "m_rod" in res["truth"] else "") + "+21 %)")
        + f"; every estimation starts from {start}. Centres of mass and inertias about them are held at "
        f"{start} (the data cannot separate an arm's mass from its centre of mass: see assumptions).",
        "Output error on Exudyn and pybullet replays the drive at 1 ms and 0.5 ms steps and "
        "extrapolates (Richardson): both engines are first order under a held torque, and the "
        "extrapolation cancels the leading error term (the replay errors it leaves: docs/estimation.md, "
        "tests/test_estimation_engines.py). The reference DAE, the slowest engine, supplies an IDIM design "
        "on a short window only; its output error is not run here. Shorter windows are stated per row."]
    cal = res.get("calibration")
    if cal:
        text.append(f"Calibration over {cal['seeds']} seeds (excitation and noise drawn from each, IDIM on "
                    f"the fast path, {cal['duration_s']:g} s each): the 95 % interval contains the truth in "
                    + ", ".join(f"{n} {k}/{cal['seeds']}" for n, k in cal["inside_95"].items()) + ".")
    fp_oe = next((r for r in res["runs"] if is_exact(r["engine"]) and r["method"] == "output_error"
                  and r.get("estimate")), None)
    if fp_oe:
        text.append("Identifiability (output error, fast path): " + ", ".join(
            f"{n} {v}" for n, v in fp_oe["estimate"]["identifiability"]["verdict"].items()) + ". " +
            " ".join(fp_oe["estimate"]["assumptions"][:2]))
    return text


def run(ctx):
    from deltabench.estimation import table3

    mode = "quick" if ctx.quick else "full"
    res = table3.reproduce(mode, seed=ctx.seed, engines=ctx.engines, task=ctx.progress.task, nominal=ctx.description)
    meas = res.pop("measurement")
    out = ctx.out / "estimation"
    out.mkdir(parents=True, exist_ok=True)
    meas.save(out / "table3_data.csv")
    names = list(res["truth"])
    head = ["estimated by", "data s", "wall s"] + [f"{n} kg" for n in names] + ["fit initial", "fit final", "status"]
    rows, figs, failures = _rows_and_figures(res, out)
    tables = [Table(head, rows, "masses +- one sigma; fit = the method's metric (see its JSON)")]
    title = "Parameter estimation: paper Table 3 reproduced" if res.get("paper") else \
        f"Parameter estimation: the paper's Table 3 experiment on {res['robot']}"
    sec = Section(title, _text(res), tables, figs,
                  status="failed" if failures else "ok")
    for f in failures:
        ctx.fail_engine(f"estimation: {f}")
    return sec, res


def headline(res) -> str:
    errs = [max(abs(r["estimate"]["parameters"][n]["value"] - t) / t for n, t in res["truth"].items())
            for r in res["runs"] if r.get("estimate")]
    if not errs:
        return "no estimate"
    return (f"Table 3 masses within {pct(max(errs))} of the truth on {len(errs)} of {len(res['runs'])} "
            "engine-method runs")
