"""Virtual experiments and estimation (IDIM, output error): recovery, calibration,
identifiability, model mismatch, bad input. Short data; the full figures are benchmarks."""

import json

import numpy as np
import pytest

from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.engines.model.scenario import FourierMotion
from deltabench.estimation import excitation
from deltabench.estimation.estimate import EstimationError
from deltabench.estimation.idim import IDIM
from deltabench.estimation.measurement import load
from deltabench.estimation.output_error import OutputError
from deltabench.estimation.virtual import MASSES, VirtualExperiment, table3_truth
from deltabench.estimation.workflow import estimate

PAPER = RobotDescription.paper()
TRUTH = table3_truth(PAPER)
TRUE = ParameterView(MASSES).get(TRUTH)
MOTION = FourierMotion.random(3, amplitude=0.15, harmonics=4)


def data(duration=8.0, seed=0, engine="fastpath", motion=MOTION, **kw):
    m, truth = VirtualExperiment(TRUTH, motion=motion, duration=duration, seed=seed, engine=engine, **kw).run()
    m.path = f"virtual_{engine}_{seed}.csv"
    return m


def check_recovery(est, true=TRUE):
    """Within the reported 2 sigma, and within 1 % where identifiability says 'well determined'."""
    std = np.array(est.std, float)
    err = est.values - true
    assert np.all(np.abs(err) <= 2 * std), (est.values, std)
    for k, n in enumerate(est.names):
        if est.analysis.verdict[n] == "well determined":
            assert abs(err[k]) <= 0.01 * true[k], n
    return err / std


def check_recovery_subset(est, names, true):
    k = [est.names.index(n) for n in names]
    std = np.array([est.std[i] for i in k], float)
    assert np.all(np.abs(est.values[k] - true) <= 2 * std)


def test_idim_fastpath_recovers_masses():
    est = IDIM(MASSES, description=PAPER).fit([data()])
    check_recovery(est)
    assert est.analysis.verdict["m_arm"] == "well determined"
    # residual at the noise floor of the low-passed torque: 0.05 N m white noise through a
    # 20 Hz filter at 1 kHz is 0.05 sqrt(2 x 20 / 1000) = 0.01 N m; the rest is encoder jitter
    assert est.fit.final < 0.05 < est.fit.initial


def test_zero_order_hold_shift_matters():
    """Without the half-sample shift the same fit is biased well outside its intervals:
    the reason the shift is in the method (and a test that can fail)."""
    m = data()
    z = (IDIM(MASSES, description=PAPER, timing="instant").fit([m]).values - TRUE)
    std = np.array(IDIM(MASSES, description=PAPER).fit([m]).std)
    assert np.max(np.abs(z) / std) > 2.0


def test_idim_calibrated_over_20_seeds():
    """95 % intervals contain the truth in at least 17 of 20 seeds (motion and noise drawn
    from the seed), for every mass."""
    hits = np.zeros(4, int)
    for seed in range(20):
        mot = FourierMotion.random(100 + seed, amplitude=0.15, harmonics=4)
        est = IDIM(MASSES, description=PAPER).fit([data(6.0, seed, motion=mot)])
        hits += np.abs(est.values - TRUE) <= 1.96 * np.array(est.std)
    assert np.all(hits >= 17), hits


def test_output_error_fastpath_recovers_masses():
    est = OutputError(MASSES, description=PAPER).fit([data(4.0)])
    check_recovery(est)
    assert est.converged and est.fit.angle_rms_final_rad < 2e-5  # ~ the 1.4e-5 rad quantisation
    assert len(est.history) >= 3  # the parameter path (Figs. 14-15) is recorded


def test_several_files_share_parameters():
    a, b = data(3.0, 1), data(3.0, 2, motion=FourierMotion.random(7, amplitude=0.15, harmonics=4))
    one = IDIM(MASSES, description=PAPER).fit([a])
    both = IDIM(MASSES, description=PAPER).fit([a, b])
    check_recovery(both)
    assert np.all(np.array(both.std) < np.array(one.std))


def test_model_mismatch_exudyn_data_fastpath_fit():
    """Data from Exudyn (its own formulation, generalized-alpha, 0.25 ms steps) fitted with
    the fast path: still recovered. Exudyn's known error under the sampled drive is first
    order in the step (docs/engines.md / test_exudyn); at 0.25 ms it moves the masses by less
    than 1 %, so the check is 1 % plus 2 sigma rather than 2 sigma alone."""
    m = data(2.0, engine="exudyn", engine_settings={"step": 2.5e-4})
    est = IDIM(MASSES, description=PAPER).fit([m])
    err = np.abs(est.values - TRUE)
    assert np.all(err <= 0.01 * TRUE + 2 * np.array(est.std)), (est.values, est.std)


def test_identifiability_flags_what_the_torques_cannot_see():
    """The arm turns about a fixed axis: with its mass, centre of mass and inertia all free
    only m c and the inertia about the axis show, so one direction is not identified and
    the three are flagged (no number is given for them), while what is identified is right."""
    names = ["m_arm", "c_arm_x", "I_arm_yy", "m_platform"]
    truth = PAPER.with_params(m_arm=3.19, m_platform=1.09)
    m, _ = VirtualExperiment(truth, motion=MOTION, duration=4.0, seed=0).run()
    est = IDIM(names, description=PAPER).fit([m])
    v = est.analysis.verdict
    assert v["m_arm"] == v["c_arm_x"] == v["I_arm_yy"] == "not identifiable"
    assert v["m_platform"] == "well determined"
    assert len(est.analysis.null_directions) == 1
    assert est.std[0] is None and abs(est.values[3] - 1.09) <= 2 * est.std[3]
    c0 = PAPER.bodies["arm"].com[0]
    assert est.values[0] * est.values[1] == pytest.approx(3.19 * c0, rel=1e-3)  # first moment


