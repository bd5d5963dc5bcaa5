"""The paper's redundant-coordinate Lagrange DAE, checked against physics and the fast path.

The fast path is an independent formulation (3 motor angles, closed-form kinematics,
Newton-Euler on partial velocities); the reference integrates 112 body coordinates with
Lagrange multipliers. Where both are converged, they must agree to round-off.
"""

import numpy as np
import pytest
from oracle.reference_python import ReferencePython

from deltabench.engines.fastpath import FastPath
from deltabench.engines.harness import compare
from deltabench.engines.model import checks, kinematics
from deltabench.engines.model import scenario as S
from deltabench.engines.model.engine import EngineError
from deltabench.engines.reference import NQ, ReferenceDAE


@pytest.fixture(scope="module")
def paper_run(reference, fastpath):
    sc = S.paper_scenario(0.5)
    return reference.run(sc), fastpath.run(sc)


@pytest.fixture(scope="module")
def swing_run(reference, fastpath):
    sc = S.free_swing(0.3)
    return reference.run(sc), fastpath.run(sc)


def test_redundancy_of_table1_joint_set(reference):
    """111 joint equations + 16 normalisations on 112 coordinates leave 3 DOF: 18 redundant
    rows (the paper's Table 1, as Exudyn's DOF analysis also reports); the redundancy is
    structural, the same away from home, and only rod-revolute rows are dropped."""
    assert reference.n_redundant == 18 and reference.dof == 3
    assert all(r.startswith("rod") for r in reference.dropped_rows)
    J = reference.constraint_jacobian(kinematics.home_angles() + [0.2, -0.1, 0.3])
    sv = np.linalg.svd(J, compute_uv=False)
    assert J.shape == (127, NQ)
    assert np.sum(sv > 1e-10 * sv[0]) == 109


def test_holding_torque_equals_virtual_work(reference, paper_desc):
    tr = reference.run(S.Scenario("hold", 0.002, S.Kinematic(S.Hold())))
    assert np.abs(tr.tau[0] - checks.virtual_work_torque(paper_desc)).max() < 1e-9


def test_paper_scenario_constraints_energy_and_agreement(paper_run, paper_desc):
    ref, fp = paper_run
    assert ref.diagnostics["constraint_residual_max"] < 1e-10
    assert ref.diagnostics["velocity_residual_max"] < 1e-10
    eb = checks.energy_balance(ref, paper_desc)
    assert abs(eb["error_J"]) < 1e-6
    c = compare(ref, fp)
    # both formulations are exact up to the integrator (rtol 1e-10 between 1 ms samples,
    # then projection) and round-off
    assert c["motor_torque_Nm"]["max"] < 1e-8
    assert c["motor_force_N"]["max"] < 1e-8
    assert c["base_force_N"]["max"] < 1e-8 and c["base_moment_Nm"]["max"] < 1e-8
    assert c["body_position_m"]["max"] < 1e-10
    assert c["body_angular_velocity_rad_s"]["max"] < 1e-8


def test_momentum_balance(swing_run, paper_desc):
    """Base reaction from the multipliers = d/dt(linear momentum) - m g, the momentum from
    the body velocities and differentiated by a 4th-order difference at 1 ms (truncation
    ~h^4 p^(5)/30). That needs a smooth motion whose derivatives stay moderate: the first
    0.15 s of the free swing (1.6e-7 N measured; past 0.2 s the chains near the stretched
    configuration and p^(5) grows, 8e-6 N at 0.25 s; the paper path's ramp end has a jump in
    its 4th derivative, where a stencil across t = 0.1 s errs by 8e-4 N)."""
    ref, _ = swing_run
    mb = checks.momentum_balance(ref.slice(slice(0, 151)), paper_desc)
    assert mb["max_error_N"] < 1e-6, mb["max_error_N"]
    # not vacuous: the base force drops from m g = 206 N as the robot starts to fall
    assert np.ptp(mb["expected"][:, 2]) > 20


def test_free_swing_conserves_energy(swing_run, paper_desc):
    ref, fp = swing_run
    eb = checks.energy_balance(ref, paper_desc)
    assert eb["max_kinetic_J"] > 10  # the robot really falls
    assert eb["energy_drift_J"] / eb["max_kinetic_J"] < 1e-7
    assert compare(ref, fp)["platform_position_m"]["max"] < 1e-9


def test_pd_drive_forward_dynamics_agrees_over_one_second(reference, fastpath):
    sc = S.paper_pd_scenario(1.0)
    ref, fp = reference.run(sc), fastpath.run(sc)
    c = compare(ref, fp)
    assert c["platform_position_m"]["max"] < 1e-9
    assert c["motor_torque_Nm"]["max"] < 1e-6  # a PD gain of 4000 N m/rad amplifies 1e-10 rad


