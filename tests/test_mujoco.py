"""MuJoCo engine against the fast path (exact), shortened scenarios.

Known error (docs/engines.md): MuJoCo's loop closures are soft by design. At the default
settings (RK4 at 0.25 ms, equality time constant 4 steps at the stiffest impedance MuJoCo
allows, Newton to 1e-12) the loops give by ~3e-9 m under the load, the platform turns by
~5e-8 rad over the 3 s paper path, and the state error is second order in the step with the time constant tied to it.
"""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("mujoco")

from deltabench.engines.fastpath import FastPath  # noqa: E402
from deltabench.engines.harness import compare  # noqa: E402
from deltabench.engines.model import checks  # noqa: E402
from deltabench.engines.model import scenario as S  # noqa: E402

HOLD = S.Scenario("hold", 0.01, S.Kinematic(S.Hold()))


@pytest.fixture(scope="module")
def mujoco_engine(paper_desc):
    from deltabench.engines.mujoco_engine import MujocoEngine

    return MujocoEngine(paper_desc)


def test_holding_torque_equals_virtual_work(mujoco_engine, paper_desc):
    tr = mujoco_engine.run(HOLD)
    # settled at rest before the run (without it the regulariser left 3.4e-4 N m to the first
    # sample); measured 6.5e-10 N m at every sample
    assert np.abs(tr.tau - checks.virtual_work_torque(paper_desc)).max() < 1e-8


def test_paper_scenario_within_mujoco_error(mujoco_engine, fastpath):
    sc = S.paper_scenario(0.5)
    tr = mujoco_engine.run(sc)
    c = compare(fastpath.run(sc), tr)
    # MujocoEngine.known_error (its reason there), measured 3.2e-9 m, 2.7e-5 N m, 7.5e-5 N here
    # (8.7e-9 m over 3 s)
    assert all(c[k]["max"] <= v for k, v in mujoco_engine.known_error.items()), c
    assert c["body_position_m"]["max"] <= 1e-7
    assert c["base_moment_Nm"]["max"] <= 1e-3  # measured 3.4e-5
    # the softness, reported: the loops' gap and the platform's turn, which the exact model has not
    assert 0 < tr.diagnostics["closure_residual_max_m"] <= 1e-7  # measured 1.6e-9
    assert 0 < tr.diagnostics["platform_rotation_max_rad"] <= 1e-6  # measured 5.4e-8 rad (3 s)


def test_pd_drive_and_free_swing_within_mujoco_error(mujoco_engine, fastpath):
    """Held torques: the actuators hold each sample's torque through MuJoCo's own steps."""
    sc = S.paper_pd_scenario(0.5)
    c = compare(fastpath.run(sc), mujoco_engine.run(sc))
    assert c["platform_position_m"]["max"] <= 1e-7  # measured 4.2e-9
    assert c["motor_torque_Nm"]["max"] <= 1e-3  # measured 2.2e-5 (kp 4000 on the angle error)
    assert c["motor_force_N"]["max"] <= 3e-3  # measured 2.9e-4 (the first sample's)
    sc = S.free_swing(0.3)
    c = compare(fastpath.run(sc), mujoco_engine.run(sc))
    assert c["platform_position_m"]["max"] <= 1e-7  # measured 4.9e-9
    # the loops' time constant resolved by 4 RK4 steps: 1.5e-3 N of 330 N (2 steps: 2.9e-2)
    assert c["motor_force_N"]["max"] <= 5e-3


def test_state_error_falls_with_the_step(paper_desc):
    """Second order in the step (RK4, with the loops' time constant tied to it): on 0.3 s of
    the exciting motion the platform error falls ~4x per halving (measured 6.2e-7, 1.2e-7,
    2.8e-8 m at 1, 0.5, 0.25 ms)."""
    from deltabench.engines.mujoco_engine import MujocoEngine

    sc = S.exciting_scenario(0.3)
    exact = FastPath(paper_desc).run(sc)
    e = [compare(exact, MujocoEngine(paper_desc, step=h).run(sc))["platform_position_m"]["max"] for h in (1e-3, 5e-4)]
    assert 3.0 < e[0] / e[1] < 6.0, e


def test_any_start_with_velocity(paper_desc, fastpath):
    """A replay starts from a measured state, not from home at rest: every joint coordinate is
    set from the exact kinematics of the start (pybullet refuses such starts)."""
    from deltabench.engines.model import kinematics
    from deltabench.engines.mujoco_engine import MujocoEngine

    home = kinematics.home_angles(paper_desc.geometry)
    sc = S.Scenario("swing_from_motion", 0.2, S.ZeroTorque(), initial_angles=tuple(home + [0.05, -0.03, 0.02]),
                    initial_velocities=(0.4, -0.2, 0.1))
    c = compare(fastpath.run(sc), MujocoEngine(paper_desc).run(sc))
    assert c["platform_position_m"]["max"] <= 1e-7, c["platform_position_m"]
    assert c["motor_velocity_rad_s"]["max"] <= 1e-4, c["motor_velocity_rad_s"]


def test_the_model_is_the_mechanism(mujoco_engine):
    """The MJCF holds the tree (3 hinges, 6 balls, 6 rod hinges, a free platform) and the
    loop closures as connect equalities (6 lower balls, 12 rod points)."""
    import mujoco

    m = mujoco.MjModel.from_xml_string(mujoco_engine.model_text)
    kinds = np.bincount(m.jnt_type, minlength=4)  # free, ball, slide, hinge
    assert kinds.tolist() == [1, 6, 0, 9]
    assert m.neq == 18 and set(m.eq_type.tolist()) == {int(mujoco.mjtEq.mjEQ_CONNECT)}
    # 54 rows of rank 30: the paper's 18 redundant equations and one per rod of its two points
    assert (mujoco_engine.constraint_rows, mujoco_engine.redundant_constraints, mujoco_engine.dof) == (54, 24, 3)


def test_without_rods(paper_desc, fastpath):
    """The D3S-800 without its connecting rods (its paper forearm is symmetric about its axis):
    no rod bodies nor equalities, the six lower balls in 18 rows of full rank, 9 freedoms (the
    forearms' spins among them), within the errors of the robot with rods (measured 3.1e-9 m,
    2.4e-5 N m, 6.4e-5 N)."""
    import mujoco

    from deltabench.engines.mujoco_engine import MujocoEngine

    desc = dataclasses.replace(paper_desc, geometry=dataclasses.replace(paper_desc.geometry, rods=False),
                               bodies={k: b for k, b in paper_desc.bodies.items() if k != "rod"})
    eng = MujocoEngine(desc)
    assert np.bincount(eng.model.jnt_type, minlength=4).tolist() == [1, 6, 0, 3] and eng.model.neq == 6
    assert (eng.constraint_rows, eng.redundant_constraints, eng.dof) == (18, 0, 9)
    assert mujoco.mj_name2id(eng.model, mujoco.mjtObj.mjOBJ_BODY, "rod1_upper") < 0
    sc = S.paper_scenario(0.5, geometry=desc.geometry)
    tr = eng.run(sc)
    c = compare(FastPath(desc).run(sc), tr)
    assert all(c[k]["max"] <= v for k, v in eng.known_error.items()), c
    assert c["body_angular_velocity_rad_s"]["max"] <= 1e-5  # no spin starts; measured 8.7e-7
    assert np.isnan(tr.body_position[:, 9:15]).all() and np.isfinite(tr.body_position[:, :9]).all()
