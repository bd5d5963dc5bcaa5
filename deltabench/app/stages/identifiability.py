"""Stage `identifiability`: a robot whose CAD is off. Base parameters against the truth's,
derived masses with their data and prior parts, and the four-mass fit that hides the
assumption (deltabench.estimation.table3.mismatched_prior)."""

from __future__ import annotations

from typing import Any

import numpy as np

from deltabench.engines.registry import data_engine
from deltabench.reports.report import Section, Table


def _base_items(run) -> list[dict]:
    """A base-parameter run's items (name, value, std), read from its estimate's JSON record."""
    return run["estimate"]["base_parameters"]["items"]


def _base_rows(beta_true, base_runs):
    """Rows of base parameters against the truth's, and each method's worst deviation in sigma."""
    rows: list[list] = []
    worst: dict[str, Any] = {}
    for k, bt in enumerate(beta_true):
        row = [_base_items(base_runs[0])[k]["name"] if base_runs else k, bt]
        for r in base_runs:
            it = _base_items(r)[k]
            z = (it["value"] - bt) / it["std"] if it["std"] else None
            # a base parameter the data did not identify counts as missed, not as 0 sigma
            worst[r["method"]] = max(worst.get(r["method"], 0.0), np.inf if z is None else abs(z))
            row.append(f"{it['value']:.5g} +- {it['std']:.2g} ({z:+.2f} sigma)" if z is not None
                       else f"{it['value']:.5g}")
        rows.append(row)
    return rows, worst


def _agreement(base_runs):
    """Output error against IDIM, in combined sigma: its unquantised replay leaves a ~1.2-sigma
    bias on three base parameters per 4 s (docs/estimation.md), so it is held to agreeing with
    IDIM."""
    by = {r["method"]: _base_items(r) for r in base_runs}
    if "idim" in by and "output_error" in by:
        return max((abs(a["value"] - b["value"]) / np.hypot(a["std"], b["std"]) if a["std"] and b["std"] else np.inf)
                   for a, b in zip(by["output_error"], by["idim"]))
    return None


def _mass_rows(res, runs) -> list[list]:
    mrows = []
    for n, t in res["truth"]["masses"].items():
        row = [n, t]
        for r in runs:
            p = r["estimate"]["parameters"][n]
            if p.get("std"):
                row.append(f"{p['value']:.4g} +- {p['std']:.2g} ({(p['value'] - t) / p['std']:+.1f} sigma; data alone "
                           f"+- {p['std_data']:.2g})")
            else:
                row.append(f"{p['value']:.4g} (no std)")
        mrows.append(row)
    return mrows


def _figures(base_runs, out) -> list:
    from deltabench.reports import estimation_plots

    figs = []
    for r in base_runs:
        sub = out / r["method"]
        sub.mkdir(exist_ok=True)
        figs += [f for f in estimation_plots.estimate_figures(r["estimate"], sub) if f.name.startswith("derived")]
    return figs


def _text(res, engine, dur, worst, agree) -> list[str]:
    from deltabench.estimation.virtual import MISMATCH_COM

    return [
        f"Virtual data from the {engine} engine ({dur:g} s, PD drive, quantised encoder, torque noise, seed "
        f"{res['seed']}) of a robot with Table 3's masses, every centre of mass moved by {100 * MISMATCH_COM:.0f} % "
        "of its body's length and inertias 30 % off; every fit starts from the CAD and runs on the fast path.",
        "Base parameters (what the torques depend on): largest deviation from the truth's " + ", ".join(
            f"{m} {w:.2f} sigma" for m, w in worst.items())
        + (f"; output error against IDIM at most {agree:.2f} combined sigma (its known quantisation bias, "
           "docs/estimation.md)" if agree is not None else "") + ".",
        "Masses: derived values carry the prior's part of the uncertainty; the four-mass fit with the CAD's "
        "centres of mass and inertias held shows the data-only std a user used to get, beside the honest one."]


def run(ctx):
    from deltabench.estimation import table3

    mode = "quick" if ctx.quick else "full"
    engine = data_engine(ctx.engines)
    dur = table3.MISMATCH_PLAN[mode]["data_s"]
    with ctx.progress.task(f"mismatched-prior data on {engine} ({dur:g} s)") as cb:
        res = table3.mismatched_prior(dur, ctx.seed, engine, task=ctx.progress.task, prior=ctx.description)
        cb(1.0)
    out = ctx.out / "identifiability"
    out.mkdir(parents=True, exist_ok=True)
    runs = [r for r in res["runs"] if r.get("estimate")]
    base_runs = [r for r in runs if r["estimate"].get("mode") == "base_parameters"]
    head = ["base parameter", "truth"] + [f"{r['method']}" for r in base_runs]
    rows, worst = _base_rows(res["truth"]["base_parameters"], base_runs)
    agree = _agreement(base_runs)
    mrows = _mass_rows(res, runs)
    figs = _figures(base_runs, out)
    mass_head = ["mass", "truth"] + [
        f"{r['method']} ({'base' if r['estimate'].get('mode') == 'base_parameters' else 'four masses'})" for r in runs]
    ok = worst.get("idim", np.inf) <= 3.0 and (agree is None or agree <= 3.0) \
        and len(base_runs) == sum(1 for r in res["runs"] if r.get("mode") == "base_parameters")
    sec = Section("Identifiability: a robot whose CAD is off", _text(res, engine, dur, worst, agree),
                  [Table(head, rows, "base parameters: estimate +- one sigma (deviation from the truth's)"),
                   Table(mass_head, mrows, "masses: estimate +- std (data and prior)")], figs,
                  status="ok" if ok else "failed")
    # a base parameter without a std has no distance in sigma: null in results.json, not inf
    res["worst_base_sigma"] = {k: (float(v) if np.isfinite(v) else None) for k, v in worst.items()}
    res["output_error_vs_idim_sigma"] = float(agree) if agree is not None and np.isfinite(agree) else None
    return sec, res


def headline(res) -> str:
    w = {k: float("nan") if v is None else v for k, v in res["worst_base_sigma"].items()}
    agree = res.get("output_error_vs_idim_sigma")
    return (f"CAD off by 16 % (centres of mass) and 30 % (inertias): IDIM's base parameters within "
            f"{w.get('idim', float('nan')):.2f} sigma of the truth's "
            f"(output error {w.get('output_error', float('nan')):.2f}, "
            f"{float('nan') if agree is None else agree:.2f} sigma from IDIM's)")
