"""pybullet engine against the fast path (exact), shortened scenarios.

Known error (docs/engines.md): semi-implicit Euler with an iterative constraint solver
(1 x 70 passes, erp 0.3, step 1 ms): a constraint drift growing linearly in time (platform
6.7e-6 m after the 3 s paper path, ~1.1e-6 m after 0.5 s), first order in the step for
torque-driven motion.
"""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("pybullet")

from deltabench.engines.fastpath import FastPath  # noqa: E402
from deltabench.engines.harness import compare  # noqa: E402
from deltabench.engines.model import checks  # noqa: E402
from deltabench.engines.model import scenario as S

HOLD = S.Scenario("hold", 0.01, S.Kinematic(S.Hold()))


@pytest.fixture(scope="module")
def pybullet_engine(paper_desc):
    from deltabench.engines.pybullet_engine import PybulletEngine

    return PybulletEngine(paper_desc)


def test_holding_torque_equals_virtual_work(pybullet_engine, paper_desc):
    tr = pybullet_engine.run(HOLD)
    # the iterative solver's residual at 70 passes per step leaves 1.7e-5 N m on 19.85 N m
    # (measured; 140 passes: 4.9e-6); every sample, the solver being warm-started at build
    assert np.abs(tr.tau - checks.virtual_work_torque(paper_desc)).max() < 5e-5


def test_paper_scenario_within_pybullet_error(pybullet_engine, fastpath):
    sc = S.paper_scenario(0.5)
    c = compare(fastpath.run(sc), pybullet_engine.run(sc))
    assert c["platform_position_m"]["max"] <= 1e-5  # issue #4 bound; measured 2.4e-6 (drift, see top)
    assert c["motor_torque_Nm"]["rms"] <= 0.05  # issue bound; measured 1.1e-3
    assert c["body_position_m"]["max"] <= 1e-5  # measured 2.4e-6
    assert c["motor_force_N"]["max"] <= 0.5  # issue bound; measured 0.043
    assert c["base_moment_Nm"]["max"] <= 0.1  # measured 0.019 (sensor moments + motor torques)


def test_newton_euler_reactions_match_the_joint_sensors(paper_desc, fastpath):
    """The reactions of torque runs come from the bodies' accelerations and the constraint
    forces (the joint sensors are wrong there); on a kinematic run, where the sensors are
    right, both must give the reference's motor forces and base wrench."""
    from deltabench.engines.pybullet_engine import PybulletEngine

    sc = S.paper_scenario(0.3)
    ref = fastpath.run(sc)
    eng = PybulletEngine(paper_desc, step=2.5e-4)
    sensors = compare(ref, eng.run(sc))
    eng.kinematic_reactions = "newton_euler"
    ne = compare(ref, eng.run(sc))
    for k in ("motor_force_N", "base_force_N", "base_moment_Nm"):
        assert ne[k]["max"] <= 0.05, (k, ne[k], sensors[k])  # measured 0.023 / 0.018 / 0.016
        assert abs(ne[k]["max"] - sensors[k]["max"]) <= 0.02


def test_pd_drive_within_pybullet_error(paper_desc, fastpath):
    """Under a held torque semi-implicit Euler is first order in the step (the free swing
    test): at 1 ms the platform is 2.1e-5 m off after 0.5 s, at 0.25 ms 5.3e-6 m (measured),
    so this check runs at 0.25 ms."""
    from deltabench.engines.pybullet_engine import PybulletEngine

    sc = S.paper_pd_scenario(0.5)
    c = compare(fastpath.run(sc), PybulletEngine(paper_desc, step=2.5e-4).run(sc))
    assert c["platform_position_m"]["max"] <= 1e-5  # measured 5.3e-6
    assert c["motor_torque_Nm"]["rms"] <= 0.05  # measured 0.012 (kp 4000 on the angle error)
    # reactions by Newton-Euler, first order like the state: 2.35 N at 1 ms, 0.60 N at 0.25 ms
    assert c["motor_force_N"]["max"] <= 1.0
    assert c["base_force_N"]["max"] <= 3.0  # measured 1.8 N (7.0 N at 1 ms)


def test_torque_run_reactions_converge_first_order(paper_desc):
    from deltabench.engines.pybullet_engine import PybulletEngine

    sc = S.free_swing(0.2)
    exact = FastPath(paper_desc, integrator="DOP853", rtol=1e-13, atol=1e-14).run(sc)
    e = [compare(exact, PybulletEngine(paper_desc, step=h).run(sc))["motor_force_N"]["rms"] for h in (1e-3, 5e-4)]
    assert 1.5 < e[0] / e[1] < 2.6, e  # the sensors were 177 N off here; now first order


