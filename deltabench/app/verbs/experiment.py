"""`deltabench experiment`: a virtual experiment's measurement files and its truth."""

from __future__ import annotations

import numpy as np

from ..inputs import description, engine_name, out_dir
from ..options import add_description, add_engine, add_out, file_stem, non_negative, positive


def add_parser(sub) -> None:
    from deltabench.estimation.virtual import DEFAULT_COUNTS, DEFAULT_TORQUE_NOISE

    x = sub.add_parser("experiment", help="write a virtual experiment (measurement files + truth)",
                       description="Run an engine as a virtual robot (the D3S-800, or --robot FILE) under the "
                                   "sampled PD drive with "
                                   "encoder quantisation and torque noise; write NAME.csv/.json (the "
                                   "measurement contract) and NAME.truth.json to --out.")
    add_engine(x, "engine of the virtual robot")
    x.add_argument("--truth", choices=["table3", "default", "mismatched"], default="table3",
                   help="the true robot: the paper's Table 3 masses (default; on another robot its own moved by "
                        "Table 3's ratios to Table 2), the description itself, or a CAD that is off (mismatched: "
                        "those masses, every centre of mass moved 16 %% of its body's length, inertias 30 %% off)")
    x.add_argument("--set", nargs="*", metavar="NAME=VALUE", help="override true parameters, e.g. m_rod=0.31")
    x.add_argument("--duration", type=positive(), default=8.0, help="seconds (default 8)")
    x.add_argument("--counts", type=non_negative(int), default=DEFAULT_COUNTS,
                   help=f"encoder counts per revolution, 0 for an exact reading "
                        f"(default 2^{int(np.log2(DEFAULT_COUNTS))})")
    x.add_argument("--torque-noise", type=non_negative(), default=DEFAULT_TORQUE_NOISE,
                   help=f"torque noise std, N m (default {DEFAULT_TORQUE_NOISE:g})")
    x.add_argument("--optimise", action="store_true", help="optimise the Fourier excitation first")
    x.add_argument("--seed", type=int, default=0, help="seed of the motion and the noise (recorded)")
    x.add_argument("--name", type=file_stem, default="virtual", help="file stem inside --out (default virtual)")
    add_description(x, "base description")
    add_out(x, "experiment")
    x.set_defaults(func=run)


def _truth(args, base):
    from deltabench.estimation.virtual import mismatched_truth, table3_truth

    truth = {"table3": table3_truth, "mismatched": mismatched_truth}.get(args.truth, lambda d: d)(base)
    if args.set:
        try:
            truth = truth.with_params({k: float(v) for k, v in (kv.split("=") for kv in args.set)})
        except (ValueError, KeyError) as exc:
            raise SystemExit(f"deltabench experiment: --set: {exc}") from None
    return truth


def run(args) -> int:
    from deltabench.engines.model.description import ParameterView
    from deltabench.estimation import excitation
    from deltabench.estimation.virtual import MASSES, SensorModel, VirtualExperiment
    from deltabench.progress import Progress

    engine = engine_name(args.engine, "experiment")
    out = out_dir(args.out)
    base = description(args)
    truth = _truth(args, base)
    prog = Progress()
    if args.optimise:
        with prog.task("optimising the excitation") as cb:
            opt = excitation.optimise(base.own(MASSES), base, seed=args.seed, starts=2, maxiter=150, progress=cb)
        motion = opt.motion
        prog.note(f"excitation: condition number {opt.initial_condition_number:.1f} -> {opt.condition_number:.1f}")
    else:
        motion = excitation.random_motion(args.seed, geometry=base.geometry)
    exp = VirtualExperiment(truth, motion=motion, duration=args.duration, engine=engine,
                            sensor=SensorModel(args.counts, args.torque_noise), seed=args.seed, name=args.name)
    with prog.task(f"virtual experiment on {engine}") as cb:
        res = exp.write(out, progress=cb)
    masses = truth.own(MASSES)
    vals = ParameterView(masses).get(truth)
    prog.note("truth: " + ", ".join(f"{n} {v:.4g}" for n, v in zip(masses, vals)) + f"; seed {args.seed}")
    for p in res["files"].values():
        print(p)
    return 0
