"""pybullet engine against the fast path (exact), shortened scenarios.

Known error (docs/engines.md): semi-implicit Euler with an iterative constraint solver
(200 iterations, residual 1e-12, step 0.1 ms): loop closure ~1e-8 m, a platform error of
~6e-6 m over 0.5 s of the paper path, first order in the step for torque-driven motion.
"""

import numpy as np
import pytest

pytest.importorskip("pybullet")

from deltabench.benchmarks.harness import compare  # noqa: E402
from deltabench.engines.fastpath import FastPath  # noqa: E402
from deltabench.engines.model import checks, scenario as S  # noqa: E402

HOLD = S.Scenario("hold", 0.01, S.Kinematic(S.Hold()))


@pytest.fixture(scope="module")
def pybullet_engine(paper_desc):
    from deltabench.engines.pybullet_engine import PybulletEngine

    return PybulletEngine(paper_desc)


def test_holding_torque_equals_virtual_work(pybullet_engine, paper_desc):
    tr = pybullet_engine.run(HOLD)
    # after the solver's start-up (first ms) the held torque is the static one
    assert np.abs(tr.tau[-1] - checks.virtual_work_torque(paper_desc)).max() < 1e-5


def test_paper_scenario_within_pybullet_error(pybullet_engine, fastpath):
    sc = S.paper_scenario(0.5)
    c = compare(fastpath.run(sc), pybullet_engine.run(sc))
    assert c["platform_position_m"]["max"] <= 1e-5  # issue #4 bound; measured 5.8e-6
    assert c["motor_torque_Nm"]["rms"] <= 0.05  # measured 9e-4
    assert c["body_position_m"]["max"] <= 2e-5  # measured 9.7e-6
    assert c["motor_force_N"]["max"] <= 0.5  # issue bound; measured 0.051
    assert c["base_moment_Nm"]["max"] <= 0.1  # measured 0.022 (sensor moments + motor torques)


def test_pd_drive_within_pybullet_error(pybullet_engine, fastpath):
    sc = S.paper_pd_scenario(0.5)
    c = compare(fastpath.run(sc), pybullet_engine.run(sc))
    assert c["platform_position_m"]["max"] <= 1e-5  # measured 2.3e-6
    assert c["motor_torque_Nm"]["rms"] <= 0.05  # measured 0.014 (kp 4000 on a 6e-6 rad error)


def test_free_swing_first_order(paper_desc):
    from deltabench.engines.pybullet_engine import PybulletEngine

    sc = S.free_swing(0.2)
    exact = FastPath(paper_desc, integrator="DOP853", rtol=1e-13, atol=1e-14).run(sc)
    e = [compare(exact, PybulletEngine(paper_desc, step=h).run(sc))["platform_position_m"]["max"]
         for h in (2e-4, 1e-4)]
    assert 1.5 < e[0] / e[1] < 2.6, e  # semi-implicit Euler: first order


def test_parameter_change_equals_rebuild(paper_desc):
    from deltabench.engines.pybullet_engine import PybulletEngine

    new = paper_desc.with_params(m_arm=3.19, m_platform=1.09)
    eng = PybulletEngine(paper_desc)
    eng.set_description(new)
    a, b = eng.run(HOLD), PybulletEngine(new).run(HOLD)
    assert np.abs(a.tau - b.tau).max() < 1e-9
    assert np.abs(a.tau[-1] - checks.virtual_work_torque(new)).max() < 1e-5


def test_cad_inertias_with_near_equal_moments():
    """CAD inertias carry ~1e-13 off-diagonal terms and the forearm's Ixx ~ Izz: pybullet's
    own diagonalisation then turned the centre-of-mass frame that constraint pivots refer to,
    and the holding torque started 3.2 N m off. Principal axes are now written explicitly."""
    from deltabench.engines.model.description import RobotDescription
    from deltabench.engines.pybullet_engine import PybulletEngine

    cad = RobotDescription.default()
    tr = PybulletEngine(cad).run(S.Scenario("hold", 0.005, S.Kinematic(S.Hold())))
    assert np.abs(tr.tau - checks.virtual_work_torque(cad)).max() < 2e-2  # measured 8.4e-3 (first ms)
