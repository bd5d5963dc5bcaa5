"""Stage `cad`: the CAD regeneration, run in a worker process from the start of the job
(``start``) and collected later (``run``), checked against the committed files."""

from __future__ import annotations

from deltabench.cad import job as cad_job
from deltabench.reports import render
from deltabench.reports.report import Section


def start(ctx):
    # a worker process from the start: CadQuery/OCP alone is a long job, independent of the
    # engines' stages
    return render.Job(cad_job.regenerate_and_check, ctx.out / "cad", not ctx.quick)


def run(ctx):
    desc = ctx.description
    with ctx.progress.task("CAD regeneration (in a worker process)") as cb:
        res, problems, tables, rows = ctx.cad_job.result()
        cb(1.0)
    sec = Section("CAD model and mass properties", [
        "Parts generated with CadQuery in their engine body frames; mass properties from the "
        "re-imported STEP files (OCP), cross-checked on the shape and on the STL (trimesh). "
        + ("The committed mass-properties file and STEP files match this regeneration."
           if not problems else f"MISMATCH with the committed files: {problems[:5]}"),
        f"The engines in this run use: {desc.name} ({desc.source})."],
        tables, [res["paths"]["assembly_png"]] if "assembly_png" in res["paths"] else [],
        status="ok" if not problems else "failed")
    if problems:
        raise RuntimeError(f"CAD check failed: {problems[:3]}")
    return sec, {"check_problems": problems, "table": rows, "checks": res["data"]["checks"]}


def headline(res) -> str:
    return "committed files match a fresh regeneration" if not res["check_problems"] else \
        f"{len(res['check_problems'])} mismatches"
