"""Another delta robot from a robot file (issue "Your delta robot"): a compact delta about
0.64 times the D3S-800's reach, with rods, its parts built by `deltabench cad`. Every engine
on its scaled paper path within the D3S-800's per-engine bounds, its base parameters, an
estimate from a CAD that is off and a diagnosis, and the refusals of a bad file."""

import json
import subprocess
import sys

import numpy as np
import pytest

from deltabench.engines.harness import compare
from deltabench.engines.model import base_parameters as bp
from deltabench.engines.model import checks
from deltabench.engines.model import scenario as S
from deltabench.engines.model.description import ParameterView
from deltabench.engines.model.effects import Effect
from deltabench.engines.model.geometry import D3S800
from deltabench.engines.model.robot_file import read_robot_file
from deltabench.engines.registry import LIBRARIES, available, create, installed
from deltabench.estimation.excitation import random_motion
from deltabench.estimation.idim import IDIM
from deltabench.estimation.virtual import MASSES, VirtualExperiment

COMPACT = {"format": "deltabench.robot/1", "name": "compact-delta",
           "geometry": {"R": 0.100, "L_arm": 0.250, "L_forearm": 0.600, "w": 0.060, "r": 0.040, "s": 0.030,
                        "azimuth_deg": [0, 120, 240], "home": [0.0, 0.0, -0.55]},
           "rods": True}

# The D3S-800's per-engine bounds on 0.5 s of its paper path against the fast path (the engines'
# own tests: test_exudyn, test_pybullet, test_mujoco (MujocoEngine.known_error), test_pinocchio;
# the reference DAE's: DOP853 at rtol 1e-10 with projection), held on the compact robot's
# scaled path. Measured on the compact robot, in this order: position, torque, motor force.
BOUNDS = {
    "reference": {"platform_position_m": 1e-8, "motor_torque_Nm": 1e-5, "motor_force_N": 1e-4},  # 2e-13, 3e-13, 2e-12
    "exudyn": {"platform_position_m": 1e-8, "motor_torque_Nm": 0.05, "motor_force_N": 0.1},  # 4.5e-13, 2.7e-3, 1.0e-2
    "pybullet": {"platform_position_m": 1e-5, "motor_torque_Nm": 0.05, "motor_force_N": 0.5},  # 2.3e-6, 2.4e-3, 1.7e-2
    "mujoco": {"platform_position_m": 1e-7, "motor_torque_Nm": 1e-3, "motor_force_N": 3e-3},  # 5.0e-9, 1.0e-5, 3.9e-5
    "pinocchio": {"platform_position_m": 1e-8, "motor_torque_Nm": 1e-5, "motor_force_N": 1e-5},  # 3e-10, 2.7e-8, 1.8e-7
}


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "deltabench", *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def compact_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("robot") / "compact.json"
    path.write_text(json.dumps(COMPACT))
    return path


@pytest.fixture(scope="module")
def compact(compact_file):
    from deltabench.cad.build import bodies_for

    return read_robot_file(compact_file, bodies_for=bodies_for)  # its bodies: its CAD's parts (cached)


@pytest.fixture(scope="module")
def compact_fastpath(compact):
    return create("fastpath", compact)


def test_the_compact_robot_is_built_from_its_own_cad(compact):
    assert compact.geometry.L_arm == 0.25 and compact.name == "compact-delta"
    assert "for" in compact.source and "compact.json" in compact.source
    # smaller parts than the D3S-800's, every one physical (body_from_record checked them)
    from deltabench.engines.model.description import RobotDescription

    d3s = RobotDescription.default()
    assert all(compact.bodies[k].mass < 0.5 * d3s.bodies[k].mass for k in ("arm", "forearm", "rod", "platform"))


def holds_its_bounds(name, robot, fastpath):
    """The checks of engine ``name`` on ``robot`` (skipped when its library is not installed):
    independent of the fast path, the holding torque against the potential's virtual work, the
    energy balance of the scaled paper path and its joints closed; then that path against the
    fast path within BOUNDS. Returns (the fast path's run, the engine's)."""
    if name not in installed([name]):
        pytest.skip(f"{name}: its library ({', '.join(LIBRARIES.get(name, ()))}) is not installed")
    from test_all_engines import BOUNDS as STATICS  # the D3S-800's bounds of each engine

    eng = create(name, robot)
    tau_tol, energy_tol, closure_tol = STATICS[name]
    hold = eng.run(S.Scenario("hold", 0.01, S.Kinematic(S.Hold(geometry=robot.geometry))))
    assert np.abs(hold.tau[-1] - checks.virtual_work_torque(robot)).max() < tau_tol
    sc = S.paper_scenario(0.5, geometry=robot.geometry)
    ref, tr = fastpath.run(sc), eng.run(sc)
    eb = checks.energy_balance(tr, robot)
    assert abs(eb["error_J"]) < energy_tol and abs(eb["energy_change_J"]) > 0.1, eb
    assert checks.closure_residual(tr, robot.geometry).max() < closure_tol
    c = compare(ref, tr)
    # the first-order engines' torque bounds are on the rms (their tests' and the issue's)
    stat = {k: "rms" if name in ("exudyn", "pybullet") and k == "motor_torque_Nm" else "max" for k in BOUNDS[name]}
    assert all(c[k][stat[k]] <= v for k, v in BOUNDS[name].items()), c
    return ref, tr


