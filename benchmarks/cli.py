"""The `deltabench` command line. Every verb that produces results takes --out DIR."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

DEFAULT_OUT = Path("reports") / "d3s800"


def _out_dir(path) -> Path:
    """Create the output folder and prove it is writable before any long work starts."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / ".deltabench-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise SystemExit(f"deltabench: output folder {p} is not writable: {exc.strerror or exc}")
    return p


def _description(args):
    from deltabench.engines.model.description import RobotDescription

    try:
        return RobotDescription.from_file(args.mass_properties) if args.mass_properties \
            else RobotDescription.default()
    except ValueError as exc:
        raise SystemExit(f"deltabench: {exc}")


def cmd_run(args) -> int:
    from .pipeline import run_pipeline

    out = _out_dir(args.out)
    return run_pipeline(out, quick=args.quick, seed=args.seed)


def cmd_simulate(args) -> int:
    from deltabench.engines.model.engine import EngineError
    from deltabench.engines.model.kinematics import KinematicsError
    from deltabench.engines.model.scenario import SCENARIOS, Scenario
    from deltabench.engines.model.checks import energy_balance
    from deltabench.engines.registry import create
    from deltabench.reports import plots

    from .progress import Progress

    out = _out_dir(args.out)
    desc = _description(args)
    kw = {}
    if args.duration is not None:
        kw["duration"] = args.duration
    sc = SCENARIOS[args.scenario](**kw)
    if args.rate is not None:
        if args.scenario == "paper_pd":
            raise SystemExit("deltabench simulate: --rate sets the output rate; the PD scenario "
                             "samples at its drive rate")
        sc = Scenario(sc.name, sc.duration, sc.drive, output_rate_hz=args.rate)
    prog = Progress()
    engine = create(args.engine, desc)
    try:
        with prog.task(f"{sc.name} on {engine.name}") as cb:
            tr = engine.run(sc, progress=cb)
    except (KinematicsError, ValueError) as exc:
        print(f"deltabench simulate: {exc}", file=sys.stderr)
        return 1
    except EngineError as exc:
        print(f"deltabench simulate: {exc}", file=sys.stderr)
        if exc.partial is not None:
            paths = exc.partial.save(out, f"{sc.name}_{engine.name}_partial")
            print(f"deltabench simulate: kept {exc.partial.n} samples in {paths['csv']}", file=sys.stderr)
        return 1
    paths = tr.save(out)
    figs = plots.trajectory_figures([tr], out)
    eb = energy_balance(tr)
    prog.note(f"{tr.n} samples, wall {tr.diagnostics['wall_time_s']:.2f} s; drive work "
              f"{eb['work_J']:.6f} J, energy change {eb['energy_change_J']:.6f} J")
    for p in [*paths.values(), *figs]:
        print(p)
    return 0


