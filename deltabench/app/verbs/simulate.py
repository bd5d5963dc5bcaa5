"""`deltabench simulate`: one scenario on one engine; the trajectory files and its figures."""

from __future__ import annotations

import sys

from ..inputs import description, out_dir
from ..options import add_description, add_out, positive


def add_parser(sub) -> None:
    from deltabench.engines.model.scenario import SCENARIOS
    from deltabench.engines.registry import available

    s = sub.add_parser("simulate", help="run one scenario on one engine",
                       description="Simulate a scenario and write the trajectory (CSV, NPZ, JSON) "
                                   "and plots (paper Figs. 9-13) to --out.")
    s.add_argument("--scenario", choices=sorted(SCENARIOS), default="paper")
    # the registry lists the reference engine, the one the others are compared with, first
    s.add_argument("--engine", choices=available(), default=available()[0])
    s.add_argument("--duration", type=positive(), default=None, help="seconds (default: the scenario's)")
    s.add_argument("--rate", type=positive(), default=None, help="output rate, Hz (kinematic/zero-torque)")
    add_description(s)
    add_out(s, "simulate")
    s.set_defaults(func=run)


def _scenario(args, geometry):
    from deltabench.engines.model.scenario import SCENARIOS, Scenario

    kw = {"geometry": geometry}
    if args.duration is not None:
        kw["duration"] = args.duration
    sc = SCENARIOS[args.scenario](**kw)
    if args.rate is not None:
        if args.scenario == "paper_pd":
            raise SystemExit("deltabench simulate: --rate sets the output rate; the PD scenario "
                             "samples at its drive rate")
        sc = Scenario(sc.name, sc.duration, sc.drive, output_rate_hz=args.rate, geometry=geometry)
    return sc


def run(args) -> int:
    from deltabench.engines.model.checks import energy_balance
    from deltabench.engines.model.engine import EngineError
    from deltabench.engines.model.kinematics import KinematicsError
    from deltabench.engines.registry import create
    from deltabench.progress import Progress
    from deltabench.reports import plots

    out = out_dir(args.out)
    desc = description(args)
    sc = _scenario(args, desc.geometry)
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
