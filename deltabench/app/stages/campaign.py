"""Stage `campaign`: a small campaign on the process pool. A Monte Carlo of the estimators
over seeds and a sweep of hidden effects, interrupted half way and resumed from its cache; a
few tasks are then rerun from scratch and must match the resumed results bit for bit."""

from __future__ import annotations

from deltabench.benchmarks import campaign
from deltabench.files import canonical_json
from deltabench.reports.report import Section, Table


def _tasks(ctx):
    quick = ctx.quick
    robot = None if ctx.description.is_d3s800 else ctx.description
    seeds = range(ctx.seed, ctx.seed + (3 if quick else 6))
    tasks = campaign.tasks_of(seeds, methods=("idim",) if quick else ("idim", "output_error"), duration=2.0,
                              robot=robot)
    tasks += campaign.tasks_of(range(ctx.seed, ctx.seed + (1 if quick else 2)), methods=("diagnose",),
                               effects=("viscous_friction", "payload_mass") if quick else
                               ("viscous_friction", "coulomb_friction", "payload_mass", "encoder_offset"),
                               duration=2.0, robot=robot)
    return seeds, tasks


def _interrupted_and_resumed(ctx, tasks, out, ex, half):
    with ctx.progress.task(f"campaign: {len(tasks)} tasks, interrupted after {half}") as cb:
        try:
            campaign.run_campaign(tasks, out, ex, progress=cb, stop_after=half)
        except campaign.Interrupted:
            pass
    with ctx.progress.task("campaign: resumed") as cb:
        return campaign.run_campaign(tasks, out, ex, progress=cb)


def _rerun_identical(tasks, rec) -> bool:
    """One task run before the interruption and one after, rerun from scratch: bit for bit the
    resumed campaign's results (but their wall times)."""
    check = [tasks[0], tasks[-1]]
    fresh = [r for _, r in campaign.SerialExecutor().map(campaign.run_task, check)]
    key = {campaign.task_key(t): i for i, t in enumerate(tasks)}

    def same(a, b):
        strip = lambda r: {k: v for k, v in r.items() if k != "wall_s"}  # noqa: E731
        return canonical_json(strip(a)) == canonical_json(strip(b))

    return all(same(f, rec["results"][key[campaign.task_key(t)]]) for t, f in zip(check, fresh))


def _rows(rec) -> list[list]:
    rows = []
    for k, v in rec["summary"].items():
        if "inside_95" in v:
            rows.append([k, v["runs"], ", ".join(f"{n} {c}/{v['runs']}" for n, c in v["inside_95"].items()),
                         ", ".join(f"{n} {v['mean_error'][n]:+.4f}" for n in v["mean_error"])])
        else:
            rows.append([k, v["runs"], f"named exactly {v['named_exactly']}/{v['runs']}",
                         f"false alarms {v['false_alarms']}"])
    return rows


def run(ctx):
    seeds, tasks = _tasks(ctx)
    out = ctx.out / "campaign"
    for p in (out / "cache").glob("*.json"):
        p.unlink()  # this run's numbers are computed in this run
    # the quick job's campaign on one worker: a second one spent its start-up (imports, compiled
    # kernels loaded) for no gain on 2 cores already busy with the figures (measured: the stage's
    # time was the same, the whole job faster); the full job keeps two
    ex = campaign.ProcessExecutor(1 if ctx.quick else 2)
    half = len(tasks) // 2
    try:
        rec = _interrupted_and_resumed(ctx, tasks, out, ex, half)
    finally:
        ex.close()
    identical = _rerun_identical(tasks, rec)
    fig = campaign.plot(rec, out)
    res = {k: rec[k] for k in ("executor", "tasks", "from_cache", "run_now", "wall_s", "summary")}
    res.update({"interrupted_after": half, "rerun_identical": identical, "seeds": list(seeds), "workers": ex.workers})
    sec = Section("Campaign: Monte Carlo and hidden-effect sweep", [
        f"{len(tasks)} tasks (seeds {seeds.start}-{seeds.stop - 1}, 2 s of virtual data each) on a process "
        f"pool of {ex.workers} worker{'s' if ex.workers > 1 else ''}, stopped after {half} finished tasks and "
        f"resumed: {rec['from_cache']} came from the cache, {rec['run_now']} ran on resuming "
        f"({rec['wall_s']:.1f} s). Two tasks rerun from scratch "
        f"(one from each side of the interruption) {'match' if identical else 'DO NOT match'} the resumed "
        "campaign bit for bit. `deltabench campaign` runs larger studies, on dask.distributed with --scheduler."],
        [Table(["study", "runs", "inside 95 % / named", "mean error kg / alarms"], _rows(rec))], [fig],
        status="ok" if identical else "failed")
    return sec, res


def headline(res) -> str:
    return (f"{res['tasks']} tasks, {res['from_cache']} from the cache after the interruption; rerun identical: "
            f"{res['rerun_identical']}")
