"""`deltabench scaling`: each verb's time and memory against the log's length, a fleet's
time against its workers (deltabench.benchmarks.long_logs)."""

from __future__ import annotations

import sys

from ..inputs import out_dir
from ..options import add_out

MEMORY_BUDGET_GIB = 2.0  # what an hour of data may take in any verb (the fleet issue's bound)


def add_parser(sub) -> None:
    s = sub.add_parser("scaling", help="wall time and memory against log length (8 s to 1 h) and workers",
                       description="Write virtual experiments of 8, 60, 300 and 3600 s and run estimate (IDIM), "
                                   "diagnose and output error on each, every verb in its own process (its wall "
                                   "time and peak resident memory measured), then monitor a small virtual "
                                   "fleet on 1 and 2 local workers; writes the figure and a report to --out. "
                                   "About half an hour on 2 cores.")
    s.add_argument("--quick", action="store_true", help="logs of 8 and 30 s, a fleet of 2 logs of 8 s")
    add_out(s, "scaling")
    s.set_defaults(func=run)


def _fmt(r) -> str:
    if r is None or "skipped" in r:
        return "not run"
    if "largest_difference_sigma" in r:
        return f"base parameters {r['largest_difference_sigma']:.2g} sigma apart"
    if "error" in r:
        return "not compared"
    tree = r.get("peak_tree_bytes")
    more = "" if not tree or tree <= r["peak_bytes"] * 1.05 else f" ({tree / 2**30:.2f} GiB with its workers)"
    failed = "" if r["rc"] == 0 else f" (exit {r['rc']})"
    return f"{r['wall_s']:.1f} s, {r['peak_bytes'] / 2**30:.2f} GiB{more}{failed}"


def run(args) -> int:
    from deltabench.benchmarks import long_logs
    from deltabench.progress import Progress
    from deltabench.reports.fleet_plots import scaling_figure
    from deltabench.reports.report import Section, Table, write_report

    out = out_dir(args.out)
    prog = Progress()
    lengths = long_logs.QUICK_LENGTHS_S if args.quick else long_logs.LENGTHS_S
    with prog.task(f"verbs on logs of {', '.join(f'{L:g}' for L in lengths)} s") as cb:
        table = long_logs.lengths_table(out, lengths, cb)
    with prog.task("a fleet on 1 and 2 workers") as cb:
        workers = long_logs.workers_table(out, long_logs.QUICK_FLEET if args.quick else long_logs.FLEET, cb)
    ys = long_logs.yardstick_time()
    rec = {"lengths": table, "workers": workers, "memory_budget_gib": MEMORY_BUDGET_GIB, "yardstick": ys}
    fig = scaling_figure(rec, out)
    yard = "not measured" if ys["paper_s"] is None else f"{ys['paper_s']:.2f} s"
    verbs = list(dict.fromkeys(v for row in table.values() for v in row))
    rows = [[f"{L} s"] + [_fmt(row.get(v)) for v in verbs] for L, row in table.items()]
    notes = sorted({r["skipped"] for row in table.values() for r in row.values() if "skipped" in r})
    wk = [[w, _fmt(r)] for w, r in workers.items() if w != "fleet"]
    f = workers["fleet"]
    fleet_text = (f"deltabench monitor on {f['robots']} robots x {f['days']} days of {f['duration']:g} s, a local "
                  "process pool, each run into a folder of its own (no cache).")
    write_report(out, "deltabench scaling", [
        Section("Time and memory against the log's length",
                ["Each verb in a process of its own, on a `deltabench experiment` file of that length (1 kHz): "
                 "wall time and peak resident memory (of the verb's process; with its worker processes where "
                 "they add more: output error's segments run on every core); the machine's yardstick, "
                 f"{ys['engine']}'s 3 s paper path, {yard} the same run."] + [f"Not run: {n}." for n in notes],
                [Table(["log", *verbs], rows)], [fig]),
        Section("A fleet against its workers", [fleet_text], [Table(["workers", "monitor"], wk)])], {"long_logs": rec})
    for line in long_logs.failures(rec):
        print(f"deltabench scaling: {line} (see {out / 'verbs.log'})", file=sys.stderr)
    print(out / "index.html")
    return 1 if long_logs.failures(rec) else 0
