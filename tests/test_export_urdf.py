"""`deltabench export --format urdf`: the spanning tree as URDF files with the loop closures in
a sidecar, read back by the pybullet engine and run against the exact engine; loadable by
pybullet alone from what the sidecar says; refused when edited out of step with the robot."""

import json

import numpy as np
import pytest

pb = pytest.importorskip("pybullet")

from deltabench.app.main import main  # noqa: E402
from deltabench.engines.fastpath import FastPath  # noqa: E402
from deltabench.engines.harness import compare  # noqa: E402
from deltabench.engines.model import scenario as S  # noqa: E402
from deltabench.engines.model.description import RobotDescription  # noqa: E402
from deltabench.engines.pybullet_engine import PybulletEngine  # noqa: E402


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("urdf")
    assert main(["export", "--format", "urdf", "--out", str(out)]) == 0
    return out, json.loads((out / "export.json").read_text())


def test_the_exported_urdf_runs_within_pybullets_known_error(exported):
    out, rec = exported
    assert rec["model_format"] == "urdf" and rec["engine"] == "pybullet" and rec["check"]["ok"]
    assert sorted(rec["files"]) == ["delta.closures.json"] + [f"delta_{k}.urdf" for k in
                                                             ("chain1", "chain2", "chain3", "platform")]
    # the files, read back, are the engine's own model: the same run as the generated one, to round-off
    desc = RobotDescription.default()
    sc = S.paper_scenario(0.3)
    a = PybulletEngine(desc, model_file=str(out / "delta.closures.json")).run(sc)
    b = PybulletEngine(desc).run(sc)
    assert np.abs(a.tau - b.tau).max() <= 1e-9 and np.abs(a.platform - b.platform).max() <= 1e-12
    # and against the exact engine within pybullet's known error (export.json's check, redone)
    c = compare(FastPath(desc).run(sc), a)
    assert all(c[k]["max"] <= v for k, v in PybulletEngine.known_error.items()), c


def test_pybullet_alone_loads_the_files_as_the_sidecar_says(exported):
    """What a user of pybullet does with the files, and nothing of deltabench: the loops hold."""
    out, _ = exported
    side = json.loads((out / "delta.closures.json").read_text())
    cl = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(*side["gravity"], physicsClientId=cl)
        pb.setTimeStep(side["settings"]["step_s"], physicsClientId=cl)
        pb.setPhysicsEngineParameter(numSolverIterations=side["settings"]["solver_iterations"],
                                     numNonContactInnerIterations=side["settings"]["inner_iterations"],
                                     erp=side["settings"]["erp"], physicsClientId=cl)
        uid = {}
        for b in side["bodies"]:
            uid[b["name"]] = pb.loadURDF(str(out / b["file"]), b["position"], b["orientation_xyzw"],
                                         useFixedBase=b["fixed_base"], flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                         physicsClientId=cl)

        def link(ref):
            if ref[1] is None:
                return uid[ref[0]], -1
            names = {pb.getJointInfo(uid[ref[0]], j, physicsClientId=cl)[12].decode(): j
                     for j in range(pb.getNumJoints(uid[ref[0]], physicsClientId=cl))}
            return uid[ref[0]], names[ref[1]]

        for c in side["closures"]:
            cid = pb.createConstraint(*link(c["parent"]), *link(c["child"]), pb.JOINT_POINT2POINT, [0, 0, 0],
                                      c["parent_pivot"], c["child_pivot"], physicsClientId=cl)
            pb.changeConstraint(cid, maxForce=c["max_force"], physicsClientId=cl)
        for n in ("chain1", "chain2", "chain3"):  # the motors held
            pb.setJointMotorControl2(uid[n], 0, pb.POSITION_CONTROL, targetPosition=0.0, force=1e6, physicsClientId=cl)
        for _ in range(200):
            pb.stepSimulation(physicsClientId=cl)
        P = np.array(pb.getBasePositionAndOrientation(uid["platform"], physicsClientId=cl)[0])
    finally:
        pb.disconnect(cl)
    assert len(side["closures"]) == 18  # 6 lower balls, 6 rods x 2 axis points
    # the platform hangs where the robot's home puts it (its centre of mass, 2 mm from P)
    home = np.array(RobotDescription.default().geometry.home)
    assert np.abs(P - home).max() < 5e-3, P


def test_an_edited_urdf_is_refused_naming_the_link(exported, tmp_path):
    out, _ = exported
    for f in out.iterdir():
        (tmp_path / f.name).write_bytes(f.read_bytes())
    text = (tmp_path / "delta_chain2.urdf").read_text()
    start = text.index('<link name="f0">')
    m0 = text.index('<mass value="', start) + len('<mass value="')
    m1 = text.index('"', m0)
    (tmp_path / "delta_chain2.urdf").write_text(text[:m0] + str(1.5 * float(text[m0:m1])) + text[m1:])
    with pytest.raises(ValueError, match="chain2 link f0: mass"):
        PybulletEngine(RobotDescription.default(), model_file=str(tmp_path / "delta.closures.json"))
    side = json.loads((tmp_path / "delta.closures.json").read_text())
    side["settings"]["step_s"] = 5e-4
    (tmp_path / "delta.closures.json").write_text(json.dumps(side))
    with pytest.raises(ValueError, match="field 'settings'"):
        PybulletEngine(RobotDescription.default(), model_file=str(tmp_path / "delta.closures.json"))


def test_a_robot_without_rods_exports_its_lower_balls_only(tmp_path):
    """Without connecting rods the chains' URDFs end at the forearms and the six lower balls
    are the closures; the sidecar says rods false, the files run within pybullet's known error
    and are refused for the robot with rods of the same lengths."""
    paper = RobotDescription.paper()
    robot = tmp_path / "rodless.json"
    robot.write_text(json.dumps({"format": "deltabench.robot/1", "name": "rodless",
                                 "geometry": paper.geometry.to_dict(), "rods": False,
                                 "bodies": {k: paper.bodies[k].to_dict() for k in ("arm", "forearm", "platform")}},
                                default=float))
    out = tmp_path / "urdf"
    assert main(["export", "--format", "urdf", "--robot", str(robot), "--out", str(out)]) == 0
    assert json.loads((out / "export.json").read_text())["check"]["ok"]
    side = json.loads((out / "delta.closures.json").read_text())
    assert side["geometry"]["rods"] is False
    assert [c["parent"][1] for c in side["closures"]] == ["f0", "f1"] * 3
    for k in (1, 2, 3):
        text = (out / f"delta_chain{k}.urdf").read_text()
        assert '<link name="f1">' in text and '<link name="r0">' not in text and 'name="rod0"' not in text
    with pytest.raises(ValueError, match="field 'geometry'"):
        PybulletEngine(paper, model_file=str(out / "delta.closures.json"))
