"""Compiled single-sample kernels: exact kinematics and rigid-body dynamics of the D3S-800.

Everything the fast path, the kinematics API and the regressor need is derived here once:
every body pose is an exact function of the motor angles and the platform position, and
velocities/accelerations are propagated alongside the positions (value, first and second
time derivative of every vector), so no finite difference enters anywhere.

Conventions (spec/d3s800.md):
    arm i      origin a_i (motor joint); x toward the elbow, y = u_i, z = x × y
    forearm ij origin mid-way between its balls; y = v_i (upper ball -> lower ball),
               z = n_i = unit(v_i × u_i) (the rod revolute axis), x = y × z
    rod ik     origin at its middle; x = u_i, z = n_i, y = z × x (k = 0 upper, 1 lower)
    platform   origin P, base axes
Inertial parameters per kind, in the body frame about the body origin, linear order
``[m, m cx, m cy, m cz, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]`` (PARAMS_PER_KIND = 10).

Singular or out-of-reach configurations return a non-zero status instead of NaN:
    1 out of reach (no real inverse/forward solution), 2 closure Jacobian singular,
    3 forearm parallel to the motor axis (parallelogram normal undefined).
"""

from __future__ import annotations

import numpy as np
from numba import njit

PARAMS_PER_KIND = 10
N_KIND = 4
SINGULAR_TOL = 1e-9

_KIND = np.array([0] * 3 + [1] * 6 + [2] * 6 + [3], dtype=np.int64)


@njit(cache=True)
def _cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def _tmul(R, v):
    """R^T v for a 3x3 frame."""
    out = np.empty(3)
    for k in range(3):
        out[k] = R[0, k] * v[0] + R[1, k] * v[1] + R[2, k] * v[2]
    return out


@njit(cache=True)
def _solve3(A, b):
    """Cramer's rule; returns (x, det)."""
    det = (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
           - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
           + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))
    x = np.zeros(3)
    if det == 0.0:
        return x, det
    for k in range(3):
        M = A.copy()
        for r in range(3):
            M[r, k] = b[r]
        dk = (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
              - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
              + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))
        x[k] = dk / det
    return x, det


@njit(cache=True)
def ik_sample(P, geo, E):
    """Motor angles (elbow-out) for platform centre P. Returns (theta, status)."""
    R, La, Lf, r = geo[0], geo[1], geo[2], geo[4]
    theta = np.zeros(3)
    for i in range(3):
        d0 = P[0] + (r - R) * E[i, 0]
        d1 = P[1] + (r - R) * E[i, 1]
        d2 = P[2]
        A = d0 * E[i, 0] + d1 * E[i, 1]
        B = d2
        K = (La * La + d0 * d0 + d1 * d1 + d2 * d2 - Lf * Lf) / (2.0 * La)
        rho = np.sqrt(A * A + B * B)
        if rho == 0.0 or abs(K) > rho:
            return theta, 1
        th = -np.arctan2(B, A) - np.arccos(K / rho)
        th = (th + np.pi) % (2.0 * np.pi) - np.pi
        theta[i] = th
    return theta, 0


@njit(cache=True)
def elbows(theta, geo, E):
    R, La = geo[0], geo[1]
    b = np.empty((3, 3))
    for i in range(3):
        c, s = np.cos(theta[i]), np.sin(theta[i])
        b[i, 0] = R * E[i, 0] + La * c * E[i, 0]
        b[i, 1] = R * E[i, 1] + La * c * E[i, 1]
        b[i, 2] = -La * s
    return b


@njit(cache=True)
def fk_sample(theta, geo, E):
    """Platform centre from motor angles: the lower intersection of three spheres."""
    Lf, r = geo[2], geo[4]
    b = elbows(theta, geo, E)
    c = np.empty((3, 3))
    for i in range(3):
        for k in range(3):
            c[i, k] = b[i, k] - r * E[i, k]
    d21 = c[1] - c[0]
    d31 = c[2] - c[0]
    d = np.sqrt(_dot(d21, d21))
    ex = d21 / d
    ii = _dot(ex, d31)
    ey = d31 - ii * ex
    ney = np.sqrt(_dot(ey, ey))
    P = np.zeros(3)
    if d == 0.0 or ney < SINGULAR_TOL:
        return P, 2
    ey = ey / ney
    ez = _cross(ex, ey)
    jj = _dot(ey, d31)
    x = 0.5 * d
    y = (ii * ii + jj * jj - 2.0 * ii * x) / (2.0 * jj)
    z2 = Lf * Lf - x * x - y * y
    if z2 < 0.0:
        return P, 1
    z = np.sqrt(z2)
    P1 = c[0] + x * ex + y * ey + z * ez
    P2 = c[0] + x * ex + y * ey - z * ez
    if P1[2] < P2[2]:
        return P1, 0
    return P2, 0


