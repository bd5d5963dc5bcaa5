"""The `deltabench` command line. Every verb that produces results takes --out DIR."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

DEFAULT_OUT = Path("reports") / "d3s800"


def _out_dir(path) -> Path:
    """Create the output folder and prove it is writable before any long work starts."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / ".deltabench-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise SystemExit(f"deltabench: output folder {p} is not writable: {exc.strerror or exc}") from exc
    return p


def _description(args):
    from deltabench.engines.model.description import RobotDescription

    try:
        return RobotDescription.from_file(args.mass_properties) if args.mass_properties \
            else RobotDescription.default()
    except ValueError as exc:
        raise SystemExit(f"deltabench: {exc}") from exc


def cmd_run(args) -> int:
    from .pipeline import run_pipeline

    out = _out_dir(args.out)
    return run_pipeline(out, quick=args.quick, seed=args.seed)


def cmd_simulate(args) -> int:
    from deltabench.engines.model.engine import EngineError
    from deltabench.engines.model.kinematics import KinematicsError
    from deltabench.engines.model.scenario import SCENARIOS, Scenario
    from deltabench.engines.model.checks import energy_balance
    from deltabench.engines.registry import create
    from deltabench.reports import plots

    from .progress import Progress

    out = _out_dir(args.out)
    desc = _description(args)
    kw = {}
    if args.duration is not None:
        kw["duration"] = args.duration
    sc = SCENARIOS[args.scenario](**kw)
    if args.rate is not None:
        if args.scenario == "paper_pd":
            raise SystemExit("deltabench simulate: --rate sets the output rate; the PD scenario "
                             "samples at its drive rate")
        sc = Scenario(sc.name, sc.duration, sc.drive, output_rate_hz=args.rate)
    prog = Progress()
    engine = create(args.engine, desc)
    try:
        with prog.task(f"{sc.name} on {engine.name}") as cb:
            tr = engine.run(sc, progress=cb)
    except (KinematicsError, ValueError) as exc:
        print(f"deltabench simulate: {exc}", file=sys.stderr)
        return 1
    except EngineError as exc:
        print(f"deltabench simulate: {exc}", file=sys.stderr)
        if exc.partial is not None:
            paths = exc.partial.save(out, f"{sc.name}_{engine.name}_partial")
            print(f"deltabench simulate: kept {exc.partial.n} samples in {paths['csv']}", file=sys.stderr)
        return 1
    paths = tr.save(out)
    figs = plots.trajectory_figures([tr], out)
    eb = energy_balance(tr)
    prog.note(f"{tr.n} samples, wall {tr.diagnostics['wall_time_s']:.2f} s; drive work "
              f"{eb['work_J']:.6f} J, energy change {eb['energy_change_J']:.6f} J")
    for p in [*paths.values(), *figs]:
        print(p)
    return 0


