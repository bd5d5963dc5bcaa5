"""CAD parts, STEP-derived mass properties, regeneration and its check."""

import json

import numpy as np
import pytest

cq = pytest.importorskip("cadquery")

from deltabench.cad import build, massprops, parts  # noqa: E402
from deltabench.cad.parameters import ArmParams, ForearmParams  # noqa: E402
from deltabench.engines.fastpath import FastPath  # noqa: E402
from deltabench.engines.model import checks, kinematics  # noqa: E402
from deltabench.engines.model.description import RobotDescription  # noqa: E402
from deltabench.engines.reference import ReferenceDAE  # noqa: E402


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