def test_identifiability_finds_the_rod_arm_platform_degeneracy():
    """With the arm's centre of mass and inertia free as well, the rods' mass is no longer
    separable: the upper rods ride at the elbow (a point mass on the arm) and the lower at
    the platform, so a second null direction appears and m_rod is flagged. (Physics the
    rank test found; the paper's four masses are identifiable only with centres of mass and
    inertias held at their CAD values.)"""
    names = ["m_arm", "c_arm_x", "I_arm_yy", "m_forearm", "m_rod", "m_platform"]
    est = IDIM(names, description=PAPER).fit([data(4.0)])
    assert len(est.analysis.null_directions) == 2
    assert est.analysis.verdict["m_rod"] == "not identifiable"


def test_excitation_optimisation_lowers_the_condition_number():
    res = excitation.optimise(MASSES, PAPER, seed=0, starts=1, maxiter=40)
    assert res.condition_number < 0.7 * res.initial_condition_number
    assert res.peak_torque <= excitation.TORQUE_LIMIT * 1.01


def test_cli_experiment_estimate_validate(tmp_path):
    from deltabench.app.main import main

    exp = tmp_path / "exp"
    assert main(["experiment", "--duration", "3", "--seed", "1", "--name", "fit", "--out", str(exp),
                 "--mass-properties", str(PAPER.source)]) == 0
    assert main(["experiment", "--duration", "3", "--seed", "2", "--name", "held", "--out", str(exp),
                 "--mass-properties", str(PAPER.source)]) == 0
    truth = json.loads((exp / "fit.truth.json").read_text())
    assert truth["seed"] == 1 and truth["masses"]["m_rod"] == pytest.approx(0.3)
    out = tmp_path / "est"
    assert main(["estimate", str(exp / "fit.csv"), "--mass-properties", str(PAPER.source), "--out", str(out)]) == 0
    rec = json.loads((out / "estimate.json").read_text())
    for key in ("data", "engine", "method", "parameters", "fit", "wall_time_s"):
        assert key in rec
    assert set(rec["parameters"]["m_arm"]) >= {"value", "std", "initial", "unit"}
    assert (out / "index.html").exists() and (out / "fig14_15_parameter_convergence.png").exists()
    assert rec["mode"] == "base_parameters" and rec["base_parameters"]["count"] == 13
    assert main(["validate", str(out / "estimate.json"), str(exp / "held.csv"), "--out", str(tmp_path / "val")]) == 0
    val = json.loads((tmp_path / "val" / "validation.json").read_text())
    f = val["files"][0]
    # held-out data: the estimated model predicts the angles and the low-passed torque far
    # better than the initial one (the raw torque is dominated by the drive's encoder jitter)
    assert f["rms_angle_residual_rad"] < 0.2 * f["rms_angle_residual_initial_rad"]
    assert f["rms_torque_residual_lowpass_Nm"] < 0.2 * f["rms_torque_residual_lowpass_initial_Nm"]


def test_bad_input_and_non_convergence(tmp_path):
    m = data(2.0)
    m.qref = None
    with pytest.raises(EstimationError, match="qref1..qref3"):
        OutputError(MASSES, description=PAPER).fit([m])
    with pytest.raises(KeyError, match="m_wheel"):
        IDIM(["m_wheel"], description=PAPER)
    # a fit stopped early says so and still returns what it reached (one evaluation: from the
    # IDIM start two can already meet the Gauss-Newton step test)
    est, failure = estimate([data(2.0)], method="output_error", params=MASSES, description=PAPER, max_nfev=1)
    assert failure is not None and "did not converge" in str(failure)
    rec = est.to_json()
    assert rec["converged"] is False and rec["parameters"]["m_arm"]["value"] != 3.0
    # a file that breaks the contract is refused naming file, line and column
    bad = tmp_path / "bad.csv"
    bad.write_text("t,q1,q2,q3,tau1,tau2,tau3\n" + "\n".join(f"{i * 1e-3},0,0,0,1,1,x" if i == 5 else
                                                             f"{i * 1e-3},0,0,0,1,1,1" for i in range(20)))
    with pytest.raises(ValueError, match=r"bad.csv: line 7, column 'tau3'"):
        load(bad)


def test_the_noise_floor_is_what_a_right_model_reaches_and_the_prior_is_far_above_it():
    """The floor a fit is judged against: a right model's low-passed residual sits at it
    (within a factor 2 either way), and the residual of the prior the fit starts from is more
    than the failure factor above it, so an estimate that never left its prior is no answer.
    (The floor of the white-noise reading of the torque above 100 Hz was 0.13 N m here, 4x the
    fit's residual, and passed the prior's 0.93 N m.)"""
    from deltabench.estimation.estimate import FAIL_FACTOR

    est = IDIM(description=PAPER).fit([data(4.0, seed=3)])
    fit = est.fit
    assert 0.5 * fit.noise_floor < fit.final < 2.0 * fit.noise_floor, fit
    assert fit.initial > FAIL_FACTOR * fit.noise_floor, fit
