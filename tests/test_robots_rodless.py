"""A delta without connecting rods (issue "Your delta robot"): a wide, flat delta whose forearm
pairs have no rods, its parts built by `deltabench cad`. Each forearm hangs on two ball joints
and spins freely about its axis, so the mechanism has no redundant constraint and 9 degrees
of freedom (3 platform translations, 6 spins that stay at rest). Every engine on its scaled
paper path within the per-engine bounds of a robot with rods, its base parameters (5, not
13), an estimate from a CAD that is off, a diagnosis, and the refusals particular to it."""

import json

import numpy as np
import pytest
from test_robots import holds_its_bounds, run_cli

from deltabench.engines.harness import compare
from deltabench.engines.model import base_parameters as bp
from deltabench.engines.model import scenario as S
from deltabench.engines.model.description import ParameterView
from deltabench.engines.model.effects import Effect
from deltabench.engines.model.robot_file import read_robot_file
from deltabench.engines.registry import available, create
from deltabench.estimation.excitation import random_motion
from deltabench.estimation.idim import IDIM
from deltabench.estimation.virtual import MASSES, VirtualExperiment

FLAT = {"format": "deltabench.robot/1", "name": "wide-flat",
        "geometry": {"R": 0.200, "L_arm": 0.300, "L_forearm": 0.700, "w": 0.080, "r": 0.080, "s": 0.040,
                     "azimuth_deg": [0, 120, 240], "home": [0.0, 0.0, -0.6]},
        "rods": False}


# the largest spin of a forearm about its own axis on the path (rad/s; its turn is 0.079 rad/s),
# each bound 10x above the engine's measured value: the spin inertia is 2000 times the
# transverse one smaller, so each engine's residual force error shows in it (reference 7.1e-9
# at DOP853 1e-10, Exudyn 1.5e-8 at Newton 1e-10, pybullet 8.9e-6 by its constraint softness,
# MuJoCo 8.0e-12, Pinocchio 1.1e-10)
SPIN = {"reference": 1e-7, "exudyn": 1e-7, "pybullet": 1e-4, "mujoco": 1e-10, "pinocchio": 1e-9}


@pytest.fixture(scope="module")
def flat_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("robot") / "flat.json"
    path.write_text(json.dumps(FLAT))
    return path


@pytest.fixture(scope="module")
def flat(flat_file):
    from deltabench.cad.build import bodies_for

    return read_robot_file(flat_file, bodies_for=bodies_for)  # its CAD's parts (cached)


@pytest.fixture(scope="module")
def flat_fastpath(flat):
    return create("fastpath", flat)


def test_the_rodless_robot_is_built_from_its_own_cad_without_rods(flat):
    assert not flat.geometry.rods and flat.kinds == ("arm", "forearm", "platform")
    assert set(flat.bodies) == {"arm", "forearm", "platform"}
    # a forearm without rod bosses: a tube and two sockets, symmetric about its axis (y)
    f = flat.bodies["forearm"]
    I = f.inertia_matrix
    assert abs(I[0, 0] - I[2, 2]) < 1e-9 * I[0, 0] and np.abs(f.com_vector).max() < 1e-9
    assert flat.standard_parameters()[20:30].tolist() == [0.0] * 10  # the rod slots carry nothing


@pytest.mark.parametrize("name", [n for n in available() if n != "fastpath"])
def test_every_engine_holds_its_bounds_without_rods(name, flat, flat_fastpath):
    _, tr = holds_its_bounds(name, flat, flat_fastpath)
    # the rod slots are reported as absent, the bodies the robot has are compared
    assert np.isnan(tr.body_position[:, 9:15]).all() and np.isfinite(tr.body_position[:, :9]).all()
    # no spin starts: each forearm's angular velocity stays normal to its axis (y), as the fast
    # path's omega = v x v' has it, within SPIN (above)
    fa = slice(3, 9)
    spin = np.abs(np.einsum("tbi,tbi->tb", tr.body_angular_velocity[:, fa], tr.body_rotation[:, fa, :, 1]))
    assert spin.max() < SPIN[name], spin.max()


