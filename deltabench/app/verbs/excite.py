"""`deltabench excite`: an excitation trajectory for the base parameters, for a controller to run."""

from __future__ import annotations

import sys

from ..inputs import description, out_dir
from ..options import add_description, add_out, positive


def add_parser(sub) -> None:
    from deltabench.estimation.excitation import Limits
    from deltabench.estimation.virtual import DEFAULT_TORQUE_NOISE

    d = Limits()
    x = sub.add_parser("excite", help="design an excitation trajectory for the base parameters",
                       description="Optimise a Fourier excitation for the robot's base parameters within its "
                                   "angle, velocity, acceleration and torque limits; write excitation.csv (the "
                                   "reference angles, velocities and accelerations at the controller's rate, with "
                                   "the predicted torques), excitation.json (condition number, the std each base "
                                   "parameter is expected to get, the limits and peaks, and a run on the reference "
                                   "engine under the PD drive) and excitation.png to --out.")
    add_description(x, "the robot")
    x.add_argument("--duration", type=positive(), default=10.0, help="seconds, fade-in included (default 10)")
    x.add_argument("--rate", type=positive(), default=1000.0, help="the controller's rate, Hz (default 1000)")
    x.add_argument("--max-angle", type=positive(), default=d.angle_rad,
                   help=f"largest distance of a motor angle from home, rad (default {d.angle_rad:g})")
    x.add_argument("--max-velocity", type=positive(), default=d.velocity_rad_s,
                   help=f"rad/s (default {d.velocity_rad_s:g})")
    x.add_argument("--max-acceleration", type=positive(), default=d.acceleration_rad_s2,
                   help=f"rad/s^2 (default {d.acceleration_rad_s2:g})")
    x.add_argument("--max-torque", type=positive(), default=d.torque_Nm, help=f"N m (default {d.torque_Nm:g})")
    x.add_argument("--torque-noise", type=positive(), default=DEFAULT_TORQUE_NOISE,
                   help="white torque noise of the virtual experiment the expected std come from, N m rms "
                        f"(default {DEFAULT_TORQUE_NOISE:g}, the virtual D3S-800's)")
    x.add_argument("--seed", type=int, default=0, help="seed of the optimiser's starts (recorded)")
    x.add_argument("--starts", type=positive(int), default=2, help="optimiser starts (default 2)")
    x.add_argument("--maxiter", type=positive(int), default=150, help="iterations per start (default 150)")
    x.add_argument("--no-verify", action="store_true", help="skip the run on the reference engine")
    x.add_argument("--bag", action="store_true",
                   help="also write excitation_bag/, a ROS 2 bag (sqlite3) of one trajectory_msgs/JointTrajectory "
                        "(needs the ros extra: rosbags)")
    x.add_argument("--joints", default="joint1,joint2,joint3", metavar="A,B,C",
                   help="the controller's names of motors 1, 2, 3 in the bag (default joint1,joint2,joint3)")
    add_out(x, "excite")
    x.set_defaults(func=run)


def _joint_names(joints: str) -> list[str]:
    names = [j.strip() for j in joints.split(",")]
    if len(names) != 3 or not all(names) or len(set(names)) != 3:
        raise SystemExit(f"deltabench excite: --joints: {joints!r} is not three distinct names A,B,C")
    return names


def _bag(plan, names: list[str], out):
    """excitation_bag/ beside the CSV, written whole or not at all (into a temporary folder
    that then replaces it: rosbags refuses to write into an existing bag)."""
    import shutil

    try:
        from deltabench.estimation.rosbag_export import write_trajectory_bag
    except ImportError as exc:
        raise SystemExit(f"deltabench excite: --bag needs rosbags (pip install -e '.[ros]'): {exc}") from None
    target, scratch = out / "excitation_bag", out / ".excite-bag.tmp"  # the bag's file takes its folder's name
    shutil.rmtree(scratch, ignore_errors=True)
    try:
        write_trajectory_bag(scratch / target.name, plan.t, plan.q, plan.qd, plan.qdd, names)
        shutil.rmtree(target, ignore_errors=True)
        (scratch / target.name).rename(target)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return target


def run(args) -> int:
    from deltabench.estimation.excitation import Limits
    from deltabench.estimation.excite import design, verified
    from deltabench.progress import Progress
    from deltabench.reports.excitation_report import write_excitation

    out = out_dir(args.out)
    desc = description(args)
    names = _joint_names(args.joints) if args.bag else []
    try:
        limits = Limits(args.max_angle, args.max_velocity, args.max_acceleration, args.max_torque)
    except ValueError as err:
        raise SystemExit(f"deltabench excite: {err}") from None
    prog = Progress()
    with prog.task("optimising the excitation") as cb:
        try:
            plan = design(desc, limits, args.duration, args.rate, seed=args.seed, starts=args.starts,
                        maxiter=args.maxiter, torque_noise=args.torque_noise, progress=cb)
        except ValueError as err:
            raise SystemExit(f"deltabench excite: {err}") from None
    prog.note(f"condition number {plan.condition_number:.3g}; peaks " + ", ".join(
        f"{k} {v:.3g}" for k, v in plan.peaks.items()) + f" (amplitudes x {plan.optimisation['amplitude_scale']:.3g} "
        "to hold the limits)")
    checked = None
    if not args.no_verify:
        with prog.task("the excitation on the reference engine under the PD drive") as cb:
            plan, checked = verified(desc, plan, progress=cb)
        held = checked["limits_held"]
        prog.note("reference engine under the PD drive: " + ", ".join(
            f"{k} {v:.3g} ({'held' if held[k] else 'EXCEEDED'})" for k, v in checked["peaks"].items()))
    paths = write_excitation(plan, checked, desc.to_dict(), args.rate, out)
    if args.bag:
        paths["bag"] = _bag(plan, names, out)
    for p in paths.values():
        print(p)
    if checked is not None and not checked["ok"]:
        print("deltabench excite: the robot under its PD drive exceeds a limit the trajectory holds: lower the "
              "limits (the drive's tracking adds to the planned peaks)", file=sys.stderr)
        return 1
    return 0