def cmd_cad(args) -> int:
    import tempfile
    import time

    try:
        from deltabench.cad import build
    except ImportError as exc:
        raise SystemExit(f"deltabench cad needs CadQuery: {exc} (install with pip install -e '.[cad]')")
    from .progress import Progress

    prog = Progress()
    t0 = time.perf_counter()
    if args.check:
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
    out = _out_dir(args.out)
    res = build.regenerate(out, progress=prog.note, pictures=not args.no_pictures)
    for p in res["paths"].values():
        print(p)
    if args.update:
        for p in build.install(out):
            print(f"updated {p}")
    prog.note(f"cad: done in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_compare(args) -> int:
    from deltabench.engines.registry import available

    from .pipeline import run_compare

    engines = args.engines.split(",")
    bad = [e for e in engines if e not in available()]
    if bad:
        raise SystemExit(f"deltabench compare: unknown engine(s) {bad}; available: {available()}")
    out = _out_dir(args.out)
    return run_compare(out, engines, args.scenarios.split(","), args.duration)


def cmd_info(args) -> int:
    from deltabench.engines.model import kinematics
    from deltabench.engines.registry import available

    desc = _description(args)
    print(f"robot: {desc.name} ({desc.source})")
    print(f"geometry: {desc.geometry.to_dict()}")
    print(f"home motor angle: {kinematics.home_angles(desc.geometry)[0] * 180 / 3.141592653589793:.6f} deg")
    for k, b in desc.bodies.items():
        print(f"{k:9s} m {b.mass:8.4f} kg  com {list(b.com)}  I_com diag "
              f"{[b.inertia[i][i] for i in range(3)]}")
    print(f"engines: {', '.join(available())}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from deltabench import __version__

    p = argparse.ArgumentParser(prog="deltabench", description=__doc__ or "deltabench")
    p.add_argument("--version", action="version", version=f"deltabench {__version__}")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    r = sub.add_parser("run", help="the main job on the built-in D3S-800 defaults, with a report",
                       description="Run every stage of the benchmark on the built-in D3S-800 defaults "
                                   "and write index.html, summary.md and results.json to --out.")
    r.add_argument("--out", default=str(DEFAULT_OUT), help=f"output folder (default {DEFAULT_OUT})")
    r.add_argument("--quick", action="store_true", help="shortened scenarios (a smoke run)")
    r.add_argument("--seed", type=int, default=0, help="seed of every random draw (recorded)")
    r.set_defaults(func=cmd_run)

    from deltabench.engines.model.scenario import SCENARIOS
    from deltabench.engines.registry import available

    s = sub.add_parser("simulate", help="run one scenario on one engine",
                       description="Simulate a scenario and write the trajectory (CSV, NPZ, JSON) "
                                   "and plots (paper Figs. 9-13) to --out.")
    s.add_argument("--scenario", choices=sorted(SCENARIOS), default="paper")
    s.add_argument("--engine", choices=available(), default="reference")
    s.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's)")
    s.add_argument("--rate", type=float, default=None, help="output rate, Hz (kinematic/zero-torque)")
    s.add_argument("--mass-properties", default=None, help="mass-properties JSON (default: built-in)")
    s.add_argument("--out", default="simulate-out", help="output folder (default simulate-out)")
    s.set_defaults(func=cmd_simulate)

    k = sub.add_parser("compare", help="run scenarios on several engines and compare them",
                       description="Run scenarios on every engine; errors of each against the first "
                                   "engine (determinate quantities), overlay and error plots, JSON.")
    k.add_argument("--engines", default="reference,fastpath,exudyn,pybullet",
                   help="comma-separated; the first is the reference (default reference,fastpath,exudyn,pybullet)")
    k.add_argument("--scenarios", default="paper,exciting,free_swing", help="comma-separated scenario names")
    k.add_argument("--duration", type=float, default=None, help="seconds (default: each scenario's)")
    k.add_argument("--out", default="compare-out", help="output folder (default compare-out)")
    k.set_defaults(func=cmd_compare)

    c = sub.add_parser("cad", help="regenerate the CAD parts and their mass properties",
                       description="Build the D3S-800 parts with CadQuery, export STEP/STL, the assembly "
                                   "(STEP, GLB, PNG), mass properties from the STEP files and the table "
                                   "CAD vs Table 2, to --out.")
    c.add_argument("--out", default="cad-out", help="output folder (default cad-out)")
    c.add_argument("--check", action="store_true",
                   help="regenerate in a temporary folder and compare with the committed files; "
                        "exit 1 with the differences")
    c.add_argument("--update", action="store_true",
                   help="also replace the committed files (cad/mass_properties.json, cad/step/*.step)")
    c.add_argument("--no-pictures", action="store_true", help="skip the assembly STEP/GLB/PNG")
    c.set_defaults(func=cmd_cad)

    i = sub.add_parser("info", help="print the robot description and the engines",
                       description="Print the robot description, the home angle and the engines.")
    i.add_argument("--mass-properties", default=None)
    i.set_defaults(func=cmd_info)
    return p


def main(argv=None) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
