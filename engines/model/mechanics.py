"""Engine-independent mechanics from body states: energy and the wrench on the base.

Used to post-process any engine's body motion and as independent checks (momentum
balance, energy balance) of the reactions and torques an engine reports.
"""

from __future__ import annotations

import numpy as np

from .description import RobotDescription
from .geometry import BODY_KIND, KINDS
from .kinematics import BodyStates


def body_inertias(desc: RobotDescription):
    """Per body: mass (16,), centre of mass in the body frame (16, 3), inertia about it
    (16, 3, 3); effects applied (payload on the platform, rotor inertia on each arm).

    The rotor is a thin disk on the motor axis (the arm's y) turning with the arm: polar
    inertia J about y, J / 2 about x and z, no mass. Adding J about y alone breaks the
    triangle inequality of a slender arm, which pybullet answers by zeroing the inertia and
    Exudyn with a warning; the disk's x, z parts only change the indeterminate moments normal
    to the axis (the arm turns about y alone)."""
    eff = desc.effective_bodies()
    m = np.array([eff[KINDS[k]].mass for k in BODY_KIND])
    c = np.array([eff[KINDS[k]].com_vector for k in BODY_KIND])
    I = np.array([eff[KINDS[k]].inertia_matrix for k in BODY_KIND])
    J = desc.joint_effects()[0:3]
    for i in range(3):
        I[i] += J[i] * np.diag([0.5, 1.0, 0.5])
    return m, c, I


def com_motion(bs: BodyStates, desc: RobotDescription):
    m, c, I = body_inertias(desc)
    R = bs.rotation
    rc = np.einsum("tbij,bj->tbi", R, c)
    w, al = bs.angular_velocity, bs.angular_acceleration
    pos = bs.position + rc
    vel = bs.velocity + np.cross(w, rc)
    acc = bs.acceleration + np.cross(al, rc) + np.cross(w, np.cross(w, rc))
    Iw = np.einsum("tbij,bjk,tblk->tbil", R, I, R)
    return m, pos, vel, acc, Iw


def energy(bs: BodyStates, desc: RobotDescription) -> tuple[np.ndarray, np.ndarray]:
    """Kinetic and potential energy (J) of the moving bodies; potential zero at z = 0."""
    m, pos, vel, _, Iw = com_motion(bs, desc)
    g = desc.gravity_vector()
    w = bs.angular_velocity
    kin = 0.5 * np.einsum("b,tbi,tbi->t", m, vel, vel) + 0.5 * np.einsum("tbi,tbij,tbj->t", w, Iw, w)
    pot = -np.einsum("b,tbi,i->t", m, pos, g)
    return kin, pot


def base_wrench(bs: BodyStates, desc: RobotDescription) -> np.ndarray:
    """Total wrench (T, 6) the moving bodies exert on the base, moment about the base origin:
    gravity minus the rate of change of momentum (all joint and motor reactions summed)."""
    m, pos, _, acc, Iw = com_motion(bs, desc)
    g = desc.gravity_vector()
    f = m[None, :, None] * (g[None, None, :] - acc)
    w, al = bs.angular_velocity, bs.angular_acceleration
    Hdot = np.einsum("tbij,tbj->tbi", Iw, al) + np.cross(w, np.einsum("tbij,tbj->tbi", Iw, w))
    M = np.cross(pos, f) - Hdot
    return np.concatenate([f.sum(axis=1), M.sum(axis=1)], axis=1)
