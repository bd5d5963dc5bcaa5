"""Stage `cad`: the CAD regeneration, run in a worker process from the start of the job
(``start``) and collected later (``run``), checked against the committed files."""

from __future__ import annotations

from deltabench.cad import job as cad_job
from deltabench.reports import render
from deltabench.reports.report import Section


def from_cad(desc) -> bool:
    """Whether a robot's bodies are the CAD's of its geometry (a robot file without bodies)."""
    return "deltabench cad" in (desc.source or "")


def start(ctx):
    # a worker process from the start: CadQuery/OCP alone is a long job, independent of the
    # engines' stages
    desc = ctx.description
    if desc.is_d3s800:
        return render.Job(cad_job.regenerate_and_check, ctx.out / "cad", not ctx.quick)
    used = {k: b.to_dict() for k, b in desc.bodies.items()} if from_cad(desc) else None
    return render.Job(cad_job.regenerate_and_check, ctx.out / "cad", not ctx.quick, desc.geometry, desc.name, used)


def run(ctx):
    desc = ctx.description
    with ctx.progress.task("CAD regeneration (in a worker process)") as cb:
        res, problems, tables, rows = ctx.cad_job.result()
        cb(1.0)
    d3s800 = desc.is_d3s800
    against = ("the committed mass-properties file and STEP files" if d3s800 else
               "the bodies the engines use (the CAD of the robot file's geometry)" if from_cad(desc) else None)
    verdict = (f"{against[0].upper()}{against[1:]} match this regeneration." if against and not problems else
               f"MISMATCH with {against}: {problems[:5]}" if against else
               "The engines use the robot file's own bodies; the CAD's parts for its geometry are listed beside them.")
    sec = Section("CAD model and mass properties", [
        "Parts generated with CadQuery in their engine body frames"
        + ("" if d3s800 else f", for {desc.name}'s geometry (the D3S-800's design rules, sections scaled)")
        + "; mass properties from the re-imported STEP files (OCP), cross-checked on the shape and on the STL "
        "(trimesh). " + verdict,
        f"The engines in this run use: {desc.name} ({desc.source})."],
        tables, [res["paths"]["assembly_png"]] if "assembly_png" in res["paths"] else [],
        status="ok" if not problems else "failed")
    if problems:
        raise RuntimeError(f"CAD check failed: {problems[:3]}")
    checked = "committed files" if d3s800 else "the bodies in use" if from_cad(desc) else "nothing (own bodies)"
    return sec, {"check_problems": problems, "table": rows, "checks": res["data"]["checks"],
                 "checked_against": checked}


def headline(res) -> str:
    what = res.get("checked_against", "committed files")
    if what.startswith("nothing"):
        return "parts built for the geometry; the robot file's own bodies in use"
    return f"{what} match a fresh regeneration" if not res["check_problems"] else \
        f"{len(res['check_problems'])} mismatches"
