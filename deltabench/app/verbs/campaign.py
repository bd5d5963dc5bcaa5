"""`deltabench campaign`: Monte Carlo and sweep studies (deltabench.benchmarks.campaign)."""

from __future__ import annotations

import json
import sys

from ..inputs import description, executor, out_dir
from ..options import add_description, add_executor_options, add_out, positive


def add_parser(sub) -> None:
    from deltabench.engines.registry import exact_engine

    g = sub.add_parser("campaign", help="Monte Carlo / sweep studies over seeds, engines, methods, effects",
                       description="Virtual experiments and their estimation (or diagnosis) for every "
                                   "combination, mapped over a process pool (default), in-process dask or a "
                                   "dask.distributed scheduler; each task cached under --out/cache, so a "
                                   "rerun resumes an interrupted campaign.")
    g.add_argument("--seeds", default="0-9", help="e.g. 0-19 or 1,2,5 (default 0-9)")
    g.add_argument("--engines", default=exact_engine(), help="comma-separated estimation engines")
    g.add_argument("--methods", default="idim", help="comma-separated: idim, output_error, diagnose")
    g.add_argument("--effects", default="none", help="comma-separated hidden effects ('none' for clean data)")
    g.add_argument("--duration", type=positive(), default=4.0, help="seconds per virtual experiment")
    add_executor_options(g)
    add_description(g, "the robot of the virtual experiments (default the D3S-800, nominal Table 2)")
    add_out(g, "campaign")
    g.set_defaults(func=run)


def seeds_of(text: str) -> list[int]:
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


def _checked(args) -> tuple[list[str], list[str], list[str], list[int]]:
    """Engines, methods, effects and seeds, each known, before any work."""
    from deltabench.engines.model.effects import EFFECTS
    from deltabench.engines.registry import available
    from deltabench.estimation.workflow import METHODS

    engines, methods = args.engines.split(","), args.methods.split(",")
    effects = args.effects.split(",")
    bad = [e for e in engines if e not in available()] + [m for m in methods if m not in (*METHODS, "diagnose")] \
        + [x for x in effects if x != "none" and x not in EFFECTS]
    if bad:
        raise SystemExit(f"deltabench campaign: unknown engine, method or effect {bad}")
    try:
        seeds = seeds_of(args.seeds)
    except ValueError as exc:
        raise SystemExit(f"deltabench campaign: --seeds {args.seeds!r}: {exc}; use e.g. 0-19 or 1,2,5") from None
    return engines, methods, effects, seeds


def _write_report(rec, args, out) -> None:
    from deltabench.benchmarks import campaign
    from deltabench.reports.report import Section, Table, write_report

    fig = campaign.plot(rec, out)
    rows = [[k, v["runs"],
             json.dumps(v.get("inside_95", {k2: v[k2] for k2 in ("named_exactly", "false_alarms") if k2 in v}))]
            for k, v in rec["summary"].items()]
    write_report(out, "deltabench campaign", [Section("Campaign", [
        f"{rec['tasks']} tasks ({rec['from_cache']} from the cache, {rec['run_now']} run now) on the {rec['executor']} "
        f"executor in {rec['wall_s']:.1f} s; seeds {args.seeds} (recorded per task)."],
        [Table(["study", "runs", "inside 95 % / named"], rows)], [fig])], {"campaign": rec})


def run(args) -> int:
    from deltabench.benchmarks import campaign
    from deltabench.progress import Progress

    engines, methods, effects, seeds = _checked(args)
    robot = description(args) if (args.robot or args.mass_properties) else None
    out = out_dir(args.out)
    ex = executor(args, "campaign")
    tasks = campaign.tasks_of(seeds, engines, methods, effects, args.duration, robot=robot)
    prog = Progress()
    try:
        with prog.task(f"campaign: {len(tasks)} tasks on {ex.name}") as cb:
            rec = campaign.run_campaign(tasks, out, ex, progress=cb)
    finally:
        ex.close()
    _write_report(rec, args, out)
    prog.note(f"campaign: {rec['tasks']} tasks, {rec['from_cache']} cached; {out / 'campaign.json'}")
    if rec["failed"]:
        print(f"deltabench campaign: {len(rec['failed'])} task(s) failed (recorded in campaign.json; a rerun retries "
              f"them), first: {rec['failed'][0]['error'][:200]}", file=sys.stderr)
        return 1
    return 0
