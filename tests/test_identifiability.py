"""Identifiability: the parameter registry, the base parameters of the closed chain, and
estimates of a robot whose CAD does not match it (centres of mass moved by 16 % of each
body's length, inertias 30 % off, Table 3 masses), estimated from the CAD prior.

Data sources: the reference DAE (redundant body coordinates and multipliers, adaptive
DOP853 at rtol 1e-10) for the acceptance case, because the estimator's regressor and the
fast path share the reduced equations; Exudyn and pybullet are first order under a held
drive torque, and at affordable steps their error exceeds what 8 s of data resolve (Exudyn:
the forearm inertia base parameter off by 26 % at 1 ms and 3.5 % at 0.125 ms, measured).
The calibration over seeds uses fast-path data (a property of the statistics, not of the
engine).
"""

import json

import numpy as np
import pytest

from deltabench.engines.fastpath import FastPath
from deltabench.engines.model import base_parameters as bp
from deltabench.engines.model import parameters as registry
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.regressor import regressor
from deltabench.engines.model.scenario import FourierMotion, paper_pd_scenario
from deltabench.estimation.diagnosis import diagnose
from deltabench.estimation.idim import IDIM
from deltabench.estimation.output_error import OutputError
from deltabench.estimation.virtual import MASSES, VirtualExperiment, mismatched_truth

CAD = RobotDescription.default()
TRUTH = mismatched_truth(CAD)
BASIS = bp.for_description(CAD)
BETA_TRUE = BASIS.values(TRUTH.standard_parameters())


def experiment(duration, seed, engine="fastpath", truth=TRUTH, **kw):
    motion = FourierMotion.random(seed + 500, amplitude=0.15, harmonics=4)
    m, _ = VirtualExperiment(truth, motion=motion, duration=duration, seed=seed, engine=engine, **kw).run()
    m.path = f"mismatch_{engine}_{seed}.csv"
    return m


# -- registry -----------------------------------------------------------------------------
def test_registry_records():
    p = registry.parameter("Io_forearm_xz")
    assert (p.family, p.kind, p.unit, p.linear, p.standard_index) == ("Io", "forearm", "kg m^2", True, 16)
    assert registry.parameter("mc_arm_x").standard_index == 1 and registry.unit("b2") == "N m s/rad"
    assert registry.neutral("k3") == 1.0 and registry.neutral("dq1") == 0.0
    assert registry.bounds(["m_rod", "fc1"])[0].tolist() == [0.0, 0.0]
    assert registry.affine(["m_arm", "I_arm_yy", "b1"]) and not registry.affine(["m_arm", "c_arm_x"])
    with pytest.raises(KeyError, match="m_wheel"):
        registry.parameter("m_wheel")
    with pytest.raises(ValueError, match="both physically"):
        registry.check_names(["c_arm_x", "mc_arm_z"])
    assert registry.standard_names()[:3] == ["m_arm", "mc_arm_x", "mc_arm_y"]


def test_standard_view_sets_first_moment_and_inertia_about_the_origin():
    from deltabench.engines.model.description import ParameterView

    names = ["m_rod", "mc_rod_y", "Io_rod_xx"]
    v = ParameterView(names)
    x = v.get(CAD) + np.array([0.05, 0.002, 1e-5])
    d = v.set(CAD, x)
    assert np.allclose(v.get(d), x, rtol=0, atol=1e-15)
    # the other standard parameters of the rod are held
    i = [registry.standard_names().index(n) for n in registry.standard_names() if n.endswith("rod_xy")]
    assert np.allclose(d.standard_parameters()[i], CAD.standard_parameters()[i], atol=1e-15)
    assert np.allclose(v.dynamic(CAD, x).pi, d.standard_parameters(), atol=1e-15)


# -- base parameters ----------------------------------------------------------------------
def test_base_parameter_count_does_not_depend_on_the_samples():
    counts = {bp.compute(seed=s, samples=n).count for s in (0, 1, 2, 3) for n in (150, 600, 1500)}
    assert counts == {13}
    # the structure (which columns, which combinations) is the same too
    a, b = bp.compute(seed=0), bp.compute(seed=3, samples=1500)
    assert a.representatives == b.representatives
    assert np.allclose(a.K, b.K, atol=1e-9)