@njit(cache=True)
def _unit_jet(m, md, mdd):
    """n = m/|m| with its first and second time derivatives."""
    s = np.sqrt(_dot(m, m))
    n = m / s
    sd = _dot(n, md)
    nd = (md - n * sd) / s
    sdd = _dot(nd, md) + _dot(n, mdd)
    ndd = (mdd - 2.0 * nd * sd - n * sdd) / s
    return n, nd, ndd, s


@njit(cache=True)
def _rates(R, Rd, Rdd):
    """Angular velocity and acceleration (world) from a frame and its derivatives:
    omega = 1/2 sum_k r_k × r_k', alpha = 1/2 sum_k r_k × r_k'' (columns r_k)."""
    w = np.zeros(3)
    a = np.zeros(3)
    for k in range(3):
        w += 0.5 * _cross(R[:, k], Rd[:, k])
        a += 0.5 * _cross(R[:, k], Rdd[:, k])
    return w, a


@njit(cache=True)
def jet(theta, thd, thdd, apd, apdd, P, geo, E, U):
    """Pose, velocity and acceleration of the origin and frame of all 16 bodies.

    theta, thd, thdd: motor angle and its derivatives (3,); apd, apdd: velocity and
    acceleration of the three motor pivots (3, 3), zero for the real robot and unit
    vectors when a partial velocity for a pivot reaction is wanted; P: platform centre
    consistent with theta (fk_sample). Returns (pos, Rm, vel, omg, acc, alp, Pd, Pdd, status).
    """
    R, La, Lf, w, r, s = geo[0], geo[1], geo[2], geo[3], geo[4], geo[5]
    pos = np.zeros((16, 3))
    Rm = np.zeros((16, 3, 3))
    vel = np.zeros((16, 3))
    omg = np.zeros((16, 3))
    acc = np.zeros((16, 3))
    alp = np.zeros((16, 3))
    zhat = np.array([0.0, 0.0, 1.0])
    b = np.empty((3, 3))
    bd = np.empty((3, 3))
    bdd = np.empty((3, 3))
    D = np.empty((3, 3))
    rhs = np.empty(3)
    for i in range(3):
        c, sn = np.cos(theta[i]), np.sin(theta[i])
        e = E[i]
        u = U[i]
        xa = c * e - sn * zhat
        za = sn * e + c * zhat
        t1 = La * (-sn * e - c * zhat)
        t2 = -La * xa
        a = R * e
        for k in range(3):
            b[i, k] = a[k] + La * xa[k]
            bd[i, k] = apd[i, k] + thd[i] * t1[k]
            bdd[i, k] = apdd[i, k] + thdd[i] * t1[k] + thd[i] * thd[i] * t2[k]
            D[i, k] = P[k] + r * e[k] - b[i, k]
        ia = i
        pos[ia] = a
        vel[ia] = apd[i]
        acc[ia] = apdd[i]
        for k in range(3):
            Rm[ia, k, 0] = xa[k]
            Rm[ia, k, 1] = u[k]
            Rm[ia, k, 2] = za[k]
        omg[ia] = thd[i] * u
        alp[ia] = thdd[i] * u
        rhs[i] = _dot(D[i], bd[i])
    Pd, det = _solve3(D, rhs)
    scale = Lf * Lf * Lf
    if abs(det) < SINGULAR_TOL * scale:
        return pos, Rm, vel, omg, acc, alp, Pd, Pd, 2
    for i in range(3):
        rel = Pd - bd[i]
        rhs[i] = _dot(D[i], bdd[i]) - _dot(rel, rel)
    Pdd, det = _solve3(D, rhs)
    pos[15] = P
    vel[15] = Pd
    acc[15] = Pdd
    for k in range(3):
        Rm[15, k, k] = 1.0
    for i in range(3):
        u = U[i]
        v = D[i] / Lf
        vd = (Pd - bd[i]) / Lf
        vdd = (Pdd - bdd[i]) / Lf
        m = _cross(v, u)
        if np.sqrt(_dot(m, m)) < SINGULAR_TOL:
            return pos, Rm, vel, omg, acc, alp, Pd, Pdd, 3
        n, nd, ndd, _ = _unit_jet(m, _cross(vd, u), _cross(vdd, u))
        x = _cross(v, n)
        xd = _cross(vd, n) + _cross(v, nd)
        xdd = _cross(vdd, n) + 2.0 * _cross(vd, nd) + _cross(v, ndd)
        Rf = np.empty((3, 3))
        Rfd = np.empty((3, 3))
        Rfdd = np.empty((3, 3))
        for k in range(3):
            Rf[k, 0], Rf[k, 1], Rf[k, 2] = x[k], v[k], n[k]
            Rfd[k, 0], Rfd[k, 1], Rfd[k, 2] = xd[k], vd[k], nd[k]
            Rfdd[k, 0], Rfdd[k, 1], Rfdd[k, 2] = xdd[k], vdd[k], ndd[k]
        wf, af = _rates(Rf, Rfd, Rfdd)
        ny = _cross(n, u)
        nyd = _cross(nd, u)
        nydd = _cross(ndd, u)
        Rr = np.empty((3, 3))
        Rrd = np.zeros((3, 3))
        Rrdd = np.zeros((3, 3))
        for k in range(3):
            Rr[k, 0], Rr[k, 1], Rr[k, 2] = u[k], ny[k], n[k]
            Rrd[k, 1], Rrd[k, 2] = nyd[k], nd[k]
            Rrdd[k, 1], Rrdd[k, 2] = nydd[k], ndd[k]
        wr, ar = _rates(Rr, Rrd, Rrdd)
        for j in range(2):
            f = 3 + 2 * i + j
            sg = -0.5 * w if j == 0 else 0.5 * w
            pos[f] = b[i] + sg * u + 0.5 * Lf * v
            vel[f] = bd[i] + 0.5 * Lf * vd
            acc[f] = bdd[i] + 0.5 * Lf * vdd
            Rm[f] = Rf
            omg[f] = wf
            alp[f] = af
        for kk in range(2):
            rr = 9 + 2 * i + kk
            ds = s if kk == 0 else Lf - s
            pos[rr] = b[i] + ds * v
            vel[rr] = bd[i] + ds * vd
            acc[rr] = bdd[i] + ds * vdd
            Rm[rr] = Rr
            omg[rr] = wr
            alp[rr] = ar
    return pos, Rm, vel, omg, acc, alp, Pd, Pdd, 0


