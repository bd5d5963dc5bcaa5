"""The CAD regeneration as one job for a worker process (the main job runs it beside the
engines' stages).

A spawned worker imports the module of the function it is given: this one imports only
deltabench.cad.build (CadQuery, OCP, trimesh), where the pipeline's module would also bring in
SciPy, matplotlib and the estimators (0.7 s of the worker's CPU, measured).
"""

from __future__ import annotations


def regenerate_and_check(out, pictures: bool, geometry=None, name: str | None = None, bodies=None):
    """Regenerate the CAD outputs into ``out`` and compare them: the D3S-800's with the
    committed files; another robot's (``geometry``) with the ``bodies`` its description got from
    the CAD (mass-properties records; None when its robot file gives its own). Returns (the
    regeneration, the differences, the report tables, the CAD-vs-Table-2 rows (the D3S-800's))."""
    from . import build

    if geometry is None:
        res = build.regenerate(out, progress=lambda m: None, pictures=pictures)
        return res, build.check(out), build.tables(res["data"]), build.table_rows(res["data"])
    res = build.regenerate(out, progress=lambda m: None, pictures=pictures,
                           robot=build.Robot(geometry=geometry, name=name or "robot"))
    return res, build.body_differences(res["data"]["bodies"], bodies or {}), build.tables(res["data"]), []
