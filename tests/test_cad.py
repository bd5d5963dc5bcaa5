"""CAD parts, STEP-derived mass properties, regeneration and its check."""

import json
import shutil
import subprocess
import sys
from dataclasses import fields, replace

import numpy as np
import pytest

cq = pytest.importorskip("cadquery")

from deltabench.app.main import main  # noqa: E402
from deltabench.cad import build, massprops, parts  # noqa: E402
from deltabench.cad.parameters import DEFAULTS, ArmParams, ForearmParams, for_geometry, joints  # noqa: E402
from deltabench.engines.fastpath import FastPath  # noqa: E402
from deltabench.engines.model import checks, kinematics  # noqa: E402
from deltabench.engines.model.description import RobotDescription  # noqa: E402
from deltabench.engines.model.geometry import D3S800, Geometry  # noqa: E402
from deltabench.engines.reference import ReferenceDAE  # noqa: E402
from deltabench.formats import validate  # noqa: E402

COMPACT = Geometry(R=0.1, L_arm=0.25, L_forearm=0.6, w=0.06, r=0.04, s=0.03, home=(0, 0, -0.55))
# wide and flat; home low enough that the arms point below the base plate (at -0.45 they rise through it)
FLAT = Geometry(R=0.2, L_arm=0.3, L_forearm=0.7, w=0.08, r=0.08, s=0.04, home=(0, 0, -0.6))


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "deltabench", *args], capture_output=True, text=True,
                          timeout=300)


def robot_file(path, name, geometry, rods=True):
    doc = {"format": "deltabench.robot/1", "name": name, "geometry": geometry.to_dict(), "rods": rods,
           "notes": "a test robot"}
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    out = tmp_path_factory.mktemp("cad")
    res = build.regenerate(out, pictures=False)
    return out, res["data"]


def test_regeneration_matches_committed_files(fresh):
    out, _ = fresh
    assert build.check(out) == []


def test_check_reports_a_changed_value(fresh, tmp_path):
    out, data = fresh
    fake = tmp_path / "fake"
    (fake / "step").mkdir(parents=True)
    changed = json.loads(json.dumps(data))
    changed["bodies"]["rod"]["mass"] *= 1 + 1e-6
    (fake / "mass_properties.json").write_text(json.dumps(changed))
    problems = build.check(fake)
    assert any("bodies.rod.mass" in p for p in problems), problems


def test_masses_within_two_percent_of_table2():
    data = json.loads((build.PACKAGE_DIR / "mass_properties.json").read_text())
    for kind, rec in data["bodies"].items():
        m2, _ = build.table2(kind)
        assert abs(rec["mass"] / m2 - 1) < 0.02, kind


def test_step_round_trip_and_trimesh_agree(fresh):
    _, data = fresh
    for kind, c in data["checks"].items():
        assert max(c["step_vs_shape"].values()) < 1e-9, kind  # measured ~1e-13
        assert max(c["trimesh_vs_step"].values()) < build.TRIMESH_AGREEMENT, kind  # measured <= 4.0e-4


def test_step_files_are_byte_stable(fresh, tmp_path):
    out, _ = fresh
    again = build.write_step(parts.rod(), tmp_path / "rod.step", "rod.step")
    assert again.read_bytes() == (out / "step" / "rod.step").read_bytes()


def test_cad_description_is_the_default_and_passes_virtual_work():
    cad = RobotDescription.default()
    assert cad.name == "cad-d3s800"
    paper = RobotDescription.paper()
    th = kinematics.home_angles()
    for desc in (cad, paper):
        vw = checks.virtual_work_torque(desc)
        assert np.abs(FastPath(desc).inverse_dynamics(th, np.zeros(3), np.zeros(3))[0] - vw).max() < 1e-9
    ref = ReferenceDAE(cad)
    from deltabench.engines.model import scenario as S

    tau = ref.run(S.Scenario("hold", 0.002, S.Kinematic(S.Hold()))).tau[0]
    assert np.abs(tau - checks.virtual_work_torque(cad)).max() < 1e-9
    # the CAD arm's centre of mass is not at the arm's middle: the torques differ from Table 2's
    assert abs(cad.bodies["arm"].com[0] - 0.185) > 0.01