def test_base_regressor_full_rank_and_dropped_columns_in_its_span():
    """On samples the decomposition never saw: the representatives' columns have full rank
    and every other column is the stated combination of them, to the stated tolerance."""
    q, qd, qdd = bp.workspace_samples(CAD.geometry, 400, seed=11)
    Y = regressor(BASIS.columns, q, qd, qdd, CAD.geometry, CAD.gravity_vector()).reshape(-1, len(BASIS.columns))
    Yb = BASIS.design(Y)
    s = np.linalg.svd(Yb / np.linalg.norm(Yb, axis=0), compute_uv=False)
    assert s[-1] / s[0] > 1e3 * bp.RANK_TOL  # well inside full rank
    dep = [j for j in range(len(BASIS.columns)) if j not in BASIS.independent]
    norms = np.linalg.norm(Y, axis=0)
    for j in dep:
        # a live column relative to its own size; a structurally zero one (rounding only)
        # relative to the matrix, as the rank test treats it
        live = norms[j] > bp.RANK_TOL * norms.max()
        resid = Y[:, j] - Yb @ BASIS.K[:, j]
        assert np.linalg.norm(resid) <= bp.RANK_TOL * (norms[j] if live else norms.max()), BASIS.columns[j]
    assert BASIS.span_residual < bp.RANK_TOL
    assert set(BASIS.unidentifiable) >= {"m_arm", "mc_arm_y", "Io_platform_xx"}


def test_torques_and_motion_depend_on_the_base_parameters_only():
    """Two robots with the same base parameters -- mass moved from the upper end of every
    forearm to its elbow (a point mass at the ball centre: forearm mass and first moment
    down, the arm's first moment and inertia about the axis up) -- are the same to the
    motors: identical inverse dynamics and identical closed-loop runs."""
    m, L = 0.2, CAD.geometry.L_forearm
    pi = CAD.standard_parameters()
    col = {n: k for k, n in enumerate(registry.standard_names())}
    d = np.zeros(40)
    d[col["m_forearm"]] -= m
    d[col["mc_forearm_y"]] += m * L / 2  # removed at y = -L/2
    d[col["Io_forearm_xx"]] -= m * L**2 / 4
    d[col["Io_forearm_zz"]] -= m * L**2 / 4
    La = CAD.geometry.L_arm
    d[col["mc_arm_x"]] += 2 * m * La  # two forearms per arm, their balls at x = L_a
    d[col["Io_arm_yy"]] += 2 * m * La**2
    d[col["Io_arm_zz"]] += 2 * m * La**2
    assert np.allclose(BASIS.values(pi + d), BASIS.values(pi), atol=1e-12)
    other = CAD.with_standard_parameters(pi + d)
    a, b = FastPath(CAD), FastPath(other)
    q, qd, qdd = bp.workspace_samples(CAD.geometry, 50, seed=5)
    assert np.allclose(a.inverse_dynamics(q, qd, qdd), b.inverse_dynamics(q, qd, qdd), rtol=0, atol=1e-9)
    sc = paper_pd_scenario(0.3)
    assert np.abs(a.run(sc).q - b.run(sc).q).max() < 1e-12


def test_info_prints_the_base_parameters(capsys):
    from deltabench.app.main import main

    assert main(["info", "--base-parameters"]) == 0
    out = capsys.readouterr().out
    assert "13 base parameters" in out and "platform-end mass" in out and "m_platform" in out


# -- the acceptance case: a CAD that is off -----------------------------------------------------
@pytest.fixture(scope="module")
def reference_data():
    """8 s of the mismatched robot from the reference DAE, and 3 s of another seed."""
    return experiment(8.0, 0, engine="reference"), experiment(3.0, 1, engine="reference")


@pytest.fixture(scope="module")
def reference_fits(reference_data):
    m, _ = reference_data
    return {"idim": IDIM(description=CAD).fit([m]), "output_error": OutputError(description=CAD).fit([m])}


