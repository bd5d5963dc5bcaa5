import numpy as np
import pytest

from deltabench.engines.model import kinematics
from deltabench.engines.model.geometry import D3S800
from deltabench.engines.model.kinematics import KinematicsError


def workspace_points(rng, n=5000):
    """Uniform in the cylinder r <= 0.3 m, -1.15 <= z <= -0.75 m around the home position."""
    r = 0.3 * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(-1.15, -0.75, n)], axis=1)


def test_home_angle_matches_spec():
    th = kinematics.home_angles()
    assert np.allclose(np.rad2deg(th), -1.528476, atol=5e-7)


def test_ik_fk_roundtrip_over_workspace(rng):
    P = workspace_points(rng)
    th = kinematics.inverse(P)
    assert np.abs(kinematics.forward(th) - P).max() < 1e-12
    # and the other way round, from motor angles
    th2 = kinematics.home_angles() + rng.uniform(-0.5, 0.5, (2000, 3))
    P2 = kinematics.forward(th2)
    assert np.abs(kinematics.inverse(P2) - th2).max() < 1e-11


def test_jacobian_matches_finite_difference(rng):
    th = kinematics.home_angles() + rng.uniform(-0.3, 0.3, 3)
    J = kinematics.jacobian(th)
    h = 1e-6
    Jfd = np.stack([(kinematics.forward(th + h * e) - kinematics.forward(th - h * e)) / (2 * h)
                    for e in np.eye(3)], axis=1)
    assert np.abs(J - Jfd).max() < 1e-8


def test_body_kinematics_closure_and_frames(rng):
    """Every joint of Table 1 holds: balls coincide, rods span the two forearms, frames are
    rotations, and body velocities are the time derivatives of the poses."""
    g = D3S800
    t = np.linspace(0, 1, 401)
    th = kinematics.home_angles() + 0.3 * np.sin(np.outer(t, [2.0, 3.0, 1.5]) + [0, 1, 2])
    thd = 0.3 * np.cos(np.outer(t, [2.0, 3.0, 1.5]) + [0, 1, 2]) * [2.0, 3.0, 1.5]
    thdd = -0.3 * np.sin(np.outer(t, [2.0, 3.0, 1.5]) + [0, 1, 2]) * np.array([2.0, 3.0, 1.5]) ** 2
    bs = kinematics.body_states(th, thd, thdd)
    R = bs.rotation
    assert np.abs(np.einsum("tbki,tbkj->tbij", R, R) - np.eye(3)).max() < 1e-14
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-14)
    for i in range(3):
        arm, fa, fb, ru, rl = i, 3 + 2 * i, 4 + 2 * i, 9 + 2 * i, 10 + 2 * i
        for f, sg in ((fa, -1), (fb, 1)):
            top = bs.position[:, f] - 0.5 * g.L_forearm * R[:, f, :, 1]
            bottom = bs.position[:, f] + 0.5 * g.L_forearm * R[:, f, :, 1]
            elbow = bs.position[:, arm] + g.L_arm * R[:, arm, :, 0] + sg * 0.5 * g.w * g.u[i]
            assert np.abs(top - elbow).max() < 1e-14
            lower = bs.position[:, 15] + g.r * g.e[i] + sg * 0.5 * g.w * g.u[i]
            assert np.abs(bottom - lower).max() < 1e-14
            # rod ends on the forearm axis at s from the balls, rod axes = forearm z
            for rod, d in ((ru, g.s), (rl, g.L_forearm - g.s)):
                end = bs.position[:, rod] + sg * 0.5 * g.w * R[:, rod, :, 0]
                assert np.abs(end - (top + d * R[:, f, :, 1])).max() < 1e-14
                assert np.abs(R[:, rod, :, 2] - R[:, f, :, 2]).max() < 1e-14
    dt = t[1] - t[0]
    vfd = (bs.position[2:] - bs.position[:-2]) / (2 * dt)
    assert np.abs(vfd - bs.velocity[1:-1]).max() < 1e-4  # O(dt^2) with dt = 2.5 ms
    afd = (bs.velocity[2:] - bs.velocity[:-2]) / (2 * dt)
    assert np.abs(afd - bs.acceleration[1:-1]).max() < 1e-3


def test_out_of_reach_target_names_sample_time_and_point():
    P = np.array([[0, 0, -0.85], [0, 0, -0.85], [0.0, 0.0, -1.5]])
    with pytest.raises(KinematicsError, match=r"out of reach .* sample 2 \(t = 0.02 s\).*-1\.5"):
        kinematics.inverse(P, t=np.array([0, 0.01, 0.02]))


def test_singular_and_bad_input_refused():
    with pytest.raises(ValueError, match="non-finite value at sample 1"):
        kinematics.inverse([[0, 0, -0.85], [np.nan, 0, -0.85]])
    with pytest.raises(ValueError, match=r"expected shape \(3,\) or \(T, 3\)"):
        kinematics.forward(np.zeros((4, 2)))
    # all three chains nearly stretched (reach ends at z = -1.32851 m): transmission -> 0,
    # which the Jacobian's condition number alone would miss (it stays ~30 there)
    th = kinematics.inverse([0, 0, -1.3284])
    with pytest.raises(KinematicsError, match=r"near-singular configuration at sample 0.*transmission"):
        kinematics.check_workspace(th)
    tr, pl = kinematics.singularity_measures(kinematics.home_angles())
    assert tr.min() > 0.8 and pl[0] > 0.4  # home is far from both kinds


def test_singularity_measures_are_their_definitions(rng):
    """The compiled measures against their definitions written out from the D3S-800 geometry:
    transmission |d_i . db_i/dtheta_i| / (L_f L_a), platform |det(D / L_f)| with the forearm
    vectors d_i = P + r e_i - b_i and P from the forward kinematics."""
    g = D3S800
    th = kinematics.home_angles() + rng.uniform(-0.4, 0.4, (400, 3))
    tr, pl = kinematics.singularity_measures(th)
    P = kinematics.forward(th)
    z = np.array([0.0, 0.0, 1.0])
    c, s = np.cos(th)[..., None], np.sin(th)[..., None]
    b = g.R * g.e + g.L_arm * (c * g.e - s * z)
    d = P[:, None, :] + g.r * g.e - b
    db = g.L_arm * (-s * g.e - c * z)
    assert np.abs(tr - np.abs(np.sum(d * db, axis=-1)) / (g.L_forearm * g.L_arm)).max() < 1e-14
    assert np.abs(pl - np.abs(np.linalg.det(d / g.L_forearm))).max() < 1e-14
    assert tr.min() > 0.1 and pl.min() > 0.1  # the sampled box stays in the working region
