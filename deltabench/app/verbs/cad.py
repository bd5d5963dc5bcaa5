"""`deltabench cad`: the CAD parts and their mass properties, regenerated (CadQuery)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..inputs import out_dir
from ..options import add_out


def add_parser(sub) -> None:
    c = sub.add_parser("cad", help="regenerate the CAD parts and their mass properties",
                       description="Build the D3S-800 parts (or, with --robot, another robot's) with CadQuery, "
                                   "export STEP/STL, the assembly (STEP, GLB, PNG), mass properties from the "
                                   "STEP files and the table CAD vs Table 2 (another robot: a table of its "
                                   "parts, and its robot file with the CAD's bodies), to --out.")
    add_out(c, "cad")
    c.add_argument("--robot", default=None, metavar="FILE",
                   help="a robot file (format deltabench.robot/1): build its parts, sized from the "
                        "D3S-800's for its geometry, and write FILE's robot with the CAD's bodies to --out")
    c.add_argument("--check", action="store_true",
                   help="regenerate in a temporary folder and compare with the committed files (with "
                        "--robot: with the outputs in --out); exit 1 with the differences")
    c.add_argument("--update", action="store_true",
                   help="also replace the committed files (cad/mass_properties.json, the STEP files of cad/step/)")
    c.add_argument("--no-pictures", action="store_true", help="skip the assembly STEP/GLB/PNG")
    c.set_defaults(func=run)


def read_robot(path):
    """The robot file's document and the CAD's Robot for it; a bad file is refused in one line."""
    from deltabench.cad.build import Robot
    from deltabench.engines.model.robot_file import read_geometry
    from deltabench.formats import FormatError, validate

    try:
        doc = json.loads(Path(path).read_text())
    except OSError as exc:
        raise SystemExit(f"deltabench cad: {path}: cannot read the robot file: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise SystemExit(f"deltabench cad: {path}: not valid JSON: {exc}") from None
    try:
        validate(doc, "robot", str(path))
    except FormatError as exc:
        raise SystemExit(f"deltabench cad: {exc}") from None
    try:  # the checks every verb makes of a robot file's geometry (robot_file.read_geometry)
        geometry = read_geometry(doc, path)
    except ValueError as exc:
        raise SystemExit(f"deltabench cad: {exc}") from None
    return doc, Robot(geometry, doc.get("name", Path(path).stem))  # geometry.rods: the file's rods


def _report(problems, t0, prog) -> int:
    import time

    if problems:
        print("deltabench cad --check: the committed CAD files differ from a fresh regeneration:",
              file=sys.stderr)
        for p in problems:
            print(f"  {p}", file=sys.stderr)
        return 1
    prog.note(f"cad --check: committed files match a fresh regeneration "
              f"({time.perf_counter() - t0:.1f} s)")
    return 0


def _check(build, prog, t0, robot=None, doc=None, committed=None) -> int:
    """--check: a regeneration in a temporary folder against the committed files (another
    robot's: those in ``committed``)."""
    import tempfile

    if committed is not None and not (Path(committed) / "mass_properties.json").exists():
        raise SystemExit(f"deltabench cad --check: {committed}: no CAD outputs to compare (no "
                         f"mass_properties.json); write them with deltabench cad --robot FILE --out {committed}")
    with tempfile.TemporaryDirectory() as td:
        if robot is None:
            build.regenerate(td, progress=prog.note, pictures=False)
        else:
            build.regenerate(td, progress=prog.note, pictures=False, robot=robot, robot_doc=doc)
        problems = build.check(td, committed)
    return _report(problems, t0, prog)


def run(args) -> int:
    import time

    try:
        from deltabench.cad import build
    except ImportError as exc:
        raise SystemExit(f"deltabench cad needs CadQuery: {exc} (install with pip install -e '.[cad]')") from exc
    from deltabench.progress import Progress

    if args.robot and args.update:
        raise SystemExit("deltabench cad: --update replaces the D3S-800's committed files; it does not "
                         "go with --robot")
    robot, doc = None, None
    if args.robot:
        doc, robot = read_robot(args.robot)
    prog = Progress()
    t0 = time.perf_counter()
    try:
        if args.check:
            return _check(build, prog, t0, robot, doc, args.out if robot else None)
        out = out_dir(args.out)
        if robot is None:
            res = build.regenerate(out, progress=prog.note, pictures=not args.no_pictures)
        else:
            target = out / build.robot_file_name(robot.name)
            if target.exists() and target.resolve() == Path(args.robot).resolve():
                raise SystemExit(f"deltabench cad: {target} would be overwritten by the robot file with the "
                                 "CAD's bodies; choose another --out")
            res = build.regenerate(out, progress=prog.note, pictures=not args.no_pictures, robot=robot,
                                   robot_doc=doc)
    except ValueError as exc:  # CadError: parts that the geometry makes impossible
        if robot is None:
            raise
        raise SystemExit(f"deltabench cad: {args.robot}: {exc}") from None
    for p in res["paths"].values():
        print(p)
    if args.update:
        for path in build.install(out):
            print(f"updated {path}")
    prog.note(f"cad: done in {time.perf_counter() - t0:.1f} s")
    return 0
