"""The CAD regeneration as one job for a worker process (the main job runs it beside the
engines' stages).

A spawned worker imports the module of the function it is given: this one imports only
deltabench.cad.build (CadQuery, OCP, trimesh), where the pipeline's module would also bring in
SciPy, matplotlib and the estimators (0.7 s of the worker's CPU, measured).
"""

from __future__ import annotations


def regenerate_and_check(out, pictures: bool):
    """Regenerate the CAD outputs into ``out`` and compare them with the committed files:
    (the regeneration, the differences, the report tables, the CAD-vs-Table-2 rows)."""
    from . import build

    res = build.regenerate(out, progress=lambda m: None, pictures=pictures)
    return res, build.check(out), build.tables(res["data"]), build.table_rows(res["data"])
