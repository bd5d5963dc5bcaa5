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