def test_free_swing_first_order(paper_desc):
    from deltabench.engines.pybullet_engine import PybulletEngine

    sc = S.free_swing(0.2)
    exact = FastPath(paper_desc, integrator="DOP853", rtol=1e-13, atol=1e-14).run(sc)
    e = [compare(exact, PybulletEngine(paper_desc, step=h).run(sc))["platform_position_m"]["max"]
         for h in (2e-4, 1e-4)]
    assert 1.5 < e[0] / e[1] < 2.6, e  # semi-implicit Euler: first order


def test_cad_inertias_with_near_equal_moments():
    """CAD inertias carry ~1e-13 off-diagonal terms and the forearm's Ixx ~ Izz: pybullet's
    own diagonalisation then turned the centre-of-mass frame that constraint pivots refer to,
    and the holding torque started 3.2 N m off. Principal axes are now written explicitly."""
    from deltabench.engines.model.description import RobotDescription
    from deltabench.engines.pybullet_engine import PybulletEngine

    cad = RobotDescription.default()
    tr = PybulletEngine(cad).run(S.Scenario("hold", 0.005, S.Kinematic(S.Hold())))
    # the solver residual bound of the hold tests above (measured 1.6e-5 at every sample; the
    # 8.4e-3 of the first millisecond went with the saved-state warm start, docs/engines.md)
    assert np.abs(tr.tau - checks.virtual_work_torque(cad)).max() < 5e-5


def test_constraint_drift_past_the_bound_fails_naming_it(paper_desc):
    """Without Baumgarte correction (erp 0) and 5 solver passes the loops open by 2.6e-3 m in
    0.5 s (measured); the run must fail naming the engine, the time and the gap, and keep the
    trajectory up to there."""
    from deltabench.engines.model.engine import EngineError
    from deltabench.engines.pybullet_engine import PybulletEngine

    with pytest.raises(EngineError) as err:
        PybulletEngine(paper_desc, erp=0.0, inner_iterations=5).run(S.paper_scenario(0.5))
    e = err.value
    assert e.engine == PybulletEngine.name and "drift" in str(e) and e.residual > PybulletEngine.DRIFT_LIMIT
    assert 0 < e.t < 0.5 and e.partial is not None and e.partial.t[-1] < e.t


def test_without_rods_the_lower_balls_close_the_loops(paper_desc):
    """The D3S-800 without its connecting rods (its forearms are symmetric about their axes):
    chains of the arm and two forearms, the six lower balls the only closures. The paper path
    within the bounds of the robot with rods (at 1 ms: 2.3e-6 m, 0.031 N; with rods 2.5e-6,
    0.045), the forearm spins at rest (1.1e-5 rad/s; the rods turn them by 1e-3), and the
    Newton-Euler reactions of torque runs, with no rod constraint forces in their bookkeeping,
    as right as the joint sensors (at 0.25 ms: 2.4e-3 N against 0.019 N)."""
    from deltabench.engines.model.geometry import FIRST_FOREARM, FIRST_ROD
    from deltabench.engines.pybullet_engine import PybulletEngine

    desc = dataclasses.replace(paper_desc, geometry=dataclasses.replace(paper_desc.geometry, rods=False),
                               bodies={k: b for k, b in paper_desc.bodies.items() if k != "rod"})
    sc = S.paper_scenario(0.3, geometry=desc.geometry)
    ref = FastPath(desc).run(sc)
    eng = PybulletEngine(desc)
    assert len(eng.constraints) == 6 and all(ch.links == ("arm", "f0", "f1") for ch in eng.chains)
    tr = eng.run(sc)
    assert tr.diagnostics["point_constraints"] == 6
    c = compare(ref, tr)
    assert c["platform_position_m"]["max"] <= 1e-5 and c["motor_force_N"]["max"] <= 0.5
    assert c["motor_torque_Nm"]["rms"] <= 0.05
    fa = slice(FIRST_FOREARM, FIRST_ROD)
    spin = np.einsum("tbi,tbi->tb", tr.body_angular_velocity[:, fa], tr.body_rotation[:, fa, :, 1])
    assert np.abs(spin).max() < 1e-4
    assert np.isnan(tr.body_position[:, FIRST_ROD:FIRST_ROD + 6]).all()
    fine = PybulletEngine(desc, step=2.5e-4)
    fine.kinematic_reactions = "newton_euler"
    ne = compare(ref, fine.run(sc))
    for k in ("motor_force_N", "base_force_N", "base_moment_Nm"):
        assert ne[k]["max"] <= 0.05, (k, ne[k])  # measured 2.4e-3 / 2.5e-3 / 1.4e-3
