"""The exact 3-DOF reduction: statics, linearity, forward/inverse consistency, convergence."""

import numpy as np
import pytest

from deltabench.engines.fastpath import FastPath
from deltabench.engines.model import checks, kinematics
from deltabench.engines.model import scenario as S
from deltabench.engines.model.description import PAPER_TABLE3, DynamicParameters
from deltabench.engines.model.effects import Effect
from deltabench.engines.model.engine import EngineError

ZERO = np.zeros(3)


def test_holding_torque_equals_virtual_work(fastpath, paper_desc):
    th = kinematics.home_angles()
    tau = fastpath.inverse_dynamics(th, ZERO, ZERO)[0]
    vw = checks.virtual_work_torque(paper_desc)
    # virtual work by a 6th-order difference of the potential: its error is ~1e-11 N m
    assert np.abs(tau - vw).max() < 1e-9
    assert tau == pytest.approx([-19.851] * 3, abs=5e-4)  # the conventions' check value (3 decimals)
    t3 = paper_desc.with_masses({k[2:]: v[1] for k, v in PAPER_TABLE3.items()})
    assert FastPath(t3).inverse_dynamics(th, ZERO, ZERO)[0] == pytest.approx([-19.053] * 3, abs=5e-4)


def test_holding_torque_away_from_home(fastpath, paper_desc, rng):
    for _ in range(3):
        th = kinematics.home_angles() + rng.uniform(-0.4, 0.4, 3)
        tau = fastpath.inverse_dynamics(th, ZERO, ZERO)[0]
        assert np.abs(tau - checks.virtual_work_torque(paper_desc, th)).max() < 1e-9


def test_regressor_is_linear_and_mass_matrix_consistent(fastpath, rng):
    th = kinematics.home_angles() + rng.uniform(-0.3, 0.3, (5, 3))
    thd = rng.normal(0, 1, (5, 3))
    thdd = rng.normal(0, 5, (5, 3))
    Y = fastpath.regressor(th, thd, thdd, reactions=True)
    gf = fastpath.generalized_forces(th, thd, thdd)
    assert np.abs(Y @ DynamicParameters.of(fastpath.description).pi - gf).max() < 1e-11
    for n in range(5):
        M = fastpath.mass_matrix(th[n])
        assert np.allclose(M, M.T, atol=1e-13)
        assert np.linalg.eigvalsh(M).min() > 0
        # tau(thdd) - tau(0) = M thdd at the same (q, qd)
        d = fastpath.inverse_dynamics(th[n], thd[n], thdd[n]) - fastpath.inverse_dynamics(th[n], thd[n], ZERO)
        assert np.abs(d[0] - M @ thdd[n]).max() < 1e-11


def test_kinetic_energy_is_half_qd_M_qd(fastpath, paper_desc, rng):
    from deltabench.engines.model import mechanics

    th = kinematics.home_angles() + rng.uniform(-0.3, 0.3, 3)
    thd = rng.normal(0, 1, 3)
    bs = kinematics.body_states(th, thd)
    kin, _ = mechanics.energy(bs, paper_desc)
    assert kin[0] == pytest.approx(0.5 * thd @ fastpath.mass_matrix(th) @ thd, rel=1e-12)


def test_forward_then_inverse_dynamics_reproduces_torque(fastpath):
    tr = fastpath.run(S.paper_pd_scenario(0.5))
    tau = fastpath.inverse_dynamics(tr.q, tr.qd, tr.qdd)
    assert np.abs(tau - tr.tau).max() < 1e-9


def test_energy_balance_paper_scenario(fastpath, paper_desc):
    tr = fastpath.run(S.paper_scenario())
    eb = checks.energy_balance(tr, paper_desc)
    # Simpson on 1 kHz samples of a smooth power: error ~1e-9 J
    assert abs(eb["error_J"]) < 1e-6
    assert tr.platform[-1] == pytest.approx([0.17032, 0.17032, -1.01732], abs=5e-6)


def test_energy_balance_pd_drive_is_exact_under_zoh(fastpath, paper_desc):
    tr = fastpath.run(S.paper_pd_scenario(1.0))
    eb = checks.energy_balance(tr, paper_desc)
    assert abs(eb["error_J"]) < 1e-9  # work of a held torque is exact; RK4 error ~1e-14


