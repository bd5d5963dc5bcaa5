"""`deltabench estimate`: parameters fitted to measurement files (IDIM or output error)."""

from __future__ import annotations

import shutil
import sys

from ..inputs import description, engine_name, measurements, names, out_dir, prior
from ..options import add_data_options, add_description, add_engine, add_out, add_prior_options

SEGMENT_CACHE = "segment-cache"  # under --out: an interrupted long output-error fit resumes from it


def add_parser(sub) -> None:
    e = sub.add_parser("estimate", help="estimate parameters from measurement files",
                       description="Fit parameters to one or more measurement files (CSV + JSON contract; "
                                   "several files share the parameters). Writes estimate.json, figures "
                                   "and a report to --out.")
    e.add_argument("files", nargs="+", help="measurement CSV files")
    add_engine(e)
    e.add_argument("--method", default="idim", help="idim or output_error (default idim)")
    e.add_argument("--params", default="",
                   help="comma-separated parameter names to fit with everything else held at the prior "
                        "(e.g. m_arm,m_forearm,m_rod,m_platform; their std then includes what the held "
                        "parameters' prior uncertainty can move them by); default: the base parameters")
    e.add_argument("--derive", default="m_arm,m_forearm,m_rod,m_platform",
                   help="parameters reported from the base parameters and the prior (default the four masses)")
    add_prior_options(e)
    e.add_argument("--start", choices=["idim", "prior"], default="idim",
                   help="output error: start from the IDIM estimate (default) or from the prior")
    e.add_argument("--workers", type=int, default=None, metavar="N",
                   help="IDIM on an engine without a regressor: its design's runs on N local processes; "
                        "output error on a log longer than 120 s: its segments on N local processes "
                        "(default every core this process may use; 1: one after the other; the numbers "
                        "are the same)")
    e.add_argument("--segment", type=float, default=None, metavar="SECONDS",
                   help="output error: replay the log in segments of SECONDS, each from the measured state "
                        "2 s before it (bounded memory, segments in parallel, an interrupted fit resumes); "
                        "0: one whole replay (default: 60 s segments for a log longer than 120 s)")
    e.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="output error on a long log: its segments on this dask.distributed scheduler, "
                        "e.g. tcp://127.0.0.1:8786")
    e.add_argument("--scheduler-timeout", type=float, default=None,
                   help="seconds to reach the dask scheduler before giving up (default 10)")
    add_description(e, "prior description")
    add_data_options(e)
    add_out(e, "estimate")
    e.set_defaults(func=run)


def _check_in_description(params, desc) -> None:
    """Each of --params is a parameter of the description (names() knew it)."""
    if params:
        try:
            from deltabench.engines.model.description import ParameterView

            ParameterView(params).get(desc)
        except KeyError as exc:
            raise SystemExit(f"deltabench estimate: --params: {exc.args[0]}") from None


def _print_estimate(rec, prog) -> None:
    """The estimate as the user reads it: base parameters (if fitted), parameters, notes, fit."""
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


def _segment_executor(args, meas):
    """Where a long log's output-error segments run: the dask scheduler of --scheduler, else
    --workers local processes (default every core); None for a log replayed whole, or one
    worker (this process)."""
    from deltabench.estimation.parallel_runs import local_workers
    from deltabench.estimation.replay_segments import LONG_LOG_S, SETTLE_S

    if args.segment is not None and args.segment != 0 and not SETTLE_S < args.segment < float("inf"):
        raise SystemExit(f"deltabench estimate: --segment must be 0 or longer than the {SETTLE_S:g} s settling "
                         f"window, got {args.segment:g}")
    if args.segment == 0 or (args.segment is None and max(float(m.t[-1] - m.t[0]) for m in meas) <= LONG_LOG_S):
        return None
    if args.scheduler:
        from ..inputs import executor

        args.executor = "dask"
        return executor(args, "estimate")
    n = args.workers or local_workers()
    if n == 1:
        return None
    from deltabench.benchmarks.executors import ProcessExecutor

    return ProcessExecutor(n)


def run(args) -> int:
    from deltabench.estimation.fleet import robot_id_of
    from deltabench.estimation.workflow import METHODS, estimate
    from deltabench.progress import Progress
    from deltabench.reports.estimation_report import write_estimate
    from deltabench.resources import peak_memory

    engine = engine_name(args.engine, "estimate")
    if args.method not in METHODS:
        raise SystemExit(f"deltabench estimate: unknown method {args.method!r}; available: {', '.join(METHODS)}")
    params = names(args.params, "estimate", "--params") or None
    derive = names(args.derive, "estimate", "--derive")
    desc = description(args)
    _check_in_description(params, desc)
    meas, warnings = measurements(args, "estimate", args.method, desc)
    try:
        robot = robot_id_of(meas)
    except ValueError as exc:
        raise SystemExit(f"deltabench estimate: {exc}") from None
    out = out_dir(args.out)
    prog = Progress()
    options = {"prior": prior(args, "estimate"), "derive": derive}
    if args.workers is not None and args.workers < 1:
        raise SystemExit(f"deltabench estimate: --workers must be at least 1, got {args.workers}")
    if (args.scheduler or args.segment is not None) and args.method != "output_error":
        raise SystemExit("deltabench estimate: --segment and --scheduler are output error's (--method "
                         "output_error); IDIM's design runs on local processes (--workers)")
    pool = None
    if args.method == "output_error":
        options["start"] = args.start
        pool = _segment_executor(args, meas)
        options.update(executor=pool, cache_dir=str(out / SEGMENT_CACHE), segment_s=args.segment)
    else:
        options["workers"] = args.workers
    from deltabench.engines.model.engine import EngineError
    from deltabench.engines.model.kinematics import KinematicsError
    from deltabench.estimation.consistent import ConsistencyError
    from deltabench.estimation.estimate import EstimationError

    try:
        with prog.task(f"{args.method} on {engine}" + (" (base parameters)" if params is None else "")) as cb:
            est, failure = estimate(meas, engine, args.method, params, desc, progress=cb, **options)
    except (EstimationError, ConsistencyError, EngineError, KinematicsError, ValueError) as exc:
        raise SystemExit(f"deltabench estimate: {exc}") from exc
    finally:
        if pool is not None:
            pool.close()
    if failure is None:  # a fit that ended keeps nothing to resume from
        shutil.rmtree(out / SEGMENT_CACHE, ignore_errors=True)
    est.warnings = warnings
    rec = est.to_json()
    seg = (rec.get("settings") or {}).get("segments") or {}
    rec["peak_memory"] = peak_memory(int(seg["largest_worker_mib"] * 2**20) if seg.get("largest_worker_mib") else None)
    if robot is not None:
        rec["robot_id"] = robot
    write_estimate(rec, est.model(), out)
    if failure is not None:
        print(f"deltabench estimate: {failure}; what it reached is in {out / 'estimate.json'}", file=sys.stderr)
        return 2
    _print_estimate(rec, prog)
    print(out / "estimate.json")
    print(out / "model.json")
    return 0
