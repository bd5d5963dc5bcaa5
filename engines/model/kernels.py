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
from numba import njit, prange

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


@njit(cache=True, inline="always")
def _tmul3(R, v):
    """R^T v, v a tuple."""
    return (R[0, 0] * v[0] + R[1, 0] * v[1] + R[2, 0] * v[2],
            R[0, 1] * v[0] + R[1, 1] * v[1] + R[2, 1] * v[2],
            R[0, 2] * v[0] + R[1, 2] * v[1] + R[2, 2] * v[2])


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


# Small vectors are tuples (stack values in compiled code): the kinematics below would
# otherwise spend most of its time allocating 3-element arrays.
@njit(cache=True, inline="always")
def _v(a):
    return (a[0], a[1], a[2])


@njit(cache=True, inline="always")
def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(cache=True, inline="always")
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(cache=True, inline="always")
def _mul(s, a):
    return (s * a[0], s * a[1], s * a[2])


@njit(cache=True, inline="always")
def _axpy(s, a, b):
    """s a + b"""
    return (s * a[0] + b[0], s * a[1] + b[1], s * a[2] + b[2])


@njit(cache=True, inline="always")
def _tcross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True, inline="always")
def _put(out, k, a):
    out[k, 0] = a[0]
    out[k, 1] = a[1]
    out[k, 2] = a[2]


@njit(cache=True, inline="always")
def _put_frame(Rm, k, c0, c1, c2):
    for r in range(3):
        Rm[k, r, 0] = c0[r]
        Rm[k, r, 1] = c1[r]
        Rm[k, r, 2] = c2[r]


@njit(cache=True, inline="always")
def _rates(c0, c1, c2, d0, d1, d2, dd0, dd1, dd2):
    """Angular velocity and acceleration (world) of the frame with columns c_k:
    omega = 1/2 sum_k c_k x c_k', alpha = 1/2 sum_k c_k x c_k''."""
    w = _mul(0.5, _add(_add(_tcross(c0, d0), _tcross(c1, d1)), _tcross(c2, d2)))
    a = _mul(0.5, _add(_add(_tcross(c0, dd0), _tcross(c1, dd1)), _tcross(c2, dd2)))
    return w, a


