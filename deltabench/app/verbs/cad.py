"""`deltabench cad`: the CAD parts and their mass properties, regenerated (CadQuery)."""

from __future__ import annotations

import sys

from ..inputs import out_dir
from ..options import add_out


def add_parser(sub) -> None:
    c = sub.add_parser("cad", help="regenerate the CAD parts and their mass properties",
                       description="Build the D3S-800 parts with CadQuery, export STEP/STL, the assembly "
                                   "(STEP, GLB, PNG), mass properties from the STEP files and the table "
                                   "CAD vs Table 2, to --out.")
    add_out(c, "cad")
    c.add_argument("--check", action="store_true",
                   help="regenerate in a temporary folder and compare with the committed files; "
                        "exit 1 with the differences")
    c.add_argument("--update", action="store_true",
                   help="also replace the committed files (cad/mass_properties.json, the STEP files of cad/step/)")
    c.add_argument("--no-pictures", action="store_true", help="skip the assembly STEP/GLB/PNG")
    c.set_defaults(func=run)


def _check(build, prog, t0) -> int:
    """--check: a regeneration in a temporary folder against the committed files."""
    import tempfile
    import time

    with tempfile.TemporaryDirectory() as td:
        build.regenerate(td, progress=prog.note, pictures=False)
        problems = build.check(td)
    if problems:
        print("deltabench cad --check: the committed CAD files differ from a fresh regeneration:",
              file=sys.stderr)
        for p in problems:
            print(f"  {p}", file=sys.stderr)
        return 1
    prog.note(f"cad --check: committed files match a fresh regeneration "
              f"({time.perf_counter() - t0:.1f} s)")
    return 0


def run(args) -> int:
    import time

    try:
        from deltabench.cad import build
    except ImportError as exc:
        raise SystemExit(f"deltabench cad needs CadQuery: {exc} (install with pip install -e '.[cad]')") from exc
    from deltabench.progress import Progress

    prog = Progress()
    t0 = time.perf_counter()
    if args.check:
        return _check(build, prog, t0)
    out = out_dir(args.out)
    res = build.regenerate(out, progress=prog.note, pictures=not args.no_pictures)
    for p in res["paths"].values():
        print(p)
    if args.update:
        for path in build.install(out):
            print(f"updated {path}")
    prog.note(f"cad: done in {time.perf_counter() - t0:.1f} s")
    return 0
