"""Estimation and validation end to end: files in, results JSON + report out.

Used by `deltabench estimate`, `deltabench validate` and the `deltabench run` pipeline.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from deltabench.engines.model.description import ParameterView
from deltabench.engines.model.files import atomic_write_json

from .estimate import Estimate, EstimationError, model_from_json
from .idim import DEFAULT_CUTOFF_HZ, IDIM, Prepared, engine_torques, torque_timing
from .measurement import Measurement, load_many
from .output_error import OutputError, _Replay

METHODS = {"idim": IDIM, "output_error": OutputError}
DEFAULT_PARAMS = ["m_arm", "m_forearm", "m_rod", "m_platform"]


def make_estimator(method: str, params, engine="fastpath", description=None, **options):
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; available: {', '.join(METHODS)}")
    return METHODS[method](params, engine=engine, description=description, **options)


def parameter_rows(est: dict, paper: dict | None = None) -> list:
    rows = []
    for n, rec in est["parameters"].items():
        std = rec.get("std")
        row = [n, rec["initial"], rec["value"], "not identifiable" if std is None else std,
               rec.get("unit", ""), rec.get("verdict") or ""]
        if paper is not None:
            row.append(paper.get(n, ("", ""))[1] if n in paper else "")
        rows.append(row)
    return rows


def report_sections(est: dict, figures: list, title: str | None = None):
    from deltabench.reports.report import Section, Table

    ident = est.get("identifiability", {})
    fit = est.get("fit", {})
    text = [f"Method {est['method']} on engine {est['engine']}, data: {', '.join(map(str, est['data']))}. "
            f"{'Converged' if est.get('converged') else 'DID NOT CONVERGE'}: {est.get('message', '')}. "
            f"Wall time {est['wall_time_s']:.2f} s.",
            f"Fit ({fit.get('metric', '')}): {fit.get('initial', float('nan')):.4g} -> {fit.get('final', float('nan')):.4g}. "
            f"Condition number of the normalised design: {ident.get('condition_number') or float('nan'):.3g}. "
            f"Uncertainty: {ident.get('covariance', '')}."]
    if ident.get("null_directions"):
        text.append("Directions the data do not identify (left at their initial values): "
                    + "; ".join(json.dumps({k: round(v, 3) for k, v in d.items()}) for d in ident["null_directions"]))
    text += [f"Assumption: {a}" for a in est.get("assumptions", [])]
    tables = [Table(["parameter", "initial", "estimate", "std (1 sigma)", "unit", "identifiability"],
                    parameter_rows(est), "values with the method's one-sigma uncertainty")]
    return Section(title or f"Estimation: {est['method']} on {est['engine']}", text, tables, list(figures))


def estimate(files, engine="fastpath", method="idim", params=None, description=None, out=None,
             progress=None, **options) -> dict:
    """Fit ``params`` to measurement files; writes ``estimate.json``, figures and a report
    to ``out``. A fit that does not converge still writes what it reached, then raises."""
    from deltabench.reports import estimation_plots
    from deltabench.reports.report import write_report

    meas = files if files and isinstance(files[0], Measurement) else load_many(files)
    est_obj = make_estimator(method, params or DEFAULT_PARAMS, engine, description, **options)
    failure = None
    try:
        res: Estimate = est_obj.fit(meas, progress=progress)
    except EstimationError as exc:
        if exc.partial is None:
            raise
        res, failure = exc.partial, exc
    record = res.to_json()
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / "estimate.json", record)
        figs = estimation_plots.estimate_figures(record, out)
        write_report(out, f"deltabench estimate: {method} on {res.engine}", [report_sections(record, figs)],
                     {"estimate": record})
    if failure is not None:
        raise failure
    return record


def validate(model_file, files, engine="fastpath", out=None, progress=None) -> dict:
    """Predict held-out data with an estimated model (closed-loop replay when the files
    allow it, else inverse dynamics along the measured motion) and report the residual."""
    from deltabench.engines.registry import create
    from deltabench.reports import estimation_plots
    from deltabench.reports.report import Section, Table, write_report

    path = Path(model_file)
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the estimate: {exc}") from None
    if "parameters" not in record:
        raise ValueError(f"{path}: field 'parameters' missing: not an estimate JSON")
    model = model_from_json(record)
    initial = ParameterView(list(record["parameters"])).set(
        model, np.array([v["initial"] for v in record["parameters"].values()], float))
    meas = load_many(files)
    eng = create(engine, model)
    rows, per_file, series = [], [], {}
    for m in meas:
        try:
            rp = _Replay(eng, m)
            how = "closed-loop replay"
        except EstimationError:
            rp, how = None, "inverse dynamics along the measured motion"
        res = {}
        for label, desc in (("estimated", model), ("initial", initial)):
            eng.set_description(desc)
            if rp is not None:
                o = rp.outputs()
                res[label] = (o[:, 3:] - rp.y[:, 3:], o[:, :3] - rp.y[:, :3], o)
            else:
                pr = Prepared(m, DEFAULT_CUTOFF_HZ, torque_timing(m, "auto"), None)
                res[label] = (engine_torques(eng, pr) - pr.tau, None, None)
        tr_e, tr_i = res["estimated"][0], res["initial"][0]
        rec = {"file": m.path, "prediction": how,
               "rms_torque_residual_Nm": float(np.sqrt(np.mean(tr_e**2))),
               "rms_torque_residual_initial_Nm": float(np.sqrt(np.mean(tr_i**2))),
               "per_motor_Nm": np.sqrt(np.mean(tr_e**2, axis=0)).tolist()}
        if res["estimated"][1] is not None:
            # the logged torque carries the drive's encoder jitter (~0.7 N m) that no model
            # predicts; its low-passed residual shows the model error
            from scipy import signal

            sos = signal.butter(4, 20.0, fs=m.sample_rate_hz, output="sos")
            for label, key in (("estimated", "rms_torque_residual_lowpass_Nm"),
                               ("initial", "rms_torque_residual_lowpass_initial_Nm")):
                rec[key] = float(np.sqrt(np.mean(signal.sosfiltfilt(sos, res[label][0], axis=0) ** 2)))
            rec["rms_angle_residual_rad"] = float(np.sqrt(np.mean(res["estimated"][1] ** 2)))
            rec["rms_angle_residual_initial_rad"] = float(np.sqrt(np.mean(res["initial"][1] ** 2)))
            if not series:
                step = max(1, rp.n // 2000)
                series = {"t": (m.t[: rp.n:step] - m.t[0]).tolist(), "tau_measured": rp.y[::step, 3:].tolist(),
                          "tau_model_final": res["estimated"][2][::step, 3:].tolist(),
                          "tau_model_initial": res["initial"][2][::step, 3:].tolist()}
        per_file.append(rec)
        rows.append([m.path, how, rec["rms_torque_residual_initial_Nm"], rec["rms_torque_residual_Nm"],
                     rec.get("rms_torque_residual_lowpass_initial_Nm", ""), rec.get("rms_torque_residual_lowpass_Nm", ""),
                     rec.get("rms_angle_residual_initial_rad", ""), rec.get("rms_angle_residual_rad", "")])
    out_rec = {"format": "deltabench.validation/1", "model": str(path), "engine": eng.name,
               "parameters": record["parameters"], "files": per_file}
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / "validation.json", out_rec)
        figs = []
        if series:
            figs.append(estimation_plots.fit_overlay(
                {"method": "validation", "engine": eng.name, "series": series,
                 "fit": {"metric": "rms torque residual, N m", "initial": per_file[0]["rms_torque_residual_initial_Nm"],
                         "final": per_file[0]["rms_torque_residual_Nm"]}}, out, "validation_overlay.png"))
        sec = Section("Validation on held-out data", [
            f"Model {path} (estimated by {record.get('method')} on {record.get('engine')}), predicted on "
            f"{eng.name}. Columns: rms torque residual with the initial and the estimated parameters."],
            [Table(["file", "prediction", "rms tau initial N m", "rms tau estimated N m",
                    "low-passed (20 Hz) initial", "low-passed estimated", "rms angle initial rad",
                    "rms angle estimated rad"], rows)],
            figs)
        write_report(out, "deltabench validate", [sec], {"validation": out_rec})
    return out_rec