def test_multiplier_choice_changes_only_indeterminate_components():
    sc = S.free_swing(0.3, rate_hz=20)
    a = ReferenceDAE().run(sc)  # independent rows
    b = ReferencePython(multipliers="minimum_norm").run(sc)
    for key in ("motor_torque_Nm", "motor_force_N", "base_force_N", "base_moment_Nm", "body_position_m"):
        assert compare(a, b)[key]["max"] < 1e-9, key
    # the moments of the motor revolutes normal to the motor axis are not determined:
    # the two valid multiplier sets disagree by ~25 N m once the robot moves (0.06 N m
    # after 0.05 s, 24.6 N m after 0.3 s of free swing)
    assert np.abs(a.motor_moment_normal - b.motor_moment_normal).max() > 1.0


@pytest.mark.parametrize("method", ["DOP853", "RK45"])
def test_error_falls_with_tolerance(method):
    """Against the fast path integrated at rtol 1e-13, with 100 ms between projections (at
    1 kHz output the segments are too short for the tolerance to matter). Measured, DOP853:
    3.0e-7, 1.0e-8, 2.8e-11, 7.0e-13 m for rtol 1e-4 ... 1e-10. The engine integrates by DOP853;
    the Python oracle by any solve_ivp method."""
    sc = S.free_swing(0.3, rate_hz=10)
    exact = FastPath(integrator="DOP853", rtol=1e-13, atol=1e-14).run(sc)

    def engine(**tol):
        return ReferenceDAE(**tol) if method == "DOP853" else ReferencePython(method=method, **tol)

    errs = [compare(exact, engine(rtol=r, atol=r * 1e-2).run(sc))
            ["platform_position_m"]["max"] for r in (1e-4, 1e-6, 1e-8, 1e-10)]
    assert all(a > 5 * b for a, b in zip(errs, errs[1:])), errs
    assert errs[-1] < 1e-10


def test_set_description_equals_rebuild(paper_desc):
    new = paper_desc.with_params(m_platform=1.09, c_arm_x=0.2, I_forearm_xx=0.12)
    sc = S.paper_scenario(0.02, rate_hz=200)
    eng = ReferenceDAE(paper_desc)
    eng.set_description(new)
    a, b = eng.run(sc), ReferenceDAE(new).run(sc)
    assert np.abs(a.tau - b.tau).max() < 1e-12
    assert np.abs(a.tau - FastPath(new).run(sc).tau).max() < 1e-8


def test_stalled_integrator_raises_with_partial_result():
    eng = ReferenceDAE(max_nfev_per_segment=10)
    with pytest.raises(EngineError, match=r"engine reference failed at t = .*integrator stalled") as ei:
        eng.run(S.free_swing(0.05, rate_hz=100))
    assert ei.value.partial is not None and ei.value.partial.n >= 1


def test_out_of_workspace_scenario_refused_before_work(reference):
    from deltabench.engines.model.kinematics import KinematicsError

    with pytest.raises(KinematicsError, match=r"out of reach .*t = 6\.1"):
        reference.run(S.paper_scenario(8.0))


@pytest.mark.parametrize("make", [lambda: S.paper_scenario(0.06), lambda: S.paper_pd_scenario(0.06),
                                  lambda: S.free_swing(0.06)], ids=["paper", "paper_pd", "free_swing"])
def test_compiled_step_loop_agrees_with_the_python_one(make, paper_desc):
    """The compiled engine against the Python oracle (solve_ivp with a Python right-hand
    side, tests/oracle/reference_python.py): the same equations and steps, so only rounding may differ (the
    augmented solves by refinement stop at 1e-13 of the solution: measured 1e-12 N m)."""
    sc = make()
    a = ReferenceDAE(paper_desc).run(sc)
    b = ReferencePython(paper_desc).run(sc)
    assert a.diagnostics["method"].endswith("(compiled step loop)") and "compiled" not in b.diagnostics["method"]
    for name in ("q", "qd", "tau", "platform", "motor_force", "base_wrench"):
        assert np.abs(getattr(a, name) - getattr(b, name)).max() < 1e-10, name
    # the same steps, but for a prescribed motion the initial-step probe reads the Hermite
    # table (1e-12 off the motion), which can tip a first step into a rejection: +16 % of
    # evaluations over these 60 ms, +4 % over 0.3 s (measured)
    assert abs(a.diagnostics["nfev"] - b.diagnostics["nfev"]) <= 0.2 * b.diagnostics["nfev"]
