"""Pinocchio engine against the fast path (exact), and its tree regressor projected through the
loop closures against the fast path's kernels.

Known error (docs/engines.md): rigid constraints (constraintDynamics, proximal), RK4 in the
tangent space at 1 ms with a 0.1 s Baumgarte correction: the loops stay closed to ~1e-11 m
(1e-9 m on 3 s of the exciting motion); the torque-driven state error is RK4's; the
kinematic drive tracks the reference to ~3e-9 rad.
"""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from deltabench.engines.fastpath import FastPath  # noqa: E402
from deltabench.engines.harness import compare  # noqa: E402
from deltabench.engines.model import base_parameters as bp  # noqa: E402
from deltabench.engines.model import checks  # noqa: E402
from deltabench.engines.model import parameters as registry  # noqa: E402
from deltabench.engines.model import scenario as S  # noqa: E402
from deltabench.engines.model.description import RobotDescription  # noqa: E402

HOLD = S.Scenario("hold", 0.01, S.Kinematic(S.Hold()))


@pytest.fixture(scope="module")
def pinocchio_engine(paper_desc):
    from deltabench.engines.pinocchio_engine import PinocchioEngine

    return PinocchioEngine(paper_desc)


@pytest.fixture(scope="module")
def exact(paper_desc):
    return FastPath(paper_desc, integrator="DOP853", rtol=1e-13, atol=1e-14)


def test_holding_torque_equals_virtual_work(pinocchio_engine, paper_desc):
    tr = pinocchio_engine.run(HOLD)
    assert np.abs(tr.tau - checks.virtual_work_torque(paper_desc)).max() < 1e-9  # measured 1.4e-11


def test_paper_scenario_within_pinocchio_error(pinocchio_engine, fastpath):
    sc = S.paper_scenario(0.5)
    tr = pinocchio_engine.run(sc)
    c = compare(fastpath.run(sc), tr)
    assert c["platform_position_m"]["max"] <= 1e-8  # measured 6.0e-10 (the drive's tracking)
    assert c["motor_torque_Nm"]["max"] <= 1e-5  # measured 1.3e-7
    assert c["motor_force_N"]["max"] <= 1e-5  # measured 4.4e-7
    assert c["base_moment_Nm"]["max"] <= 1e-5  # measured 1.7e-7
    # the reactions come from rnea with the constraint forces: the passive joints then carry
    # no torque, to round-off (a wrong sign or frame left 22 N m)
    assert tr.diagnostics["passive_torque_max_Nm"] <= 1e-10
    assert tr.diagnostics["closure_residual_max_m"] <= 1e-9  # measured 4.4e-12


def test_torque_drives_are_rk4(pinocchio_engine, paper_desc, exact):
    """Held torques: RK4 between samples. The PD drive at 1 ms within 1e-13 m of the exact run
    (measured 4e-14 over 3 s); the free swing's error falls as h^4 (0.2 s: 2.0e-10, 1.2e-11,
    7.7e-13 m at 2, 1, 0.5 ms)."""
    from deltabench.engines.pinocchio_engine import PinocchioEngine

    sc = S.paper_pd_scenario(0.3)
    c = compare(exact.run(sc), pinocchio_engine.run(sc))
    assert c["platform_position_m"]["max"] <= 1e-10
    assert c["motor_force_N"]["max"] <= 1e-6  # measured 7e-10
    sc = S.free_swing(0.2, rate_hz=500)
    ref = exact.run(sc)
    e = [compare(ref, PinocchioEngine(paper_desc, step=h).run(sc))["platform_position_m"]["max"] for h in (2e-3, 1e-3)]
    assert 12.0 < e[0] / e[1] < 20.0, e  # fourth order: 16.0