def test_rk4_converges_fourth_order():
    """Free swing, 1 kHz output: halving the RK4 step divides the error by ~16."""
    sc = S.free_swing(0.3)
    exact = FastPath(integrator="DOP853", rtol=1e-13, atol=1e-14).run(sc).platform
    errs = [np.abs(FastPath(max_step=h).run(sc).platform - exact).max() for h in (1e-3, 5e-4, 2.5e-4)]
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 12) & (ratios < 20)), (errs, ratios)
    assert errs[0] < 1e-10  # the default step


def test_set_description_equals_rebuild(fastpath, paper_desc):
    new = paper_desc.with_params(m_arm=3.19, m_forearm=1.36, I_arm_yy=0.03)
    eng = FastPath(paper_desc)
    eng.set_description(new)
    sc = S.paper_pd_scenario(0.3)
    a, b = eng.run(sc), FastPath(new).run(sc)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.tau, b.tau)
    assert not np.allclose(a.tau, fastpath.run(sc).tau)


def test_viscous_friction_dissipates_what_it_should(paper_desc):
    d = paper_desc.with_effects(Effect("viscous_friction", {"b1": 2.0, "b2": 1.0, "b3": 0.5}))
    eng = FastPath(d)
    tr = eng.run(S.paper_scenario(1.0))
    b = np.array([2.0, 1.0, 0.5])
    from scipy.integrate import simpson

    dissipated = simpson(np.sum(b * tr.qd**2, axis=1), x=tr.t)
    eb = checks.energy_balance(tr, d)
    assert eb["error_J"] == pytest.approx(dissipated, rel=1e-6, abs=1e-9)
    assert dissipated > 1e-3


def test_bad_scenarios_fail_clearly(fastpath):
    from deltabench.engines.model.kinematics import KinematicsError

    with pytest.raises(KinematicsError, match=r"out of reach .*t = 6\.1"):
        fastpath.run(S.paper_scenario(8.0))
    with pytest.raises(ValueError, match="duration must be positive"):
        S.paper_scenario(-1.0)
    with pytest.raises(ValueError, match="non-finite value at sample 2"):
        fastpath.inverse_dynamics(np.array([[0, 0, 0], [0, 0, 0], [np.nan, 0, 0]]), np.zeros((3, 3)),
                                  np.zeros((3, 3)))


def test_engine_error_keeps_partial_result():
    """A free swing long enough to reach the platform singularity stops there, naming the
    engine and time, and hands back what it finished."""
    with pytest.raises(EngineError) as ei:
        FastPath().run(S.free_swing(1.5))
    err = ei.value
    assert err.engine == FastPath.name and "platform singularity" in str(err)
    assert err.partial is not None and err.partial.n > 100
    assert np.isfinite(err.partial.q).all()


def test_newton_euler_equals_regressor_times_parameters(fastpath, rng):
    """Two evaluations of the same dynamics: the regressor (linear in the parameters, used
    by identification; one explicit partial velocity per virtual coordinate) and direct
    Newton-Euler (used for simulation; all 12 generalised forces, motor torques and pivot
    forces, by the adjoint of the velocity map)."""
    th = kinematics.home_angles() + rng.uniform(-0.3, 0.3, (20, 3))
    thd, thdd = rng.normal(0, 1, (20, 3)), rng.normal(0, 5, (20, 3))
    dp = DynamicParameters.of(fastpath.description)
    pi = dp.pi * rng.uniform(0.5, 1.5, dp.pi.shape)  # any parameter vector
    fp = FastPath(fastpath.description)
    fp.set_parameters(DynamicParameters(pi, dp.gravity, dp.joint))
    Y = fp.regressor(th, thd, thdd, reactions=True)
    ne = fp.generalized_forces(th, thd, thdd, reactions=True)
    assert np.abs(Y @ pi - ne).max() < 1e-10


def test_warm_up_leaves_the_engine_as_it_was(fastpath):
    """The pipeline and the bench call warm_up before their timed runs: it must not change
    what the engine computes afterwards."""
    from deltabench.engines.model.engine import Warmable

    assert isinstance(fastpath, Warmable)
    th = kinematics.home_angles() + np.array([0.1, -0.05, 0.2])
    before = fastpath.generalized_forces(th, ZERO + 0.3, ZERO - 1.0)
    fastpath.warm_up()
    assert np.array_equal(fastpath.generalized_forces(th, ZERO + 0.3, ZERO - 1.0), before)