def test_the_reference_dae_counts_no_redundant_constraint_without_rods(flat):
    eng = create("reference", flat)
    # Gruebler: 10 moving bodies (60) - 3 motor revolutes (15) - 12 balls (36) = 9 freedoms,
    # the 3 translations and the 6 forearm spins; its rank test finds the same, none redundant
    assert eng.n_redundant == 0 and eng.dof == 9


def test_the_rodless_robots_base_parameters(flat, capsys):
    b = bp.for_description(flat)
    assert b.count == 5
    assert b.representatives == ["m_platform", "mc_arm_x", "mc_arm_z", "Io_arm_yy", "Io_forearm_xx"]
    # the forearm's one inertia is xx and zz together, about its middle
    inertia = b.combination(4)
    assert inertia["Io_forearm_xx"] == pytest.approx(1.0, abs=1e-12)
    assert inertia["Io_forearm_zz"] == pytest.approx(1.0, abs=1e-12)
    assert inertia["m_forearm"] == pytest.approx(-2 * (0.7 / 2) ** 2, abs=1e-9)
    assert not any("rod" in n for k in range(b.count) for n in b.combination(k))


def _off_cad(desc):
    return desc.with_masses({"arm": 1.2 * desc.bodies["arm"].mass, "forearm": 0.85 * desc.bodies["forearm"].mass,
                             "platform": 1.1 * desc.bodies["platform"].mass})


def test_base_parameters_and_masses_of_an_off_cad_rodless_robot_within_3_sigma(flat):
    truth = _off_cad(flat)
    meas, _ = VirtualExperiment(truth, motion=random_motion(7, geometry=flat.geometry), duration=8.0,
                                seed=7).run()
    meas.path = "flat_off_cad"
    rec = IDIM(description=flat).fit([meas]).to_json()
    beta = bp.for_description(flat).values(truth.standard_parameters())
    items = rec["base_parameters"]["items"]
    z = np.array([(it["value"] - b) / it["std"] for it, b in zip(items, beta)])
    assert len(z) == 5 and np.abs(z).max() <= 3.0, z
    masses = flat.own(MASSES)
    assert masses == ("m_arm", "m_forearm", "m_platform") and "m_rod" not in rec["parameters"]
    true_m = ParameterView(masses).get(truth)
    zm = [(rec["parameters"][n]["value"] - t) / rec["parameters"][n]["std"] for n, t in zip(masses, true_m)]
    assert np.abs(zm).max() <= 3.0, zm
    assert rec["converged"]


def test_diagnose_names_a_hidden_viscous_friction_of_the_rodless_robot(flat):
    from deltabench.estimation.diagnosis import diagnose

    b = {"b1": 0.5, "b2": 0.55, "b3": 0.45}
    meas, _ = VirtualExperiment(flat.with_effects(Effect("viscous_friction", b)),
                                motion=random_motion(3, geometry=flat.geometry), duration=8.0, seed=3).run()
    meas.path = "flat_friction"
    found = {e["id"]: e for e in diagnose([meas], flat).to_json()["effects"]}
    assert set(found) == {"viscous_friction"}, found
    for k, v in b.items():
        assert found["viscous_friction"]["parameters"][k] == pytest.approx(v, rel=0.10)


