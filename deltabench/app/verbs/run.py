"""`deltabench run`: the main job (deltabench.app.pipeline) on the built-in defaults."""

from __future__ import annotations

from ..inputs import description, out_dir
from ..options import DEFAULT_OUT, add_description, add_out


def add_parser(sub) -> None:
    r = sub.add_parser("run", help="the main job (the built-in D3S-800, or --robot FILE), with a report",
                       description="Run every stage of the benchmark on the built-in D3S-800 defaults, or on "
                                   "the robot of --robot FILE, and write index.html, summary.md and results.json "
                                   "to --out.")
    add_out(r, "run", DEFAULT_OUT)
    add_description(r, "the robot")
    r.add_argument("--quick", action="store_true", help="shortened scenarios (a smoke run)")
    r.add_argument("--seed", type=int, default=0, help="seed of every random draw (recorded)")
    r.set_defaults(func=run)


def run(args) -> int:
    from ..pipeline import run_pipeline

    desc = description(args) if (args.robot or args.mass_properties) else None
    out = out_dir(args.out)
    return run_pipeline(out, quick=args.quick, seed=args.seed, description=desc)