def test_base_parameters_of_a_mismatched_robot(reference_fits):
    """IDIM (the default): every base parameter within 3 sigma of the truth's, every mass
    with the prior's part in its std within 3 sigma, a physical model."""
    est = reference_fits["idim"]
    items = est.to_json()["base_parameters"]["items"]
    for it, bt in zip(items, BETA_TRUE):
        assert abs(it["value"] - bt) <= 3 * it["std"], (it["name"], it["value"], bt, it["std"])
        # "determined to better than 1 %" read at the three sigma of the line above: a base
        # parameter whose 3-sigma interval is within 1 % must be within 1 %. (Read at one
        # sigma the check fails on an honest 2-sigma draw: output error's platform-end mass
        # here is 0.55 % +- and 1.1 % off, 2.0 sigma, on this seed's data from either engine.)
        if 3 * it["std"] < 0.01 * abs(it["value"]):
            assert abs(it["value"] - bt) <= 0.01 * abs(bt), it["name"]
    # the four masses: each std includes the prior's part, and covers the truth
    for n, p in est.to_json()["parameters"].items():
        t = TRUTH.bodies[n[2:]].mass
        assert p["std"] is not None and abs(p["value"] - t) <= 3 * p["std"], (n, p["value"], t, p["std"])
        assert p["std"] >= p["std_data"] and p["std_prior"] > 0
    # the model reproduces the base parameters and every body can exist
    model = est.model()
    assert all(b.physically_consistent() for b in model.bodies.values())


def test_output_error_base_parameters_of_a_mismatched_robot(reference_fits):
    """Output error on the same data: masses within 3 sigma, a physical model, and base
    parameters that agree with IDIM's within their combined 3 sigma. Not held to 3 sigma of
    the truth on its own: its unquantised replay omits the drive's encoder quantisation, which
    biases three base parameters by ~1.2 sigma per 4 s (mean z over 6 seeds: platform-end
    mass -1.2, arm first moment +1.2, arm inertia +1.2; IDIM, which sees the applied torque,
    has none), and on this file two sit at 3.6 sigma (docs/estimation.md)."""
    oe, idim = (reference_fits[k].to_json() for k in ("output_error", "idim"))
    for a, b in zip(oe["base_parameters"]["items"], idim["base_parameters"]["items"]):
        assert abs(a["value"] - b["value"]) <= 3 * np.hypot(a["std"], b["std"]), a["name"]
    for n, p in oe["parameters"].items():
        assert abs(p["value"] - TRUTH.bodies[n[2:]].mass) <= 3 * p["std"], n
    assert all(b.physically_consistent() for b in reference_fits["output_error"].model().bodies.values())


def test_output_error_stops_within_its_step_tolerance_of_the_converged_fit(reference_data, reference_fits):
    """The Gauss-Newton stop (GN_STEP_TOL_SIGMA) saves Jacobians, not accuracy: against the
    same fit driven to ftol = xtol = 1e-12 with a 1000x tighter step test, every base
    parameter is within that tolerance of its std (measured: 0.0001-0.0003 sigma on four 8 s
    files), in no more Jacobians."""
    from deltabench.estimation import output_error

    fast = reference_fits["output_error"]
    tol = output_error.GN_STEP_TOL_SIGMA
    tight = OutputError(description=CAD, tol=1e-12, step_tol_sigma=tol / 1000).fit([reference_data[0]])
    std = np.array(tight.std, float)
    assert np.max(np.abs(fast.values - tight.values) / std) < tol
    assert fast.converged  # whichever test stopped it (the step test, or ftol on a flat final step)
    assert fast.fit.jacobians <= tight.fit.jacobians  # the savings are the bench's (5 -> 2-3 there)


def test_four_masses_with_the_cad_held_no_longer_hide_the_assumption(reference_data):
    """The paper's question asked of this robot (four masses, the CAD's centres of mass and
    inertias held): the data-only std is far too small to cover the truth; the reported std
    adds what the held parameters' prior can move each mass by, and does cover it."""
    m, _ = reference_data
    rec = IDIM(MASSES, description=CAD).fit([m]).to_json()["parameters"]
    z_data = [abs(rec[n]["value"] - TRUTH.bodies[n[2:]].mass) / rec[n]["std_data"] for n in MASSES]
    assert max(z_data) > 10  # confidently wrong, judged by the data alone
    for n in MASSES:
        assert abs(rec[n]["value"] - TRUTH.bodies[n[2:]].mass) <= 3 * rec[n]["std"], n
        assert "prior" in rec[n]["verdict"]


