"""Exudyn engine against the fast path (exact) on shortened scenarios.

Tolerances come from Exudyn's known errors, measured (docs/engines.md): kinematically
driven, positions follow the constraints to the Newton tolerance, and torques/forces carry
the O(h^2) acceleration error of generalized-alpha (spectral radius 0.8, h = 1 ms: 7.8e-4 N m
RMS, 0.018 N max over 0.5 s of the paper scenario); torque-driven, positions carry O(h^2)
for smooth loads (free swing 3.2e-6 m at 1 ms) and O(h) at the jumps of a held drive torque
(4.4e-5 m, 0.17 N m RMS).
"""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("exudyn")

from deltabench.engines.fastpath import FastPath  # noqa: E402
from deltabench.engines.harness import compare  # noqa: E402
from deltabench.engines.model import checks, kinematics  # noqa: E402
from deltabench.engines.model import scenario as S

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def exudyn_engine(paper_desc):
    from deltabench.engines.exudyn_engine import ExudynEngine

    return ExudynEngine(paper_desc)


def test_holding_torque_equals_virtual_work(exudyn_engine, paper_desc):
    tr = exudyn_engine.run(S.Scenario("hold", 0.01, S.Kinematic(S.Hold())))
    # static: only the Newton tolerance (1e-10 relative) and the start-up of generalized-alpha
    assert np.abs(tr.tau - checks.virtual_work_torque(paper_desc)).max() < 5e-5


def test_torques_do_not_drift_on_exciting_motion(exudyn_engine, fastpath):
    """With no numerical damping (spectral radius 1) the torques drifted by 172 N m over
    this run; the default damping keeps them at the integrator's error."""
    sc = S.exciting_scenario(0.6)
    ref, tr = fastpath.run(sc), exudyn_engine.run(sc)
    assert np.abs(tr.tau[-100:] - ref.tau[-100:]).max() < 0.01  # measured 4e-4
    assert compare(ref, tr)["platform_position_m"]["max"] < 1e-8


def test_paper_scenario_matches_reference_within_exudyn_error(exudyn_engine, fastpath):
    sc = S.paper_scenario(0.5)
    c = compare(fastpath.run(sc), exudyn_engine.run(sc))
    assert c["platform_position_m"]["max"] <= 1e-8  # issue #4 bound; measured 4e-13
    assert c["motor_torque_Nm"]["rms"] <= 0.05  # issue bound; measured 7.8e-4 at h = 1 ms
    assert c["motor_force_N"]["max"] <= 0.1  # measured 0.018
    assert c["base_force_N"]["max"] <= 0.2 and c["base_moment_Nm"]["max"] <= 0.1


def test_kinematic_torque_error_falls_with_step(paper_desc, fastpath):
    from deltabench.engines.exudyn_engine import ExudynEngine

    sc = S.paper_scenario(0.3)
    ref = fastpath.run(sc)
    e = [compare(ref, ExudynEngine(paper_desc, step=h, spectral_radius=0.6).run(sc))["motor_torque_Nm"]["rms"]
         for h in (1e-3, 5e-4)]
    assert e[1] < e[0] / 2.5, e  # second order: measured ratio ~4


def test_free_swing_second_order(paper_desc, fastpath):
    from deltabench.engines.exudyn_engine import ExudynEngine

    sc = S.free_swing(0.3)
    ref = fastpath.run(sc)
    e = [compare(ref, ExudynEngine(paper_desc, step=h).run(sc))["platform_position_m"]["max"]
         for h in (1e-3, 5e-4)]
    assert e[0] < 1e-5 and 3.2 < e[0] / e[1] < 4.8, e


def test_pd_drive_first_order_at_torque_jumps(exudyn_engine, fastpath, paper_desc):
    sc = S.paper_pd_scenario(0.5)
    ref = fastpath.run(sc)
    tr = exudyn_engine.run(sc)
    c = compare(ref, tr)
    assert c["platform_position_m"]["max"] < 1e-4 and c["motor_torque_Nm"]["rms"] < 0.3
    eb = checks.energy_balance(tr, paper_desc)
    assert abs(eb["error_J"]) < 0.02  # the integrator's energy error, measured 0.0066 J


def test_parameter_change_without_rebuild(paper_desc, fastpath):
    from deltabench.engines.exudyn_engine import ExudynEngine

    new = paper_desc.with_params(m_arm=3.19, m_forearm=1.36, m_rod=0.3, m_platform=1.09, c_arm_x=0.2)
    eng = ExudynEngine(paper_desc)
    eng.set_description(new)
    sc = S.Scenario("hold", 0.005, S.Kinematic(S.Hold()))
    a, b = eng.run(sc), ExudynEngine(new).run(sc)
    assert np.abs(a.tau - b.tau).max() < 1e-9
    th = kinematics.home_angles()
    from deltabench.engines.fastpath import FastPath

    assert np.abs(a.tau[-1] - FastPath(new).inverse_dynamics(th, np.zeros(3), np.zeros(3))[0]).max() < 5e-5


