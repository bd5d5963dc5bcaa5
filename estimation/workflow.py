"""Estimation and validation end to end: measurements in, results out (the verbs and the
run pipeline hand the results to reports/ to be written).

Used by `deltabench estimate`, `deltabench validate` and the `deltabench run` pipeline.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy import signal

from deltabench.engines.model.engine import EngineError
from deltabench.engines.model.kinematics import KinematicsError
from deltabench.engines.registry import estimation_engine, estimation_settings
from deltabench.formats import validate as validate_format

from .base_model import DEFAULT_DERIVED
from .estimate import Estimate, EstimationError, initial_from_json, model_from_json
from .idim import IDIM
from .measurement import Measurement, load_many
from .output_error import OutputError
from .prepared import DEFAULT_CUTOFF_HZ, FILTER_ORDER, Prepared, engine_torques, torque_timing
from .replay import Replay

METHODS = {"idim": IDIM, "output_error": OutputError}
DEFAULT_METHOD = "idim"


def make_estimator(method: str, params=None, engine=None, description=None, **options):
    """``params`` None: the base parameters (the default); a list: exactly those. ``engine``
    None: the estimators' default (registry.estimation_engine)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; available: {', '.join(METHODS)}")
    engine = engine or estimation_engine()
    if isinstance(engine, str) and "engine_settings" not in options:
        # the settings the engine states its estimation runs need (its estimation_settings:
        # pybullet's IDIM runs at a finer step than its default), as Table 3 runs them
        options["engine_settings"] = estimation_settings(engine, method)
    return METHODS[method](params, engine=engine, description=description, **options)


def estimate(files, engine=None, method=DEFAULT_METHOD, params=None, description=None,
             progress=None, **options) -> tuple[Estimate, EstimationError | None]:
    """Fit to measurement files (or loaded measurements). Returns the estimate and, when
    the fit did not finish, the error with what it reached (the estimate is then partial)."""
    meas = files if files and isinstance(files[0], Measurement) else load_many(files)
    est_obj = make_estimator(method, params, engine, description, **options)
    try:
        return est_obj.fit(meas, progress=progress), None
    except EstimationError as exc:
        if exc.partial is None:
            raise
        return exc.partial, exc


def read_estimate(path) -> dict:
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the estimate: {exc}") from None
    # an estimate written before files named their format has no key: read as version 1
    # a later 1.x may add fields, engines or methods: what this release needs is checked
    return validate_format(record, "estimate", str(path), required=False, strict=False)


def validate(model_file, files, engine=None, progress=None) -> dict:
    """Predict held-out data with an estimated model (closed-loop replay when the files
    allow it, else inverse dynamics along the measured motion) and report the residual
    against the model the estimation started from."""
    from deltabench.engines.registry import create

    engine = engine or estimation_engine()

    path = Path(model_file)
    record = read_estimate(path)
    model = model_from_json(record, str(path))
    initial = initial_from_json(record, model, str(path))
    meas = files if files and isinstance(files[0], Measurement) else load_many(files)
    eng = create(engine, model, **estimation_settings(engine, "output_error"))  # its replay settings
    per_file: list[dict] = []
    series: dict[str, list] = {}
    for m in meas:
        try:
            rp = Replay(eng, m)
            how = "closed-loop replay"
        except EstimationError:
            rp, how = None, "inverse dynamics along the measured motion"
        # per model: torque residual, angle residual and outputs (the last two of a replay only)
        res: dict[str, tuple[np.ndarray, np.ndarray | None, np.ndarray | None]] = {}
        for label, desc in (("estimated", model), ("initial", initial)):
            eng.set_description(desc)
            if rp is not None:
                try:
                    o = rp.outputs()
                except (EngineError, KinematicsError) as exc:
                    raise ValueError(f"{m.path}: the {label} model cannot replay the file on "
                                     f"{eng.name}: {exc}") from None
                res[label] = (o[:, 3:] - rp.y[:, 3:], o[:, :3] - rp.y[:, :3], o)
            else:
                pr = Prepared(m, DEFAULT_CUTOFF_HZ, torque_timing(m, "auto"), None)
                res[label] = (engine_torques(eng, pr) - pr.tau, None, None)
        tr_e, tr_i = res["estimated"][0], res["initial"][0]
        rec = {"file": m.path, "prediction": how,
               "rms_torque_residual_Nm": float(np.sqrt(np.mean(tr_e**2))),
               "rms_torque_residual_initial_Nm": float(np.sqrt(np.mean(tr_i**2))),
               "per_motor_Nm": np.sqrt(np.mean(tr_e**2, axis=0)).tolist()}
        (_, est_angles, est_out), (_, ini_angles, ini_out) = res["estimated"], res["initial"]
        if rp is not None and est_angles is not None and ini_angles is not None and est_out is not None \
                and ini_out is not None:
            # the logged torque carries the drive's encoder jitter (~0.7 N m) that no model
            # predicts; its low-passed residual shows the model error
            sos = signal.butter(FILTER_ORDER, DEFAULT_CUTOFF_HZ, fs=m.sample_rate_hz, output="sos")
            for label, key in (("estimated", "rms_torque_residual_lowpass_Nm"),
                               ("initial", "rms_torque_residual_lowpass_initial_Nm")):
                rec[key] = float(np.sqrt(np.mean(signal.sosfiltfilt(sos, res[label][0], axis=0) ** 2)))
            rec["rms_angle_residual_rad"] = float(np.sqrt(np.mean(est_angles ** 2)))
            rec["rms_angle_residual_initial_rad"] = float(np.sqrt(np.mean(ini_angles ** 2)))
            if not series:
                step = max(1, rp.n // 2000)
                series = {"t": (m.t[: rp.n:step] - m.t[0]).tolist(), "tau_measured": rp.y[::step, 3:].tolist(),
                          "tau_model_final": est_out[::step, 3:].tolist(),
                          "tau_model_initial": ini_out[::step, 3:].tolist()}
        per_file.append(rec)
    return {"model": str(path), "engine": eng.name,
            "method": record.get("method"), "estimated_on": record.get("engine"),
            "parameters": record["parameters"], "files": per_file, "series": series}


__all__ = ["DEFAULT_DERIVED", "METHODS", "estimate", "make_estimator", "read_estimate", "validate"]
