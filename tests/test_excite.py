"""`deltabench excite`: a trajectory a controller can run, within the limits, whose promised
std are what a fit of it gives, checked on the reference engine under the PD drive."""

import json

import numpy as np
import pytest

from deltabench.app.main import main
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.scenario import FourierMotion
from deltabench.engines.registry import create
from deltabench.estimation.idim import IDIM
from deltabench.estimation.measurement import load
from deltabench.estimation.virtual import VirtualExperiment


@pytest.fixture(scope="module")
def excited(tmp_path_factory):
    out = tmp_path_factory.mktemp("excite")
    assert main(["excite", "--duration", "4", "--starts", "1", "--maxiter", "40", "--max-velocity", "2.0",
                 "--out", str(out)]) == 0
    return out, json.loads((out / "excitation.json").read_text())


def test_the_trajectory_holds_its_limits_at_the_controllers_rate(excited):
    out, rec = excited
    with open(out / "excitation.csv") as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(out / "excitation.csv", delimiter=",", skiprows=1)
    assert header == rec["columns"] and data.shape == (4001, 13) and np.allclose(np.diff(data[:, 0]), 1e-3)
    m = rec["motion"]
    motion = FourierMotion(tuple(map(tuple, m["a"])), tuple(map(tuple, m["b"])), m["base_frequency"], m["fade"])
    q, qd, qdd = motion.evaluate(data[:, 0])
    assert np.allclose(data[:, 1:4], q, atol=1e-11) and np.allclose(data[:, 4:7], qd, atol=1e-9)
    tau = create("fastpath", RobotDescription.default()).inverse_dynamics(q, qd, qdd)
    assert np.allclose(data[:, 10:13], tau, atol=1e-8)  # the predicted torques: the description's
    home = q[0]
    assert np.abs(q - home).max() <= rec["limits"]["angle_rad"]
    assert np.abs(qd).max() <= rec["limits"]["velocity_rad_s"] == 2.0  # the user's limit, held
    assert np.abs(qdd).max() <= rec["limits"]["acceleration_rad_s2"] and np.abs(tau).max() <= rec["limits"]["torque_Nm"]
    v = rec["verification"]
    assert v["engine"] == "reference" and v["ok"] and v["tracking_error_rad"]["max"] < 0.05


def test_the_expected_std_are_what_a_fit_of_the_trajectory_gives(excited):
    """The promise is IDIM on one seeded virtual experiment of the trajectory; another seed's
    noise gives each base parameter's std within 20 % of it (the std of a std from ~150
    decimated samples per motor is ~6 %)."""
    _, rec = excited
    m = rec["motion"]
    motion = FourierMotion(tuple(map(tuple, m["a"])), tuple(map(tuple, m["b"])), m["base_frequency"], m["fade"])
    meas, _ = VirtualExperiment(RobotDescription.default(), motion=motion, duration=rec["duration_s"],
                                engine="fastpath", seed=rec["optimisation"]["seed"] + 1).run()
    est = IDIM(description=RobotDescription.default()).fit([meas])
    got = np.array([it["std"] for it in est.base.base_parameters["items"]])
    promised = np.array([it["std"] for it in rec["expected_std"]])
    ratio = got / promised
    print("fitted std / promised", ratio.round(2))
    assert np.all((ratio > 0.8) & (ratio < 1.2)), ratio


def test_limits_that_cannot_be_met_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):  # argparse: a limit must be positive
        main(["excite", "--max-torque", "0", "--out", str(tmp_path)])
    assert "--max-torque" in capsys.readouterr().err


def test_the_excitation_as_a_ros_bag_and_back_as_a_robot_would_log_it(excited, tmp_path):
    """Round trip as a user would: the excitation's bag read back with rosbags (one
    JointTrajectory, every sample a point); the robot running it (a virtual experiment of the
    motion), logged as a ROS 2 bag with epoch stamps, a gear and a flipped motor; imported; the
    estimate from the import equals the estimate from the experiment's own file."""
    pytest.importorskip("rosbags.rosbag2")
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    from test_import import JOINTS, write_bag

    from deltabench.estimation.rosbag_export import write_trajectory_bag

    out, rec = excited
    data = np.loadtxt(out / "excitation.csv", delimiter=",", skiprows=1)
    bag = write_trajectory_bag(tmp_path / "excitation_bag", data[:, 0], data[:, 1:4], data[:, 4:7], data[:, 7:10],
                               ["a", "b", "c"])
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        (conn, _, raw), = list(reader.messages())
        msg = reader.deserialize(raw, conn.msgtype)
    assert msg.joint_names == ["a", "b", "c"] and len(msg.points) == len(data)
    last = msg.points[-1]
    assert np.allclose(last.positions, data[-1, 1:4]) and last.time_from_start.sec + 1e-9 * \
        last.time_from_start.nanosec == pytest.approx(data[-1, 0])

    m = rec["motion"]
    motion = FourierMotion(tuple(map(tuple, m["a"])), tuple(map(tuple, m["b"])), m["base_frequency"], m["fade"])
    exp = VirtualExperiment(RobotDescription.default(), motion=motion, duration=rec["duration_s"], seed=7)
    exp.write(tmp_path / "robot", "run")
    logged = load(tmp_path / "robot" / "run.csv")
    write_bag(tmp_path / "run_bag", logged)
    assert main(["import", str(tmp_path / "run_bag"), *JOINTS, "--qref-topic", "/arm_controller/joint_trajectory",
                 "--kp", "4000", "--kd", "60", "--controller-rate", "1000", "--velocity-cutoff", "150",
                 "--encoder-counts", str(2**17 // 8), "--out", str(tmp_path / "imported"), "--name", "run"]) == 0
    a = IDIM(description=RobotDescription.default()).fit([load(tmp_path / "imported" / "run.csv")])
    b = IDIM(description=RobotDescription.default()).fit([logged])
    for x, y in zip(a.base.base_parameters["items"], b.base.base_parameters["items"]):
        assert abs(x["value"] - y["value"]) <= 1e-6 * y["std"]
    # then diagnose, both: the same verdict, nothing named, the same gap
    verdicts = []
    for name, path in (("imported", tmp_path / "imported" / "run.csv"), ("logged", tmp_path / "robot" / "run.csv")):
        assert main(["diagnose", str(path), "--out", str(tmp_path / f"diag_{name}")]) == 0
        d = json.loads((tmp_path / f"diag_{name}" / "diagnosis.json").read_text())
        verdicts.append((d["status"], [e["id"] for e in d["effects"]], round(d["gap"]["after"], 9)))
    assert verdicts[0] == verdicts[1] and verdicts[0][0] == "explained" and verdicts[0][1] == []