def test_base_wrench_from_motor_reactions(exudyn_engine, fastpath):
    """The base moment sums the motor joints' moments incl. the components normal to the
    axis: it checks the per-axis signs of Exudyn's TorqueLocal (a wrong x sign gives 1.25 N m)."""
    sc = S.paper_scenario(0.5)
    c = compare(fastpath.run(sc), exudyn_engine.run(sc))
    assert c["base_moment_Nm"]["max"] < 0.05  # measured 0.018, the torque error's scale


def test_paper_joint_set_redundant_but_determinate_outputs_agree(paper_desc, exudyn_engine, reference):
    """Table 1's joint set: Exudyn's DOF analysis finds the 18 redundant constraints, it runs
    only with the dense full-pivot solver, and the determinate outputs match the
    non-redundant set (measured: torque 3.3e-5 N m, forces 8.8e-5 N). The base moment agrees
    to 0.16 N m only: the solve that ignores the singular Jacobian is documented as possibly
    erroneous (docs/engines.md), and this is where it shows."""
    from deltabench.engines.exudyn_engine import ExudynEngine

    paper = ExudynEngine(paper_desc, joint_set="paper")
    # three counts of one fact: Gruebler's (joint equations less the locked structure's 96
    # coordinates) that the build checks Exudyn's SVD against, and our own rank analysis of
    # the paper's 111 joint equations in the reference DAE
    assert paper.gruebler_redundant == paper.redundant_constraints == reference.n_redundant
    assert exudyn_engine.gruebler_redundant == exudyn_engine.redundant_constraints == 0
    sc = S.paper_scenario(0.5)
    c = compare(exudyn_engine.run(sc), paper.run(sc))
    assert c["platform_position_m"]["max"] < 1e-10
    assert c["motor_torque_Nm"]["max"] < 1e-3 and c["motor_force_N"]["max"] < 1e-3
    assert c["base_moment_Nm"]["max"] < 0.3
    with pytest.raises(ValueError, match="joint_set must be one of"):
        ExudynEngine(paper_desc, joint_set="other")


@pytest.mark.parametrize("sc, bound", [(S.paper_scenario(3.0), 0.02), (S.free_swing(0.3), 1e-3)])
def test_base_moment_as_the_arms_turn(paper_desc, sc, bound):
    """The determinate base moment while the arms turn far from home (0.76 rad over the 3 s
    paper path, 1.3 rad in the free swing). Read in the fixed joint frame, TorqueLocal put it
    1.41 / 0.42 N m off: the rotation constraints act along the turning arm's axes, and with
    the axis free their multipliers do not resolve the normal moments at all (torque runs now
    take the base wrench from the momentum balance). Measured 5.7e-3 / 4.2e-5 N m."""
    from deltabench.engines.exudyn_engine import ExudynEngine

    c = compare(FastPath(paper_desc).run(sc), ExudynEngine(paper_desc).run(sc))
    assert c["base_moment_Nm"]["max"] <= bound


def test_without_rods_the_forearm_spins_are_free_and_counted(paper_desc):
    """The D3S-800 without its connecting rods (its forearms are symmetric about their axes):
    10 bodies and the 12 balls, the same in both joint sets. With the motors locked Gruebler
    leaves the six forearm spins, which Exudyn's SVD finds as its degrees of freedom (9 with
    the motors free), none redundant; on the paper path the spins stay at rest (measured
    8e-9 rad/s, 1e-3 with rods, which turn the forearms) and the errors are those with rods
    (5.7e-3 N m, 0.017 N; with rods 6.3e-3, 0.019)."""
    from deltabench.engines.exudyn_engine import ExudynEngine
    from deltabench.engines.model.geometry import FIRST_FOREARM, FIRST_ROD

    desc = dataclasses.replace(paper_desc, geometry=dataclasses.replace(paper_desc.geometry, rods=False),
                               bodies={k: b for k, b in paper_desc.bodies.items() if k != "rod"})
    sc = S.paper_scenario(0.3, geometry=desc.geometry)
    ref = FastPath(desc).run(sc)
    for joint_set in ExudynEngine.JOINT_SETS:
        eng = ExudynEngine(desc, joint_set=joint_set)
        assert sum(b is not None for b in eng.bodies) == 10
        assert (eng.redundant_constraints, eng.gruebler_redundant, eng.dof_driven, eng.dof) == (0, 0, 6, 9)
        tr = eng.run(sc)
        assert (tr.diagnostics["redundant_constraints"], tr.diagnostics["dof"]) == (0, 9)
        c = compare(ref, tr)
        assert c["platform_position_m"]["max"] <= 1e-8 and c["motor_force_N"]["max"] <= 0.1
        assert c["motor_torque_Nm"]["rms"] <= 0.05
        fa = slice(FIRST_FOREARM, FIRST_ROD)
        spin = np.einsum("tbi,tbi->tb", tr.body_angular_velocity[:, fa], tr.body_rotation[:, fa, :, 1])
        assert np.abs(spin).max() < 1e-7
        assert np.isnan(tr.body_position[:, FIRST_ROD:FIRST_ROD + 6]).all()
