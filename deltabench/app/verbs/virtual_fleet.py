"""`deltabench virtual-fleet`: a fleet of virtual robots' logs and baselines to monitor."""

from __future__ import annotations

from ..inputs import executor, out_dir
from ..options import add_executor_options, add_out, non_negative, positive


def add_parser(sub) -> None:
    v = sub.add_parser("virtual-fleet", help="write a virtual fleet's daily logs and baselines (some robots change)",
                       description="Robots of the D3S-800 design whose body masses differ a little, each "
                                   "commissioned (a clean log and its baseline estimate) and then logged once a "
                                   "day; the robots of --changes gain an effect from their day on. Writes "
                                   "logs/ROBOT/DATE.csv, commissioning/, baselines/ROBOT/estimate.json and "
                                   "fleet_truth.json; then: deltabench monitor OUT/logs --baselines OUT/baselines.")
    v.add_argument("--robots", type=positive(int), default=6, help="robots (default 6)")
    v.add_argument("--days", type=positive(int), default=5, help="daily logs per robot (default 5)")
    v.add_argument("--duration", type=positive(), default=600.0, help="seconds per log (default 600)")
    v.add_argument("--changes", default="robot-2=viscous_friction@3,robot-5=payload_mass@4",
                   metavar="ROBOT=EFFECT@DAY,...",
                   help="which robots change, with what, from which day (default "
                        "robot-2=viscous_friction@3,robot-5=payload_mass@4; 'none' for none)")
    v.add_argument("--seed", type=non_negative(int), default=0, help="seed of motions, noise and parts (recorded)")
    add_executor_options(v)
    add_out(v, "virtual-fleet")
    v.set_defaults(func=run)


def changes_of(text: str, robots: int, days: int) -> dict:
    """--changes as {robot: (effect, day)}, each robot, effect and day known."""
    from deltabench.benchmarks.virtual_fleet import robot_names
    from deltabench.estimation.virtual import HIDDEN_EFFECTS

    out: dict = {}
    if text.strip() == "none":
        return out
    for item in (x.strip() for x in text.split(",") if x.strip()):
        rid, _, rest = item.partition("=")
        eff, _, day = rest.partition("@")
        if rid not in robot_names(robots):
            raise SystemExit(f"deltabench virtual-fleet: --changes: {item!r}: no robot {rid!r} among "
                             f"robot-1..robot-{robots}")
        if eff not in HIDDEN_EFFECTS:
            raise SystemExit(f"deltabench virtual-fleet: --changes: {item!r}: unknown effect {eff!r}; known: "
                             f"{', '.join(HIDDEN_EFFECTS)}")
        if not day.isdigit() or not 1 <= int(day) <= days:
            raise SystemExit(f"deltabench virtual-fleet: --changes: {item!r}: the day must be 1..{days}")
        out[rid] = (eff, int(day))
    return out


def run(args) -> int:
    from deltabench.benchmarks import virtual_fleet
    from deltabench.progress import Progress

    changes = changes_of(args.changes, args.robots, args.days)
    out = out_dir(args.out)
    ex = executor(args, "virtual-fleet")
    prog = Progress()
    n = args.robots * (args.days + 1)
    try:
        with prog.task(f"virtual fleet: {n} logs of {args.duration:g} s on {ex.name}") as cb:
            virtual_fleet.make_fleet(out, ex, progress=cb, robots=args.robots, days=args.days,
                                     duration=args.duration, seed=args.seed, changes=changes)
    finally:
        ex.close()
    prog.note(f"logs in {out / 'logs'}, baselines in {out / 'baselines'}, truth in {out / 'fleet_truth.json'}")
    print(out / "fleet_truth.json")
    return 0