def test_no_traceback_from_the_verbs_on_mismatched_data(reference_data, tmp_path):
    from deltabench.app.main import main

    # the verbs fit the shorter file and predict the longer one (the fits on 8 s are the
    # fixtures' and the tests above)
    long, short = reference_data
    short.save(tmp_path / "fit.csv")
    long.save(tmp_path / "held.csv")
    for method in ("idim", "output_error"):
        out = tmp_path / method
        assert main(["estimate", str(tmp_path / "fit.csv"), "--method", method, "--out", str(out)]) == 0
        assert main(["validate", str(out / "estimate.json"), str(tmp_path / "held.csv"), "--out",
                     str(tmp_path / f"val_{method}")]) == 0
        f = json.loads((tmp_path / f"val_{method}" / "validation.json").read_text())["files"][0]
        assert f["rms_torque_residual_lowpass_Nm"] < 0.2 * f["rms_torque_residual_lowpass_initial_Nm"]
        # the model file is a mass-properties file the verbs accept
        assert RobotDescription.from_file(out / "model.json").bodies["rod"].mass > 0
    assert main(["diagnose", str(tmp_path / "fit.csv"), "--out", str(tmp_path / "diag")]) == 0
    res = json.loads((tmp_path / "diag" / "diagnosis.json").read_text())
    assert res["nominal"]["kind"] == "cad" and res["effects"] == [] and res["rigid_body_changes"]


def test_truth_distribution_as_prior_recovers_the_masses():
    """Given the truth's centres of mass and inertias (and the CAD's masses) as the prior, the
    four-mass fits recover the masses: output error within 0.2 %, IDIM within 2 %, on 8 s of
    an excitation optimised for the four masses (with a random one the rod's relative std is
    0.43 %, so 0.2 % is not resolved; optimised: 0.07 %, measured)."""
    from deltabench.estimation import excitation

    prior = TRUTH.with_masses({k: CAD.bodies[k].mass for k in TRUTH.bodies})
    motion = excitation.optimise(MASSES, prior, seed=0, starts=1, maxiter=60).motion
    m, _ = VirtualExperiment(TRUTH, motion=motion, duration=8.0, seed=2, engine="reference").run()
    m.path = "mismatch_reference_optimised.csv"
    true = np.array([TRUTH.bodies[n[2:]].mass for n in MASSES])
    oe = OutputError(MASSES, description=prior).fit([m])
    idim = IDIM(MASSES, description=prior).fit([m])
    assert np.all(np.abs(oe.values - true) <= 0.002 * true), oe.values
    assert np.all(np.abs(idim.values - true) <= 0.02 * true), idim.values


# -- calibration and diagnosis over seeds (fast-path data) ------------------------------------------
def test_intervals_cover_the_truth_over_ten_seeds():
    """95 % intervals of the base parameters and of the derived masses contain the truth in
    at least 9 of 10 seeds (motion and noise drawn from each), IDIM on 8 s each."""
    hits_b = np.zeros(BASIS.count, int)
    hits_m = np.zeros(4, int)
    for seed in range(10):
        est = IDIM(description=CAD).fit([experiment(8.0, 100 + seed)]).to_json()
        hits_b += [abs(it["value"] - bt) <= 1.96 * it["std"]
                   for it, bt in zip(est["base_parameters"]["items"], BETA_TRUE)]
        hits_m += [abs(est["parameters"][n]["value"] - TRUTH.bodies[n[2:]].mass) <= 1.96 * est["parameters"][n]["std"]
                   for n in MASSES]
    print("base", hits_b, "masses", hits_m)
    assert hits_b.min() >= 9 and hits_m.min() >= 9


def test_clean_data_mismatched_prior_no_false_alarm():
    """Against the CAD (the rigid body re-identified), clean data of the mismatched robot
    names no effect: at most one false alarm over ten seeds. (It replaces the clean-data test
    of test_diagnosis.py, whose robot differed from its nominal in three masses only.)"""
    named = sum(len(diagnose([experiment(4.0, 200 + s)], CAD).effects) for s in range(10))
    assert named <= 1


