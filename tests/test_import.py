"""`deltabench import`: ROS 2 bags (sqlite3 and MCAP) to the measurement contract.

A short virtual experiment is written as a real bag with rosbags' Writer, as a robot with a
gearbox would log it: sensor_msgs/msg/JointState of joints named motor_a, motor_b, motor_c
(in a shuffled order, with a joint that is not the robot's), on the motor side of an 8:1 gear,
one motor mounted the other way round (sign flip), Unix-epoch header stamps, bag receive times
later than the stamps; the reference as two trajectory_msgs/msg/JointTrajectory messages, the
second replacing the end of the first. Importing it must give back the experiment's file.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags.rosbag2")

from test_docs_commands import PAGES, blocks, commands  # noqa: E402

from deltabench.app.main import main  # noqa: E402
from deltabench.estimation.measurement import load  # noqa: E402
from deltabench.estimation.rosbag_joints import BagImportError, JointMap  # noqa: E402
from deltabench.estimation.rosbag_reference import TRAJECTORY, ReferenceTrack, add_trajectory  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EPOCH_NS = 1_700_000_000_123_456_789  # the first header stamp: 1.7e9 s, not a whole second
GEAR = 8.0
COUNTS = 2**17 // 8  # motor-side encoder: 2^17 counts per arm revolution, as the experiment's
ORDER = ("motor_c", "gripper", "motor_a", "motor_b")  # the messages' order; q1..q3 = motor_a, motor_b, motor_c
SIGNS = {"motor_a": 1.0, "motor_b": -1.0, "motor_c": 1.0, "gripper": 1.0}
JOINTS = ["--joints", "motor_a,motor_b,motor_c", "--signs", "1,-1,1", "--gear-ratio", f"{GEAR:g}"]
GAINS = ["--kp", "4000", "--kd", "60", "--controller-rate", "1000", "--velocity-cutoff", "150",
         "--encoder-counts", str(COUNTS)]


ARMS = ("motor_a", "motor_b", "motor_c")


def motor_side(values: np.ndarray, scale: float) -> dict:
    """Arm-side values of joints 1..3 as the motors log them (times ``scale``, signed), by name."""
    out = {name: values[:, i] * scale * SIGNS[name] for i, name in enumerate(ARMS)}
    out["gripper"] = np.full(len(values), 0.25)
    return out


# control_msgs/msg/JointTrajectoryControllerState as ROS 2 Humble's control_msgs has defined it:
# from 4.4 on (reference, ..., the deprecated desired and actual), and before (desired, actual, error)
STATE = "control_msgs/msg/JointTrajectoryControllerState"
STATE_FIELDS = {"reference": ("reference", "feedback", "error", "output", "desired", "actual"),
                "desired": ("desired", "actual", "error")}


def state_msg(field: str) -> str:
    return "\n".join(["std_msgs/Header header", "string[] joint_names",
                      *(f"trajectory_msgs/JointTrajectoryPoint {f}" for f in STATE_FIELDS[field]),
                      "string[] multi_dof_joint_names",
                      *(f"trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_{f}" for f in STATE_FIELDS[field])])


class Messages:
    """The messages of a bag made from a measurement, built with rosbags' Humble type store."""

    def __init__(self, meas, state_field: str | None = None, jitter_ns: int = 0):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.ts = get_typestore(Stores.ROS2_HUMBLE)
        if state_field:
            self.ts.register(get_types_from_msg(state_msg(state_field), STATE))
        self.T = self.ts.types
        self.stamps = EPOCH_NS + np.rint(meas.t * 1e9).astype(np.int64)
        self.pos, self.tau = motor_side(meas.q, GEAR), motor_side(meas.tau, 1 / GEAR)
        self.ref = motor_side(meas.qref, GEAR)
        self.vel = {n: np.gradient(v, meas.t) for n, v in self.pos.items()}
        self.late = np.random.default_rng(0).integers(0, jitter_ns + 1, len(self.stamps))  # a logger's lateness

    def cdr(self, msg) -> bytes:
        return self.ts.serialize_cdr(msg, msg.__msgtype__)

    def header(self, ns: int):
        T = self.T
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(ns // 10**9),
                                                                              nanosec=int(ns % 10**9)), frame_id="")

    def point(self, values=(), after_ns: int = 0):
        empty = np.array([], float)
        return self.T["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=np.array(values, float), velocities=empty, accelerations=empty, effort=empty,
            time_from_start=self.T["builtin_interfaces/msg/Duration"](sec=after_ns // 10**9, nanosec=after_ns % 10**9))

    def joint_state(self, k: int):
        return self.T["sensor_msgs/msg/JointState"](
            header=self.header(self.stamps[k] + self.late[k]), name=list(ORDER),
            position=np.array([self.pos[n][k] for n in ORDER]), velocity=np.array([self.vel[n][k] for n in ORDER]),
            effort=np.array([self.tau[n][k] for n in ORDER]))

    def trajectory(self, k0: int, k1: int):
        """Samples k0..k1 - 1 of the reference, stamped at sample k0, joints in another order."""
        names = ["motor_b", "motor_a", "motor_c"]
        pts = [self.point([self.ref[n][k] for n in names], int(self.stamps[k] - self.stamps[k0]))
               for k in range(k0, k1)]
        return self.T["trajectory_msgs/msg/JointTrajectory"](header=self.header(self.stamps[k0]), joint_names=names,
                                                             points=pts)

    def state(self, k: int, field: str):
        """The controller's state at sample k, its reference in ``field``."""
        values = {f: self.point() for f in STATE_FIELDS[field]}
        values[field] = self.point([self.ref[n][k] for n in ARMS])
        multi = self.T["trajectory_msgs/msg/MultiDOFJointTrajectoryPoint"](
            transforms=[], velocities=[], accelerations=[],
            time_from_start=self.T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0))
        values.update({f"multi_dof_{f}": multi for f in STATE_FIELDS[field]})
        return self.T[STATE](header=self.header(self.stamps[k]), joint_names=list(ARMS), multi_dof_joint_names=[],
                             **values)


TRAJECTORY_TOPIC, STATE_TOPIC = "/arm_controller/joint_trajectory", "/arm_controller/controller_state"


def write_bag(path: Path, meas, storage: str = "sqlite3", joint_topic: str = "/joint_states",
              reference: str | None = "trajectory", gap: int | None = None, jitter_ns: int = 0) -> Path:
    """``meas`` as a ROS 2 bag written by rosbags, receive times after the header stamps. The
    reference: ``trajectory`` (two JointTrajectory messages, the second replacing the end of
    the first), ``reference`` or ``desired`` (the controller's state at every other sample, in
    that field; the bag's message definitions then removed, as a Humble sqlite3 bag has none).
    ``gap``: a joint state left out (a message the recorder lost); ``jitter_ns``: joint states
    stamped late by up to that much."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    m = Messages(meas, None if reference in (None, "trajectory") else reference, jitter_ns)
    n = len(m.stamps)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        js = w.add_connection(joint_topic, "sensor_msgs/msg/JointState", typestore=m.ts)
        cmd = w.add_connection(TRAJECTORY_TOPIC, "trajectory_msgs/msg/JointTrajectory", typestore=m.ts)
        if reference == "trajectory":  # received before they start, as a trajectory is sent
            half = n * 6 // 10
            w.write(cmd, int(m.stamps[0]) - 50_000_000, m.cdr(m.trajectory(0, half)))
            w.write(cmd, int(m.stamps[half // 2]), m.cdr(m.trajectory(half // 2 + 100, n)))
        elif reference is not None:
            st = w.add_connection(STATE_TOPIC, STATE, typestore=m.ts)
            for k in range(0, n, 2):
                w.write(st, int(m.stamps[k]) + 400_000, m.cdr(m.state(k, reference)))
        for k in (k for k in range(n) if k != gap):
            w.write(js, int(m.stamps[k] + m.late[k]) + 250_000 + 7_000 * (k % 5), m.cdr(m.joint_state(k)))
    if reference not in (None, "trajectory"):
        import sqlite3

        with sqlite3.connect(next(path.glob("*.db3"))) as db:
            db.execute("DELETE FROM message_definitions")
        db.close()
    return path


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp")
    assert main(["experiment", "--duration", "2", "--seed", "3", "--name", "virtual", "--out", str(out)]) == 0
    return load(out / "virtual.csv")


def run_import(bag: Path, out: Path, *options: str, name: str = "run") -> dict:
    assert main(["import", str(bag), *JOINTS, "--out", str(out), "--name", name, *options]) == 0
    return json.loads((out / f"{name}.json").read_text())


def refusal(*argv: str) -> str:
    """The one line a refused import ends with."""
    with pytest.raises(SystemExit) as exc:
        main(["import", *argv])
    text = str(exc.value.code)
    assert text.startswith("deltabench import: ") and "\n" not in text, text
    return text


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_a_bag_imports_as_the_experiment_it_logged(experiment, tmp_path, storage):
    bag = write_bag(tmp_path / "bag", experiment, storage)
    if storage == "mcap":  # the storage file named instead of its folder
        bag = next(bag.glob("*.mcap"))
    meta = run_import(bag, tmp_path / "out", "--qref-topic", TRAJECTORY_TOPIC, *GAINS)
    got = load(tmp_path / "out" / "run.csv")
    # header stamps (not receive times), relative to the first exactly: the experiment's t
    np.testing.assert_allclose(got.t, experiment.t, rtol=0, atol=1e-12)
    assert got.t0 == "0" and (tmp_path / "out" / "run.csv").read_text().splitlines()[2].startswith("0.001000000,")
    # gear, sign and joint order undone: the experiment's values to the last bit of the text
    for key in ("q", "tau", "qref"):
        np.testing.assert_allclose(getattr(got, key), getattr(experiment, key), rtol=1e-15, atol=0, err_msg=key)
    assert got.qd is not None  # the messages' velocities, converted as the angles
    np.testing.assert_allclose(got.qd, np.gradient(experiment.q, experiment.t, axis=0), rtol=1e-12, atol=1e-12)
    original = experiment.meta
    assert meta["sample_rate_hz"] == original["sample_rate_hz"] == 1000.0
    assert meta["encoder_counts_per_rev"] == original["encoder_counts_per_rev"] == 2**17
    assert meta["controller"] == original["controller"]
    notes = meta["notes"]
    for said in (f"({storage} storage)", "1700000000.123456789 s", "q2 = -1 x 'motor_b'", "gear ratio 8",
                 "2 trajectories", "replaced by the next one: ", "peak memory of the importing process"):
        assert said in notes, said


def test_estimate_on_the_import_gives_the_originals_base_parameters(experiment, tmp_path):
    run_import(write_bag(tmp_path / "bag", experiment), tmp_path / "imp", *GAINS,
               "--qref-topic", TRAJECTORY_TOPIC)
    base = {}
    for label, csv in (("original", experiment.path), ("imported", str(tmp_path / "imp" / "run.csv"))):
        assert main(["estimate", csv, "--out", str(tmp_path / label)]) == 0
        rec = json.loads((tmp_path / label / "estimate.json").read_text())
        base[label] = np.array([it["value"] for it in rec["base_parameters"]["items"]])
    assert len(base["original"]) == 13
    np.testing.assert_allclose(base["imported"], base["original"], rtol=1e-9, atol=1e-12)


def test_without_gains_the_sidecar_has_no_controller_and_output_error_refuses(experiment, tmp_path):
    meta = run_import(write_bag(tmp_path / "bag.mcap", experiment, "mcap"), tmp_path / "out",
                      "--qref-topic", TRAJECTORY_TOPIC)
    assert "controller" not in meta and "no controller" in meta["notes"]
    with pytest.raises(SystemExit) as exc:
        main(["estimate", str(tmp_path / "out" / "run.csv"), "--method", "output_error", "--out", str(tmp_path / "e")])
    assert "controller" in str(exc.value.code)


def test_refusals_name_the_file_the_topic_and_the_field(experiment, tmp_path):
    bag = write_bag(tmp_path / "bag", experiment, reference=None)
    out = ["--out", str(tmp_path / "out")]
    said = refusal(str(bag), *JOINTS, "--joint-topic", "/robot/joint_states", *out)
    assert "no topic '/robot/joint_states'" in said and "/joint_states (sensor_msgs/msg/JointState)" in said
    said = refusal(str(bag), "--joints", "motor_a,motor_x,motor_c", *out)
    assert "field name: no joint named 'motor_x'" in said
    assert "'motor_c', 'gripper', 'motor_a', 'motor_b'" in said
    said = refusal(str(bag), *JOINTS, "--qref-topic", "/joint_states", *out)
    assert "is a sensor_msgs/msg/JointState, not a trajectory_msgs/msg/JointTrajectory" in said
    said = refusal(str(bag), *JOINTS, "--qref-topic", TRAJECTORY_TOPIC, *out)
    assert "topic /arm_controller/joint_trajectory: no reference point in its 0 message(s)" in said
    (tmp_path / "junk.db3").write_text("not a database")
    assert "junk.db3: cannot open as a ROS 2 bag" in refusal(str(tmp_path / "junk.db3"), *JOINTS, *out)
    assert "no such file or folder" in refusal(str(tmp_path / "missing"), *JOINTS, *out)
    assert "--kp and --kd come together" in refusal(str(bag), *JOINTS, "--kp", "4000", *out)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())  # nothing half-written


def test_the_command_line_refuses_in_one_line(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "deltabench", "import", str(tmp_path / "none.mcap"), "--joints", "a,b,c",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and r.stderr.strip().splitlines() == [f"deltabench import: {tmp_path / 'none.mcap'}: "
                                                                  "no such file or folder"]



@pytest.mark.parametrize("field", ["reference", "desired"])
def test_the_controller_state_of_a_humble_bag_gives_the_reference(experiment, tmp_path, field):
    """No definition in the bag, control_msgs in no rosbags type store: the layout of the
    message is found among Humble's; the state's every other sample interpolated between."""
    meta = run_import(write_bag(tmp_path / "bag", experiment, reference=field), tmp_path / "out",
                      "--qref-topic", STATE_TOPIC)
    got = load(tmp_path / "out" / "run.csv")
    assert got.n == experiment.n  # the last sample is a state's: nothing after it dropped
    np.testing.assert_allclose(got.qref[::2], experiment.qref[::2], rtol=1e-15, atol=0)
    mid = 0.5 * (experiment.qref[:-2:2] + experiment.qref[2::2])
    np.testing.assert_allclose(got.qref[1::2], mid, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(got.q, experiment.q, rtol=1e-15, atol=0)
    layout = "control_msgs >= 4.4" if field == "reference" else "control_msgs < 4.4"
    assert f"positions of field {field}" in meta["notes"] and layout in meta["notes"]


def test_stamps_that_jitter_keep_the_rate_the_reader_puts_them_on(experiment, tmp_path):
    meta = run_import(write_bag(tmp_path / "bag", experiment, jitter_ns=150_000), tmp_path / "out", *GAINS,
                      "--qref-topic", TRAJECTORY_TOPIC)
    assert meta["sample_rate_hz"] == pytest.approx(1000.0, rel=1e-5) and "stamps jitter by up to 0.07" in meta["notes"]
    got = load(tmp_path / "out" / "run.csv")  # the reader puts them on the grid the rate says
    assert any("jitter" in n for n in got.notes)
    np.testing.assert_allclose(np.diff(got.t), 1e-3, rtol=1e-6)
    np.testing.assert_allclose(got.q, experiment.q, rtol=1e-15, atol=0)


def test_stamps_that_are_not_uniform_keep_no_rate_and_refuse_a_drive(experiment, tmp_path):
    bag = write_bag(tmp_path / "bag", experiment, reference=None, gap=700)
    said = refusal(str(bag), *JOINTS, *GAINS, "--out", str(tmp_path / "out"))
    assert "header stamps are not uniform: a step of 0.002 s before message 700" in said and "pd controller" in said
    assert not list((tmp_path / "out").iterdir())  # the CSV streamed so far removed, no temporary file left
    meta = run_import(bag, tmp_path / "out")
    assert "sample_rate_hz" not in meta and "controller" not in meta and "not uniform" in meta["notes"]
    assert load(tmp_path / "out" / "run.csv").n == experiment.n - 1


def test_the_pages_example_runs(experiment, tmp_path, monkeypatch):
    """own-logs.md's "From a ROS 2 bag" example (a block the page's command test does not run:
    it needs a bag), on a bag of the joints, signs and gear it names."""
    page = PAGES / "own-logs.md"
    section = page.read_text().split("### From a ROS 2 bag", 1)[1]
    body = next(b for info, _, b in blocks(page) if info == "console" and "\n".join(b) in section)
    monkeypatch.chdir(tmp_path)
    for cmd, shown in commands(body):
        argv = shlex.split(cmd.replace("\\\n", " "))
        if argv[0] == "deltabench":
            bag = Path(argv[2])
            write_bag(bag, experiment)
            assert argv[3:9] == JOINTS
            assert main(argv[1:]) == 0
        else:
            assert argv[0] == "ls"
            assert sorted(" ".join(shown).split()) == sorted(p.name for p in Path(argv[1]).iterdir())
    meta = json.loads(Path("logs/run1.json").read_text())
    assert meta["controller"]["kp"] == [4000.0] * 3 and meta["encoder_counts_per_rev"] == 2**17


def test_trajectories_are_taken_as_the_trajectory_controller_takes_them():
    """A pause between two trajectories holds the last point; a trajectory starts from where
    the reference is at its header stamp; one sent in the middle of another takes over."""
    from types import SimpleNamespace as O

    def time(ns: int):
        return O(sec=ns // 10**9, nanosec=ns % 10**9)

    def trajectory(start_s: float, points):
        return O(header=O(stamp=time(round(start_s * 1e9))), joint_names=["c", "a", "b"],
                 points=[O(time_from_start=time(round(t * 1e9)), positions=[3 * v, v, 2 * v]) for t, v in points])

    track = ReferenceTrack("/cmd", TRAJECTORY, hold=True)
    joints = JointMap(("a", "b", "c"), signs=(1, 1, -1), gear_ratio=2.0)  # q = s * position / 2
    for msg in (trajectory(1.0, [(0, 0.0), (0.1, 1.0)]), trajectory(1.5, [(0.2, 3.0)])):
        add_trajectory(track, msg, 0, joints, "m")
    got = {t: track.at(round(t * 1e9)) for t in (0.9, 1.0, 1.05, 1.1, 1.3, 1.5, 1.6, 1.7, 2.5)}
    assert got[0.9] is None
    assert {t: v[0] for t, v in got.items() if v} == pytest.approx(
        {1.0: 0.0, 1.05: 0.25, 1.1: 0.5, 1.3: 0.5, 1.5: 0.5, 1.6: 1.0, 1.7: 1.5, 2.5: 1.5}, abs=1e-12)
    assert got[1.6] == pytest.approx([1.0, 2.0, -3.0])  # b twice a, c three times a, signed
    add_trajectory(track, trajectory(1.65, [(0.05, 5.0)]), 0, joints, "m")  # takes over at 1.65 s
    assert track.value_at(round(1.65e9))[0] == pytest.approx(1.25)
    assert track.value_at(round(1.7e9))[0] == pytest.approx(2.5) and track.counts["replaced"] == 1
    with pytest.raises(BagImportError, match="m, field points.1..time_from_start: not after the point before it"):
        add_trajectory(track, trajectory(3.0, [(0.1, 1.0), (0.1, 2.0)]), 0, joints, "m")
