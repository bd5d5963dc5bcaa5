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
from .geometry import D3S800, GRAVITY, KINDS, Geometry
from .layout import PARAMS_PER_BODY

JOINT_EFFECT_COLUMNS = {"J": "qdd", "b": "qd", "fc": "sign"}


def parameter_map(geometry: Geometry) -> np.ndarray | None:
    """S (40, 40) with the robot's torques = Y_kernels @ S @ pi, or None (identity) for a
    robot with rods. Without rods the kernels still move rod slots, which have no parameters
    (their columns go), and each forearm turns without spin in a frame whose turn about the
    forearm is not its own: only a mass symmetric about that axis has a meaning there
    (description.free_spin_problem), so its parameters enter symmetrised (the first moment
    along the axis, the inertia normal to it as the mean of Ixx and Izz)."""
    if geometry.rods:
        return None
    S = np.eye(registry.N_STANDARD)
    rod = KINDS.index("rod") * PARAMS_PER_BODY
    S[rod:rod + PARAMS_PER_BODY] = 0.0
    f = KINDS.index("forearm") * PARAMS_PER_BODY  # [m, mc_x, mc_y, mc_z, xx, xy, xz, yy, yz, zz]
    for k in (1, 3, 5, 6, 8):  # mc_x, mc_z, Ixy, Ixz, Iyz
        S[f + k, f + k] = 0.0
    S[f + 4, f + 4] = S[f + 4, f + 9] = S[f + 9, f + 4] = S[f + 9, f + 9] = 0.5
    return S


def mapped(Y: np.ndarray, geometry: Geometry) -> np.ndarray:
    """The kernels' regressor Y (..., 40) as the robot's (parameter_map)."""
    S = parameter_map(geometry)
    return Y if S is None else Y @ S


def standard_regressor(q, qd, qdd, geometry: Geometry = D3S800, gravity=GRAVITY, t=None) -> np.ndarray:
    """Y (T, 3, 40): motor torques of the rigid bodies = Y @ standard_parameters()."""
    from . import kernels

    q = kinematics.as_samples(q, "motor angles", t)[0]
    qd = kinematics.as_samples(qd, "motor velocities", t)[0]
    qdd = kinematics.as_samples(qdd, "motor accelerations", t)[0]
    Y, st = kernels.regressor_traj(q, qd, qdd, kernels.linkage(geometry), kernels.c_array(gravity), 3)
    kinematics.raise_status(st, "regressor", q, t)
    return mapped(Y, geometry)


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