@pytest.mark.parametrize("name", [n for n in available() if n != "fastpath"])
def test_every_engine_holds_its_bounds_on_the_scaled_paper_path(name, compact, compact_fastpath):
    ref, _ = holds_its_bounds(name, compact, compact_fastpath)
    # the path is the paper's scaled by the reach ratio: 0.64 x 100 mm/s along (1, 1, -1), so
    # 0.64 x 45 mm in 0.5 s after the ramp's 0.05 s of lag
    travel = np.linalg.norm(ref.platform[-1] - ref.platform[0])
    assert travel == pytest.approx(compact.geometry.reach_ratio * 0.1 * (0.5 - 0.05), rel=1e-9)


def test_an_engine_refuses_a_scenario_made_for_another_robot(compact, compact_fastpath):
    with pytest.raises(ValueError, match="made for another robot"):
        compact_fastpath.run(S.paper_scenario(0.01))  # the D3S-800's path
    with pytest.raises(ValueError, match="its motion was made for another robot"):
        S.Scenario("x", 0.01, S.Kinematic(S.PlatformLine()), geometry=compact.geometry)


def test_the_compact_robots_base_parameters(compact):
    b = bp.for_description(compact)
    assert b.count == 13
    # the combinations carry the robot's own lengths: the forearm's and rod's masses enter the
    # arm's first moment at the elbow (L_arm) and its inertia as L_arm^2 (D3S-800: 0.37, 0.1369)
    arm_moment = b.combination(b.representatives.index("mc_arm_x"))
    arm_inertia = b.combination(b.representatives.index("Io_arm_yy"))
    assert arm_moment["m_forearm"] == pytest.approx(0.25, abs=1e-9)
    assert arm_inertia["m_forearm"] == pytest.approx(0.25**2, abs=1e-9)


def _off_cad(desc):
    """The compact robot with masses 10-30 % off its CAD (centres of mass and inertias kept)."""
    return desc.with_masses({"arm": 1.2 * desc.bodies["arm"].mass, "forearm": 0.85 * desc.bodies["forearm"].mass,
                             "rod": 1.3 * desc.bodies["rod"].mass, "platform": 1.1 * desc.bodies["platform"].mass})


def test_base_parameters_and_masses_of_an_off_cad_compact_robot_within_3_sigma(compact):
    truth = _off_cad(compact)
    meas, _ = VirtualExperiment(truth, motion=random_motion(7, geometry=compact.geometry), duration=8.0,
                                seed=7).run()
    meas.path = "compact_off_cad"
    est = IDIM(description=compact).fit([meas])
    rec = est.to_json()
    beta = bp.for_description(compact).values(truth.standard_parameters())
    items = rec["base_parameters"]["items"]
    z = np.array([(it["value"] - b) / it["std"] for it, b in zip(items, beta)])
    assert np.abs(z).max() <= 3.0, z
    true_m = ParameterView(MASSES).get(truth)
    zm = [(rec["parameters"][n]["value"] - t) / rec["parameters"][n]["std"] for n, t in zip(MASSES, true_m)]
    assert np.abs(zm).max() <= 3.0, zm
    assert rec["converged"]


def test_diagnose_names_a_hidden_viscous_friction_of_the_compact_robot(compact):
    from deltabench.estimation.diagnosis import diagnose

    b = {"b1": 0.5, "b2": 0.55, "b3": 0.45}  # N m s/rad: the compact robot holds 4.3 N m at home
    truth = compact.with_effects(Effect("viscous_friction", b))
    meas, _ = VirtualExperiment(truth, motion=random_motion(3, geometry=compact.geometry), duration=8.0,
                                seed=3).run()
    meas.path = "compact_friction"
    res = diagnose([meas], compact).to_json()
    found = {e["id"]: e for e in res["effects"]}
    assert set(found) == {"viscous_friction"}, found
    for k, v in b.items():
        assert found["viscous_friction"]["parameters"][k] == pytest.approx(v, rel=0.10)


