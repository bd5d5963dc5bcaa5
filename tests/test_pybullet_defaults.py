"""Every pybullet default that departs from an ideal multibody model (docs/engines.md) is
switched off by the engine, one test each. A behavioural test puts pybullet's default back on
a fresh engine and shows that the run then departs from the reference while ours does not;
where our scenarios never reach a default limit (speed cap 100 rad/s, constraint force cap
500 N) the variant uses a limit they do reach, and the test checks pybullet holds ours.
"""

import numpy as np
import pytest

pb = pytest.importorskip("pybullet")

from deltabench.engines.fastpath import FastPath  # noqa: E402
from deltabench.engines.model import checks, kinematics  # noqa: E402
from deltabench.engines.model import scenario as S  # noqa: E402
from deltabench.engines.model.effects import Effect  # noqa: E402
from deltabench.engines.model.mechanics import body_inertias  # noqa: E402
from deltabench.engines.pybullet_engine import LINKS, PybulletEngine, principal  # noqa: E402

SWING = S.free_swing(0.3)
HOLD = S.Scenario("hold", 0.01, S.Kinematic(S.Hold()))


@pytest.fixture(scope="module")
def exact(paper_desc):
    return FastPath(paper_desc, integrator="DOP853", rtol=1e-13, atol=1e-14).run(SWING)


def _all_links(e):
    for uid in e.uids + [e.platform]:
        for link in range(-1, pb.getNumJoints(uid, physicsClientId=e.client)):
            yield uid, link


@pytest.fixture(scope="module")
def ours(paper_desc, exact):
    tr = PybulletEngine(paper_desc).run(SWING)
    err = np.abs(tr.platform - exact.platform).max()
    assert err < 2e-3  # semi-implicit Euler at 1 ms, first order (test_pybullet): measured 1.2e-3 m
    return tr, err


def _platform_error(e, exact):
    return np.abs(e.run(SWING).platform - exact.platform).max()


def test_gravity_is_set(paper_desc):
    e = PybulletEngine(paper_desc)
    assert pb.getPhysicsEngineParameters(physicsClientId=e.client)["gravityAccelerationZ"] == -9.81
    tau = e.run(HOLD).tau
    assert np.abs(tau - checks.virtual_work_torque(paper_desc)).max() < 5e-5  # solver residual, see test_pybullet
    pb.setGravity(0, 0, 0, physicsClientId=e.client)  # pybullet's default
    assert np.abs(e.run(HOLD).tau).max() < 0.5  # ~nothing left to hold (the settled impulses fade)


def test_link_damping_is_off(paper_desc, ours):
    """0.04 linear and angular damping on every link by default: energy leaks."""
    e = PybulletEngine(paper_desc)
    for uid, link in _all_links(e):
        pb.changeDynamics(uid, link, linearDamping=0.04, angularDamping=0.04, physicsClientId=e.client)
    drift = lambda tr: np.abs(tr.energy - tr.energy[0]).max()  # noqa: E731
    # ours loses 0.67 J of 53 J in 0.3 s (semi-implicit Euler, first order); damped 2.5 J
    assert drift(e.run(SWING)) > 3 * drift(ours[0])


def test_joint_velocity_motors_are_off(paper_desc, ours, exact):
    """Every revolute and spherical joint comes with a velocity motor holding zero relative
    speed; on the spherical joints even a 10 N m one stops the forearms swinging."""
    e = PybulletEngine(paper_desc)
    for uid in e.uids:
        for j in range(pb.getNumJoints(uid, physicsClientId=e.client)):
            if pb.getJointInfo(uid, j, physicsClientId=e.client)[2] == pb.JOINT_SPHERICAL:
                pb.setJointMotorControlMultiDof(uid, j, pb.POSITION_CONTROL, targetPosition=[0, 0, 0, 1],
                                                targetVelocity=[0, 0, 0], positionGain=0, velocityGain=1,
                                                force=[10, 10, 10], physicsClientId=e.client)
    assert _platform_error(e, exact) > 10 * ours[1]  # measured 0.46 m against 1.2e-3 m


def test_joint_speed_cap_is_raised(paper_desc, ours, exact):
    """pybullet caps joint speeds at 100 rad/s; the swing turns the arms at up to 2.9 rad/s, so
    a 1 rad/s cap stands in for a motion fast enough to reach the default."""
    e = PybulletEngine(paper_desc)
    assert np.abs(ours[0].qd).max() > 1.0
    for uid, link in _all_links(e):
        pb.changeDynamics(uid, link, maxJointVelocity=1.0, physicsClientId=e.client)
    assert _platform_error(e, exact) > 10 * ours[1]  # measured 0.36 m


