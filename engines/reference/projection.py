"""Post-stabilisation, compiled: at each sample the state is projected onto the position and
velocity constraint manifolds of the kept rows, and the residuals over the full row set are
what the run reports."""

from __future__ import annotations

import numpy as np
from numba import njit

from .assembly import assemble_into, row_count
from .prescribed import drive_reference
from .workspaces import NQ

NEWTON_MAX = 20  # Newton steps onto the position constraints per sample


@njit(cache=True)
def _gram(Jm, row_bodies):
    """Jm Jm^T from the rows' body pattern (a row fills the 7 columns of at most two bodies):
    the dense product cost more than the rest of the projection."""
    n = Jm.shape[0]
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = 0.0
            for k in range(2):
                b = row_bodies[i, k]
                if b < 0 or (row_bodies[j, 0] != b and row_bodies[j, 1] != b):
                    continue
                for c in range(7 * b, 7 * b + 7):
                    acc += Jm[i, c] * Jm[j, c]
            out[i, j] = acc
            out[j, i] = acc
    return out


@njit(cache=True)
def _spd_solve(G, b):
    """G x = b for the symmetric positive definite Gram matrix by Cholesky (scipy's cho_factor
    in the Python oracle), the triangular solves written out: half the cost of
    np.linalg.solve's LU at this size (measured)."""
    L = np.linalg.cholesky(G)
    n = len(b)
    y = np.empty(n)
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= L[i, k] * y[k]
        y[i] = acc / L[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = y[i]
        for k in range(i + 1, n):
            acc -= L[k, i] * x[k]
        x[i] = acc / L[i, i]
    return x


@njit(cache=True)
def project(q, qd, t, drive, model, projection_tol):
    """Newton onto the position constraints of the kept rows, then the velocity projection;
    residuals over the full row set. Returns (q, qd, res_pos, res_vel)."""
    ref = drive_reference(drive, t)
    joints, E = model.joints, model.motors.e
    rows, row_bodies = model.rows.kept, model.rows.bodies
    nrow = row_count(joints, drive.kinematic)
    q = q.copy()
    moved = True  # q changed since the last assembly
    for _ in range(NEWTON_MAX):
        phi, Jf, _, phit = assemble_into(q, qd, joints, drive.kinematic, ref, E, np.zeros((nrow, NQ)))
        Jm = Jf[rows]
        pm = phi[rows]
        moved = False
        if np.abs(pm).max() < projection_tol:
            break
        q = q - Jm.T @ _spd_solve(_gram(Jm, row_bodies), pm)
        moved = True
    if moved:  # the Newton steps ran out: the velocity projection needs Phi_q at the last q
        phi, Jf, _, phit = assemble_into(q, qd, joints, drive.kinematic, ref, E, np.zeros((nrow, NQ)))
        Jm = Jf[rows]
    qd = qd - Jm.T @ _spd_solve(_gram(Jm, row_bodies), Jm @ qd + phit[rows])
    phi, Jf, _, phit = assemble_into(q, qd, joints, drive.kinematic, ref, E, np.zeros((nrow, NQ)))
    vres = Jf @ qd + phit
    return q, qd, np.abs(phi).max(), np.abs(vres).max()