N_VIRTUAL = 12  # 3 motor angles, then 3 chains x 3 world components of a pivot translation


@njit(cache=True)
def partials(theta, P, geo, E, U, nvirt):
    """Partial velocities (origin velocity, angular velocity) of all bodies for the first
    ``nvirt`` virtual coordinates: k < 3 motor angle k; k = 3 + 3 i + c translation of
    motor pivot i along world axis c (its generalised force is the base -> arm force)."""
    V = np.zeros((nvirt, 16, 3))
    W = np.zeros((nvirt, 16, 3))
    z3 = np.zeros(3)
    z33 = np.zeros((3, 3))
    status = 0
    for k in range(nvirt):
        thd = np.zeros(3)
        apd = np.zeros((3, 3))
        if k < 3:
            thd[k] = 1.0
        else:
            apd[(k - 3) // 3, (k - 3) % 3] = 1.0
        _, _, vel, omg, _, _, _, _, st = jet(theta, thd, z3, apd, z33, P, geo, E, U)
        if st != 0:
            status = st
        V[k] = vel
        W[k] = omg
    return V, W, status


@njit(cache=True)
def body_regressor(Rb, a_o, alpha, omega, g, Vb, Wb, out, col0):
    """Add to out[:, col0:col0+10] the generalised inertia-minus-gravity forces of one body,
    linear in its parameters [m, h' (3), I' (6)] (body frame, about the origin)."""
    nk = Vb.shape[0]
    ag = a_o - g
    ab = _tmul(Rb, alpha)
    wb = _tmul(Rb, omega)
    w2 = _dot(omega, omega)
    for k in range(nk):
        v = Vb[k]
        wk = Wb[k]
        out[k, col0] += _dot(ag, v)
        ch = _cross(v, alpha) + omega * _dot(omega, v) - v * w2 + _cross(ag, wk)
        chb = _tmul(Rb, ch)
        out[k, col0 + 1] += chb[0]
        out[k, col0 + 2] += chb[1]
        out[k, col0 + 3] += chb[2]
        wp = _tmul(Rb, wk)
        z = _cross(wp, wb)
        out[k, col0 + 4] += wp[0] * ab[0] + z[0] * wb[0]
        out[k, col0 + 5] += wp[0] * ab[1] + wp[1] * ab[0] + z[0] * wb[1] + z[1] * wb[0]
        out[k, col0 + 6] += wp[0] * ab[2] + wp[2] * ab[0] + z[0] * wb[2] + z[2] * wb[0]
        out[k, col0 + 7] += wp[1] * ab[1] + z[1] * wb[1]
        out[k, col0 + 8] += wp[1] * ab[2] + wp[2] * ab[1] + z[1] * wb[2] + z[2] * wb[1]
        out[k, col0 + 9] += wp[2] * ab[2] + z[2] * wb[2]


@njit(cache=True)
def regressor_from_motion(Rm, acc, alp, omg, g, V, W):
    """Y (nvirt, 40): generalised forces = Y @ pi for the motion (acc, alp, omg)."""
    nk = V.shape[0]
    Y = np.zeros((nk, N_KIND * PARAMS_PER_KIND))
    for bdy in range(16):
        body_regressor(Rm[bdy], acc[bdy], alp[bdy], omg[bdy], g, V[:, bdy], W[:, bdy],
                       Y, PARAMS_PER_KIND * _KIND[bdy])
    return Y


@njit(cache=True)
def regressor_sample(theta, thd, thdd, geo, E, U, g, nvirt):
    """Regression matrix of the generalised forces (motor torques first, then pivot
    forces) at one sample of a prescribed motion. Returns (Y, P, status)."""
    P, st = fk_sample(theta, geo, E)
    if st != 0:
        return np.zeros((nvirt, N_KIND * PARAMS_PER_KIND)), P, st
    z33 = np.zeros((3, 3))
    _, Rm, _, omg, acc, alp, _, _, st = jet(theta, thd, thdd, z33, z33, P, geo, E, U)
    if st != 0:
        return np.zeros((nvirt, N_KIND * PARAMS_PER_KIND)), P, st
    V, W, st = partials(theta, P, geo, E, U, nvirt)
    return regressor_from_motion(Rm, acc, alp, omg, g, V, W), P, st


@njit(cache=True)
def mass_bias(theta, thd, geo, E, U, g, pi):
    """Mass matrix M(theta) and bias h(theta, thd) (Coriolis, centrifugal, gravity) of the
    exact 3-DOF reduction: M thdd + h = tau. Returns (M, h, status)."""
    Mm = np.zeros((3, 3))
    h = np.zeros(3)
    P, st = fk_sample(theta, geo, E)
    if st != 0:
        return Mm, h, st
    z3 = np.zeros(3)
    z33 = np.zeros((3, 3))
    _, Rm, _, omg, acc, alp, _, _, st = jet(theta, thd, z3, z33, z33, P, geo, E, U)
    if st != 0:
        return Mm, h, st
    V, W, st = partials(theta, P, geo, E, U, 3)
    h = regressor_from_motion(Rm, acc, alp, omg, g, V, W) @ pi
    zero = np.zeros((16, 3))
    for col in range(3):
        Mm[:, col] = regressor_from_motion(Rm, V[col], W[col], zero, z3, V, W) @ pi
    return Mm, h, st


@njit(cache=True)
def inverse_dynamics_traj(theta, thd, thdd, geo, E, U, g, pi, nvirt):
    """Generalised forces (T, nvirt) = Y @ pi along a prescribed motion; status per sample."""
    T = theta.shape[0]
    out = np.zeros((T, nvirt))
    status = np.zeros(T, dtype=np.int64)
    for n in range(T):
        Y, _, st = regressor_sample(theta[n], thd[n], thdd[n], geo, E, U, g, nvirt)
        status[n] = st
        out[n] = Y @ pi
    return out, status


@njit(cache=True)
def regressor_traj(theta, thd, thdd, geo, E, U, g, nvirt):
    T = theta.shape[0]
    out = np.zeros((T, nvirt, N_KIND * PARAMS_PER_KIND))
    status = np.zeros(T, dtype=np.int64)
    for n in range(T):
        Y, _, st = regressor_sample(theta[n], thd[n], thdd[n], geo, E, U, g, nvirt)
        status[n] = st
        out[n] = Y
    return out, status


@njit(cache=True)
def bodies_traj(theta, thd, thdd, geo, E, U):
    """Poses and twists of all bodies along a motor-angle trajectory."""
    T = theta.shape[0]
    pos = np.zeros((T, 16, 3))
    Rm = np.zeros((T, 16, 3, 3))
    vel = np.zeros((T, 16, 3))
    omg = np.zeros((T, 16, 3))
    acc = np.zeros((T, 16, 3))
    alp = np.zeros((T, 16, 3))
    status = np.zeros(T, dtype=np.int64)
    z33 = np.zeros((3, 3))
    for n in range(T):
        P, st = fk_sample(theta[n], geo, E)
        if st != 0:
            status[n] = st
            continue
        p_, R_, v_, w_, a_, al_, _, _, st = jet(theta[n], thd[n], thdd[n], z33, z33, P, geo, E, U)
        status[n] = st
        pos[n], Rm[n], vel[n], omg[n], acc[n], alp[n] = p_, R_, v_, w_, a_, al_
    return pos, Rm, vel, omg, acc, alp, status


@njit(cache=True)
def ik_traj(P, geo, E):
    T = P.shape[0]
    out = np.zeros((T, 3))
    status = np.zeros(T, dtype=np.int64)
    for n in range(T):
        th, st = ik_sample(P[n], geo, E)
        out[n] = th
        status[n] = st
    return out, status


@njit(cache=True)
def fk_traj(theta, geo, E):
    T = theta.shape[0]
    out = np.zeros((T, 3))
    status = np.zeros(T, dtype=np.int64)
    for n in range(T):
        p, st = fk_sample(theta[n], geo, E)
        out[n] = p
        status[n] = st
    return out, status


@njit(cache=True)
def motor_rates_traj(P, Pd, Pdd, theta, geo, E):
    """Motor velocities and accelerations for a platform path (P, Pd, Pdd) with IK angles
    theta: differentiated closure d_i . (P - b_i) terms, exact."""
    R, La, Lf, r = geo[0], geo[1], geo[2], geo[4]
    T = P.shape[0]
    thd = np.zeros((T, 3))
    thdd = np.zeros((T, 3))
    status = np.zeros(T, dtype=np.int64)
    zhat = np.array([0.0, 0.0, 1.0])
    for n in range(T):
        for i in range(3):
            c, sn = np.cos(theta[n, i]), np.sin(theta[n, i])
            e = E[i]
            xa = c * e - sn * zhat
            t1 = La * (-sn * e - c * zhat)
            t2 = -La * xa
            d = P[n] + r * e - R * e - La * xa
            dt = _dot(d, t1)
            if abs(dt) < SINGULAR_TOL * Lf * La:
                status[n] = 2
                break
            thd[n, i] = _dot(d, Pd[n]) / dt
            bd = thd[n, i] * t1
            rel = Pd[n] - bd
            thdd[n, i] = (_dot(d, Pdd[n]) + _dot(rel, rel) - thd[n, i] ** 2 * _dot(d, t2)) / dt
    return thd, thdd, status


@njit(cache=True)
def _fd_rhs(theta, thd, tau, geo, E, U, g, pi, joint):
    """thdd of the exact reduction with joint effects: joint = [J_rotor(3), b_visc(3),
    f_coulomb(3), coulomb_velocity_scale]."""
    Mm, h, st = mass_bias(theta, thd, geo, E, U, g, pi)
    for i in range(3):
        Mm[i, i] += joint[i]
        fr = joint[3 + i] * thd[i]
        if joint[6 + i] != 0.0:
            fr += joint[6 + i] * np.tanh(thd[i] / joint[9])
        h[i] += fr
    x, det = _solve3(Mm, tau - h)
    if det == 0.0:
        st = 2
    return x, st


@njit(cache=True)
def quantise(q, counts):
    """Encoder reading: q rounded to 2 pi / counts (no rounding when counts <= 0)."""
    if counts <= 0:
        return q.copy()
    step = 2.0 * np.pi / counts
    out = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        out[i] = np.floor(q[i] / step + 0.5) * step
    return out


@njit(cache=True)
def pd_update(q_true, qprev, vf, qref, qdref, ff, kp, kd, alpha_f, counts, Ts):
    """One sample of the drive of measurement-format.md: read the encoder, backward
    difference through the first-order low-pass, PD law. Returns (tau, q_read, vf_new);
    pass q_read and vf_new back as qprev and vf at the next sample."""
    qm = quantise(q_true, counts)
    vnew = np.empty(3)
    for i in range(3):
        raw = (qm[i] - qprev[i]) / Ts
        vnew[i] = vf[i] + alpha_f * (raw - vf[i])
    tau = kp * (qref - qm) + kd * (qdref - vnew) + ff
    return tau, qm, vnew


@njit(cache=True)
def pd_forward(theta0, thd0, qref, qdref, tau_ff, Ts, nsub, kp, kd, alpha_f, counts,
               geo, E, U, g, pi, joint, tau_ext):
    """Forward dynamics under the sampled PD drive of measurement-format.md.

    At sample n (t = n Ts) the drive reads q_n (quantised to ``counts`` per revolution when
    counts > 0), forms the backward-difference velocity through a first-order low-pass
    (alpha_f; 1 means unfiltered), computes tau_n = kp (qref_n - q_n) + kd (qdref_n - qd_n)
    + tau_ff_n and holds it over [t_n, t_n+1) where ``nsub`` classical RK4 steps integrate.
    ``tau_ext`` (N, 3) is added to the drive torque (zero for a pure PD run; a pure torque
    run uses kp = kd = 0). Returns (theta, thd, thdd, tau, status, n_done) at the samples.
    """
    N = qref.shape[0]
    th = theta0.copy()
    w = thd0.copy()
    TH = np.zeros((N, 3))
    WD = np.zeros((N, 3))
    AC = np.zeros((N, 3))
    TAU = np.zeros((N, 3))
    qprev = th.copy()
    vf = np.zeros(3)
    h = Ts / nsub
    for n in range(N):
        if n == 0:
            qprev = quantise(th, counts)
        tau, qprev, vf = pd_update(th, qprev, vf, qref[n], qdref[n], tau_ff[n] + tau_ext[n],
                                   kp, kd, alpha_f, counts, Ts)
        TH[n] = th
        WD[n] = w
        TAU[n] = tau
        a0, st = _fd_rhs(th, w, tau, geo, E, U, g, pi, joint)
        AC[n] = a0
        if st != 0:
            return TH, WD, AC, TAU, st, n
        if n == N - 1:
            break
        for _ in range(nsub):
            k1, s1 = _fd_rhs(th, w, tau, geo, E, U, g, pi, joint)
            k2, s2 = _fd_rhs(th + 0.5 * h * w, w + 0.5 * h * k1, tau, geo, E, U, g, pi, joint)
            w2 = w + 0.5 * h * k1
            k3, s3 = _fd_rhs(th + 0.5 * h * w2, w + 0.5 * h * k2, tau, geo, E, U, g, pi, joint)
            w3 = w + 0.5 * h * k2
            k4, s4 = _fd_rhs(th + h * w3, w + h * k3, tau, geo, E, U, g, pi, joint)
            w4 = w + h * k3
            if s1 + s2 + s3 + s4 != 0:
                return TH, WD, AC, TAU, max(s1, s2, s3, s4), n
            th = th + h / 6.0 * (w + 2.0 * w2 + 2.0 * w3 + w4)
            w = w + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return TH, WD, AC, TAU, 0, N