def test_constraint_force_cap_is_raised(paper_desc):
    """Loop-closure constraints are capped at 500 N by default: ours are at 1e9 N; a cap the
    held robot reaches (1 N: the platform hangs on its six balls) lets it sag."""
    e = PybulletEngine(paper_desc)
    for cid in e.constraints:
        assert pb.getConstraintInfo(cid, physicsClientId=e.client)[10] >= 1e9
        pb.changeConstraint(cid, maxForce=1.0, physicsClientId=e.client)
    assert np.abs(e.run(HOLD).tau - checks.virtual_work_torque(paper_desc)).max() > 100 * 5e-5


def test_inertia_is_read_from_the_file(paper_desc):
    """Without URDF_USE_INERTIA_FROM_FILE pybullet computes inertia from collision shapes
    (there are none: it would be a default box); a tensor it finds invalid it zeroes."""
    # with rotors on the slender arms (a tensor pybullet once zeroed, mechanics.body_inertias)
    desc = paper_desc.with_effects(Effect("rotor_inertia", {"J1": 0.05, "J2": 0.04, "J3": 0.03}))
    e = PybulletEngine(desc)
    m, c, I = body_inertias(desc)
    for ch, uid, idx in zip(e.chains, e.uids, e.link_index):
        for name in LINKS:
            info = pb.getDynamicsInfo(uid, idx[name], physicsClientId=e.client)
            b = ch.body[name]
            assert info[0] == pytest.approx(m[b], rel=1e-12)
            assert np.allclose(info[2], principal(I[b])[0], rtol=1e-9, atol=0)
            assert min(info[2]) > 0


def test_pivots_meet_at_home(paper_desc):
    """Constraint pivots are relative to the link's centre-of-mass frame, not the URDF link
    frame: both pivots of every loop-closure constraint must coincide at home."""
    e = PybulletEngine(paper_desc)
    cl = e.client

    def world(uid, link, local):
        if link == -1:
            p, o = pb.getBasePositionAndOrientation(uid, physicsClientId=cl)
        else:
            st = pb.getLinkState(uid, link, computeForwardKinematics=1, physicsClientId=cl)
            p, o = st[0], st[1]
        return np.array(p) + np.array(pb.getMatrixFromQuaternion(o)).reshape(3, 3) @ np.array(local)

    pb.restoreState(e.home_state, physicsClientId=cl)
    for cid in e.constraints:
        info = pb.getConstraintInfo(cid, physicsClientId=cl)
        a = world(info[0], info[1], info[6])
        b = world(info[2], info[3], info[7])
        # measured 2.2e-7 m: the steady violation of the loaded constraints at 70 passes (the
        # URDF link frame instead of the COM frame would put them centimetres apart)
        assert np.linalg.norm(a - b) < 1e-6


def test_link_states_are_current(paper_desc):
    """getLinkState is one step stale unless computeForwardKinematics=1: the arm poses the
    engine reports must belong to the motor angles of the same sample (stale would be qd h,
    ~1e-4 rad, off)."""
    tr = PybulletEngine(paper_desc).run(S.paper_scenario(0.1))
    R = tr.body_rotation[:, :3]
    g = paper_desc.geometry
    angle = np.arctan2(-R[..., 2, 0], np.einsum("tij,ij->ti", R[..., :, 0], g.e))
    assert np.abs(angle - tr.q).max() < 1e-7  # measured 6e-9
    bs = kinematics.body_states(tr.q, geometry=g)
    assert np.abs(bs.position[:, :3] - tr.body_position[:, :3]).max() < 1e-7


def test_urdf_cache_does_not_leak_between_engines(paper_desc):
    """pybullet caches URDFs by file name for a connection's life; two engines with different
    masses in one process must each hold their own robot."""
    heavy = paper_desc.with_params(m_arm=3.19, m_platform=1.09)
    a, b = PybulletEngine(paper_desc), PybulletEngine(heavy)
    ta, tb = a.run(HOLD).tau, b.run(HOLD).tau
    assert np.abs(ta - checks.virtual_work_torque(paper_desc)).max() < 5e-5
    assert np.abs(tb - checks.virtual_work_torque(heavy)).max() < 5e-5