def test_invalid_parameters_name_part_and_parameter():
    with pytest.raises(ValueError, match=r"CAD part arm: parameter hub_radius must be a positive"):
        parts.arm(ArmParams(hub_radius=-1.0))
    with pytest.raises(ValueError, match=r"CAD part forearm: parameter tube_inner"):
        parts.forearm(ForearmParams(tube_inner=30.0))
    with pytest.raises(ValueError, match=r"CAD part arm: parameter beam_wall"):
        parts.arm(ArmParams(beam_wall=30.0))
    two = cq.Workplane().box(1, 1, 1).union(cq.Workplane().box(1, 1, 1).translate((5, 0, 0)))
    with pytest.raises(parts.CadError, match=r"CAD part test: the union gives 2 separate solids"):
        parts.single_solid("test", two, "hint")


def test_mass_properties_of_a_box_are_exact(tmp_path):
    """Known answer: a 100 x 200 x 300 mm steel box."""
    box = cq.Workplane().box(100, 200, 300).val()
    p = massprops.from_step(build.write_step(box, tmp_path / "b.step", "b.step"), 7850.0)
    m = 7850 * 0.1 * 0.2 * 0.3
    assert p["mass"] == pytest.approx(m, rel=1e-12)
    assert np.allclose(np.diag(p["inertia_com"]), m / 12 * np.array([0.2**2 + 0.3**2, 0.1**2 + 0.3**2,
                                                                        0.1**2 + 0.2**2]), rtol=1e-10)


def test_parameters_for_the_d3s800_are_the_defaults():
    assert for_geometry(D3S800) == DEFAULTS and list(for_geometry(D3S800)) == list(DEFAULTS)
    assert "rod" not in for_geometry(D3S800, rods=False)
    # the D3S-800 halved in every length: every part halved, joints from the geometry
    half = Geometry(R=0.0625, L_arm=0.185, L_forearm=0.48, w=0.0475, r=0.031, s=0.025, home=(0, 0, -0.4235))
    at = joints(half)
    assert at["forearm"] == {"length": 480.0, "boss_offset": 25.0}
    for kind, p in for_geometry(half).items():
        assert p.material == DEFAULTS[kind].material
        for f in (f for f in fields(p) if f.name != "material"):
            want = at[kind].get(f.name, getattr(DEFAULTS[kind], f.name) / 2)
            assert getattr(p, f.name) == pytest.approx(want, rel=1e-12), (kind, f.name)


@pytest.fixture(scope="module")
def compact(tmp_path_factory):
    """The compact robot's outputs, made by the command line (in this process: no start-up)."""
    d = tmp_path_factory.mktemp("compact")
    robot = robot_file(d / "compact.robot.json", "compact", COMPACT)
    assert main(["cad", "--robot", str(robot), "--out", str(d / "out"), "--no-pictures"]) == 0
    return robot, d / "out"


def test_compact_robot_parts_bodies_and_robot_file(compact):
    robot, out = compact
    assert sorted(p.name for p in (out / "step").glob("*.step")) == [f"{k}.step" for k in sorted(DEFAULTS)]
    data = json.loads((out / "mass_properties.json").read_text())
    assert data["geometry"] == COMPACT.to_dict() and data["name"] == "cad-compact"
    assert build.agreement_problems(data) == []
    d3s = json.loads((build.PACKAGE_DIR / "mass_properties.json").read_text())["bodies"]
    for kind, rec in data["bodies"].items():
        assert rec["mass"] < d3s[kind]["mass"], kind
    doc = validate(json.loads((out / "compact.json").read_text()), "robot", "compact.json")
    assert {"arm", "forearm", "rod", "platform"} <= set(doc["bodies"]) and doc["notes"] == "a test robot"
    assert doc["bodies"]["arm"]["mass"] == data["bodies"]["arm"]["mass"]
    assert RobotDescription.from_file(out / "mass_properties.json", geometry=COMPACT).bodies["rod"].mass > 0
    assert (out / "cad_parts.md").exists() and not (out / "cad_vs_table2.md").exists()


