"""What the reference DAE records: per sample (compiled) the motor angles, rates,
accelerations and torques, the base -> arm reactions from the multipliers (paper Eq. 6) and
the platform's centre; per run (Python) the trajectory with the bodies' poses and velocities,
the base wrench and the energy."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..model import kinematics, mechanics
from ..model.layout import N_BODIES as NB
from ..model.layout import PLATFORM
from ..model.trajectory import Trajectory
from .euler import g_matrices, gmat, rot, rotations
from .motors import arm_rates, friction

SAMPLE_KEYS = ("q", "qd", "qdd", "tau", "P", "Pd")  # (N, 3) each in a run's samples


def new_samples(n: int) -> dict:
    """The per-sample records of a run of ``n`` samples, zeroed: the motor channels and the
    platform (SAMPLE_KEYS), the state and its rate, the base -> arm forces and moments."""
    out = {k: np.zeros((n, 3)) for k in SAMPLE_KEYS}
    out["state"] = np.zeros((n, 7 * NB))
    out["stated"] = np.zeros((n, 7 * NB))
    out["force"] = np.zeros((n, 3, 3))
    out["moment"] = np.zeros((n, 3, 3))
    return out


@njit(cache=True)
def reactions(q, lam, Jf_rows, drive, model, thd):
    """Motor torque, base -> arm force and moment about the motor joint per chain, from the
    kept-row multipliers ``lam`` and rows ``Jf_rows`` of Phi_q; in kinematic mode a chain's
    driving row is in the last kept row block (added here)."""
    motor_rows, U, com = model.rows.motor, model.motors.u, model.bodies.com
    nr = Jf_rows.shape[0]
    F = np.zeros((3, 3))
    Mom = np.zeros((3, 3))
    taus = np.zeros(3)
    fr = friction(model.motors.joint, thd)
    for i in range(3):
        gen = np.zeros(7)
        for k in range(motor_rows.shape[1] + 1):
            if k < motor_rows.shape[1]:
                r = motor_rows[i, k]
                if r < 0:
                    continue
            else:
                if not drive.kinematic:
                    continue
                r = nr - 3 + i
            for c in range(7):
                gen[c] -= Jf_rows[r, 7 * i + c] * lam[r]
        p = q[7 * i + 3:7 * i + 7]
        Ai = rot(p)
        n_com = Ai @ (0.5 * (gmat(p) @ gen[3:]))
        Fi = gen[:3]
        s = Ai @ (-com[i])
        cr = np.array([s[1] * Fi[2] - s[2] * Fi[1], s[2] * Fi[0] - s[0] * Fi[2], s[0] * Fi[1] - s[1] * Fi[0]])
        Mi = n_com - cr
        if drive.kinematic:
            taus[i] = Mi[0] * U[i, 0] + Mi[1] * U[i, 1] + Mi[2] * U[i, 2] + fr[i]
        else:
            taus[i] = drive.tau[i]
            Mi = Mi + (drive.tau[i] - fr[i]) * U[i]
        F[i] = Fi
        Mom[i] = Mi
    return taus, F, Mom


@njit(cache=True)
def sample_outputs(q, qd, qdd, lam, drive, model, ws):
    """What a sample records besides its state, from the accelerations and multipliers of
    solve.accelerations at (q, qd), whose Phi_q is still in ws.jacobian: motor angles, rates
    and accelerations, torques, base -> arm forces and moments, platform centre position and
    velocity. (Python calls the two in turn: numba compiles a callee's tree again inside each
    compiled caller, and the augmented solve is the largest.)"""
    th, thd = arm_rates(q, qd, model.motors)
    taus, F, Mom = reactions(q, lam, ws.jacobian[model.rows.kept], drive, model, thd)
    U = model.motors.u
    thdd = np.empty(3)
    for i in range(3):
        p = q[7 * i + 3:7 * i + 7]
        wd = rot(p) @ (2.0 * (gmat(p) @ qdd[7 * i + 3:7 * i + 7]))
        thdd[i] = wd[0] * U[i, 0] + wd[1] * U[i, 1] + wd[2] * U[i, 2]
    o = 7 * PLATFORM
    P = q[o:o + 3] - rot(q[o + 3:o + 7]) @ model.bodies.com[PLATFORM]
    return th, thd, thdd, taus, F, Mom, P, qd[o:o + 3].copy()


def trajectory(name, description, com, scenario, t, samples, diagnostics) -> Trajectory:
    """The run's Trajectory from its ``samples`` (new_samples, cut to ``t``): body origins,
    rotations and velocities from the state, the base wrench from the motor reactions, the
    motor-revolute moments normal to the motor axes, and the energy. ``com``: the centres of
    mass from the body origins, body axes (NB, 3)."""
    geo = description.geometry
    Q = samples["state"].reshape(len(t), NB, 7)
    QD = samples["stated"].reshape(len(t), NB, 7)
    R = rotations(Q[..., 3:])
    origin = Q[..., :3] - np.einsum("tbij,bj->tbi", R, com)
    wb = 2 * np.einsum("tbij,tbj->tbi", g_matrices(Q[..., 3:]), QD[..., 3:])
    w = np.einsum("tbij,tbj->tbi", R, wb)
    vel = QD[..., :3] - np.cross(w, np.einsum("tbij,bj->tbi", R, com))
    F, Mom = samples["force"], samples["moment"]
    a = geo.R * geo.e
    base = -np.concatenate([F.sum(axis=1), (np.cross(a[None], F) + Mom).sum(axis=1)], axis=1)
    normal = np.stack([np.einsum("tij,ij->ti", Mom, geo.e), Mom[..., 2]], axis=-1)
    z = np.zeros_like(vel)
    kin, pot = mechanics.energy(kinematics.BodyStates(origin, R, vel, w, z, z), description)
    o = samples
    return Trajectory(
        engine=name, scenario=scenario.describe(), t=t, q=o["q"], qd=o["qd"], qdd=o["qdd"],
        tau=o["tau"], platform=o["P"], platform_velocity=o["Pd"], body_position=origin,
        body_rotation=R, body_velocity=vel, body_angular_velocity=w, motor_force=F,
        base_wrench=base, motor_moment_normal=normal, energy=kin + pot, diagnostics=diagnostics).for_robot(geo)
