"""What several verbs read from their arguments, checked before any long work starts: the
output folder, the robot description, engine and parameter names, measurement files, the
prior and a diagnosis's nominal model. A bad input ends the verb with one line (SystemExit)."""

from __future__ import annotations

import sys
from pathlib import Path


def out_dir(path) -> Path:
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


def description(args):
    from deltabench.engines.model.description import RobotDescription
    from deltabench.engines.model.robot_file import read_robot_file

    try:
        if getattr(args, "robot", None):
            return read_robot_file(args.robot, bodies_for=cad_bodies_for)
        return RobotDescription.from_file(args.mass_properties) if args.mass_properties \
            else RobotDescription.default()
    except ValueError as exc:
        raise SystemExit(f"deltabench: {exc}") from exc


def cad_bodies_for(geometry, rods, progress=None):
    """The mass properties of the parts `deltabench cad` builds for a geometry (cached)."""
    from deltabench.cad.build import bodies_for

    return bodies_for(geometry, rods, progress=progress)


def engine_name(name, verb):
    from deltabench.engines.registry import LIBRARIES, available, installed

    if name not in available():
        raise SystemExit(f"deltabench {verb}: unknown engine {name!r}; available: {', '.join(available())}")
    if name not in installed([name]):
        raise SystemExit(f"deltabench {verb}: engine {name} needs {', '.join(LIBRARIES.get(name, ()))}, which is not "
                         'installed: pip install -e ".[all]" installs it')
    return name


def names(text: str, verb: str, option: str) -> list[str]:
    """Comma-separated parameter names, each known to the registry."""
    from deltabench.engines.model import parameters as registry

    found = [p.strip() for p in (text or "").split(",") if p.strip()]
    try:
        return registry.check_names(found, option)
    except (KeyError, ValueError) as exc:
        raise SystemExit(f"deltabench {verb}: {option}: {exc.args[0]}") from None


def candidates(text, verb: str) -> tuple:
    """--candidates: comma-separated effect ids, each known (default the whole library)."""
    from deltabench.engines.model.effects import EFFECTS

    cands = tuple(c.strip() for c in text.split(",")) if text else tuple(EFFECTS)
    bad = [c for c in cands if c not in EFFECTS]
    if bad:
        raise SystemExit(f"deltabench {verb}: --candidates: unknown effect(s) {bad}; known: {', '.join(EFFECTS)}")
    return cands


def executor(args, verb: str):
    """The executor of --executor, --scheduler, --workers and --scheduler-timeout, reached
    before any work (an unreachable scheduler, dask not installed: one line)."""
    from deltabench.benchmarks.executors import make_executor

    try:
        return make_executor(args.executor, args.scheduler, args.workers, args.scheduler_timeout)
    except (ImportError, ConnectionError) as exc:
        raise SystemExit(f"deltabench {verb}: {exc}") from exc


def reading(args, verb: str) -> dict:
    """How to read the files (measurement.load's options): units and renamed columns."""
    columns = {}
    for item in (c.strip() for c in (args.columns or "").split(",") if c.strip()):
        name, _, col = item.partition("=")
        if not (name and col):
            raise SystemExit(f"deltabench {verb}: --columns: {item!r} is not NAME=COLUMN")
        columns[name.strip()] = col.strip()
    return {"angle_unit": args.angle_unit, "torque_unit": args.torque_unit, "columns": columns}


def measurements(args, verb: str, method: str, desc):
    """Load the files with the user's units and column names, then the plausibility checks
    (estimation/plausibility.py): refused with what was measured and the likely cause,
    unless --force. Returns (measurements, warnings for the outputs)."""
    from deltabench.estimation import plausibility
    from deltabench.estimation.measurement import MeasurementError, load_many
    from deltabench.reports.estimation_report import data_warnings

    try:
        meas = load_many(args.files, **reading(args, verb))
        warnings = plausibility.require(meas, desc, method, force=args.force)
    except MeasurementError as exc:
        raise SystemExit(f"deltabench {verb}: {exc}") from exc
    failed = [w for w in warnings if not w["ok"]]
    if failed:
        print(f"deltabench {verb}: WARNING: going on with {len(failed)} failed plausibility check(s) (--force): "
              + "; ".join(f"{w['file']}: {w['check']}: {w['cause']}" for w in failed), file=sys.stderr)
    # what loading noticed, and checks passed with a word: said as the reports say them
    for line in data_warnings([w for w in warnings if w["ok"]]):
        print(f"deltabench {verb}: {line}", file=sys.stderr)
    return meas, warnings


def prior(args, verb):
    from deltabench.estimation.prior import PriorUncertainty

    try:
        return PriorUncertainty(args.prior_mass, args.prior_com, args.prior_inertia)
    except ValueError as exc:
        raise SystemExit(f"deltabench {verb}: {exc}") from None


def nominal(args, verb):
    """The nominal model of a diagnosis: the baseline's estimated model (rigid body held), a
    mass-properties file or the CAD (rigid-body base parameters re-identified). Returns
    (description, rigid, the record of it, the baseline's base-parameter covariance or None)."""
    from deltabench.estimation.estimate import base_covariance_from_json, model_from_json
    from deltabench.estimation.workflow import read_estimate

    if args.baseline:
        if args.mass_properties or args.robot:
            raise SystemExit(f"deltabench {verb}: give --baseline or a description (--mass-properties, --robot), "
                             "not both")
        try:
            rec = read_estimate(args.baseline)
            desc = model_from_json(rec, args.baseline)
        except ValueError as exc:
            raise SystemExit(f"deltabench {verb}: --baseline: {exc}") from exc
        if rec.get("status", "ok") != "ok":
            raise SystemExit(f"deltabench {verb}: --baseline {args.baseline}: field 'status' is "
                             f"{rec.get('status')!r}: a failed estimate is no baseline "
                             f"({rec.get('failure') or rec.get('message')})")
        return desc, "held", {"kind": "baseline", "source": str(args.baseline)}, base_covariance_from_json(rec)
    desc = description(args)
    kind = "file" if args.mass_properties or args.robot else "cad"
    return desc, "base", {"kind": kind, "source": desc.source or desc.name}, None
