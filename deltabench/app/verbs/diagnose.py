"""`deltabench diagnose`: the effects a model misses in measurement files, named one by one."""

from __future__ import annotations

import sys

from ..inputs import candidates, engine_name, measurements, nominal, out_dir, prior
from ..options import add_data_options, add_description, add_engine, add_out, add_prior_options


def add_parser(sub) -> None:
    d = sub.add_parser("diagnose", help="find the effects the model misses in measurement files",
                       description="Fit the nominal model, locate where it disagrees with the data, name "
                                   "the missing effects one by one (the library of named effects) until none is "
                                   "significant; writes diagnosis.json, figures and a report to --out.")
    d.add_argument("files", nargs="+", help="measurement CSV files")
    add_engine(d, "engine on which the final model is verified (the search runs on the regressor)")
    d.add_argument("--baseline", default=None, metavar="ESTIMATE_JSON",
                   help="an estimate.json of this robot (deltabench estimate on a clean run): its rigid-body "
                        "parameters are held, so a payload, rotor inertia ... are named as effects with their size")
    d.add_argument("--candidates", default=None, help="comma-separated effect ids (default the whole library)")
    add_description(d, "nominal description, whose rigid-body base parameters are re-identified first and "
                       "their moves reported as rigid_body_changes")
    add_prior_options(d)
    add_data_options(d)
    add_out(d, "diagnose")
    d.set_defaults(func=run)


def _print_diagnosis(res, rigid, nom, prog) -> None:
    """What was found, as the user reads it: the nominal, rigid-body changes, effects, the gap."""
    g = res["gap"]
    prog.note(f"nominal: {nom['kind']} ({nom['source']}); rigid-body parameters "
              + ("held" if rigid == "held" else "re-identified"))
    for c in res["rigid_body_changes"]:
        prog.note(f"rigid-body change: {c['name']} {c['nominal']:.4g} -> {c['value']:.4g} +- {c['std']:.2g} {c['unit']}"
                  + (f" (could also be: {', '.join(c['could_also_be'])})" if c["could_also_be"] else ""))
    for e in res["effects"]:
        where = f" on joints {', '.join(map(str, e['joints']))}" if e["joints"] else ""
        wb = e.get("std_with_baseline") or {}
        prog.note(f"found {e['id']}{where}: " + ", ".join(
            f"{n} = {v:.4g}" + ("" if e["std"][n] is None else f" +- {e['std'][n]:.2g}")
            + (f" (+- {wb[n]:.2g} with the baseline's uncertainty)" if wb.get(n) is not None else "")
            + f" {e['units'][n]}" for n, v in e["parameters"].items()))
        if e["not_separable_from"]:
            prog.note(f"  cannot be separated from: {', '.join(a['id'] for a in e['not_separable_from'])}")
    if not res["effects"] and res["status"] == "explained":
        prog.note("no effect named: the model explains the data within its noise")
    prog.note(f"gap {g['before']:.4g} -> {g['after']:.4g} N m (noise floor {g['noise_floor']:.4g}, the sensors' "
              f"{g['absolute_floor']:.4g}); {res['wall_time_s']:.1f} s")


def run(args) -> int:
    from deltabench.engines.model.engine import EngineError, InverseDynamics
    from deltabench.engines.model.kinematics import KinematicsError
    from deltabench.engines.registry import create
    from deltabench.estimation.consistent import ConsistencyError
    from deltabench.estimation.diagnosis import diagnose
    from deltabench.progress import Progress
    from deltabench.reports.diagnosis_plots import write_diagnosis
    from deltabench.resources import peak_memory

    engine = engine_name(args.engine, "diagnose")
    cands = candidates(args.candidates, "diagnose")
    desc, rigid, nom, baseline_cov = nominal(args, "diagnose")
    meas, warnings = measurements(args, "diagnose", "diagnose", desc)
    out = out_dir(args.out)
    prog = Progress()
    verify = create(engine, desc)
    if isinstance(verify, InverseDynamics):
        verify = None  # the search already ran on the regressor's physics: nothing new to verify
    try:
        with prog.task("diagnosis") as cb:
            res = diagnose(meas, desc, progress=cb, verify_engine=verify, candidates=cands, rigid=rigid,
                           nominal=nom, prior=prior(args, "diagnose"), baseline_cov=baseline_cov)
    except (ConsistencyError, EngineError, KinematicsError, ValueError) as exc:
        raise SystemExit(f"deltabench diagnose: {exc}") from exc
    res.warnings = warnings
    rec = res.to_json()
    rec["peak_memory"] = peak_memory()
    write_diagnosis(rec, out)
    _print_diagnosis(rec, rigid, nom, prog)
    print(out / "diagnosis.json")
    if rec["status"] != "explained":
        print(f"deltabench diagnose: {rec['verdict']}", file=sys.stderr)
        return 1
    return 0
