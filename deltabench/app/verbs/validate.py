"""`deltabench validate`: held-out measurement files predicted by an estimated model."""

from __future__ import annotations

from ..inputs import description, engine_name, measurements, out_dir
from ..options import add_data_options, add_description, add_engine, add_out


def add_parser(sub) -> None:
    v = sub.add_parser("validate", help="predict held-out data with an estimated model",
                       description="Predict measurement files with the model of an estimate.json and "
                                   "report the residual against the initial model.")
    v.add_argument("model", help="estimate.json written by deltabench estimate")
    v.add_argument("files", nargs="+", help="held-out measurement CSV files")
    add_engine(v)
    add_data_options(v)
    add_description(v, "the robot the estimate must belong to (checked: the same geometry)")
    add_out(v, "validate")
    v.set_defaults(func=run)


def run(args) -> int:
    from deltabench.engines.model.description import RobotDescription
    from deltabench.estimation.estimate import model_from_json
    from deltabench.estimation.measurement import MeasurementError
    from deltabench.estimation.workflow import read_estimate, validate
    from deltabench.reports.estimation_report import write_validation

    engine = engine_name(args.engine, "validate")
    try:  # the model's geometry checks the data; a bad data file is still said first
        model, model_error = model_from_json(read_estimate(args.model), args.model), None
    except ValueError as exc:
        model, model_error = RobotDescription.default(), exc
    if (args.robot or args.mass_properties) and model_error is None:
        robot = description(args)
        if robot.geometry != model.geometry:
            raise SystemExit(f"deltabench validate: {args.model}: field 'model.geometry': the estimate is of another "
                             f"robot than {args.robot or args.mass_properties} "
                             f"({model.geometry.differences(robot.geometry)})")
    # the checks against the built-in description, as before, for a D3S-800 estimate; another
    # robot's against its own model (its geometry's workspace, its gravity load)
    checked = RobotDescription.default() if model.is_d3s800 else model
    meas, warnings = measurements(args, "validate", "validate", checked)
    if model_error is not None:
        raise SystemExit(f"deltabench validate: {model_error}") from model_error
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
