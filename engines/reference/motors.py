"""The motor joints as the compiled loop reads them from the arms' coordinates: angles and
rates, and the friction torque the joints take from the drive."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..model.layout import COULOMB, COULOMB_SCALE, VISCOUS
from .euler import gmat, rot


@njit(cache=True)
def arm_rates(q, qd, motors):
    """Motor angles and velocities (3,) each of the arms' coordinates (workspaces.Motors)."""
    E, U = motors.e, motors.u
    th = np.empty(3)
    thd = np.empty(3)
    for i in range(3):
        p = q[7 * i + 3:7 * i + 7]
        Ai = rot(p)
        xa0, xa1, xa2 = Ai[0, 0], Ai[1, 0], Ai[2, 0]
        th[i] = np.arctan2(-xa2, xa0 * E[i, 0] + xa1 * E[i, 1] + xa2 * E[i, 2])
        wb = 2.0 * (gmat(p) @ qd[7 * i + 3:7 * i + 7])
        w = Ai @ wb
        thd[i] = w[0] * U[i, 0] + w[1] * U[i, 1] + w[2] * U[i, 2]
    return th, thd


@njit(cache=True)
def friction(joint, thd):
    """Viscous and Coulomb torque (3,) at motor velocities thd (effects.friction, compiled)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = joint[VISCOUS + i] * thd[i] + joint[COULOMB + i] * np.tanh(thd[i] / joint[COULOMB_SCALE])
    return out
