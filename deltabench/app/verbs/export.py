"""`deltabench export`: the robot as a model file for another tool, checked in its engine."""

from __future__ import annotations

from ..inputs import description, out_dir
from ..options import add_description, add_out

CHECK_S = 0.5  # s of the paper path the exported file runs against the exact engine
SUFFIX = {"mjcf": ".xml"}


def model_files(engine, stem: str, model_format: str) -> tuple[str, dict[str, str]]:
    """(the file the engine is built from, every file by name) of an engine's model: its
    model_files() where it writes several (URDF: a file per multibody and the closures), else
    its one model_text."""
    if hasattr(engine, "model_files"):
        files = engine.model_files(stem)
        main = next(n for n in files if n.endswith(".json"))
        return main, files
    name = f"{stem}{SUFFIX.get(model_format, '.txt')}"
    return name, {name: engine.model_text}


def add_parser(sub) -> None:
    from deltabench.engines.registry import model_formats

    formats = model_formats()  # format -> the engine built from it
    e = sub.add_parser("export", help="write the robot as a model file (MJCF, URDF) for another tool, checked by "
                                      "running it",
                       description="Write the robot (the built-in D3S-800, a robot file, or an estimate's "
                                   "model.json) as a model file for another tool, then load that file back into "
                                   f"its engine and run {CHECK_S:g} s of the paper path against the exact engine; "
                                   "export.json records the errors and the bounds they are held to (exit 1 past "
                                   "them). MJCF: the tree of hinges and ball joints with the loop closures as "
                                   "connect equalities, at the engine's settings. URDF: a file per chain (the "
                                   "spanning tree from each motor) and one for the free platform, with the loop "
                                   "closures in STEM.closures.json, pybullet's point-to-point constraints.")
    e.add_argument("--format", dest="model_format", choices=sorted(formats) or None,
                   default=next(iter(sorted(formats)), None),
                   help="; ".join(f"{f}: for {n}" for f, n in sorted(formats.items())) or "no engine installed")
    e.add_argument("--name", default="delta", help="file stem (default delta)")
    add_description(e, "the robot exported")
    add_out(e, "export")
    e.set_defaults(func=run)


def run(args) -> int:
    from deltabench.engines.harness import compare
    from deltabench.engines.model.engine import EngineError
    from deltabench.engines.model.scenario import paper_scenario
    from deltabench.engines.registry import create, exact_engine, installed, model_formats, trait
    from deltabench.files import atomic_write_json, atomic_write_text
    from deltabench.reports.report import provenance

    if not args.name or "/" in args.name or "\\" in args.name or args.name.startswith("."):
        raise SystemExit(f"deltabench export: --name {args.name!r}: a file stem, without a folder")
    name = model_formats()[args.model_format]
    if name not in installed([name]):
        raise SystemExit(f"deltabench export: {args.model_format} needs the {name} engine, whose library is not "
                         'installed: pip install -e ".[all]" installs it')
    desc = description(args)
    out = out_dir(args.out)
    main_file, files = model_files(create(name, desc), args.name, args.model_format)
    for fname, text in files.items():
        atomic_write_text(out / fname, text)
    path = out / main_file
    try:
        engine = create(name, desc, model_file=str(path))  # the files as written, not the text in memory
    except ValueError as exc:
        raise SystemExit(f"deltabench export: {path} was written but {name} cannot build from it: {exc}") from None
    bounds = dict(trait(name, "known_error"))
    sc = paper_scenario(CHECK_S, geometry=desc.geometry)
    try:
        c = compare(create(exact_engine(), desc).run(sc), engine.run(sc))
    except EngineError as exc:  # the file is written; it does not run
        raise SystemExit(f"deltabench export: {path} was written but does not run in {name}: {exc}") from None
    errors = {k: c[k]["max"] for k in bounds}
    ok = all(errors[k] <= v for k, v in bounds.items())
    rec = {"model_format": args.model_format, "file": path.name, "files": sorted(files), "engine": name,
           "description": {"name": desc.name, "source": desc.source},
           "settings": engine.model_settings(),
           "check": {"scenario": sc.name, "duration_s": CHECK_S, "against": exact_engine(), "errors": errors,
                     "bounds": bounds, "ok": ok},
           "provenance": provenance()}
    atomic_write_json(out / "export.json", rec, "export")
    worst = ", ".join(f"{k} {errors[k]:.2g} (bound {v:g})" for k, v in bounds.items())
    print(f"{path}: loaded back into {name}, {CHECK_S:g} s of the paper path against {exact_engine()}: {worst}")
    if not ok:
        print(f"deltabench export: {path} does not run within {name}'s known error", flush=True)
        return 1
    return 0
