"""`deltabench compare`: scenarios on several engines, each against the first."""

from __future__ import annotations

from pathlib import Path

from ..inputs import description, out_dir
from ..options import add_description, add_out, positive


def add_parser(sub) -> None:
    from deltabench.engines.registry import available

    engines = ",".join(available())
    k = sub.add_parser("compare", help="run scenarios on several engines and compare them",
                       description="Run scenarios on every engine; errors of each against the first "
                                   "engine (determinate quantities), overlay and error plots, JSON.")
    k.add_argument("--engines", default=engines,
                   help=f"comma-separated; the first is the reference (default {engines})")
    k.add_argument("--scenarios", default="paper,exciting,free_swing", help="comma-separated scenario names")
    k.add_argument("--duration", type=positive(), default=None, help="seconds (default: each scenario's)")
    add_description(k, "the robot")
    add_out(k, "compare")
    k.set_defaults(func=run)


def run(args) -> int:
    from deltabench.engines.registry import available

    engines = args.engines.split(",")
    bad = [e for e in engines if e not in available()]
    if bad:
        raise SystemExit(f"deltabench compare: unknown engine(s) {bad}; available: {available()}")
    from deltabench.engines.model.scenario import SCENARIOS

    scenarios = args.scenarios.split(",")
    bad = [s for s in scenarios if s not in SCENARIOS]
    if bad:
        raise SystemExit(f"deltabench compare: --scenarios: unknown scenario(s) {bad}; available: {list(SCENARIOS)}")
    desc = description(args)
    out = out_dir(args.out)
    return run_compare(out, engines, scenarios, args.duration, desc)


def run_compare(out, engines, scenarios, duration=None, desc=None) -> int:
    """The given scenarios on every engine, against the first engine."""
    from deltabench import interrupt
    from deltabench.engines.model.description import RobotDescription
    from deltabench.engines.model.scenario import SCENARIOS
    from deltabench.engines.registry import create
    from deltabench.progress import Progress
    from deltabench.reports.report import Section, write_report

    from ..context import RunContext
    from ..stages.scenarios import scenario_stage

    out = Path(out)
    desc = desc or RobotDescription.default()
    prog = Progress()
    ctx = RunContext(out=out, progress=prog, description=desc, engines=list(engines),
                     engine={n: create(n, desc) for n in engines})
    sections, results = [], {"engines": list(engines), "reference_engine": engines[0],
                             "robot": {"name": desc.name, "geometry": desc.geometry.to_dict()}}
    for name in scenarios:
        sc = SCENARIOS[name](geometry=desc.geometry, **({} if duration is None else {"duration": duration}))
        try:
            sec, res = scenario_stage(f"{name} ({sc.duration:g} s)", sc, ctx, [
                f"Errors against {engines[0]}; determinate quantities only (motor-revolute moments "
                "normal to the axis are indeterminate and not compared)."])
        except Exception as exc:
            interrupt.reraise_if_requested(exc)
            sec, res = Section(name, [f"{type(exc).__name__}: {exc}"], status="failed"), {"error": str(exc)}
        sections.append(sec)
        results[name] = res
    results["engine_failures"] = ctx.engine_failures
    paths = write_report(out, "deltabench compare", sections, results)
    prog.note(f"report: {paths['index']}")
    return 1 if results["engine_failures"] or any(s.status == "failed" for s in sections) else 0