@njit(cache=True)
def _inv3(A):
    """Inverse by the adjugate; returns (inverse, determinant)."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    inv = np.zeros((3, 3))
    if det == 0.0:
        return inv, det
    inv[0, 0] = c00 / det
    inv[1, 0] = c01 / det
    inv[2, 0] = c02 / det
    inv[0, 1] = (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) / det
    inv[1, 1] = (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) / det
    inv[2, 1] = (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) / det
    inv[0, 2] = (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) / det
    inv[1, 2] = (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) / det
    inv[2, 2] = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) / det
    return inv, det


@njit(cache=True)
def jet_multi_into(theta, THD, THDD, APD, APDD, P, geo, E, U, pos, Rm, vel, omg, acc, alp, Pd, Pdd, acc_rows):
    """Pose of all 16 bodies at motor angles theta, and their velocities and accelerations
    for K sets of input rates at once (the pose-dependent part is computed once).

    THD, THDD (K, 3): motor angle rates; APD, APDD (K, 3, 3): velocity and acceleration of
    the three motor pivots, zero for the real robot and unit vectors when a partial
    velocity for a pivot reaction is wanted; P: platform centre consistent with theta
    (fk_sample). Writes pos (16, 3), Rm (16, 3, 3), the rates (K, 16, 3), Pd and Pdd (K, 3)
    -- every entry, so the outputs may be reused workspace -- and returns the status
    (jet_multi allocates them). Accelerations are computed for the first ``acc_rows`` rate
    sets only (zero for the others: a partial velocity needs none).
    """
    R, La, Lf, w, r, s = geo[0], geo[1], geo[2], geo[3], geo[4], geo[5]
    K = THD.shape[0]
    zhat = (0.0, 0.0, 1.0)
    b = np.empty((3, 3))
    D = np.empty((3, 3))
    T1 = np.empty((3, 3))
    T2 = np.empty((3, 3))
    Pv = _v(P)
    for i in range(3):
        c, sn = np.cos(theta[i]), np.sin(theta[i])
        e = _v(E[i])
        u = _v(U[i])
        xa = _sub(_mul(c, e), _mul(sn, zhat))
        za = _add(_mul(sn, e), _mul(c, zhat))
        a = _mul(R, e)
        bi = _axpy(La, xa, a)
        _put(b, i, bi)
        _put(D, i, _sub(_axpy(r, e, Pv), bi))
        _put(T1, i, _mul(La, _sub(_mul(-sn, e), _mul(c, zhat))))
        _put(T2, i, _mul(-La, xa))
        _put(pos, i, a)
        _put_frame(Rm, i, xa, u, za)
    Dinv, det = _inv3(D)
    if abs(det) < SINGULAR_TOL * Lf * Lf * Lf:
        return 2
    _put(pos, 15, Pv)
    for k in range(3):
        for k2 in range(3):
            Rm[15, k, k2] = 1.0 if k == k2 else 0.0
    inv = 1.0 / Lf
    # pose-dependent forearm and rod frames
    V_ = np.empty((3, 3))
    N_ = np.empty((3, 3))
    X_ = np.empty((3, 3))
    NY = np.empty((3, 3))
    SM = np.empty(3)
    for i in range(3):
        u = _v(U[i])
        v = _mul(inv, _v(D[i]))
        m = _tcross(v, u)
        sm = np.sqrt(_dot(m, m))
        if sm < SINGULAR_TOL:
            return 3
        n = _mul(1.0 / sm, m)
        x = _tcross(v, n)
        ny = _tcross(n, u)
        _put(V_, i, v)
        _put(N_, i, n)
        _put(X_, i, x)
        _put(NY, i, ny)
        SM[i] = sm
        bi = _v(b[i])
        for j in range(2):
            f = 3 + 2 * i + j
            sg = -0.5 * w if j == 0 else 0.5 * w
            _put(pos, f, _axpy(0.5 * Lf, v, _axpy(sg, u, bi)))
            _put_frame(Rm, f, x, v, n)
        for kk in range(2):
            rr = 9 + 2 * i + kk
            _put(pos, rr, _axpy(s if kk == 0 else Lf - s, v, bi))
            _put_frame(Rm, rr, u, ny, n)
    bd = np.empty((3, 3))
    bdd = np.empty((3, 3))
    rhs = np.empty(3)
    z3 = (0.0, 0.0, 0.0)
    for kd in range(K):
        thd = THD[kd]
        thdd = THDD[kd]
        second = kd < acc_rows  # accelerations wanted for this row (partial-velocity rows need none)
        for i in range(3):
            t1 = _v(T1[i])
            bdi = _axpy(thd[i], t1, _v(APD[kd, i]))
            bddi = _axpy(thd[i] * thd[i], _v(T2[i]), _axpy(thdd[i], t1, _v(APDD[kd, i]))) if second else z3
            _put(bd, i, bdi)
            _put(bdd, i, bddi)
            rhs[i] = _dot(D[i], bdi)
            u = _v(U[i])
            _put(vel[kd], i, _v(APD[kd, i]))
            _put(acc[kd], i, _v(APDD[kd, i]) if second else z3)
            _put(omg[kd], i, _mul(thd[i], u))
            _put(alp[kd], i, _mul(thdd[i], u) if second else z3)
        Pdv = (_dot(Dinv[0], rhs), _dot(Dinv[1], rhs), _dot(Dinv[2], rhs))
        Pddv = z3
        if second:
            for i in range(3):
                rel = _sub(Pdv, _v(bd[i]))
                rhs[i] = _dot(D[i], bdd[i]) - _dot(rel, rel)
            Pddv = (_dot(Dinv[0], rhs), _dot(Dinv[1], rhs), _dot(Dinv[2], rhs))
        _put(Pd, kd, Pdv)
        _put(Pdd, kd, Pddv)
        _put(vel[kd], 15, Pdv)
        _put(acc[kd], 15, Pddv)
        for i in range(3):
            u = _v(U[i])
            v, n, x, ny, sm = _v(V_[i]), _v(N_[i]), _v(X_[i]), _v(NY[i]), SM[i]
            bdi, bddi = _v(bd[i]), _v(bdd[i])
            vd = _mul(inv, _sub(Pdv, bdi))
            md = _tcross(vd, u)
            # n = m / |m| differentiated twice (|m|' = n . m')
            sd = _dot(n, md)
            nd = _mul(1.0 / sm, _sub(md, _mul(sd, n)))
            xd = _add(_tcross(vd, n), _tcross(v, nd))
            if second:
                vdd = _mul(inv, _sub(Pddv, bddi))
                mdd = _tcross(vdd, u)
                sdd = _dot(nd, md) + _dot(n, mdd)
                ndd = _mul(1.0 / sm, _sub(_sub(mdd, _mul(2.0 * sd, nd)), _mul(sdd, n)))
                xdd = _add(_add(_tcross(vdd, n), _mul(2.0, _tcross(vd, nd))), _tcross(v, ndd))
                wf, af = _rates(x, v, n, xd, vd, nd, xdd, vdd, ndd)
                wr, ar = _rates(u, ny, n, z3, _tcross(nd, u), nd, z3, _tcross(ndd, u), ndd)
            else:
                vdd = z3
                wf = _mul(0.5, _add(_add(_tcross(x, xd), _tcross(v, vd)), _tcross(n, nd)))
                wr = _mul(0.5, _add(_tcross(ny, _tcross(nd, u)), _tcross(n, nd)))
                af = ar = z3
            for j in range(2):
                f = 3 + 2 * i + j
                _put(vel[kd], f, _axpy(0.5 * Lf, vd, bdi))
                _put(acc[kd], f, _axpy(0.5 * Lf, vdd, bddi))
                _put(omg[kd], f, wf)
                _put(alp[kd], f, af)
            for kk in range(2):
                rr = 9 + 2 * i + kk
                ds = s if kk == 0 else Lf - s
                _put(vel[kd], rr, _axpy(ds, vd, bdi))
                _put(acc[kd], rr, _axpy(ds, vdd, bddi))
                _put(omg[kd], rr, wr)
                _put(alp[kd], rr, ar)
    return 0


@njit(cache=True)
def jet_multi(theta, THD, THDD, APD, APDD, P, geo, E, U):
    """jet_multi_into with fresh outputs, accelerations of every rate set: (pos, Rm, vel,
    omg, acc, alp, Pd, Pdd, status). (Skipping the partial rows' accelerations here made
    mass_bias slower, 6.0 -> 8.5 us, measured; trajectory_outputs skips them: 15.7 -> 13.3 ms.)"""
    K = THD.shape[0]
    pos = np.zeros((16, 3))
    Rm = np.zeros((16, 3, 3))
    vel = np.zeros((K, 16, 3))
    omg = np.zeros((K, 16, 3))
    acc = np.zeros((K, 16, 3))
    alp = np.zeros((K, 16, 3))
    Pd = np.zeros((K, 3))
    Pdd = np.zeros((K, 3))
    st = jet_multi_into(theta, THD, THDD, APD, APDD, P, geo, E, U, pos, Rm, vel, omg, acc, alp, Pd, Pdd, K)
    return pos, Rm, vel, omg, acc, alp, Pd, Pdd, st


@njit(cache=True)
def jet(theta, thd, thdd, apd, apdd, P, geo, E, U):
    """jet_multi for one set of rates: (pos, Rm, vel, omg, acc, alp, Pd, Pdd, status) with
    the rates of shape (16, 3)."""
    THD = np.empty((1, 3))
    THDD = np.empty((1, 3))
    APD = np.empty((1, 3, 3))
    APDD = np.empty((1, 3, 3))
    THD[0] = thd
    THDD[0] = thdd
    APD[0] = apd
    APDD[0] = apdd
    pos, Rm, vel, omg, acc, alp, Pd, Pdd, st = jet_multi(theta, THD, THDD, APD, APDD, P, geo, E, U)
    return pos, Rm, vel[0], omg[0], acc[0], alp[0], Pd[0], Pdd[0], st


N_VIRTUAL = 12  # 3 motor angles, then 3 chains x 3 world components of a pivot translation


@njit(cache=True)
def _inputs(thd, thdd, nvirt):
    """Input rates for jet_multi: row 0 the motion (thd, thdd), rows 1..nvirt the unit rates
    of the virtual coordinates: k < 3 motor angle k; k = 3 + 3 i + c translation of motor
    pivot i along world axis c (its generalised force is the base -> arm force)."""
    THD = np.zeros((nvirt + 1, 3))
    THDD = np.zeros((nvirt + 1, 3))
    APD = np.zeros((nvirt + 1, 3, 3))
    APDD = np.zeros((nvirt + 1, 3, 3))
    THD[0] = thd
    THDD[0] = thdd
    for k in range(nvirt):
        if k < 3:
            THD[k + 1, k] = 1.0
        else:
            APD[k + 1, (k - 3) // 3, (k - 3) % 3] = 1.0
    return THD, THDD, APD, APDD


@njit(cache=True)
def partials(theta, P, geo, E, U, nvirt):
    """Partial velocities (origin velocity, angular velocity) of all bodies, shape
    (nvirt, 16, 3), for the virtual coordinates of _inputs."""
    THD, THDD, APD, APDD = _inputs(np.zeros(3), np.zeros(3), nvirt)
    _, _, vel, omg, _, _, _, _, st = jet_multi(theta, THD[1:], THDD[1:], APD[1:], APDD[1:], P, geo, E, U)
    return vel, omg, st


@njit(cache=True)
def body_regressor(Rb, a_o, alpha, omega, g, Vb, Wb, out, col0):
    """Add to out[:, col0:col0+10] the generalised inertia-minus-gravity forces of one body,
    linear in its parameters [m, h' (3), I' (6)] (body frame, about the origin):
        f   = m (a_o - g) + alpha x h + omega x (omega x h)
        n_o = I_o alpha + omega x I_o omega + h x (a_o - g),  Q_k = f . v_k + n_o . w_k."""
    nk = Vb.shape[0]
    ag = _sub(_v(a_o), _v(g))
    al = _v(alpha)
    om = _v(omega)
    ab = _tmul3(Rb, al)
    wb = _tmul3(Rb, om)
    w2 = _dot(om, om)
    for k in range(nk):
        v = _v(Vb[k])
        wk = _v(Wb[k])
        out[k, col0] += _dot(ag, v)
        ch = _add(_add(_tcross(v, al), _mul(_dot(om, v), om)), _sub(_tcross(ag, wk), _mul(w2, v)))
        chb = _tmul3(Rb, ch)
        out[k, col0 + 1] += chb[0]
        out[k, col0 + 2] += chb[1]
        out[k, col0 + 3] += chb[2]
        wp = _tmul3(Rb, wk)
        z = _tcross(wp, wb)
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
def forces_from_motion(Rm, acc, alp, omg, g, V, W, pi):
    """Generalised inertia-minus-gravity forces (nvirt,) = regressor_from_motion(...) @ pi,
    by Newton-Euler on each body directly (one wrench per body, then its partial velocities):
    the cheaper path when the parameters are known."""
    nk = V.shape[0]
    out = np.zeros(nk)
    for bdy in range(16):
        c0 = PARAMS_PER_KIND * _KIND[bdy]
        Rb = Rm[bdy]
        m = pi[c0]
        hb = (pi[c0 + 1], pi[c0 + 2], pi[c0 + 3])
        h = (Rb[0, 0] * hb[0] + Rb[0, 1] * hb[1] + Rb[0, 2] * hb[2],
             Rb[1, 0] * hb[0] + Rb[1, 1] * hb[1] + Rb[1, 2] * hb[2],
             Rb[2, 0] * hb[0] + Rb[2, 1] * hb[1] + Rb[2, 2] * hb[2])
        ag = _sub(_v(acc[bdy]), _v(g))
        al = _v(alp[bdy])
        om = _v(omg[bdy])
        f = _add(_add(_mul(m, ag), _tcross(al, h)), _tcross(om, _tcross(om, h)))
        # I_o in body axes applied to body-frame rates
        ab = _tmul3(Rb, al)
        wb = _tmul3(Rb, om)
        Ixx, Ixy, Ixz, Iyy, Iyz, Izz = pi[c0 + 4], pi[c0 + 5], pi[c0 + 6], pi[c0 + 7], pi[c0 + 8], pi[c0 + 9]
        Ia = (Ixx * ab[0] + Ixy * ab[1] + Ixz * ab[2], Ixy * ab[0] + Iyy * ab[1] + Iyz * ab[2],
              Ixz * ab[0] + Iyz * ab[1] + Izz * ab[2])
        Iw = (Ixx * wb[0] + Ixy * wb[1] + Ixz * wb[2], Ixy * wb[0] + Iyy * wb[1] + Iyz * wb[2],
              Ixz * wb[0] + Iyz * wb[1] + Izz * wb[2])
        nb = _add(Ia, _tcross(wb, Iw))
        nw = (Rb[0, 0] * nb[0] + Rb[0, 1] * nb[1] + Rb[0, 2] * nb[2],
              Rb[1, 0] * nb[0] + Rb[1, 1] * nb[1] + Rb[1, 2] * nb[2],
              Rb[2, 0] * nb[0] + Rb[2, 1] * nb[1] + Rb[2, 2] * nb[2])
        n = _add(nw, _tcross(h, ag))
        for k in range(nk):
            out[k] += _dot(f, V[k, bdy]) + _dot(n, W[k, bdy])
    return out


@njit(cache=True)
def _motion_and_partials(theta, thd, thdd, geo, E, U, nvirt):
    P, st = fk_sample(theta, geo, E)
    if st != 0:
        z = np.zeros((nvirt + 1, 16, 3))
        return P, np.zeros((16, 3, 3)), z, z, z, z, st
    THD, THDD, APD, APDD = _inputs(thd, thdd, nvirt)
    # the partial-velocity rows need no accelerations
    _, Rm, vel, omg, acc, alp, _, _, st = jet_multi(theta, THD, THDD, APD, APDD, P, geo, E, U)
    return P, Rm, vel, omg, acc, alp, st


@njit(cache=True)
def regressor_sample(theta, thd, thdd, geo, E, U, g, nvirt):
    """Regression matrix of the generalised forces (motor torques first, then pivot
    forces) at one sample of a prescribed motion. Returns (Y, P, status)."""
    P, Rm, vel, omg, acc, alp, st = _motion_and_partials(theta, thd, thdd, geo, E, U, nvirt)
    if st != 0:
        return np.zeros((nvirt, N_KIND * PARAMS_PER_KIND)), P, st
    return regressor_from_motion(Rm, acc[0], alp[0], omg[0], g, vel[1:], omg[1:]), P, st


@njit(cache=True)
def mass_bias(theta, thd, geo, E, U, g, pi):
    """Mass matrix M(theta) and bias h(theta, thd) (Coriolis, centrifugal, gravity) of the
    exact 3-DOF reduction: M thdd + h = tau. Returns (M, h, status)."""
    Mm = np.zeros((3, 3))
    P, Rm, vel, omg, acc, alp, st = _motion_and_partials(theta, thd, np.zeros(3), geo, E, U, 3)
    if st != 0:
        return Mm, np.zeros(3), st
    V, W = vel[1:], omg[1:]
    h = forces_from_motion(Rm, acc[0], alp[0], omg[0], g, V, W, pi)
    zero = np.zeros((16, 3))
    z3 = np.zeros(3)
    for col in range(3):
        # with thd = 0 the acceleration of a unit thdd_col is the partial velocity itself
        Mm[:, col] = forces_from_motion(Rm, V[col], W[col], zero, z3, V, W, pi)
    return Mm, h, st


@njit(cache=True, parallel=True)
def inverse_dynamics_traj(theta, thd, thdd, geo, E, U, g, pi, nvirt):
    """Generalised forces (T, nvirt) along a prescribed motion; status per sample."""
    T = theta.shape[0]
    out = np.zeros((T, nvirt))
    status = np.zeros(T, dtype=np.int64)
    for n in prange(T):
        _, Rm, vel, omg, acc, alp, st = _motion_and_partials(theta[n], thd[n], thdd[n], geo, E, U, nvirt)
        status[n] = st
        if st == 0:
            out[n] = forces_from_motion(Rm, acc[0], alp[0], omg[0], g, vel[1:], omg[1:], pi)
    return out, status


@njit(cache=True)
def _body_mechanics(pos, Rm, vel, omg, acc, alp, g, m, c, I):
    """Kinetic and potential energy and the wrench the moving bodies exert on the base
    (mechanics.energy and mechanics.base_wrench for one sample; per body mass m, centre of
    mass c in its frame, inertia I about it)."""
    kin, pot = 0.0, 0.0
    w = np.zeros(6)
    for b in range(16):
        Rb = Rm[b]
        cb = (c[b, 0], c[b, 1], c[b, 2])
        rc = (Rb[0, 0] * cb[0] + Rb[0, 1] * cb[1] + Rb[0, 2] * cb[2], Rb[1, 0] * cb[0] + Rb[1, 1] * cb[1] + Rb[1, 2] * cb[2],
              Rb[2, 0] * cb[0] + Rb[2, 1] * cb[1] + Rb[2, 2] * cb[2])
        om, al = _v(omg[b]), _v(alp[b])
        pc = _add(_v(pos[b]), rc)
        vc = _add(_v(vel[b]), _tcross(om, rc))
        ac = _add(_add(_v(acc[b]), _tcross(al, rc)), _tcross(om, _tcross(om, rc)))
        # world inertia applied to omega and alpha: R I R^T x
        ob, ab = _tmul3(Rb, om), _tmul3(Rb, al)
        Ib = I[b]
        Iob = (Ib[0, 0] * ob[0] + Ib[0, 1] * ob[1] + Ib[0, 2] * ob[2], Ib[1, 0] * ob[0] + Ib[1, 1] * ob[1] + Ib[1, 2] * ob[2],
               Ib[2, 0] * ob[0] + Ib[2, 1] * ob[1] + Ib[2, 2] * ob[2])
        Iab = (Ib[0, 0] * ab[0] + Ib[0, 1] * ab[1] + Ib[0, 2] * ab[2], Ib[1, 0] * ab[0] + Ib[1, 1] * ab[1] + Ib[1, 2] * ab[2],
               Ib[2, 0] * ab[0] + Ib[2, 1] * ab[1] + Ib[2, 2] * ab[2])
        Io = (Rb[0, 0] * Iob[0] + Rb[0, 1] * Iob[1] + Rb[0, 2] * Iob[2], Rb[1, 0] * Iob[0] + Rb[1, 1] * Iob[1] + Rb[1, 2] * Iob[2],
              Rb[2, 0] * Iob[0] + Rb[2, 1] * Iob[1] + Rb[2, 2] * Iob[2])
        Ia = (Rb[0, 0] * Iab[0] + Rb[0, 1] * Iab[1] + Rb[0, 2] * Iab[2], Rb[1, 0] * Iab[0] + Rb[1, 1] * Iab[1] + Rb[1, 2] * Iab[2],
              Rb[2, 0] * Iab[0] + Rb[2, 1] * Iab[1] + Rb[2, 2] * Iab[2])
        kin += 0.5 * m[b] * _dot(vc, vc) + 0.5 * _dot(om, Io)
        pot -= m[b] * _dot(pc, g)
        f = _mul(m[b], _sub(g, ac))
        hd = _add(Ia, _tcross(om, Io))
        mo = _sub(_tcross(pc, f), hd)
        for k in range(3):
            w[k] += f[k]
            w[3 + k] += mo[k]
    return kin, pot, w


@njit(cache=True, parallel=True)
def body_mechanics_traj(pos, Rm, vel, omg, acc, alp, g, m, c, I):
    """_body_mechanics along a trajectory of body states (any engine's): kin, pot (T,),
    wrench (T, 6)."""
    T = pos.shape[0]
    kin = np.zeros(T)
    pot = np.zeros(T)
    wrench = np.zeros((T, 6))
    for n in prange(T):
        kin[n], pot[n], wrench[n] = _body_mechanics(pos[n], Rm[n], vel[n], omg[n], acc[n], alp[n], g, m, c, I)
    return kin, pot, wrench


TRAJECTORY_CHUNKS = 64  # work items of trajectory_outputs: a workspace each, reused by its samples


@njit(cache=True, parallel=True)
def trajectory_outputs(theta, thd, thdd, geo, E, U, g, pi, m, c, I, nvirt):
    """Everything a run reports along a motion, one jet per sample: body poses and twists,
    generalised forces (T, nvirt) (motor torques, then pivot forces), kinetic and potential
    energy and the base wrench (T, 6); status per sample. Samples run in chunks, each with
    its own workspace (allocating it per sample cost more than the physics)."""
    T = theta.shape[0]
    pos = np.zeros((T, 16, 3))
    Rm = np.zeros((T, 16, 3, 3))
    vel = np.zeros((T, 16, 3))
    omg = np.zeros((T, 16, 3))
    acc = np.zeros((T, 16, 3))
    alp = np.zeros((T, 16, 3))
    gf = np.zeros((T, nvirt))
    kin = np.zeros(T)
    pot = np.zeros(T)
    wrench = np.zeros((T, 6))
    status = np.zeros(T, dtype=np.int64)
    nch = min(T, TRAJECTORY_CHUNKS)
    for ch in prange(nch):
        lo, hi = (ch * T) // nch, ((ch + 1) * T) // nch
        THD, THDD, APD, APDD = _inputs(np.zeros(3), np.zeros(3), nvirt)
        K = nvirt + 1
        wv = np.zeros((K, 16, 3))
        ww = np.zeros((K, 16, 3))
        wa = np.zeros((K, 16, 3))
        wl = np.zeros((K, 16, 3))
        wPd = np.zeros((K, 3))
        wPdd = np.zeros((K, 3))
        for n in range(lo, hi):
            P, st = fk_sample(theta[n], geo, E)
            if st != 0:
                status[n] = st
                continue
            THD[0] = thd[n]
            THDD[0] = thdd[n]
            st = jet_multi_into(theta[n], THD, THDD, APD, APDD, P, geo, E, U, pos[n], Rm[n], wv, ww, wa, wl, wPd, wPdd, 1)
            status[n] = st
            if st != 0:
                continue
            vel[n], omg[n], acc[n], alp[n] = wv[0], ww[0], wa[0], wl[0]
            gf[n] = forces_from_motion(Rm[n], wa[0], wl[0], ww[0], g, wv[1:], ww[1:], pi)
            kin[n], pot[n], wrench[n] = _body_mechanics(pos[n], Rm[n], wv[0], ww[0], wa[0], wl[0], g, m, c, I)
    return pos, Rm, vel, omg, acc, alp, gf, kin, pot, wrench, status


@njit(cache=True, parallel=True)
def regressor_traj(theta, thd, thdd, geo, E, U, g, nvirt):
    T = theta.shape[0]
    out = np.zeros((T, nvirt, N_KIND * PARAMS_PER_KIND))
    status = np.zeros(T, dtype=np.int64)
    for n in prange(T):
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
        for sub in range(nsub):
            if sub == 0:
                k1, s1 = a0, 0  # the sample's acceleration is the first stage
            else:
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


@njit(cache=True, parallel=True)
def pd_forward_batch(theta0, thd0, qref, qdref, tau_ff, Ts, nsub, kp, kd, alpha_f, counts,
                     geo, E, U, G, PI, JOINT, tau_ext):
    """pd_forward for K parameter sets at once (rows of G, PI, JOINT), one thread each:
    the finite-difference columns of an output-error Jacobian. Returns theta (K, N, 3),
    tau (K, N, 3), status (K,) and n_done (K,)."""
    K = PI.shape[0]
    N = qref.shape[0]
    TH = np.zeros((K, N, 3))
    TAU = np.zeros((K, N, 3))
    ST = np.zeros(K, dtype=np.int64)
    ND = np.zeros(K, dtype=np.int64)
    for k in prange(K):
        th, _, _, tau, st, nd = pd_forward(theta0, thd0, qref, qdref, tau_ff, Ts, nsub, kp, kd, alpha_f,
                                           counts, geo, E, U, G[k], PI[k], JOINT[k], tau_ext)
        TH[k] = th
        TAU[k] = tau
        ST[k] = st
        ND[k] = nd
    return TH, TAU, ST, ND
