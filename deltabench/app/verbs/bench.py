"""`deltabench bench`: the performance figures (deltabench.benchmarks.bench)."""

from __future__ import annotations

from ..inputs import description, out_dir
from ..options import add_description, add_out


def add_parser(sub) -> None:
    b = sub.add_parser("bench", help="performance figures: engines, estimation and diagnosis scaling, workers",
                       description="Time every engine on the paper scenario (kinematic and PD), estimation "
                                   "and diagnosis against trajectory length, number of parameters and of "
                                   "experiments, and a campaign against its workers; report with plots in --out.")
    b.add_argument("--quick", action="store_true", help="short scenarios")
    add_description(b, "the robot of the engines' times, the base-parameter estimation and the work-precision")
    add_out(b, "bench")
    b.set_defaults(func=run)


def run(args) -> int:
    from deltabench.benchmarks.bench import run_bench

    desc = description(args) if (args.robot or args.mass_properties) else None
    return run_bench(out_dir(args.out), quick=args.quick, desc=desc)