def test_flat_robot_without_rods(tmp_path):
    assert np.all(np.isfinite(kinematics.home_angles(FLAT)))  # home reachable
    doc = {"format": "deltabench.robot/1", "name": "flat", "geometry": FLAT.to_dict(), "rods": False}
    rodless = replace(FLAT, rods=False)
    res = build.regenerate(tmp_path, pictures=False, robot=build.Robot(rodless, "flat"), robot_doc=doc)
    assert "rod" not in res["data"]["bodies"] and res["data"]["geometry"]["rods"] is False
    assert not (tmp_path / "step" / "rod.step").exists() and not (tmp_path / "stl" / "rod.stl").exists()
    assert "rod" not in json.loads((tmp_path / "mass_properties.json").read_text())["bodies"]
    # a valid mass-properties file of a robot without rods, refused for the robot with them
    assert RobotDescription.from_file(tmp_path / "mass_properties.json").kinds == ("arm", "forearm", "platform")
    with pytest.raises(ValueError, match="rods False against True"):
        RobotDescription.from_file(tmp_path / "mass_properties.json", geometry=FLAT)
    out = validate(json.loads((tmp_path / "flat.json").read_text()), "robot", "flat.json")
    assert sorted(out["bodies"]) == ["arm", "base", "forearm", "platform"]
    # no rod bosses on its forearms
    p = for_geometry(FLAT)["forearm"]
    assert (parts.make("forearm", p, FLAT, rods=False).Volume() < parts.make("forearm", p, FLAT).Volume())


def test_bodies_for_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv(build.CACHE_ENV, str(tmp_path))
    assert build.bodies_for(D3S800) == json.loads((build.PACKAGE_DIR / "mass_properties.json").read_text())
    first = build.bodies_for(FLAT, rods=False)
    assert (build.cache_folder(FLAT, False) / "mass_properties.json").is_file()
    assert str(build.cache_folder(FLAT, False)).startswith(str(tmp_path / "cad"))

    def no_build(*args, **kw):
        raise AssertionError("built again")

    monkeypatch.setattr(build, "compute", no_build)
    assert build.bodies_for(FLAT, rods=False) == first and "rod" not in first["bodies"]
    assert build.cache_folder(FLAT, True) != build.cache_folder(FLAT, False)


def test_bad_robot_file_is_refused_in_one_line(tmp_path):
    doc = {"format": "deltabench.robot/1", "geometry": {**COMPACT.to_dict(), "L_arm": -0.25}}
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    r = run_cli("cad", "--robot", str(tmp_path / "bad.json"), "--out", str(tmp_path / "out"))
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.json" in lines[0] and "geometry.L_arm" in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_check_of_a_robot_passes_then_names_an_edited_number(compact, tmp_path, capsys):
    """A regeneration each (in this process: the start-up of the command line is tested above)."""
    robot, out = compact
    assert main(["cad", "--robot", str(robot), "--out", str(out), "--check"]) == 0
    edited = tmp_path / "edited"
    shutil.copytree(out, edited)
    mp = json.loads((edited / "mass_properties.json").read_text())
    mp["bodies"]["forearm"]["mass"] *= 1.001
    (edited / "mass_properties.json").write_text(json.dumps(mp))
    capsys.readouterr()
    assert main(["cad", "--robot", str(robot), "--out", str(edited), "--check"]) == 1
    err = capsys.readouterr().err
    differing = [line for line in err.splitlines() if ", regenerated " in line]
    assert len(differing) == 1 and "mass_properties.json bodies.forearm.mass: committed" in differing[0], err
    with pytest.raises(SystemExit, match=r"--check: .*empty: no CAD outputs to compare"):
        main(["cad", "--robot", str(robot), "--out", str(tmp_path / "empty"), "--check"])
