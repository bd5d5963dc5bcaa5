"""Quantity-by-quantity comparison of trajectories from different engines.

Only determinate quantities are compared (docs/conventions.md): positions and velocities of all
bodies, motor torques, motor-revolute forces and the total base wrench. The motor-revolute
moments normal to the axis are indeterminate under the redundant joints of a robot with rods
and are then never compared; without rods they are determinate and compared.
"""

from __future__ import annotations

from typing import Any

import numpy as np

COMPARED = {
    "platform_position_m": lambda tr: tr.platform,
    "platform_velocity_m_s": lambda tr: tr.platform_velocity,
    "body_position_m": lambda tr: tr.body_position,
    "body_velocity_m_s": lambda tr: tr.body_velocity,
    "body_angular_velocity_rad_s": lambda tr: tr.body_angular_velocity,
    "motor_angle_rad": lambda tr: tr.q,
    "motor_velocity_rad_s": lambda tr: tr.qd,
    "motor_torque_Nm": lambda tr: tr.tau,
    "motor_force_N": lambda tr: tr.motor_force,
    "base_force_N": lambda tr: None if tr.base_wrench is None else tr.base_wrench[:, :3],
    "base_moment_Nm": lambda tr: None if tr.base_wrench is None else tr.base_wrench[:, 3:],
    # determinate only without rods (no redundant constraint: Trajectory.for_robot marks it)
    "motor_moment_normal_Nm": lambda tr: tr.motor_moment_normal if tr.diagnostics.get("absent_bodies") else None,
}


def compare(ref, other) -> dict:
    """Max and RMS (over samples, of the per-sample max over components) error of ``other``
    against ``ref`` for each compared quantity; both must share their sample times."""
    n = min(ref.n, other.n)
    if not np.allclose(ref.t[:n], other.t[:n], atol=1e-12):
        raise ValueError(f"compare: {ref.engine} and {other.engine} are sampled at different times")
    out: dict[str, Any] = {}
    for name, get in COMPARED.items():
        a, b = get(ref), get(other)
        if a is None or b is None:
            continue
        a, b = np.asarray(a[:n]), np.asarray(b[:n])
        # NaN on both sides: a body slot the robot does not have (the rods of a robot without
        # rods); a NaN on one side alone stays NaN, so an engine that diverged shows
        absent = np.isnan(a) & np.isnan(b)
        d = np.where(absent, 0.0, np.abs(b - a)).reshape(n, -1)
        per = d.max(axis=1)
        out[name] = {"max": float(per.max()), "rms": float(np.sqrt(np.mean(per**2))),
                     "scale": float(np.where(absent, 0.0, np.abs(a)).max())}  # relative errors are max / scale
    out["samples"] = int(n)
    return out