def test_the_rodless_robot_on_the_command_line(flat_file, tmp_path):
    """info says the count and why; experiment -> estimate; a rod parameter asked for is refused."""
    r = run_cli("info", "--robot", str(flat_file), "--base-parameters")
    assert r.returncode == 0, r.stderr
    assert "5 base parameters" in r.stdout and "5, not 13: without connecting rods" in r.stdout
    r = run_cli("experiment", "--robot", str(flat_file), "--truth", "mismatched", "--duration", "2",
                "--out", str(tmp_path / "exp"))
    assert r.returncode == 0, r.stderr
    side = json.loads((tmp_path / "exp" / "virtual.json").read_text())
    assert side["geometry"]["rods"] is False
    r = run_cli("estimate", str(tmp_path / "exp" / "virtual.csv"), "--robot", str(flat_file),
                "--out", str(tmp_path / "est"))
    assert r.returncode == 0, r.stderr
    model = json.loads((tmp_path / "est" / "model.json").read_text())
    assert model["geometry"]["rods"] is False and "rod" not in model["bodies"]
    r = run_cli("estimate", str(tmp_path / "exp" / "virtual.csv"), "--robot", str(flat_file),
                "--derive", "m_rod", "--out", str(tmp_path / "rod"))
    assert r.returncode == 1 and "no connecting rods" in r.stderr and "Traceback" not in r.stderr, r.stderr
    # the robot with rods of the same lengths is another robot: its data are refused
    with_rods = flat_file.parent / "with_rods.json"
    with_rods.write_text(json.dumps({**FLAT, "rods": True, "name": "wide"}))
    r = run_cli("estimate", str(tmp_path / "exp" / "virtual.csv"), "--robot", str(with_rods),
                "--out", str(tmp_path / "other"))
    assert r.returncode == 1 and "rods" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def _refused(tmp_path, data):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    r = run_cli("info", "--robot", str(path))
    assert r.returncode == 1 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    return r.stderr


def test_a_rodless_file_with_a_rod_or_an_asymmetric_forearm_is_refused(flat, tmp_path):
    recs = {k: b.to_dict() for k, b in flat.bodies.items()}
    rod = {"mass": 0.05, "com": [0, 0, 0], "inertia": [[1e-6, 0, 0], [0, 2e-5, 0], [0, 0, 2e-5]]}
    msg = _refused(tmp_path, {**FLAT, "bodies": {**recs, "rod": rod}})
    assert "rod" in msg
    skew = json.loads(json.dumps(recs))
    skew["forearm"]["com"][0] = 0.001  # its centre of mass 1 mm off the axis
    msg = _refused(tmp_path, {**FLAT, "bodies": skew})
    assert "bodies.forearm" in msg and "symmetric about that axis" in msg and "com x 0.001 m" in msg


def test_a_forearm_parameter_off_its_axis_is_refused_without_rods(flat):
    with pytest.raises(ValueError, match="symmetric about its axis"):
        flat.with_params({"mc_forearm_x": 0.01})
    with pytest.raises(ValueError, match="no named parameter holds"):
        ParameterView(["Io_forearm_xx"]).dynamic(flat, [0.2])
    assert flat.with_params({"m_forearm": 0.7}).bodies["forearm"].mass == 0.7  # along the axis: its own
    # an estimate's realisation moves the representative Ixx alone: the robot holds half of it in each
    pi = flat.standard_parameters()
    pi[14] += 0.002  # Io_forearm_xx
    f = flat.with_standard_parameters(pi).bodies["forearm"]
    assert f.inertia[0][0] == f.inertia[2][2] == pytest.approx(flat.bodies["forearm"].inertia[0][0] + 0.001)


def test_the_comparison_skips_absent_bodies_and_shows_a_diverged_one(flat, flat_fastpath):
    sc = S.paper_scenario(0.05, geometry=flat.geometry)
    a, b = flat_fastpath.run(sc), flat_fastpath.run(sc)
    assert compare(a, b)["body_position_m"]["max"] == 0.0  # the rods' NaN on both sides
    b.body_position[10, 3, 0] = np.nan  # a forearm, not a rod: an engine that diverged
    assert np.isnan(compare(a, b)["body_position_m"]["max"])
    # without rods the motor moments normal to the axes are determinate, and compared
    ref = create("reference", flat).run(sc)
    assert compare(ref, ref)["motor_moment_normal_Nm"]["scale"] > 0
