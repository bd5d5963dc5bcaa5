"""Rigid-body dynamics on the jets: the Newton-Euler regressor and forces, the mass matrix and
bias of the exact 3-DOF reduction, inverse dynamics, energy and base wrench."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..geometry import BODY_KIND, KINDS
from ..layout import N_BODIES, PARAMS_PER_BODY
from .vec3 import add3, dot3, matvec3, scale3, sub3, tcross3, tmatvec3, tuple3
from .jets import body_buffers, fk_sample, jet_multi, jet_multi_into, rate_buffers


N_KIND = len(KINDS)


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
    ag = sub3(tuple3(a_o), tuple3(g))
    al = tuple3(alpha)
    om = tuple3(omega)
    ab = tmatvec3(Rb, al)
    wb = tmatvec3(Rb, om)
    w2 = dot3(om, om)
    for k in range(nk):
        v = tuple3(Vb[k])
        wk = tuple3(Wb[k])
        out[k, col0] += dot3(ag, v)
        ch = add3(add3(tcross3(v, al), scale3(dot3(om, v), om)), sub3(tcross3(ag, wk), scale3(w2, v)))
        chb = tmatvec3(Rb, ch)
        out[k, col0 + 1] += chb[0]
        out[k, col0 + 2] += chb[1]
        out[k, col0 + 3] += chb[2]
        wp = tmatvec3(Rb, wk)
        z = tcross3(wp, wb)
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
    Y = np.zeros((nk, N_KIND * PARAMS_PER_BODY))
    for bdy in range(N_BODIES):
        body_regressor(Rm[bdy], acc[bdy], alp[bdy], omg[bdy], g, V[:, bdy], W[:, bdy],
                       Y, PARAMS_PER_BODY * BODY_KIND[bdy])
    return Y


@njit(cache=True)
def forces_from_motion(Rm, acc, alp, omg, g, V, W, pi):
    """Generalised inertia-minus-gravity forces (nvirt,) = regressor_from_motion(...) @ pi,
    by Newton-Euler on each body directly (one wrench per body, then its partial velocities):
    the cheaper path when the parameters are known."""
    nk = V.shape[0]
    out = np.zeros(nk)
    for bdy in range(N_BODIES):
        c0 = PARAMS_PER_BODY * BODY_KIND[bdy]
        Rb = Rm[bdy]
        m = pi[c0]
        hb = (pi[c0 + 1], pi[c0 + 2], pi[c0 + 3])
        h = (Rb[0, 0] * hb[0] + Rb[0, 1] * hb[1] + Rb[0, 2] * hb[2],
             Rb[1, 0] * hb[0] + Rb[1, 1] * hb[1] + Rb[1, 2] * hb[2],
             Rb[2, 0] * hb[0] + Rb[2, 1] * hb[1] + Rb[2, 2] * hb[2])
        ag = sub3(tuple3(acc[bdy]), tuple3(g))
        al = tuple3(alp[bdy])
        om = tuple3(omg[bdy])
        f = add3(add3(scale3(m, ag), tcross3(al, h)), tcross3(om, tcross3(om, h)))
        # I_o in body axes applied to body-frame rates
        ab = tmatvec3(Rb, al)
        wb = tmatvec3(Rb, om)
        Ixx, Ixy, Ixz, Iyy, Iyz, Izz = pi[c0 + 4], pi[c0 + 5], pi[c0 + 6], pi[c0 + 7], pi[c0 + 8], pi[c0 + 9]
        Ia = (Ixx * ab[0] + Ixy * ab[1] + Ixz * ab[2], Ixy * ab[0] + Iyy * ab[1] + Iyz * ab[2],
              Ixz * ab[0] + Iyz * ab[1] + Izz * ab[2])
        Iw = (Ixx * wb[0] + Ixy * wb[1] + Ixz * wb[2], Ixy * wb[0] + Iyy * wb[1] + Iyz * wb[2],
              Ixz * wb[0] + Iyz * wb[1] + Izz * wb[2])
        nb = add3(Ia, tcross3(wb, Iw))
        nw = (Rb[0, 0] * nb[0] + Rb[0, 1] * nb[1] + Rb[0, 2] * nb[2],
              Rb[1, 0] * nb[0] + Rb[1, 1] * nb[1] + Rb[1, 2] * nb[2],
              Rb[2, 0] * nb[0] + Rb[2, 1] * nb[1] + Rb[2, 2] * nb[2])
        n = add3(nw, tcross3(h, ag))
        for k in range(nk):
            out[k] += dot3(f, V[k, bdy]) + dot3(n, W[k, bdy])
    return out


@njit(cache=True)
def _motion_and_partials(theta, thd, thdd, geo, E, U, nvirt):
    P, st = fk_sample(theta, geo, E)
    if st != 0:
        z = np.zeros((nvirt + 1, N_BODIES, 3))
        return P, np.zeros((N_BODIES, 3, 3)), z, z, z, z, st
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
        return np.zeros((nvirt, N_KIND * PARAMS_PER_BODY)), P, st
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
    zero = np.zeros((N_BODIES, 3))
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
    for b in range(N_BODIES):
        Rb = Rm[b]
        cb = (c[b, 0], c[b, 1], c[b, 2])
        rc = matvec3(Rb, cb)
        om, al = tuple3(omg[b]), tuple3(alp[b])
        pc = add3(tuple3(pos[b]), rc)
        vc = add3(tuple3(vel[b]), tcross3(om, rc))
        ac = add3(add3(tuple3(acc[b]), tcross3(al, rc)), tcross3(om, tcross3(om, rc)))
        # world inertia applied to omega and alpha: R I R^T x
        ob, ab = tmatvec3(Rb, om), tmatvec3(Rb, al)
        Ib = I[b]
        Io = matvec3(Rb, matvec3(Ib, ob))
        Ia = matvec3(Rb, matvec3(Ib, ab))
        kin += 0.5 * m[b] * dot3(vc, vc) + 0.5 * dot3(om, Io)
        pot -= m[b] * dot3(pc, g)
        f = scale3(m[b], sub3(g, ac))
        hd = add3(Ia, tcross3(om, Io))
        mo = sub3(tcross3(pc, f), hd)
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
    pos, Rm, vel, omg, acc, alp = body_buffers(T)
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
        wv, ww, wa, wl, wPd, wPdd = rate_buffers(K)
        for n in range(lo, hi):
            P, st = fk_sample(theta[n], geo, E)
            if st != 0:
                status[n] = st
                continue
            THD[0] = thd[n]
            THDD[0] = thdd[n]
            st = jet_multi_into(theta[n], THD, THDD, APD, APDD, P, geo, E, U, pos[n], Rm[n], wv, ww, wa, wl, wPd,
                                wPdd, 1)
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
    out = np.zeros((T, nvirt, N_KIND * PARAMS_PER_BODY))
    status = np.zeros(T, dtype=np.int64)
    for n in prange(T):
        Y, _, st = regressor_sample(theta[n], thd[n], thdd[n], geo, E, U, g, nvirt)
        status[n] = st
        out[n] = Y
    return out, status