def cmd_cad(args) -> int:
    import tempfile
    import time

    try:
        from deltabench.cad import build
    except ImportError as exc:
        raise SystemExit(f"deltabench cad needs CadQuery: {exc} (install with pip install -e '.[cad]')") from exc
    from .progress import Progress

    prog = Progress()
    t0 = time.perf_counter()
    if args.check:
        with tempfile.TemporaryDirectory() as td:
            build.regenerate(td, progress=prog.note, pictures=False)
            problems = build.check(td)
        if problems:
            print("deltabench cad --check: the committed CAD files differ from a fresh regeneration:",
                  file=sys.stderr)
            for p in problems:
                print(f"  {p}", file=sys.stderr)
            return 1
        prog.note(f"cad --check: committed files match a fresh regeneration "
                  f"({time.perf_counter() - t0:.1f} s)")
        return 0
    out = _out_dir(args.out)
    res = build.regenerate(out, progress=prog.note, pictures=not args.no_pictures)
    for p in res["paths"].values():
        print(p)
    if args.update:
        for path in build.install(out):
            print(f"updated {path}")
    prog.note(f"cad: done in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_compare(args) -> int:
    from deltabench.engines.registry import available

    from .pipeline import run_compare

    engines = args.engines.split(",")
    bad = [e for e in engines if e not in available()]
    if bad:
        raise SystemExit(f"deltabench compare: unknown engine(s) {bad}; available: {available()}")
    out = _out_dir(args.out)
    return run_compare(out, engines, args.scenarios.split(","), args.duration)


def _engine_name(name, verb):
    from deltabench.engines.registry import available

    if name not in available():
        raise SystemExit(f"deltabench {verb}: unknown engine {name!r}; available: {', '.join(available())}")
    return name


def cmd_experiment(args) -> int:
    from deltabench.engines.model.description import ParameterView
    from deltabench.estimation import excitation
    from deltabench.estimation.virtual import MASSES, SensorModel, VirtualExperiment, table3_truth

    from .progress import Progress

    engine = _engine_name(args.engine, "experiment")
    out = _out_dir(args.out)
    base = _description(args)
    truth = table3_truth(base) if args.truth == "table3" else base
    if args.set:
        try:
            truth = truth.with_params({k: float(v) for k, v in (kv.split("=") for kv in args.set)})
        except (ValueError, KeyError) as exc:
            raise SystemExit(f"deltabench experiment: --set: {exc}") from None
    prog = Progress()
    if args.optimise:
        with prog.task("optimising the excitation") as cb:
            opt = excitation.optimise(MASSES, base, seed=args.seed, starts=2, maxiter=150, progress=cb)
        motion = opt.motion
        prog.note(f"excitation: condition number {opt.initial_condition_number:.1f} -> {opt.condition_number:.1f}")
    else:
        motion = excitation.random_motion(args.seed)
    exp = VirtualExperiment(truth, motion=motion, duration=args.duration, engine=engine,
                            sensor=SensorModel(args.counts, args.torque_noise), seed=args.seed, name=args.name)
    with prog.task(f"virtual experiment on {engine}") as cb:
        res = exp.write(out, progress=cb)
    vals = ParameterView(MASSES).get(truth)
    prog.note("truth: " + ", ".join(f"{n} {v:.4g}" for n, v in zip(MASSES, vals)) + f"; seed {args.seed}")
    for p in res["files"].values():
        print(p)
    return 0


def _names(text: str, verb: str, option: str) -> list[str]:
    """Comma-separated parameter names, each known to the registry."""
    from deltabench.engines.model import parameters as registry

    names = [p.strip() for p in (text or "").split(",") if p.strip()]
    try:
        return registry.check_names(names, option)
    except (KeyError, ValueError) as exc:
        raise SystemExit(f"deltabench {verb}: {option}: {exc.args[0]}") from None


def _add_data_options(p) -> None:
    p.add_argument("--angle-unit", choices=["rad", "deg"], default="rad", help="unit of the q columns (default rad)")
    p.add_argument("--torque-unit", choices=["Nm", "mNm", "kNm"], default="Nm",
                   help="unit of the tau columns (default Nm)")
    p.add_argument("--columns", default="", metavar="NAME=COLUMN,...",
                   help="contract column names found under other names, e.g. q1=enc1,tau1=cmd1")
    p.add_argument("--force", action="store_true",
                   help="go on when a plausibility check fails (each failure is recorded in the outputs)")


def _measurements(args, verb: str, method: str, description):
    """Load the files with the user's units and column names, then the plausibility checks
    (estimation/plausibility.py): refused with what was measured and the likely cause,
    unless --force. Returns (measurements, warnings for the outputs)."""
    from deltabench.estimation import plausibility
    from deltabench.estimation.measurement import MeasurementError, load_many

    columns = {}
    for item in (c.strip() for c in (args.columns or "").split(",") if c.strip()):
        name, _, col = item.partition("=")
        if not (name and col):
            raise SystemExit(f"deltabench {verb}: --columns: {item!r} is not NAME=COLUMN")
        columns[name.strip()] = col.strip()
    try:
        meas = load_many(args.files, angle_unit=args.angle_unit, torque_unit=args.torque_unit, columns=columns)
        warnings = plausibility.require(meas, description, method, force=args.force)
    except MeasurementError as exc:
        raise SystemExit(f"deltabench {verb}: {exc}") from exc
    if warnings:
        print(f"deltabench {verb}: WARNING: going on with {sum(not w['ok'] for w in warnings)} failed plausibility "
              f"check(s) (--force): " + "; ".join(f"{w['file']}: {w['check']}: {w['cause']}" for w in warnings
                                                if not w["ok"]), file=sys.stderr)
    return meas, warnings


def _prior(args, verb):
    from deltabench.estimation.prior import PriorUncertainty

    try:
        return PriorUncertainty(args.prior_mass, args.prior_com, args.prior_inertia)
    except ValueError as exc:
        raise SystemExit(f"deltabench {verb}: {exc}") from None


def _add_prior_options(p) -> None:
    from deltabench.estimation.prior import PriorUncertainty

    d = PriorUncertainty()
    p.add_argument("--prior-mass", type=_positive(), default=d.mass,
                   help=f"one-sigma uncertainty of the prior's masses, relative (default {d.mass:g})")
    p.add_argument("--prior-com", type=_positive(), default=d.com,
                   help=f"one-sigma uncertainty of the prior's centres of mass, fraction of the body's length "
                        f"(default {d.com:g})")
    p.add_argument("--prior-inertia", type=_positive(), default=d.inertia,
                   help=f"one-sigma uncertainty of the prior's inertias, relative (default {d.inertia:g})")


def cmd_estimate(args) -> int:
    from deltabench.estimation.workflow import METHODS, estimate
    from deltabench.reports.estimation_report import write_estimate

    from .progress import Progress

    engine = _engine_name(args.engine, "estimate")
    if args.method not in METHODS:
        raise SystemExit(f"deltabench estimate: unknown method {args.method!r}; available: {', '.join(METHODS)}")
    params = _names(args.params, "estimate", "--params") or None
    derive = _names(args.derive, "estimate", "--derive")
    desc = _description(args)
    if params:
        try:
            from deltabench.engines.model.description import ParameterView

            ParameterView(params).get(desc)
        except KeyError as exc:
            raise SystemExit(f"deltabench estimate: --params: {exc.args[0]}") from None
    meas, warnings = _measurements(args, "estimate", args.method, desc)
    out = _out_dir(args.out)
    prog = Progress()
    options = {"prior": _prior(args, "estimate"), "derive": derive}
    if args.method == "output_error":
        options["start"] = args.start
    from deltabench.engines.model.engine import EngineError
    from deltabench.engines.model.kinematics import KinematicsError
    from deltabench.estimation.consistent import ConsistencyError
    from deltabench.estimation.estimate import EstimationError

    try:
        with prog.task(f"{args.method} on {engine}" + (" (base parameters)" if params is None else "")) as cb:
            est, failure = estimate(meas, engine, args.method, params, desc, progress=cb, **options)
    except (EstimationError, ConsistencyError, EngineError, KinematicsError, ValueError) as exc:
        raise SystemExit(f"deltabench estimate: {exc}") from exc
    est.warnings = warnings
    rec = est.to_json()
    write_estimate(rec, est.model(), out)
    if failure is not None:
        print(f"deltabench estimate: {failure}; what it reached is in {out / 'estimate.json'}", file=sys.stderr)
        return 2
    if rec.get("mode") == "base_parameters":
        bp = rec["base_parameters"]
        prog.note(f"{bp['count']} base parameters (combinations the data determine):")
        for it in bp["items"]:
            std = "not identifiable" if it["std"] is None else f"+- {it['std']:.3g}"
            prog.note(f"  {it['name'][:52]:52s} {it['initial']:10.5g} -> {it['value']:10.5g} {std} {it['unit']}")
        prog.note("derived (data and prior together):")
    for n, r in rec["parameters"].items():
        std = "not identifiable" if r["std"] is None else f"+- {r['std']:.3g}"
        prog.note(f"  {n:12s} {r['initial']:10.5g} -> {r['value']:10.5g} {std} {r['unit']}  ({r['verdict']})")
    for note in rec.get("notes", []):
        prog.note(f"note: {note}")
    prog.note(f"fit {rec['fit']['initial']:.4g} -> {rec['fit']['final']:.4g} ({rec['fit']['metric']}); "
              f"{rec['wall_time_s']:.2f} s")
    print(out / "estimate.json")
    print(out / "model.json")
    return 0


def cmd_validate(args) -> int:
    from deltabench.estimation.measurement import MeasurementError
    from deltabench.estimation.workflow import validate
    from deltabench.reports.estimation_report import write_validation

    from deltabench.engines.model.description import RobotDescription

    engine = _engine_name(args.engine, "validate")
    meas, warnings = _measurements(args, "validate", "validate", RobotDescription.default())
    out = _out_dir(args.out)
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


def _nominal(args, verb):
    """The nominal model of a diagnosis: the baseline's estimated model (rigid body held), a
    mass-properties file or the CAD (rigid-body base parameters re-identified)."""
    from deltabench.estimation.estimate import model_from_json
    from deltabench.estimation.workflow import read_estimate

    if args.baseline:
        if args.mass_properties:
            raise SystemExit(f"deltabench {verb}: give --baseline or --mass-properties, not both")
        try:
            rec = read_estimate(args.baseline)
            desc = model_from_json(rec, args.baseline)
        except ValueError as exc:
            raise SystemExit(f"deltabench {verb}: --baseline: {exc}") from exc
        if rec.get("status", "ok") != "ok":
            raise SystemExit(f"deltabench {verb}: --baseline {args.baseline}: field 'status' is "
                             f"{rec.get('status')!r}: a failed estimate is no baseline "
                             f"({rec.get('failure') or rec.get('message')})")
        return desc, "held", {"kind": "baseline", "source": str(args.baseline)}
    desc = _description(args)
    return desc, "base", {"kind": "file" if args.mass_properties else "cad", "source": desc.source or desc.name}


def cmd_diagnose(args) -> int:
    from deltabench.engines.model.effects import EFFECTS
    from deltabench.engines.registry import create
    from deltabench.estimation.diagnosis import diagnose
    from deltabench.reports.diagnosis_plots import write_diagnosis

    from .progress import Progress

    engine = _engine_name(args.engine, "diagnose")
    cands = tuple(c.strip() for c in args.candidates.split(",")) if args.candidates else tuple(EFFECTS)
    bad = [c for c in cands if c not in EFFECTS]
    if bad:
        raise SystemExit(f"deltabench diagnose: unknown effect(s) {bad}; known: {', '.join(EFFECTS)}")
    desc, rigid, nominal = _nominal(args, "diagnose")
    meas, warnings = _measurements(args, "diagnose", "diagnose", desc)
    out = _out_dir(args.out)
    prog = Progress()
    from deltabench.engines.model.engine import InverseDynamics

    verify = create(engine, desc)
    if isinstance(verify, InverseDynamics):
        verify = None  # the search already ran on the regressor's physics: nothing new to verify
    from deltabench.engines.model.engine import EngineError
    from deltabench.engines.model.kinematics import KinematicsError
    from deltabench.estimation.consistent import ConsistencyError

    try:
        with prog.task("diagnosis") as cb:
            res = diagnose(meas, desc, progress=cb, verify_engine=verify, candidates=cands, rigid=rigid,
                           nominal=nominal, prior=_prior(args, "diagnose"))
    except (ConsistencyError, EngineError, KinematicsError, ValueError) as exc:
        raise SystemExit(f"deltabench diagnose: {exc}") from exc
    res.warnings = warnings
    rec = res.to_json()
    write_diagnosis(rec, out)
    g = rec["gap"]
    prog.note(f"nominal: {nominal['kind']} ({nominal['source']}); rigid-body parameters "
              + ("held" if rigid == "held" else "re-identified"))
    for c in rec["rigid_body_changes"]:
        prog.note(f"rigid-body change: {c['name']} {c['nominal']:.4g} -> {c['value']:.4g} +- {c['std']:.2g} {c['unit']}"
                  + (f" (could also be: {', '.join(c['could_also_be'])})" if c["could_also_be"] else ""))
    for e in rec["effects"]:
        prog.note(f"found {e['id']} on joints {e['joints'] or '-'}: " +
                  ", ".join(f"{n} = {v:.4g} {e['units'][n]}" for n, v in e["parameters"].items()))
        if e["not_separable_from"]:
            prog.note(f"  cannot be separated from: {', '.join(a['id'] for a in e['not_separable_from'])}")
    if not rec["effects"] and rec["status"] == "explained":
        prog.note("no effect named: the model explains the data within its noise")
    prog.note(f"gap {g['before']:.4g} -> {g['after']:.4g} N m (noise floor {g['noise_floor']:.4g}, the sensors' "
              f"{g['absolute_floor']:.4g}); {rec['wall_time_s']:.1f} s")
    print(out / "diagnosis.json")
    if rec["status"] != "explained":
        print(f"deltabench diagnose: {rec['verdict']}", file=sys.stderr)
        return 1
    return 0


def _seeds(text: str) -> list[int]:
    """Seeds as given by --seeds (0-19, 1,2,5): non-negative, ranges increasing, not empty."""
    out = []
    for part in (p.strip() for p in text.split(",")):
        if "-" in part:
            a, b = (int(x) for x in part.split("-"))
            if b < a:
                raise ValueError(f"range {part!r} runs backwards")
            out += list(range(a, b + 1))
        elif part:
            out.append(int(part))
    if not out or min(out) < 0:
        raise ValueError("no seeds" if not out else "seeds must not be negative")
    return out


def _number(kind, zero_allowed: bool):
    """An argparse type: a finite number of ``kind`` above zero (or at it, if allowed)."""
    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (np.isfinite(v) and (v >= 0 if zero_allowed else v > 0)):
            raise argparse.ArgumentTypeError(f"{'must not be negative' if zero_allowed else 'must be positive'}, "
                                             f"got {text}")
        return v
    parse.__name__ = f"{'non-negative' if zero_allowed else 'positive'} {kind.__name__}"
    return parse


def _positive(kind=float):
    return _number(kind, zero_allowed=False)


def _non_negative(kind=float):
    return _number(kind, zero_allowed=True)


def _file_stem(text: str) -> str:
    """A name that stays inside --out: no folders, no '..'."""
    if not text or "/" in text or "\\" in text or text in (".", "..") or text.startswith("."):
        raise argparse.ArgumentTypeError(f"{text!r}: a plain file name (no folders, not hidden) is needed")
    return text


def cmd_campaign(args) -> int:
    from deltabench.engines.model.effects import EFFECTS
    from deltabench.engines.registry import available
    from deltabench.estimation.workflow import METHODS
    from deltabench.reports.report import Section, Table, write_report

    from . import campaign
    from .progress import Progress

    engines, methods = args.engines.split(","), args.methods.split(",")
    effects = args.effects.split(",")
    bad = [e for e in engines if e not in available()] + [m for m in methods if m not in (*METHODS, "diagnose")] \
        + [x for x in effects if x != "none" and x not in EFFECTS]
    if bad:
        raise SystemExit(f"deltabench campaign: unknown engine, method or effect {bad}")
    try:
        seeds = _seeds(args.seeds)
    except ValueError as exc:
        raise SystemExit(f"deltabench campaign: --seeds {args.seeds!r}: {exc}; use e.g. 0-19 or 1,2,5") from None
    out = _out_dir(args.out)
    try:
        ex = campaign.make_executor(args.executor, args.scheduler, args.workers, args.scheduler_timeout)
    except (ImportError, ConnectionError) as exc:
        raise SystemExit(f"deltabench campaign: {exc}") from exc
    tasks = campaign.tasks_of(seeds, engines, methods, effects, args.duration)
    prog = Progress()
    try:
        with prog.task(f"campaign: {len(tasks)} tasks on {ex.name}") as cb:
            rec = campaign.run_campaign(tasks, out, ex, progress=cb)
    finally:
        ex.close()
    fig = campaign.plot(rec, out)
    rows = [[k, v["runs"],
             json.dumps(v.get("inside_95", {k2: v[k2] for k2 in ("named_exactly", "false_alarms") if k2 in v}))]
            for k, v in rec["summary"].items()]
    write_report(out, "deltabench campaign", [Section("Campaign", [
        f"{rec['tasks']} tasks ({rec['from_cache']} from the cache, {rec['run_now']} run now) on the {rec['executor']} "
        f"executor in {rec['wall_s']:.1f} s; seeds {args.seeds} (recorded per task)."],
        [Table(["study", "runs", "inside 95 % / named"], rows)], [fig])], {"campaign": rec})
    prog.note(f"campaign: {rec['tasks']} tasks, {rec['from_cache']} cached; {out / 'campaign.json'}")
    if rec["failed"]:
        print(f"deltabench campaign: {len(rec['failed'])} task(s) failed (recorded in campaign.json; a rerun retries "
              f"them), first: {rec['failed'][0]['error'][:200]}", file=sys.stderr)
        return 1
    return 0


def cmd_bench(args) -> int:
    from .bench import run_bench

    return run_bench(_out_dir(args.out), quick=args.quick)


def cmd_info(args) -> int:
    from deltabench.engines.model import kinematics
    from deltabench.engines.registry import available

    desc = _description(args)
    print(f"robot: {desc.name} ({desc.source})")
    print(f"geometry: {desc.geometry.to_dict()}")
    print(f"home motor angle: {kinematics.home_angles(desc.geometry)[0] * 180 / 3.141592653589793:.6f} deg")
    for k, b in desc.bodies.items():
        print(f"{k:9s} m {b.mass:8.4f} kg  com {list(b.com)}  I_com diag "
              f"{[b.inertia[i][i] for i in range(3)]}")
    print(f"engines: {', '.join(available())}")
    if args.base_parameters:
        from deltabench.engines.model import base_parameters as bp

        b = bp.for_description(desc)
        print(f"{b.count} base parameters of the closed chain (pivoted QR of the regressor over {b.samples} random "
              f"workspace samples, tolerance {b.tolerance:g}; QR diagonal gap {b.r_diagonal[b.count - 1]:.2e} -> "
              f"{b.r_diagonal[b.count]:.2e}):")
        for k in range(b.count):
            terms = [("-" if c < 0 else "+", n if abs(abs(c) - 1) < 1e-9 else f"{abs(c):.6g} {n}")
                     for n, c in b.combination(k).items()]
            comb = " ".join(f"{s} {t}" for s, t in terms).removeprefix("+ ")
            print(f"  {k + 1:2d}. {b.names[k]} [{b.units()[k]}] = {comb}")
        print(f"not in the torques at all: {', '.join(b.unidentifiable)}")
    return 0


def _add_out(p, verb: str) -> None:
    p.add_argument("--out", default=f"{verb}-out", help=f"output folder (default {verb}-out)")


def _add_engine(p, what: str = "engine") -> None:
    from deltabench.engines.registry import exact_engine

    default = exact_engine()
    p.add_argument("--engine", default=default, help=f"{what} (default {default})")


def build_parser() -> argparse.ArgumentParser:
    from deltabench import __version__
    from deltabench.estimation.virtual import DEFAULT_COUNTS, DEFAULT_TORQUE_NOISE

    p = argparse.ArgumentParser(prog="deltabench", description=__doc__ or "deltabench")
    p.add_argument("--version", action="version", version=f"deltabench {__version__}")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    r = sub.add_parser("run", help="the main job on the built-in D3S-800 defaults, with a report",
                       description="Run every stage of the benchmark on the built-in D3S-800 defaults "
                                   "and write index.html, summary.md and results.json to --out.")
    r.add_argument("--out", default=str(DEFAULT_OUT), help=f"output folder (default {DEFAULT_OUT})")
    r.add_argument("--quick", action="store_true", help="shortened scenarios (a smoke run)")
    r.add_argument("--seed", type=int, default=0, help="seed of every random draw (recorded)")
    r.set_defaults(func=cmd_run)

    from deltabench.engines.model.scenario import SCENARIOS
    from deltabench.engines.registry import available

    s = sub.add_parser("simulate", help="run one scenario on one engine",
                       description="Simulate a scenario and write the trajectory (CSV, NPZ, JSON) "
                                   "and plots (paper Figs. 9-13) to --out.")
    s.add_argument("--scenario", choices=sorted(SCENARIOS), default="paper")
    s.add_argument("--engine", choices=available(), default="reference")
    s.add_argument("--duration", type=_positive(), default=None, help="seconds (default: the scenario's)")
    s.add_argument("--rate", type=_positive(), default=None, help="output rate, Hz (kinematic/zero-torque)")
    s.add_argument("--mass-properties", default=None, help="mass-properties JSON (default: built-in)")
    _add_out(s, "simulate")
    s.set_defaults(func=cmd_simulate)

    k = sub.add_parser("compare", help="run scenarios on several engines and compare them",
                       description="Run scenarios on every engine; errors of each against the first "
                                   "engine (determinate quantities), overlay and error plots, JSON.")
    k.add_argument("--engines", default="reference,fastpath,exudyn,pybullet",
                   help="comma-separated; the first is the reference (default reference,fastpath,exudyn,pybullet)")
    k.add_argument("--scenarios", default="paper,exciting,free_swing", help="comma-separated scenario names")
    k.add_argument("--duration", type=_positive(), default=None, help="seconds (default: each scenario's)")
    _add_out(k, "compare")
    k.set_defaults(func=cmd_compare)

    c = sub.add_parser("cad", help="regenerate the CAD parts and their mass properties",
                       description="Build the D3S-800 parts with CadQuery, export STEP/STL, the assembly "
                                   "(STEP, GLB, PNG), mass properties from the STEP files and the table "
                                   "CAD vs Table 2, to --out.")
    _add_out(c, "cad")
    c.add_argument("--check", action="store_true",
                   help="regenerate in a temporary folder and compare with the committed files; "
                        "exit 1 with the differences")
    c.add_argument("--update", action="store_true",
                   help="also replace the committed files (cad/mass_properties.json, cad/step/*.step)")
    c.add_argument("--no-pictures", action="store_true", help="skip the assembly STEP/GLB/PNG")
    c.set_defaults(func=cmd_cad)

    x = sub.add_parser("experiment", help="write a virtual experiment (measurement files + truth)",
                       description="Run an engine as a virtual D3S-800 under the sampled PD drive with "
                                   "encoder quantisation and torque noise; write NAME.csv/.json (the "
                                   "measurement contract) and NAME.truth.json to --out.")
    _add_engine(x, "engine of the virtual robot")
    x.add_argument("--truth", choices=["table3", "default"], default="table3",
                   help="true masses: the paper's Table 3 estimates (default) or the description's")
    x.add_argument("--set", nargs="*", metavar="NAME=VALUE", help="override true parameters, e.g. m_rod=0.31")
    x.add_argument("--duration", type=_positive(), default=8.0, help="seconds (default 8)")
    x.add_argument("--counts", type=_non_negative(int), default=DEFAULT_COUNTS,
                   help=f"encoder counts per revolution, 0 for an exact reading "
                        f"(default 2^{int(np.log2(DEFAULT_COUNTS))})")
    x.add_argument("--torque-noise", type=_non_negative(), default=DEFAULT_TORQUE_NOISE,
                   help=f"torque noise std, N m (default {DEFAULT_TORQUE_NOISE:g})")
    x.add_argument("--optimise", action="store_true", help="optimise the Fourier excitation first")
    x.add_argument("--seed", type=int, default=0, help="seed of the motion and the noise (recorded)")
    x.add_argument("--name", type=_file_stem, default="virtual", help="file stem inside --out (default virtual)")
    x.add_argument("--mass-properties", default=None, help="base description (default built-in)")
    _add_out(x, "experiment")
    x.set_defaults(func=cmd_experiment)

    e = sub.add_parser("estimate", help="estimate parameters from measurement files",
                       description="Fit parameters to one or more measurement files (CSV + JSON contract; "
                                   "several files share the parameters). Writes estimate.json, figures "
                                   "and a report to --out.")
    e.add_argument("files", nargs="+", help="measurement CSV files")
    _add_engine(e)
    e.add_argument("--method", default="idim", help="idim or output_error (default idim)")
    e.add_argument("--params", default="",
                   help="comma-separated parameter names to fit with everything else held at the prior "
                        "(e.g. m_arm,m_forearm,m_rod,m_platform; their std then includes what the held "
                        "parameters' prior uncertainty can move them by); default: the base parameters")
    e.add_argument("--derive", default="m_arm,m_forearm,m_rod,m_platform",
                   help="parameters reported from the base parameters and the prior (default the four masses)")
    _add_prior_options(e)
    e.add_argument("--start", choices=["idim", "prior"], default="idim",
                   help="output error: start from the IDIM estimate (default) or from the prior")
    e.add_argument("--mass-properties", default=None,
                   help="prior description (default built-in CAD); a model.json of an earlier estimate works too")
    _add_data_options(e)
    _add_out(e, "estimate")
    e.set_defaults(func=cmd_estimate)

    v = sub.add_parser("validate", help="predict held-out data with an estimated model",
                       description="Predict measurement files with the model of an estimate.json and "
                                   "report the residual against the initial model.")
    v.add_argument("model", help="estimate.json written by deltabench estimate")
    v.add_argument("files", nargs="+", help="held-out measurement CSV files")
    _add_engine(v)
    _add_data_options(v)
    _add_out(v, "validate")
    v.set_defaults(func=cmd_validate)

    d = sub.add_parser("diagnose", help="find the effects the model misses in measurement files",
                       description="Fit the nominal model, locate where it disagrees with the data, name "
                                   "the missing effects one by one (library of spec ids) until none is "
                                   "significant; writes diagnosis.json, figures and a report to --out.")
    d.add_argument("files", nargs="+", help="measurement CSV files")
    _add_engine(d, "engine on which the final model is verified (the search runs on the regressor)")
    d.add_argument("--baseline", default=None, metavar="ESTIMATE_JSON",
                   help="an estimate.json of this robot (deltabench estimate on a clean run): its rigid-body "
                        "parameters are held, so a payload, rotor inertia ... are named as effects with their size")
    d.add_argument("--candidates", default=None, help="comma-separated effect ids (default the whole library)")
    d.add_argument("--mass-properties", default=None,
                   help="nominal description (default the built-in CAD); its rigid-body base parameters are "
                        "re-identified first and their moves reported as rigid_body_changes")
    _add_prior_options(d)
    _add_data_options(d)
    _add_out(d, "diagnose")
    d.set_defaults(func=cmd_diagnose)

    g = sub.add_parser("campaign", help="Monte Carlo / sweep studies over seeds, engines, methods, effects",
                       description="Virtual experiments and their estimation (or diagnosis) for every "
                                   "combination, mapped over a process pool (default), in-process dask or a "
                                   "dask.distributed scheduler; each task cached under --out/cache, so a "
                                   "rerun resumes an interrupted campaign.")
    g.add_argument("--seeds", default="0-9", help="e.g. 0-19 or 1,2,5 (default 0-9)")
    g.add_argument("--engines", default="fastpath", help="comma-separated estimation engines")
    g.add_argument("--methods", default="idim", help="comma-separated: idim, output_error, diagnose")
    g.add_argument("--effects", default="none", help="comma-separated hidden effects ('none' for clean data)")
    g.add_argument("--duration", type=_positive(), default=4.0, help="seconds per virtual experiment")
    g.add_argument("--executor", default="process", choices=["serial", "process", "dask"])
    g.add_argument("--scheduler", default=None, help="dask.distributed scheduler address (implies dask)")
    g.add_argument("--workers", type=_positive(int), default=None, help="workers of the local pool or cluster")
    g.add_argument("--scheduler-timeout", type=_positive(), default=None,
                   help="seconds to reach a dask scheduler before giving up (default 10)")
    _add_out(g, "campaign")
    g.set_defaults(func=cmd_campaign)

    b = sub.add_parser("bench", help="performance figures: engines, estimation and diagnosis scaling, workers",
                       description="Time every engine on the paper scenario (kinematic and PD), estimation "
                                   "and diagnosis against trajectory length, number of parameters and of "
                                   "experiments, and a campaign against its workers; report with plots in --out.")
    b.add_argument("--quick", action="store_true", help="short scenarios")
    _add_out(b, "bench")
    b.set_defaults(func=cmd_bench)

    i = sub.add_parser("info", help="print the robot description and the engines",
                       description="Print the robot description, the home angle and the engines.")
    i.add_argument("--mass-properties", default=None)
    i.add_argument("--base-parameters", action="store_true",
                   help="also print the base parameters: the combinations of standard parameters the motor "
                        "torques depend on (what any estimation can determine)")
    i.set_defaults(func=cmd_info)
    return p


def _save_traceback(verb: str) -> Path:
    """The full traceback of an unexpected error, for a bug report (the user sees one line)."""
    import tempfile
    import traceback

    fd, path = tempfile.mkstemp(prefix=f"deltabench-{verb}-", suffix=".traceback.txt")
    with os.fdopen(fd, "w") as f:
        traceback.print_exc(file=f)
    return Path(path)


def main(argv=None) -> int:
    from deltabench import interrupt

    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        parser = build_parser()  # imports the kernels its defaults come from: ~1 s
    except KeyboardInterrupt:
        print("deltabench: interrupted", file=sys.stderr)
        return 130
    args = parser.parse_args(argv)
    stopped = f"deltabench {args.verb}: interrupted; files already written are kept"
    with interrupt.handling():
        try:
            code = int(args.func(args) or 0)
            if interrupt.requested():  # pressed, swallowed, and no progress tick came after it
                print(stopped, file=sys.stderr)
                return 130
            return code
        except KeyboardInterrupt:
            print(stopped, file=sys.stderr)
            return 130
        except Exception as exc:  # noqa: BLE001 - no traceback reaches a user
            if interrupt.requested():  # e.g. the SystemError of a Ctrl-C inside a compiled kernel
                print(stopped, file=sys.stderr)
                return 130
            if isinstance(exc, OSError):  # a full disk, an unwritable file: the path and the reason
                where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
                print(f"deltabench {args.verb}: cannot write or read{where}: {exc.strerror or exc}", file=sys.stderr)
                return 1
            path = _save_traceback(args.verb)
            print(f"deltabench {args.verb}: unexpected error: {type(exc).__name__}: {exc} (full traceback in {path}; "
                  "please report it)", file=sys.stderr)
            return 1


if __name__ == "__main__":
    raise SystemExit(main())
