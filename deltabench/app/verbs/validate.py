"""`deltabench validate`: held-out measurement files predicted by an estimated model."""

from __future__ import annotations

from ..inputs import engine_name, measurements, out_dir
from ..options import add_data_options, add_engine, add_out


def add_parser(sub) -> None:
    v = sub.add_parser("validate", help="predict held-out data with an estimated model",
                       description="Predict measurement files with the model of an estimate.json and "
                                   "report the residual against the initial model.")
    v.add_argument("model", help="estimate.json written by deltabench estimate")
    v.add_argument("files", nargs="+", help="held-out measurement CSV files")
    add_engine(v)
    add_data_options(v)
    add_out(v, "validate")
    v.set_defaults(func=run)


def run(args) -> int:
    from deltabench.engines.model.description import RobotDescription
    from deltabench.estimation.measurement import MeasurementError
    from deltabench.estimation.workflow import validate
    from deltabench.reports.estimation_report import write_validation

    engine = engine_name(args.engine, "validate")
    meas, warnings = measurements(args, "validate", "validate", RobotDescription.default())
    out = out_dir(args.out)
    try:
        rec = validate(args.model, meas, engine)
    except (MeasurementError, ValueError) as exc:
        raise SystemExit(f"deltabench validate: {exc}") from exc
    rec["warnings"] = warnings
    write_validation(rec, out)
    for f in rec["files"]:
        lp = (f"; low-passed {f['rms_torque_residual_lowpass_initial_Nm']:.4g} -> "
              f"{f['rms_torque_residual_lowpass_Nm']:.4g} N m; angles {f['rms_angle_residual_initial_rad']:.3g} -> "
              f"{f['rms_angle_residual_rad']:.3g} rad" if "rms_angle_residual_rad" in f else "")
        print(f"{f['file']}: rms torque residual {f['rms_torque_residual_initial_Nm']:.4g} (initial) -> "
              f"{f['rms_torque_residual_Nm']:.4g} N m (estimated){lp}, by {f['prediction']}")
    print(out / "validation.json")
    return 0