def test_inverse_dynamics_equals_the_fast_paths(paper_desc):
    """With the joint effects a fit may carry (rotor inertia, viscous and Coulomb friction):
    the rotor is in the arm body, so only friction is added (it was once counted twice, and
    the torques were J qdd off: 1.1 N m here)."""
    from deltabench.engines.model.effects import Effect
    from deltabench.engines.pinocchio_engine import PinocchioEngine

    desc = paper_desc.with_effects(Effect("rotor_inertia", {"J1": 0.05, "J2": 0.04, "J3": 0.03}),
                                   Effect("viscous_friction", {"b1": 2.0, "b2": 1.5, "b3": 1.0}),
                                   Effect("coulomb_friction", {"fc1": 1.0, "fc2": 0.8, "fc3": 1.2}))
    motion = S.FourierMotion.random(3, amplitude=0.15, harmonics=4)
    q, qd, qdd = motion.evaluate(np.linspace(0.0, 2.0, 40))
    a, b = PinocchioEngine(desc).inverse_dynamics(q, qd, qdd), FastPath(desc).inverse_dynamics(q, qd, qdd)
    assert np.abs(a - b).max() < 1e-9


def test_tree_regressor_confirms_the_fast_paths_and_its_base_parameters():
    """computeJointTorqueRegressor of the tree, projected onto the motors through the loop
    closures and mapped to the 40 standard parameters (the CAD description: off-axis centres of
    mass and products of inertia): the fast path's regressor to round-off (measured 4e-11 on a
    scale of 46), and the same 13 base parameters, representatives and combinations (1e-12)."""
    from deltabench.engines.fastpath import FastPath
    from deltabench.engines.pinocchio_engine import PinocchioEngine

    desc = RobotDescription.default()
    eng, fp = PinocchioEngine(desc), FastPath(desc)
    n = 150
    q, qd, qdd = bp.workspace_samples(desc.geometry, n, 0)
    Y = eng.tree_regressor(q, qd, qdd)
    assert np.abs(Y - fp.regressor(q, qd, qdd)).max() <= 1e-9 * np.abs(Y).max()
    mine, theirs = bp.from_design(registry.standard_names(), Y, n, 0), bp.compute(samples=n)
    assert mine.count == theirs.count == 13 and mine.independent == theirs.independent
    assert np.abs(mine.K - theirs.K).max() <= 1e-9


def test_without_rods(paper_desc):
    """The D3S-800 without its connecting rods (its paper forearm is symmetric about its axis):
    no rod joints, 6 lower-ball constraints in 18 rows of full rank, 9 freedoms; the paper path
    within the errors of the robot with rods (measured 6.0e-10 m, 1.1e-7 N m, 4.1e-7 N), and the
    tree regressor, mapped as the fast path's (regressor.parameter_map), its 5 base parameters."""
    from deltabench.engines.pinocchio_engine import PinocchioEngine

    desc = dataclasses.replace(paper_desc, geometry=dataclasses.replace(paper_desc.geometry, rods=False),
                               bodies={k: b for k, b in paper_desc.bodies.items() if k != "rod"})
    eng, fp = PinocchioEngine(desc), FastPath(desc)
    assert (eng.model.nv, len(eng.constraints)) == (27, 6)
    assert (eng.constraint_rows, eng.redundant_constraints, eng.dof) == (18, 0, 9)
    sc = S.paper_scenario(0.5, geometry=desc.geometry)
    tr = eng.run(sc)
    c = compare(fp.run(sc), tr)
    assert c["platform_position_m"]["max"] <= 1e-8
    assert c["motor_torque_Nm"]["max"] <= 1e-5
    assert c["motor_force_N"]["max"] <= 1e-5
    assert c["body_angular_velocity_rad_s"]["max"] <= 1e-5  # no spin starts; measured 8.7e-7
    assert tr.diagnostics["passive_torque_max_Nm"] <= 1e-10
    assert np.isnan(tr.body_position[:, 9:15]).all()
    n = 150
    q, qd, qdd = bp.workspace_samples(desc.geometry, n, 0)
    Y = eng.tree_regressor(q, qd, qdd)
    assert np.abs(Y - fp.regressor(q, qd, qdd)).max() <= 1e-9 * np.abs(Y).max()  # measured 7.6e-12 of 89
    mine, theirs = bp.from_design(registry.standard_names(), Y, n, 0), bp.compute(geometry=desc.geometry, samples=n)
    assert mine.count == theirs.count == 5 and mine.independent == theirs.independent
    assert np.abs(mine.K - theirs.K).max() <= 1e-9
