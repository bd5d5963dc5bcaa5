"""`deltabench monitor`: a fleet's logs, each diagnosed against its robot's baseline."""

from __future__ import annotations

import sys
from pathlib import Path

from ..inputs import candidates, executor, out_dir, reading
from ..options import add_data_options, add_executor_options, add_out


def add_parser(sub) -> None:
    m = sub.add_parser("monitor", help="diagnose a fleet's logs against each robot's baseline, over time",
                       description="Every measurement CSV under LOGS is matched by its sidecar's robot_id to the "
                                   "baseline estimate.json of that robot under --baselines (deltabench estimate "
                                   "records the robot_id of its data), diagnosed against it on the executor, and "
                                   "cached per log under --out/cache (a rerun does only new or changed logs). "
                                   "Writes fleet.json, one figure per robot and a report: per robot, each effect "
                                   "named over time with its std and the date it first left its noise band; logs "
                                   "that cannot be used are listed with their reasons. Exit 1 when a log failed, or "
                                   "when a log diagnosed in this run is not explained by its baseline and the "
                                   "effects named (logs from the cache do not count again).")
    m.add_argument("logs", help="folder of measurement CSV files (searched recursively), with sidecars naming "
                                "robot_id and start_time (or Unix-epoch stamps)")
    m.add_argument("--baselines", required=True, metavar="DIR",
                   help="folder of baseline estimate.json files (searched recursively), one per robot_id")
    m.add_argument("--candidates", default=None, help="comma-separated effect ids (default the whole library)")
    add_data_options(m)
    add_executor_options(m)
    add_out(m, "monitor")
    m.set_defaults(func=run)


def _rows(rec) -> list:
    rows = []
    for rid, r in rec["robots"].items():
        if not r["changes"]:
            rows.append([rid, len(r["logs"]), "nothing named", "", "", ""])
        for c in r["changes"]:
            size = ", ".join(f"{n} {v['value']:.4g} " + ("(std n/a)" if v["std"] is None else f"+- {v['std']:.2g}")
                             + f" {v['unit']}" for n, v in c["latest"].items())
            rows.append([rid, len(r["logs"]), c["effect"], c["first_date"][:16].replace("T", " ") + " UTC",
                         f"{c['named_on']}/{c['logs_since']}" + ("" if c["sustained"] else " (not sustained)"), size])
    return rows


def _write_report(rec, out) -> None:
    from deltabench.reports.fleet_plots import fleet_figures
    from deltabench.reports.report import Section, Table, write_report

    figs = fleet_figures(rec, out)
    for rid, name in figs.items():
        rec["robots"][rid]["figure"] = name
    from deltabench.files import atomic_write_json

    atomic_write_json(Path(out) / "fleet.json", rec, "fleet")
    peak = rec["worker_peak_bytes"]
    text = [f"{rec['logs']} logs: {rec['diagnosed']} diagnosed ({rec['from_cache']} from the cache), "
            f"{len(rec['bad_logs'])} unusable, {len(rec['failed_logs'])} failed; {rec['executor']} executor, "
            f"{rec['wall_s']:.1f} s" + (f"; largest worker peak {peak / 2**30:.2f} GiB" if peak else "") + ".",
            "An effect first leaves its noise band on the first log whose diagnosis names it against the robot's "
            "baseline (HAC Wald test at the family-wise level and a decisive BIC)."]
    sections = [Section("Fleet", text, [Table(["robot", "logs", "named", "first named", "named on / logs since",
                                               "latest size (+- 1 sigma)"], _rows(rec))],
                        [out / n for n in figs.values()])]
    if rec["bad_logs"] or rec["failed_logs"]:
        sections.append(Section("Logs not used", [], [Table(["log", "robot", "reason"],
                                [[b["log"], b["robot_id"] or "", b["reason"]] for b in rec["bad_logs"]]
                                + [[b["log"], b["robot_id"] or "", b["error"]] for b in rec["failed_logs"]])],
                                status="failed" if rec["failed_logs"] else "ok"))
    write_report(out, "deltabench monitor", sections, {"fleet": rec})


def run(args) -> int:
    from deltabench.benchmarks import monitor
    from deltabench.progress import Progress

    for what, path in (("LOGS", args.logs), ("--baselines", args.baselines)):
        if not Path(path).is_dir():
            raise SystemExit(f"deltabench monitor: {what} {path}: not a folder")
    cands = candidates(args.candidates, "monitor")
    out = out_dir(args.out)
    ex = executor(args, "monitor")
    prog = Progress()
    try:
        with prog.task(f"fleet: logs on {ex.name}") as cb:
            rec = monitor.monitor(args.logs, args.baselines, out, ex, cands, progress=cb,
                                  reading={**reading(args, "monitor"), "force": args.force})
    except monitor.FleetError as exc:
        raise SystemExit(f"deltabench monitor: {exc}") from None
    finally:
        ex.close()
    _write_report(rec, out)
    for rid, r in rec["robots"].items():
        named = "; ".join(f"{c['effect']} from {c['first_date'][:10]}" for c in r["changes"]) or "nothing named"
        prog.note(f"{rid}: {len(r['logs'])} logs, {named}")
    for b in rec["bad_logs"]:
        prog.note(f"not used: {b['reason']}")
    print(out / "fleet.json")
    if rec["failed_logs"]:
        print(f"deltabench monitor: {len(rec['failed_logs'])} log(s) failed (recorded in fleet.json; a rerun retries "
              f"them), first: {rec['failed_logs'][0]['error'][:200]}", file=sys.stderr)
        return 1
    unexplained = [x["log"] for r in rec["robots"].values() for x in r["logs"]
                   if x["new"] and x["status"] != "explained"]
    if unexplained:
        print(f"deltabench monitor: {len(unexplained)} new log(s) not explained by the baseline and the effects named "
              f"(first: {unexplained[0]}): see the report", file=sys.stderr)
        return 1
    return 0
