"""Quantity-by-quantity comparison of trajectories from different engines.

Only determinate quantities are compared (docs/conventions.md): positions and velocities of all
bodies, motor torques, motor-revolute forces and the total base wrench. Indeterminate
components (motor-revolute moments normal to the axis) are never compared.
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
        # NaN: a body slot the robot does not have (the rods of a robot without rods)
        d = np.abs(np.asarray(b[:n]) - np.asarray(a[:n])).reshape(n, -1)
        per = np.nanmax(d, axis=1)
        out[name] = {"max": float(per.max()), "rms": float(np.sqrt(np.mean(per**2))),
                     "scale": float(np.nanmax(np.abs(np.asarray(a[:n]))))}  # relative errors are max / scale
    out["samples"] = int(n)
    return out