def test_the_compact_robots_file_to_estimate_on_the_command_line(compact_file, tmp_path):
    """experiment -> estimate with --robot, and both refusals of a file of the other robot."""
    r = run_cli("experiment", "--robot", str(compact_file), "--truth", "mismatched", "--duration", "2",
                "--out", str(tmp_path / "exp"))
    assert r.returncode == 0, r.stderr
    side = json.loads((tmp_path / "exp" / "virtual.json").read_text())
    assert side["robot"] == "compact-delta" and side["geometry"]["L_arm"] == 0.25
    assert side["controller"]["kp"][0] == pytest.approx(4000 * (0.85 / 1.33) ** 5)  # gains scaled with the robot
    r = run_cli("estimate", str(tmp_path / "exp" / "virtual.csv"), "--robot", str(compact_file),
                "--out", str(tmp_path / "est"))
    assert r.returncode == 0, r.stderr
    model = json.loads((tmp_path / "est" / "model.json").read_text())
    assert model["geometry"]["L_forearm"] == 0.6
    # the compact robot's data against the D3S-800, and the D3S-800's model.json against them
    r = run_cli("estimate", str(tmp_path / "exp" / "virtual.csv"), "--out", str(tmp_path / "wrong"))
    assert r.returncode == 1 and "field 'geometry'" in r.stderr and "L_arm 0.25 in the file, 0.37" in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def _bad(tmp_path, edit):
    data = json.loads(json.dumps(COMPACT))
    edit(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    return path


REFUSED = [
    (lambda d: d["geometry"].update(L_arm=-0.25), "geometry.L_arm"),
    (lambda d: d["geometry"].update(home=[0, 0, 0.3]), "not below the base"),
    (lambda d: d["geometry"].update(home=[0, 0, -1.5]), "out of reach"),
    (lambda d: d["geometry"].update(home=[0, 0, -0.847]), "near a singularity"),  # chains almost stretched
    (lambda d: d["geometry"].update(L_forearm=0.2, home=[0, 0, -0.05]), "other assembly branch"),
    (lambda d: d["geometry"].update(home=[0, 0, -0.35]), "too small"),  # up against the upper boundary
    (lambda d: d["geometry"].update(home=[0, 0, -0.75]), "paper's path scaled"),  # its 3 s leave the workspace
    (lambda d: d["geometry"].update(s=0.31), "geometry.s"),
    (lambda d: d.update(wheels=3), "wheels"),
]


@pytest.mark.parametrize("edit, what", REFUSED)
def test_a_bad_robot_file_is_refused_naming_the_field(tmp_path, edit, what):
    path = _bad(tmp_path, edit)
    with pytest.raises(ValueError) as exc:
        read_robot_file(path)
    assert str(path) in str(exc.value) and what in str(exc.value), exc.value


def test_a_bad_robot_file_ends_a_verb_in_one_line(tmp_path):
    path = _bad(tmp_path, lambda d: d["geometry"].update(home=[0, 0, -1.5]))
    r = run_cli("simulate", "--robot", str(path), "--out", str(tmp_path / "o"))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1 and "geometry.home" in lines[0] and "Traceback" not in r.stderr


def test_the_d3s800_is_unchanged_by_the_robot_file_path():
    """The D3S-800's scenarios, gains and virtual experiments are the constructions they were."""
    from deltabench.engines.model.description import RobotDescription

    assert S.drive_gains(D3S800) == (S.DEFAULT_KP, S.DEFAULT_KD)
    assert S.paper_scenario() == S.Scenario("paper", 3.0, S.Kinematic(S.PlatformLine()), output_rate_hz=1000.0)
    assert S.paper_pd_scenario() == S.Scenario("paper_pd", 3.0, S.PD(S.PlatformLine()))
    assert S.free_swing() == S.Scenario("free_swing", 0.3, S.ZeroTorque(), geometry=D3S800)
    exp = VirtualExperiment(RobotDescription.paper())
    assert (exp.kp, exp.kd, exp.motion) == (S.DEFAULT_KP, S.DEFAULT_KD, S.FourierMotion())
    assert exp.scenario() == S.Scenario("virtual", 8.0, S.PD(S.FourierMotion(), rate_hz=1000.0, counts_per_rev=2**17))


def test_cad_refuses_the_files_every_verb_refuses(tmp_path):
    path = _bad(tmp_path, lambda d: d["geometry"].update(home=[0, 0, -0.35]))  # too small to excite
    r = run_cli("cad", "--robot", str(path), "--no-pictures", "--out", str(tmp_path / "cad"))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1 and "geometry.home" in lines[0] and "too small" in lines[0], r.stderr


def test_the_free_swing_is_scaled_to_stay_clear_of_singularities(compact, compact_fastpath):
    """The D3S-800's 0.3 s of free fall took the compact delta to a platform singularity at
    0.263 s; its free swing is 0.3 s x sqrt(reach ratio) = 0.24 s of simulated time, energy conserved."""
    sc = S.free_swing(geometry=compact.geometry)
    assert sc.duration == pytest.approx(0.3 * np.sqrt(compact.geometry.reach_ratio))
    tr = compact_fastpath.run(sc)
    assert tr.t[-1] == pytest.approx(sc.duration, abs=1e-3)
    assert abs(checks.energy_balance(tr, compact)["error_J"]) < 1e-6
    assert S.free_swing().duration == 0.3
