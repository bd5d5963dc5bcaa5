"""Report sections and files of an estimation and a validation, from their results alone."""

from __future__ import annotations

import json
from pathlib import Path

from deltabench.files import atomic_write_json

from . import estimation_plots
from .report import Section, Table, write_report


def _short(comb: dict, n: int = 4) -> str:
    items = sorted(comb.items(), key=lambda kv: -abs(kv[1]))
    txt = " + ".join(f"{c:.4g} {k}" if c != 1.0 else k for k, c in items[:n])
    return txt + (" + ..." if len(items) > n else "")


def base_table(est: dict) -> Table:
    rows = [[it["name"], _short(it["combination"]), it["initial"], it["value"],
             "not identifiable" if it["std"] is None else it["std"], it["unit"], it.get("verdict", "")]
            for it in est["base_parameters"]["items"]]
    return Table(["base parameter", "combination", "prior", "estimate", "std (1 sigma)", "unit", "identifiability"],
                 rows, f"{est['base_parameters']['count']} base parameters (HAC standard deviations)")


def parameter_rows(est: dict) -> list:
    rows = []
    for n, rec in est["parameters"].items():
        std = rec.get("std")
        rows.append([n, rec["initial"], rec["value"], "not identifiable" if std is None else std,
                     rec.get("std_data", ""), rec.get("std_prior", ""), rec.get("unit", ""), rec.get("verdict") or ""])
    return rows


def parameter_table(est: dict) -> Table:
    what = "derived from the base parameters and the prior" if est.get("mode") == "base_parameters" \
        else "fitted, the other parameters held at the description"
    return Table(["parameter", "initial", "estimate", "std (1 sigma)", "of it: data", "of it: prior", "unit",
                  "verdict"], parameter_rows(est), f"values {what}; std = data and prior together")


def data_warnings(warnings: list) -> list[str]:
    """The data's warnings as report lines: failed checks a forced run went past, checks that
    passed with a word (a noisy torque), and what loading converted or noticed."""
    out = []
    for w in warnings:
        if not w.get("ok"):
            out.append(f"WARNING (forced past a failed check): {w['file']}: {w['check']}: {w['value']}: {w['cause']}")
        elif w.get("cause"):
            out.append(f"WARNING: {w['file']}: {w['check']}: {w['value']}: {w['cause']}")
        else:
            out.append(f"Data note: {w['file']}: {w['value']}")
    return out


def estimate_section(est: dict, figures, title: str | None = None) -> Section:
    ident = est.get("identifiability", {})
    fit = est.get("fit", {})
    text = [f"Method {est['method']} on engine {est['engine']}, data: {', '.join(map(str, est['data']))}. "
            f"{'Converged' if est.get('converged') else 'DID NOT CONVERGE'}: {est.get('message', '')}. "
            f"Wall time {est['wall_time_s']:.2f} s.",
            f"Fit ({fit.get('metric', '')}): {fit.get('initial', float('nan')):.4g} -> "
            f"{fit.get('final', float('nan')):.4g}. "
            f"Condition number of the normalised design: {ident.get('condition_number') or float('nan'):.3g}. "
            f"Uncertainty: {ident.get('covariance', '')}."]
    if est.get("consistency"):
        text.append(f"Full model: {est['consistency']}.")
    text += [f"Note: {n}" for n in est.get("notes", [])]
    text += data_warnings(est.get("warnings", []))
    if ident.get("null_directions"):
        text.append("Directions the data do not identify (left at their initial values): "
                    + "; ".join(json.dumps({k: round(v, 3) for k, v in d.items()}) for d in ident["null_directions"]))
    text += [f"Assumption: {a}" for a in est.get("assumptions", [])]
    tables = ([base_table(est)] if est.get("mode") == "base_parameters" else []) + [parameter_table(est)]
    return Section(title or f"Estimation: {est['method']} on {est['engine']}", text, tables, list(figures))


def write_estimate(record: dict, model, out) -> dict:
    """estimate.json, the model as a mass-properties file (model.json: what --mass-properties
    reads; diagnose's --baseline reads estimate.json), figures and the report, into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"estimate": atomic_write_json(out / "estimate.json", record, "estimate")}
    # a failed fit's model is kept for inspection under a name no verb picks up by accident
    name = "model.json" if record.get("status", "ok") == "ok" else "model.failed.json"
    paths["model"] = atomic_write_json(out / name, model.to_mass_properties(
        name=f"{record['method']} on {record['engine']}",
        source=f"deltabench estimate of {', '.join(map(str, record['data']))}"), "mass_properties")
    figs = estimation_plots.estimate_figures(record, out)
    paths.update(write_report(out, f"deltabench estimate: {record['method']} on {record['engine']}",
                              [estimate_section(record, figs)], {"estimate": record}))
    return paths


def validation_section(rec: dict, figures) -> Section:
    rows = [[f["file"], f["prediction"], f["rms_torque_residual_initial_Nm"], f["rms_torque_residual_Nm"],
             f.get("rms_torque_residual_lowpass_initial_Nm", ""), f.get("rms_torque_residual_lowpass_Nm", ""),
             f.get("rms_angle_residual_initial_rad", ""), f.get("rms_angle_residual_rad", "")] for f in rec["files"]]
    return Section("Validation on held-out data", [
        f"Model {rec['model']} (estimated by {rec.get('method')} on {rec.get('estimated_on')}), predicted on "
        f"{rec['engine']}. Columns: rms torque residual with the initial and the estimated model."],
        [Table(["file", "prediction", "rms tau initial N m", "rms tau estimated N m",
                "low-passed (20 Hz) initial", "low-passed estimated", "rms angle initial rad",
                "rms angle estimated rad"], rows)], list(figures))


def write_validation(rec: dict, out) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    kept = {k: v for k, v in rec.items() if k != "series"}
    paths = {"validation": atomic_write_json(out / "validation.json", kept, "validation")}
    figs = []
    if rec.get("series"):
        f0 = rec["files"][0]
        figs.append(estimation_plots.fit_overlay(
            {"method": "validation", "engine": rec["engine"], "series": rec["series"],
             "fit": {"metric": "rms torque residual, N m", "initial": f0["rms_torque_residual_initial_Nm"],
                     "final": f0["rms_torque_residual_Nm"]}}, out, "validation_overlay.png"))
    paths.update(write_report(out, "deltabench validate", [validation_section(rec, figs)], {"validation": rec}))
    return paths