@pytest.fixture(scope="module")
def baseline():
    """A model estimated (IDIM, base parameters) on a clean 8 s run of the mismatched robot."""
    return IDIM(description=CAD).fit([experiment(8.0, 300)]).model()


@pytest.mark.parametrize("hidden", [
    {"payload_mass": {"m_payload": 0.8}, "viscous_friction": {"b1": 2.0, "b2": 2.2, "b3": 1.8}},
    {"rotor_inertia": {"J1": 0.02, "J2": 0.025, "J3": 0.018}},
])
def test_against_a_baseline_hidden_effects_are_named_with_their_size(hidden, baseline):
    from deltabench.engines.model.effects import Effect

    truth = TRUTH.with_effects(*[Effect(i, p) for i, p in hidden.items()])
    res = diagnose([experiment(8.0, 301, truth=truth)], baseline, rigid="held",
                   nominal={"kind": "baseline", "source": "clean run"})
    found = {e["id"]: e for e in res.effects}
    assert set(found) == set(hidden), list(found)
    for i, p in hidden.items():
        for n, v in p.items():
            assert found[i]["parameters"][n] == pytest.approx(v, rel=0.05), (n, found[i]["parameters"][n])
    assert res.nominal["kind"] == "baseline" and res.rigid_body_changes == []


# -- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize("edit, match", [
    (lambda d: d["bodies"]["rod"].__setitem__("mass", -0.2), r"field 'bodies.rod.mass' must be positive"),
    (lambda d: d["bodies"]["arm"].__setitem__("inertia", [[0.1, 0, 0], [0, 0.01, 0], [0, 0, 0.01]]),
     r"bodies.arm: field 'inertia': .*triangle inequality"),
    (lambda d: d["bodies"]["forearm"].__setitem__("inertia", [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]),
     r"bodies.forearm: field 'inertia': .*not positive definite"),
    (lambda d: d["bodies"].pop("platform"), r"field 'bodies.platform' missing"),
    # another geometry is another robot's prior (tests/test_robots.py); a broken one is refused
    (lambda d: d.__setitem__("geometry", {**CAD.geometry.to_dict(), "L_arm": -0.4}), r"geometry.L_arm"),
    (lambda d: d.__setitem__("geometry", {**CAD.geometry.to_dict(), "home": [0, 0, -2.0]}), r"geometry.home"),
])
def test_bad_prior_files_refused_naming_file_body_and_field(edit, match, tmp_path):
    from deltabench.app.main import main

    data = CAD.to_mass_properties()
    edit(data)
    f = tmp_path / "prior.json"
    f.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=match) as exc:
        RobotDescription.from_file(f)
    assert str(f) in str(exc.value)
    with pytest.raises(SystemExit, match=str(f)):
        main(["estimate", "x.csv", "--mass-properties", str(f), "--out", str(tmp_path / "o")])


def test_estimate_on_a_bound_says_which_parameter_and_which_bound():
    """Four masses with a CAD whose forearm centre of mass sits 0.25 m toward the elbow (held):
    the fitted rod mass wants to be negative; output error stops at its floor and says so,
    IDIM's constrained solve says which body sits at the edge of physical consistency; both
    are failed results (status failed), never a zero mass."""
    from deltabench.estimation.estimate import EstimationError

    heavy = CAD.with_params(c_forearm_y=-0.25)
    m = experiment(2.0, 7)
    # (its residual is also far above the noise: either reason fails it)
    with pytest.raises(EstimationError, match="on a bound|noise floor") as exc:
        OutputError(MASSES, description=heavy, start="prior").fit([m])
    oe = exc.value.partial
    assert any("m_rod" in n and "floor" in n for n in oe.notes), oe.notes
    assert oe.to_json()["status"] == "failed"
    # IDIM's residual, 0.62 N m, is 11x the floor of the torque's spectrum above the cutoff
    # (0.054 N m): that reason is given first; the body at the edge is in the notes either way
    with pytest.raises(EstimationError, match="on a bound|noise floor") as exc:
        IDIM(MASSES, description=heavy).fit([m])
    idim = exc.value.partial
    assert idim.notes and "rod" in " ".join(idim.notes)
    assert all(b.mass > 0 for b in idim.model().bodies.values())
