"""The engine-agnostic regressor: drive torques = Y(q, qd, qdd) @ parameters.

Columns are the standard parameters of the registry (per kind [m, mc, Io], exact, from the
compiled kernels) and the linear joint-effect parameters (rotor inertia J_i: qdd_i, viscous
friction b_i: qd_i, Coulomb friction fc_i: tanh(qd_i / scale), each on its own motor).
"""

from __future__ import annotations

import numpy as np

from . import kinematics
from . import parameters as registry
from .effects import COULOMB_VELOCITY_SCALE
from .geometry import D3S800, GRAVITY, Geometry

JOINT_EFFECT_COLUMNS = {"J": "qdd", "b": "qd", "fc": "sign"}


def standard_regressor(q, qd, qdd, geometry: Geometry = D3S800, gravity=GRAVITY, t=None) -> np.ndarray:
    """Y (T, 3, 40): motor torques of the rigid bodies = Y @ standard_parameters()."""
    from . import kernels

    q = kinematics.as_samples(q, "motor angles", t)[0]
    qd = kinematics.as_samples(qd, "motor velocities", t)[0]
    qdd = kinematics.as_samples(qdd, "motor accelerations", t)[0]
    Y, st = kernels.regressor_traj(q, qd, qdd, kernels.linkage(geometry), kernels.c_array(gravity), 3)
    kinematics.raise_status(st, "regressor", q, t)
    return Y


def joint_effect_column(name: str, qd, qdd) -> np.ndarray:
    """(T, 3) torque per unit of a linear joint-effect parameter (J_i, b_i, fc_i)."""
    p = registry.parameter(name)
    head = name.rstrip("123")
    if p.family != "effect" or head not in JOINT_EFFECT_COLUMNS:
        raise ValueError(f"{name}: not a linear joint-effect parameter (J1-3, b1-3, fc1-3)")
    qd, qdd = np.atleast_2d(qd), np.atleast_2d(qdd)
    src = {"qdd": qdd, "qd": qd, "sign": np.tanh(qd / COULOMB_VELOCITY_SCALE)}[JOINT_EFFECT_COLUMNS[head]]
    out = np.zeros_like(qd)
    out[:, p.slot] = src[:, p.slot]
    return out


def regressor(names, q, qd, qdd, geometry: Geometry = D3S800, gravity=GRAVITY, t=None) -> np.ndarray:
    """Y (T, 3, len(names)) for standard and linear joint-effect parameter names."""
    std = registry.standard_names()
    Ys = standard_regressor(q, qd, qdd, geometry, gravity, t)
    cols = []
    for n in names:
        if n in std:
            cols.append(Ys[:, :, std.index(n)])
        else:
            cols.append(joint_effect_column(n, qd, qdd))
    return np.stack(cols, axis=-1)
