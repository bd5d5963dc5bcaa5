"""Physics checks that hold for any engine's result, independent of how it was computed."""

from __future__ import annotations

import numpy as np
from scipy.integrate import simpson

from . import kinematics, mechanics
from .description import RobotDescription
from .geometry import PLATFORM, arm_index, forearm_index, rod_index


def potential_energy(theta, desc: RobotDescription) -> float:
    bs = kinematics.body_states(np.atleast_2d(theta), geometry=desc.geometry)
    return float(mechanics.energy(bs, desc)[1][0])


def virtual_work_torque(desc: RobotDescription, theta=None, h: float = 2e-3) -> np.ndarray:
    """Static holding torque tau_i = dV/dtheta_i (virtual work: tau . dtheta = dV), from the
    potential energy alone: 4th-order central differences at h and h/2, Richardson-combined
    to 6th order. With h = 2e-3 rad the truncation (~h^6 V^(7)) and round-off (~eps V / h)
    errors are both ~1e-11 N m, well below the 1e-9 N m the checks ask for."""
    th = kinematics.home_angles(desc.geometry) if theta is None else np.asarray(theta, float)

    def d4(i, hh):
        d = np.zeros(3)
        d[i] = hh
        return (-potential_energy(th + 2 * d, desc) + 8 * potential_energy(th + d, desc)
                - 8 * potential_energy(th - d, desc) + potential_energy(th - 2 * d, desc)) / (12 * hh)

    return np.array([(16 * d4(i, h / 2) - d4(i, h)) / 15 for i in range(3)])


SAMPLED_DRIVES = ("pd", "torque_table")


def drive_work(traj) -> float:
    """integral of sum_i tau_i thetadot_i dt. A sampled drive holds tau_n over
    [t_n, t_n+1), so its work is exactly sum_n tau_n . (q_n+1 - q_n); a smooth torque is
    integrated with Simpson's rule on the samples."""
    if traj.scenario.get("drive", {}).get("type") in SAMPLED_DRIVES:
        return float(np.sum(traj.tau[:-1] * np.diff(traj.q, axis=0)))
    return float(simpson(np.sum(traj.tau * traj.qd, axis=1), x=traj.t))


def energy_balance(traj, desc: RobotDescription | None = None) -> dict:
    """Work of the drives against the change of total mechanical energy; the difference is
    what friction dissipated (zero without joint effects) plus integration error.
    ``relative_error`` is relative to the largest kinetic energy reached."""
    W = drive_work(traj)
    dE = float(traj.energy[-1] - traj.energy[0])
    scale = None
    if desc is not None and traj.body_velocity is not None:
        from .kinematics import BodyStates

        z = np.zeros_like(traj.body_velocity)
        bs = BodyStates(traj.body_position, traj.body_rotation, traj.body_velocity,
                        traj.body_angular_velocity, z, z)
        scale = float(mechanics.energy(bs, desc)[0].max())
    return {"work_J": W, "energy_change_J": dE, "error_J": W - dE,
            "max_kinetic_J": scale,
            "relative_error": None if not scale else abs(W - dE) / scale,
            "energy_drift_J": float(np.abs(traj.energy - traj.energy[0]
                                           - _cumulative_work(traj)).max())}


def _cumulative_work(traj) -> np.ndarray:
    if traj.scenario.get("drive", {}).get("type") in SAMPLED_DRIVES:
        return np.concatenate([[0.0], np.cumsum(np.sum(traj.tau[:-1] * np.diff(traj.q, axis=0), axis=1))])
    from scipy.integrate import cumulative_simpson

    return cumulative_simpson(np.sum(traj.tau * traj.qd, axis=1), x=traj.t, initial=0.0)


def momentum_balance(traj, desc: RobotDescription) -> dict:
    """Force of the base on the moving bodies (minus the reported base wrench) against
    d/dt(total linear momentum) - m g, momentum from the body velocities, differentiated
    with 4th-order central differences at interior samples."""
    m, c, _ = mechanics.body_inertias(desc)
    present = desc.geometry.present  # the NaN slots of a robot without rods hold no mass
    R = np.where(present[None, :, None, None], traj.body_rotation, 0.0)
    rc = np.einsum("tbij,bj->tbi", R, c)
    vc = np.where(present[None, :, None], traj.body_velocity + np.cross(traj.body_angular_velocity, rc), 0.0)
    p = np.einsum("b,tbi->ti", m, vc)
    dt = np.diff(traj.t)
    if not np.allclose(dt, dt[0], rtol=1e-9):
        raise ValueError("momentum_balance needs uniformly sampled trajectories")
    h = dt[0]
    pdot = (-p[4:] + 8 * p[3:-1] - 8 * p[1:-3] + p[:-4]) / (12 * h)
    expected = pdot - m.sum() * desc.gravity_vector()
    reported = -traj.base_wrench[2:-2, :3]
    err = np.abs(expected - reported)
    return {"max_error_N": float(err.max()), "scale_N": float(np.abs(expected).max()),
            "expected": expected, "reported": reported}


def closure_residual(traj, geometry=None) -> np.ndarray | None:
    """Largest gap (m) per sample between the two sides of every joint of Table 1, computed
    from the body poses alone: an engine-independent measure of constraint drift."""
    from .geometry import D3S800

    g = geometry or D3S800
    pos, R = traj.body_position, traj.body_rotation
    if pos is None or R is None:
        return None
    worst = np.zeros(len(pos))
    a = g.R * g.e
    for i in range(3):
        arm, fa, fb, ru, rl = arm_index(i), forearm_index(i, 0), forearm_index(i, 1), rod_index(i, 0), rod_index(i, 1)
        gaps = [np.linalg.norm(pos[:, arm] - a[i], axis=1)]
        for f, sg in ((fa, -1), (fb, 1)):
            top = pos[:, f] - 0.5 * g.L_forearm * R[:, f, :, 1]
            bottom = pos[:, f] + 0.5 * g.L_forearm * R[:, f, :, 1]
            elbow = pos[:, arm] + g.L_arm * R[:, arm, :, 0] + sg * 0.5 * g.w * R[:, arm, :, 1]
            lower = pos[:, PLATFORM] + np.einsum("tij,j->ti", R[:, PLATFORM], g.r * g.e[i] + sg * 0.5 * g.w * g.u[i])
            gaps += [np.linalg.norm(top - elbow, axis=1), np.linalg.norm(bottom - lower, axis=1)]
            for rod, d in ((ru, g.s), (rl, g.L_forearm - g.s)) if g.rods else ():
                end = pos[:, rod] + sg * 0.5 * g.w * R[:, rod, :, 0]
                gaps.append(np.linalg.norm(end - (top + d * R[:, f, :, 1]), axis=1))
        worst = np.maximum(worst, np.max(gaps, axis=0))
    return worst
