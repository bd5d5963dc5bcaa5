"""`deltabench import`: a ROS 2 bag (sqlite3 or MCAP) to a measurement (CSV + JSON sidecar)."""

from __future__ import annotations

import argparse

from ..inputs import out_dir
from ..options import add_out, file_stem, positive

VERB = "import"


def add_parser(sub) -> None:
    x = sub.add_parser(VERB, help="convert a ROS 2 bag (.db3 or .mcap) to a measurement (CSV + JSON)",
                       description="Read the sensor_msgs/msg/JointState messages of a ROS 2 bag (sqlite3 or "
                                   "MCAP storage; through the rosbags library, no ROS installation) and write "
                                   "them as a measurement, NAME.csv and NAME.json, to --out: t from the header "
                                   "stamps (relative to the first, exact), q and tau of the three joints named "
                                   "by --joints on the arm side (signs, offsets, gear ratio and units "
                                   "converted), qd when the messages have velocities, and qref from "
                                   "--qref-topic. The sidecar's notes record every conversion.",
                       epilog="Per joint i: q = s * u * position / N + o, qd = s * u * velocity / N, "
                              "tau = s * u_tau * effort * N (s: --signs, o: --offsets, N: --gear-ratio, u and "
                              "u_tau: the units' factors to rad and N m).")
    x.add_argument("bag", help="the bag: its folder (with metadata.yaml) or its .db3 or .mcap file")
    x.add_argument("--joints", required=True, metavar="A,B,C",
                   help="the joint names in the messages that are q1, q2, q3, in this order")
    x.add_argument("--joint-topic", default="/joint_states",
                   help="topic of the sensor_msgs/msg/JointState messages (default /joint_states)")
    x.add_argument("--signs", default="1,1,1", metavar="S1,S2,S3",
                   help="1 or -1 per joint: -1 flips the joint's angle, velocity and torque (default 1,1,1)")
    x.add_argument("--offsets", default="0,0,0", metavar="O1,O2,O3",
                   help="added to each angle after the other conversions, rad on the arm side (default 0,0,0)")
    x.add_argument("--gear-ratio", type=positive(), default=1.0, metavar="N",
                   help="motor side to arm side: arm angle = motor angle / N, arm torque = motor torque * N "
                        "(default 1: the messages are on the arm side)")
    x.add_argument("--angle-unit", choices=["rad", "deg"], default="rad",
                   help="unit of the messages' positions (default rad; velocities in unit/s)")
    x.add_argument("--torque-unit", choices=["Nm", "mNm", "kNm"], default="Nm",
                   help="unit of the messages' efforts (default Nm)")
    x.add_argument("--qref-topic", default=None, metavar="TOPIC",
                   help="the reference: a trajectory_msgs/msg/JointTrajectory topic (its points at header "
                        "stamp + time_from_start) or a control_msgs/msg/JointTrajectoryControllerState topic "
                        "(its reference, or desired, positions), interpolated at the joint-state stamps")
    x.add_argument("--kp", default=None, metavar="KP[,KP,KP]",
                   help="the PD drive's proportional gains, N m/rad on the arm side (one for all joints, or "
                        "three); without --kp and --kd the sidecar has no controller: output error refuses "
                        "the file and validate predicts it by inverse dynamics, not by a closed-loop replay")
    x.add_argument("--kd", default=None, metavar="KD[,KD,KD]", help="the PD drive's derivative gains, N m s/rad")
    x.add_argument("--controller-rate", type=positive(), default=None, metavar="HZ",
                   help="the drive's update rate (default: the sample rate of the joint states)")
    x.add_argument("--velocity-cutoff", type=positive(), default=None, metavar="HZ",
                   help="cut-off of the drive's first-order low-pass on its velocity, if it has one")
    x.add_argument("--encoder-counts", type=positive(int), default=None, metavar="COUNTS",
                   help="encoder counts per revolution of the encoder's shaft (motor side; written to the "
                        "sidecar per arm revolution, times the gear ratio)")
    x.add_argument("--name", type=file_stem, default=None,
                   help="file stem inside --out (default: the bag's name)")
    add_out(x, VERB)
    x.set_defaults(func=run)


def numbers(text: str, option: str, count: int = 3, repeat: bool = False) -> tuple[float, ...]:
    """Comma-separated numbers: ``count`` of them, or one repeated when ``repeat``."""
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise SystemExit(f"deltabench {VERB}: {option}: {text!r} is not a comma-separated list of numbers") from None
    if repeat and len(vals) == 1:
        vals = vals * count
    if len(vals) != count:
        raise SystemExit(f"deltabench {VERB}: {option}: {count} values are needed (joints 1, 2, 3), got {len(vals)}")
    return vals


def default_stem(bag: str) -> str:
    """The bag's name without its storage suffix, if it is a plain file name; else 'bag'."""
    from pathlib import Path

    p = Path(bag.rstrip("/\\"))
    stem = p.stem if p.suffix in (".db3", ".mcap") else p.name
    try:
        return file_stem(stem)
    except argparse.ArgumentTypeError:
        return "bag"


def settings_of(args):
    from deltabench.estimation.rosbag_import import Drive, ImportSettings
    from deltabench.estimation.rosbag_joints import JointMap

    if (args.kp is None) != (args.kd is None):
        raise SystemExit(f"deltabench {VERB}: --kp and --kd come together (the sidecar's PD drive needs both)")
    if args.kp is None and (args.controller_rate or args.velocity_cutoff):
        raise SystemExit(f"deltabench {VERB}: --controller-rate and --velocity-cutoff describe the drive: "
                         "give its gains too (--kp, --kd)")
    joints = JointMap(tuple(n.strip() for n in args.joints.split(",")), numbers(args.signs, "--signs"),
                      numbers(args.offsets, "--offsets"), args.gear_ratio, args.angle_unit, args.torque_unit)
    drive = None if args.kp is None else Drive(numbers(args.kp, "--kp", repeat=True),
                                               numbers(args.kd, "--kd", repeat=True), args.controller_rate,
                                               args.velocity_cutoff)
    return ImportSettings(joints, args.joint_topic, args.qref_topic, drive, args.encoder_counts)


def run(args) -> int:
    from deltabench.estimation.rosbag_import import import_bag
    from deltabench.estimation.rosbag_joints import BagImportError
    from deltabench.progress import Progress

    try:
        settings = settings_of(args)
    except BagImportError as exc:
        raise SystemExit(f"deltabench {VERB}: {exc}") from None
    out = out_dir(args.out)
    stem = args.name or default_stem(args.bag)
    prog = Progress()
    try:
        with prog.task(f"importing {args.bag}") as cb:
            res = import_bag(args.bag, out / f"{stem}.csv", settings, progress=cb)
    except BagImportError as exc:
        raise SystemExit(f"deltabench {VERB}: {exc}") from None
    rate = f"{res.rate_hz:g} Hz" if res.rate_hz else "stamps not uniform"
    prog.note(f"{res.samples} samples of {settings.joint_topic} over {res.duration_s:.6g} s ({rate}); "
              f"t from the header stamp {res.first_stamp} s; columns {','.join(res.columns)}")
    for note in res.notes:
        prog.note(note)
    if res.peak_memory_mib is not None:
        prog.note(f"peak memory {res.peak_memory_mib:.0f} MiB (ru_maxrss of this process)")
    print(res.csv)
    print(res.sidecar)
    return 0
