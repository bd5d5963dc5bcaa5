"""Compiled assembly of the reference DAE: the constraint equations, their Jacobian and the
velocity-squared right-hand side gamma, the mass matrix and the generalised forces.

Row layout of the full constraint vector: 16 normalisations p.p - 1, then 3 rows per point
constraint (r_i + A_i s_i - r_j - A_j s_j, or minus a ground point), then one row per
perpendicularity constraint ((A_i h_i) . (A_j f_j), or . a ground vector), then the three
driving rows when a motion is prescribed. Body b owns columns 7b..7b+2 (centre of mass) and
7b+3..7b+6 (Euler parameters).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..model.layout import N_BODIES as NB
from .euler import gmat, rot
from .workspaces import NQ


# The scalar helpers below are plain compiled functions: LLVM inlines such small callees into
# the assembly loops by itself, where numba's IR-level inlining (inline="always") cost compile
# time for the same machine code.
@njit(cache=True)
def _rott(p0, p1, p2, p3):
    """rot() as a row-major 9-tuple (scalars: no allocation in the assembly loops)."""
    return (p0 * p0 + p1 * p1 - p2 * p2 - p3 * p3, 2 * (p1 * p2 - p0 * p3), 2 * (p1 * p3 + p0 * p2),
            2 * (p1 * p2 + p0 * p3), p0 * p0 - p1 * p1 + p2 * p2 - p3 * p3, 2 * (p2 * p3 - p0 * p1),
            2 * (p1 * p3 - p0 * p2), 2 * (p2 * p3 + p0 * p1), p0 * p0 - p1 * p1 - p2 * p2 + p3 * p3)


@njit(cache=True)
def _mv(R, s0, s1, s2):
    return (R[0] * s0 + R[1] * s1 + R[2] * s2, R[3] * s0 + R[4] * s1 + R[5] * s2, R[6] * s0 + R[7] * s1 + R[8] * s2)


@njit(cache=True)
def _rjt(e0, e1, e2, e3, s0, s1, s2):
    """rot_jac(p, s) as a row-major 12-tuple (3 rows of d/de0..de3)."""
    es = e1 * s0 + e2 * s1 + e3 * s2
    return (2 * e0 * s0 + 2 * (e2 * s2 - e3 * s1), 2 * es, -2 * s0 * e2 + 2 * e1 * s1 + 2 * e0 * s2,
            -2 * s0 * e3 + 2 * e1 * s2 - 2 * e0 * s1,
            2 * e0 * s1 + 2 * (e3 * s0 - e1 * s2), -2 * s1 * e1 + 2 * e2 * s0 - 2 * e0 * s2, 2 * es,
            -2 * s1 * e3 + 2 * e2 * s2 + 2 * e0 * s0,
            2 * e0 * s2 + 2 * (e1 * s1 - e2 * s0), -2 * s2 * e1 + 2 * e3 * s0 + 2 * e0 * s1,
            -2 * s2 * e2 + 2 * e3 * s1 - 2 * e0 * s0, 2 * es)


@njit(cache=True)
def _direction_jet(q, qd, A, Ad, b, h0, h1, h2):
    """A body-fixed direction h of body b in the world: its Jacobian in the Euler parameters
    (12-tuple, _rjt), a = A h, its rate a' = (d a / d p) p', and 2 Ad h (Ad = rot of the
    parameter rates: the p'-quadratic part of a'' that gamma takes)."""
    o = 7 * b
    Jr = _rjt(q[o + 3], q[o + 4], q[o + 5], q[o + 6], h0, h1, h2)
    a = _mv(A[b], h0, h1, h2)
    p0, p1, p2, p3 = qd[o + 3], qd[o + 4], qd[o + 5], qd[o + 6]
    ad = (Jr[0] * p0 + Jr[1] * p1 + Jr[2] * p2 + Jr[3] * p3,
          Jr[4] * p0 + Jr[5] * p1 + Jr[6] * p2 + Jr[7] * p3,
          Jr[8] * p0 + Jr[9] * p1 + Jr[10] * p2 + Jr[11] * p3)
    add = _mv(Ad[b], h0, h1, h2)
    return Jr, a, ad, (2.0 * add[0], 2.0 * add[1], 2.0 * add[2])


def assemble(q, qd, joints, drive, ref, E):
    """Full (phi, Phi_q, gamma, Phi_t) of the ``joints`` tables (workspaces.JointTables; ground
    is body index -1, then point_sj / dot_f are world vectors). ``drive``: append the driving
    rows (A_arm x') . n(theta_ref) = 0 with ref = [[theta], [thetadot], [thetaddot]] (3, 3) of
    the reference motion; E (3, 3) the motors' radial directions."""
    return assemble_into(q, qd, joints, drive, ref, E, np.zeros((row_count(joints, drive), NQ)))


@njit(cache=True)
def row_count(joints, drive):
    """The rows of the full Phi of these tables, with the driving rows or not."""
    return NB + 3 * joints.point_i.shape[0] + joints.dot_i.shape[0] + (3 if drive else 0)


@njit(cache=True)
def assemble_into(q, qd, joints, drive, ref, E, J):
    """assemble() with Phi_q written into ``J``, a buffer zeroed once for these tables: every
    call writes the same entries (each once) and leaves the others at zero, so the buffer
    needs no clearing (clearing the 127 x 112 matrix cost ~10 % of a right-hand side).
    Small vectors and matrices are scalars and tuples: the loops allocate nothing (results
    equal to rounding to those of an array version, at a tenth of its cost). Compiled callers
    call this with a buffer, not assemble: numba compiles a callee's tree again inside each
    compiled caller, and the wrapper would add one more copy."""
    nrow = row_count(joints, drive)
    phi = np.zeros(nrow)
    gam = np.zeros(nrow)
    phit = np.zeros(nrow)
    A, Ad = _normalisations_into(q, qd, phi, gam, J)
    _points_into(q, joints, A, Ad, phi, gam, J)
    _dots_into(q, qd, joints, A, Ad, phi, gam, J)
    if drive:
        _drive_rows_into(q, qd, ref, E, A, Ad, phi, gam, phit, J)
    return phi, J, gam, phit


@njit(cache=True)
def _normalisations_into(q, qd, phi, gam, J):
    """The bodies' rows p.p - 1; returns the rotation matrices of the parameters and of their
    rates (NB, 9) each, row-major, that the joint rows read."""
    A = np.empty((NB, 9))
    Ad = np.empty((NB, 9))
    for b in range(NB):
        o = 7 * b + 3
        p0, p1, p2, p3 = q[o], q[o + 1], q[o + 2], q[o + 3]
        d0, d1, d2, d3 = qd[o], qd[o + 1], qd[o + 2], qd[o + 3]
        r = _rott(p0, p1, p2, p3)
        rd = _rott(d0, d1, d2, d3)
        for k in range(9):
            A[b, k] = r[k]
            Ad[b, k] = rd[k]
        phi[b] = p0 * p0 + p1 * p1 + p2 * p2 + p3 * p3 - 1.0
        gam[b] = -2.0 * (d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3)
        J[b, o] = 2.0 * p0
        J[b, o + 1] = 2.0 * p1
        J[b, o + 2] = 2.0 * p2
        J[b, o + 3] = 2.0 * p3
    return A, Ad


@njit(cache=True)
def _points_into(q, joints, A, Ad, phi, gam, J):
    """The 3 rows of each point constraint, after the normalisations."""
    pt_i, pt_si, pt_j, pt_sj = joints.point_i, joints.point_si, joints.point_j, joints.point_sj
    for k in range(pt_i.shape[0]):
        i = pt_i[k]
        j = pt_j[k]
        si0, si1, si2 = pt_si[k, 0], pt_si[k, 1], pt_si[k, 2]
        sj0, sj1, sj2 = pt_sj[k, 0], pt_sj[k, 1], pt_sj[k, 2]
        oi = 7 * i
        Ji = _rjt(q[oi + 3], q[oi + 4], q[oi + 5], q[oi + 6], si0, si1, si2)
        xi = _mv(A[i], si0, si1, si2)
        qi = _mv(Ad[i], si0, si1, si2)
        if j >= 0:
            oj = 7 * j
            Jj = _rjt(q[oj + 3], q[oj + 4], q[oj + 5], q[oj + 6], sj0, sj1, sj2)
            xj = _mv(A[j], sj0, sj1, sj2)
            qj = _mv(Ad[j], sj0, sj1, sj2)
            xj = (q[oj] + xj[0], q[oj + 1] + xj[1], q[oj + 2] + xj[2])
        else:
            xj = (sj0, sj1, sj2)
            qj = (0.0, 0.0, 0.0)
        for c in range(3):
            row = NB + 3 * k + c
            phi[row] = q[oi + c] + xi[c] - xj[c]
            gam[row] = -(2.0 * qi[c] - 2.0 * qj[c])
            J[row, oi + c] = 1.0
            for m in range(4):
                J[row, oi + 3 + m] = Ji[4 * c + m]
            if j >= 0:  # j != i: these entries are distinct from body i's
                J[row, 7 * j + c] = -1.0
                for m in range(4):
                    J[row, 7 * j + 3 + m] = -Jj[4 * c + m]


@njit(cache=True)
def _dots_into(q, qd, joints, A, Ad, phi, gam, J):
    """The row of each perpendicularity constraint, after the point rows."""
    dt_i, dt_h, dt_j, dt_f = joints.dot_i, joints.dot_h, joints.dot_j, joints.dot_f
    base = NB + 3 * joints.point_i.shape[0]
    for k in range(dt_i.shape[0]):
        i = dt_i[k]
        j = dt_j[k]
        h0, h1, h2 = dt_h[k, 0], dt_h[k, 1], dt_h[k, 2]
        f0, f1, f2 = dt_f[k, 0], dt_f[k, 1], dt_f[k, 2]
        oi = 7 * i
        Ja, a, ad, add = _direction_jet(q, qd, A, Ad, i, h0, h1, h2)
        if j >= 0:
            Jb, bv, bd, bdd = _direction_jet(q, qd, A, Ad, j, f0, f1, f2)
        else:
            bv = (f0, f1, f2)
            bd = (0.0, 0.0, 0.0)
            bdd = (0.0, 0.0, 0.0)
        row = base + k
        phi[row] = a[0] * bv[0] + a[1] * bv[1] + a[2] * bv[2]
        gam[row] = -((add[0] * bv[0] + add[1] * bv[1] + add[2] * bv[2])
                     + 2.0 * (ad[0] * bd[0] + ad[1] * bd[1] + ad[2] * bd[2])
                     + (a[0] * bdd[0] + a[1] * bdd[1] + a[2] * bdd[2]))
        for m in range(4):
            J[row, oi + 3 + m] = bv[0] * Ja[m] + bv[1] * Ja[4 + m] + bv[2] * Ja[8 + m]
        if j >= 0:
            for m in range(4):
                J[row, 7 * j + 3 + m] = a[0] * Jb[m] + a[1] * Jb[4 + m] + a[2] * Jb[8 + m]


@njit(cache=True)
def _drive_rows_into(q, qd, ref, E, A, Ad, phi, gam, phit, J):
    """The three driving rows, last: the arm's x axis normal to n(theta_ref) of its motor."""
    base = J.shape[0] - 3
    for i in range(3):
        th, thd, thdd = ref[0, i], ref[1, i], ref[2, i]
        s, c = np.sin(th), np.cos(th)
        e0_, e1_, e2_ = E[i, 0], E[i, 1], E[i, 2]
        n = (-s * e0_, -s * e1_, -s * e2_ - c)
        dn = (-c * e0_, -c * e1_, -c * e2_ + s)
        nd = (thd * dn[0], thd * dn[1], thd * dn[2])
        ndd = (thdd * dn[0] + thd * thd * s * e0_, thdd * dn[1] + thd * thd * s * e1_,
               thdd * dn[2] + thd * thd * (s * e2_ + c))
        oi = 7 * i
        Jx, ax, axd, axdd = _direction_jet(q, qd, A, Ad, i, 1.0, 0.0, 0.0)  # the arm's x axis
        row = base + i
        for m in range(4):
            J[row, oi + 3 + m] = n[0] * Jx[m] + n[1] * Jx[4 + m] + n[2] * Jx[8 + m]
        phi[row] = ax[0] * n[0] + ax[1] * n[1] + ax[2] * n[2]
        phit[row] = ax[0] * nd[0] + ax[1] * nd[1] + ax[2] * nd[2]
        gam[row] = -((axdd[0] * n[0] + axdd[1] * n[1] + axdd[2] * n[2])
                     + 2.0 * (axd[0] * nd[0] + axd[1] * nd[1] + axd[2] * nd[2])
                     + (ax[0] * ndd[0] + ax[1] * ndd[1] + ax[2] * ndd[2]))


@njit(cache=True)
def mass_forces_into(K, F, q, qd, bodies, tau, U):
    """The mass matrix into the top-left (NQ, NQ) block of K (its block pattern only: other
    entries are left as they are) and the generalised forces into F (NQ,): gravity on the
    centres of mass, motor torques tau_i about U_i on arms 0-2, and the quadratic-velocity
    vector 8 G(pd)^T J' G(pd) p on the Euler parameters (paper Eq. 5)."""
    m, Jb, g = bodies.mass, bodies.inertia, bodies.gravity
    # the 3 x 4 products written out: a BLAS call per small block cost more than the physics
    G = np.empty((3, 4))
    Gd = np.empty((3, 4))
    JG = np.empty((3, 4))
    w = np.empty(3)
    Jw = np.empty(3)
    nb = np.empty(3)
    for b in range(NB):
        o = 7 * b
        p = q[o + 3:o + 7]
        pd = qd[o + 3:o + 7]
        G[:, :] = gmat(p)
        Gd[:, :] = gmat(pd)
        Jm = Jb[b]
        for i in range(3):
            for c in range(4):
                JG[i, c] = Jm[i, 0] * G[0, c] + Jm[i, 1] * G[1, c] + Jm[i, 2] * G[2, c]
        for r in range(4):
            for c in range(4):
                K[o + 3 + r, o + 3 + c] = 4.0 * (G[0, r] * JG[0, c] + G[1, r] * JG[1, c] + G[2, r] * JG[2, c])
        for c in range(3):
            K[o + c, o + c] = m[b]
            F[o + c] = m[b] * g[c]
        for i in range(3):
            w[i] = Gd[i, 0] * p[0] + Gd[i, 1] * p[1] + Gd[i, 2] * p[2] + Gd[i, 3] * p[3]
        for i in range(3):
            Jw[i] = Jm[i, 0] * w[0] + Jm[i, 1] * w[1] + Jm[i, 2] * w[2]
        for r in range(4):
            F[o + 3 + r] = 8.0 * (Gd[0, r] * Jw[0] + Gd[1, r] * Jw[1] + Gd[2, r] * Jw[2])
        if b < 3:
            A = rot(p)
            for i in range(3):
                nb[i] = tau[b] * (A[0, i] * U[b, 0] + A[1, i] * U[b, 1] + A[2, i] * U[b, 2])
            for r in range(4):
                F[o + 3 + r] += 2.0 * (G[0, r] * nb[0] + G[1, r] * nb[1] + G[2, r] * nb[2])


@njit(cache=True)
def mass_forces(q, qd, bodies, tau, U):
    """Mass matrix (NQ, NQ) and generalised forces (NQ,) (mass_forces_into, fresh arrays)."""
    M = np.zeros((NQ, NQ))
    F = np.zeros(NQ)
    mass_forces_into(M, F, q, qd, bodies, tau, U)
    return M, F
