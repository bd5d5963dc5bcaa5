"""Rigid-body dynamics on the jets: the Newton-Euler regressor and forces, the mass matrix and
bias of the exact 3-DOF reduction, inverse dynamics, energy and base wrench."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..geometry import BODY_KIND, KINDS
from ..layout import FIRST_FOREARM, FIRST_ROD, N_BODIES, PARAMS_PER_BODY, PLATFORM, RODS_SLOT
from .jets import (
    W_BD,
    W_D,
    W_DINV,
    W_N,
    W_NY,
    W_SCALARS,
    W_T1,
    W_V,
    W_X,
    fk_point,
    jet_multi,
    jet_work,
    motion_jet,
    motion_workspace,
    rate_buffers,
    sample_pose,
    store_motion,
)
from .vec3 import add3, axpy3, dot3, matvec3, put3, scale3, sub3, tcross3, tmatvec3, tuple3
from .workspaces import MotionWorkspace, Pose, RateInputs, ReducedWorkspace, SampleWorkspace

N_KIND = len(KINDS)


N_VIRTUAL = 12  # 3 motor angles, then 3 chains x 3 world components of a pivot translation


@njit(cache=True)
def _inputs(thd, thdd, nvirt):
    """Input rates (RateInputs) for jet_multi: row 0 the motion (thd, thdd), rows 1..nvirt
    the unit rates of the virtual coordinates: k < 3 motor angle k; k = 3 + 3 i + c
    translation of motor pivot i along world axis c (its generalised force is the base ->
    arm force). nvirt an int64 (a literal would compile a specialisation of its own)."""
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
    return RateInputs(THD, THDD, APD, APDD)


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
def body_wrenches(Rm, acc, alp, omg, g, pi, F, Nw):
    """Inertia-minus-gravity wrench of every body about its origin (world axes), by
    Newton-Euler with the parameters known, into F and Nw (16, 3):
        f = m (a_o - g) + alpha x h + omega x (omega x h),  n_o = I_o alpha + omega x I_o omega + h x (a_o - g).
    The generalised force of a virtual coordinate k is then sum_b f_b . v_bk + n_b . w_bk."""
    for bdy in range(N_BODIES):
        c0 = PARAMS_PER_BODY * BODY_KIND[bdy]
        Rb = Rm[bdy]
        m = pi[c0]
        h = matvec3(Rb, (pi[c0 + 1], pi[c0 + 2], pi[c0 + 3]))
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
        n = add3(matvec3(Rb, add3(Ia, tcross3(wb, Iw))), tcross3(h, ag))
        put3(F, bdy, f)
        put3(Nw, bdy, n)


@njit(cache=True)
def _project(F, Nw, V, W, out):
    """out[k] = sum_b F_b . V[k, b] + Nw_b . W[k, b]: body wrenches on partial velocities."""
    for k in range(V.shape[0]):
        acc = 0.0
        for bdy in range(N_BODIES):
            acc += dot3(F[bdy], V[k, bdy]) + dot3(Nw[bdy], W[k, bdy])
        out[k] = acc


@njit(cache=True)
def generalised_forces(linkage, work, F, Nw, out):
    """All N_VIRTUAL generalised forces of the body wrenches F, Nw (body_wrenches) at once:
    out[k] = sum_b F_b . v_bk + Nw_b . w_bk for the virtual coordinates of _inputs (motor
    angles, then pivot translations), with the partial velocities v_bk, w_bk never formed.
    They are linear in the virtual rates, so the sum is propagated backwards through
    jet_multi_into's velocity map (its adjoint, one pass instead of one per coordinate);
    ``work`` holds that map's pose-dependent quantities from jet_multi_into at this pose.
    tests/test_fastpath.py checks it against the regressor, built on the explicit partial
    velocities."""
    geo, U = linkage.geo, linkage.U
    Lf, s = geo[2], geo[5]
    rods = geo[RODS_SLOT] > 0.5
    inv = 1.0 / Lf
    D, T1, Dinv = work[W_D], work[W_T1], work[W_DINV]
    gbd = work[W_BD]  # reused: the adjoint of each elbow velocity
    SM = work[W_SCALARS, 0]
    gPd = tuple3(F[PLATFORM])  # the platform translates with Pd and does not rotate
    for i in range(3):
        u = tuple3(U[i])
        v, n, x, ny = tuple3(work[W_V, i]), tuple3(work[W_N, i]), tuple3(work[W_X, i]), tuple3(work[W_NY, i])
        f0, f1 = FIRST_FOREARM + 2 * i, FIRST_FOREARM + 2 * i + 1
        r0, r1 = FIRST_ROD + 2 * i, FIRST_ROD + 2 * i + 1
        Ff = add3(tuple3(F[f0]), tuple3(F[f1]))
        Nf = add3(tuple3(Nw[f0]), tuple3(Nw[f1]))
        Fr = add3(tuple3(F[r0]), tuple3(F[r1]))
        Nr = add3(tuple3(Nw[r0]), tuple3(Nw[r1]))
        # forearm origins at b + Lf/2 vd, rods at b + s vd and b + (Lf - s) vd
        gvd = add3(scale3(0.5 * Lf, Ff), add3(scale3(s, tuple3(F[r0])), scale3(Lf - s, tuple3(F[r1]))))
        if rods:
            # forearm w = (x x xd + v x vd + n x nd) / 2 with xd = vd x n + v x nd
            gxd = scale3(0.5, tcross3(Nf, x))
            gvd = add3(add3(gvd, scale3(0.5, tcross3(Nf, v))), tcross3(n, gxd))
            gnd = add3(scale3(0.5, tcross3(Nf, n)), tcross3(gxd, v))
        else:  # forearm w = v x vd, no spin
            gvd = add3(gvd, tcross3(Nf, v))
            gnd = (0.0, 0.0, 0.0)
        # rod w = (ny x (nd x u) + n x nd) / 2
        gnd = add3(gnd, scale3(0.5, add3(tcross3(u, tcross3(Nr, ny)), tcross3(Nr, n))))
        # nd = (md - (n . md) n) / |m|, md = vd x u
        gmd = scale3(1.0 / SM[i], sub3(gnd, scale3(dot3(n, gnd), n)))
        gvd = add3(gvd, tcross3(u, gmd))
        # vd = (Pd - bd) / Lf
        gPd = axpy3(inv, gvd, gPd)
        put3(gbd, i, sub3(add3(Ff, Fr), scale3(inv, gvd)))
    # Pd = D^-1 rhs, rhs_i = D_i . bd_i
    for i in range(3):
        grhs = Dinv[0, i] * gPd[0] + Dinv[1, i] * gPd[1] + Dinv[2, i] * gPd[2]
        gb = axpy3(grhs, tuple3(D[i]), tuple3(gbd[i]))
        # bd_i = thd_i T1_i + apd_i; the arm turns with thd_i u_i and translates with apd_i
        out[i] = dot3(gb, tuple3(T1[i])) + dot3(tuple3(Nw[i]), tuple3(U[i]))
        fa = add3(gb, tuple3(F[i]))
        out[3 + 3 * i] = fa[0]
        out[4 + 3 * i] = fa[1]
        out[5 + 3 * i] = fa[2]


@njit(cache=True)
def _motion_and_partials(theta, thd, thdd, linkage, nvirt):
    P, st = fk_point(theta, linkage.geo, linkage.E)
    if st != 0:
        z = np.zeros((nvirt + 1, N_BODIES, 3))
        return np.zeros(3), np.zeros((N_BODIES, 3, 3)), z, z, z, z, st
    pose, rates, st = jet_multi(theta, P, linkage, _inputs(thd, thdd, nvirt))
    return pose.pos[PLATFORM], pose.rot, rates.vel, rates.omg, rates.acc, rates.alp, st


@njit(cache=True)
def regressor_sample(theta, thd, thdd, linkage, g, nvirt):
    """Regression matrix of the generalised forces (motor torques first, then pivot
    forces) at one sample of a prescribed motion. Returns (Y, P, status)."""
    P, Rm, vel, omg, acc, alp, st = _motion_and_partials(theta, thd, thdd, linkage, nvirt)
    if st != 0:
        return np.zeros((nvirt, N_KIND * PARAMS_PER_BODY)), P, st
    return regressor_from_motion(Rm, acc[0], alp[0], omg[0], g, vel[1:], omg[1:]), P, st


@njit(cache=True)
def reduced_workspace():
    """Workspace of mass_bias_into (allocated once per forward run, not at every stage):
    ReducedWorkspace."""
    four = np.int64(4)
    mws = MotionWorkspace(_inputs(np.zeros(3), np.zeros(3), np.int64(3)), rate_buffers(four), jet_work())
    return ReducedWorkspace(mws, Pose(np.zeros((N_BODIES, 3)), np.zeros((N_BODIES, 3, 3))), np.zeros((N_BODIES, 3)),
                            np.zeros((N_BODIES, 3)), np.zeros((N_BODIES, 3)), np.zeros((3, 3)), np.zeros(3),
                            np.zeros((3, 3)))


@njit(cache=True)
def mass_bias_into(theta, thd, linkage, g, pi, ws):
    """Mass matrix M(theta) and bias h(theta, thd) (Coriolis, centrifugal, gravity) of the
    exact 3-DOF reduction, M thdd + h = tau, into ws.M and ws.h (reduced_workspace);
    returns the status (M and h zero when it is not OK)."""
    Rm, F, Nw, zero, Mm, h = ws.pose.rot, ws.force, ws.moment, ws.zero, ws.M, ws.h
    # the motion's accelerations at thdd = 0 (the bias); the partial rows need none
    st = motion_jet(theta, thd, zero[0], linkage, ws.pose, ws.motion)
    if st != 0:
        Mm[:] = 0.0
        h[:] = 0.0
        return st
    r = ws.motion.rates
    V, W = r.vel[1:], r.omg[1:]
    body_wrenches(Rm, r.acc[0], r.alp[0], r.omg[0], g, pi, F, Nw)
    _project(F, Nw, V, W, h)
    g0 = zero[0]  # no gravity on the unit accelerations
    Mt = ws.Minv  # M^T row by row (a contiguous row for _project), before M^-1 is formed there
    for col in range(3):
        # with thd = 0 the acceleration of a unit thdd_col is the partial velocity itself
        body_wrenches(Rm, V[col], W[col], zero, g0, pi, F, Nw)
        _project(F, Nw, V, W, Mt[col])
    Mm[:, :] = Mt.T
    return st


@njit(cache=True)
def mass_bias(theta, thd, linkage, g, pi):
    """mass_bias_into with its own workspace: (M, h, status)."""
    ws = reduced_workspace()
    st = mass_bias_into(theta, thd, linkage, g, pi, ws)
    return ws.M.copy(), ws.h.copy(), st


@njit(cache=True)
def _sample_forces(theta, thd, thdd, linkage, g, pi, pose, sws):
    """One sample of a prescribed motion: body poses (into pose), the motion's rates (in
    the motion workspace), body wrenches and all N_VIRTUAL generalised forces (into sws.gf,
    _sample_workspace). Returns the status."""
    mws = sws.motion
    st = motion_jet(theta, thd, thdd, linkage, pose, mws)
    if st != 0:
        return st
    r = mws.rates
    body_wrenches(pose.rot, r.acc[0], r.alp[0], r.omg[0], g, pi, sws.force, sws.moment)
    generalised_forces(linkage, mws.work, sws.force, sws.moment, sws.gf)
    return st


@njit(cache=True)
def _sample_workspace():
    """Workspace of _sample_forces: SampleWorkspace."""
    return SampleWorkspace(motion_workspace(), np.zeros((N_BODIES, 3)), np.zeros((N_BODIES, 3)), np.zeros(N_VIRTUAL))


@njit(cache=True)
def inverse_dynamics_traj(theta, thd, thdd, linkage, g, pi, nvirt):
    """Generalised forces (T, nvirt) along a prescribed motion; status per sample."""
    T = theta.shape[0]
    out = np.zeros((T, nvirt))
    status = np.zeros(T, dtype=np.int64)
    sws = _sample_workspace()
    pose = Pose(np.zeros((N_BODIES, 3)), np.zeros((N_BODIES, 3, 3)))
    for n in range(T):
        st = _sample_forces(theta[n], thd[n], thdd[n], linkage, g, pi, pose, sws)
        status[n] = st
        if st == 0:
            out[n] = sws.gf[:nvirt]
    return out, status


@njit(cache=True)
def _body_mechanics(pos, Rm, vel, omg, acc, alp, g, m, c, I, w):
    """Kinetic and potential energy, and into w (6,) the wrench the moving bodies exert on
    the base (mechanics.energy and mechanics.base_wrench for one sample; per body mass m,
    centre of mass c in its frame, inertia I about it). Returns (kin, pot)."""
    kin, pot = 0.0, 0.0
    w[:] = 0.0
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
    return kin, pot


@njit(cache=True)
def body_mechanics_traj(states, g, bodies):
    """_body_mechanics along a trajectory of body states (BodyStates, any engine's) with
    ``bodies`` (BodyInertias): kin, pot (T,), wrench (T, 6)."""
    T = states.pos.shape[0]
    m, c, I = bodies
    kin = np.zeros(T)
    pot = np.zeros(T)
    wrench = np.zeros((T, 6))
    for n in range(T):
        kin[n], pot[n] = _body_mechanics(states.pos[n], states.rot[n], states.vel[n], states.omg[n], states.acc[n],
                                         states.alp[n], g, m, c, I, wrench[n])
    return kin, pot, wrench


@njit(cache=True)
def trajectory_outputs(theta, thd, thdd, linkage, g, pi, bodies, nvirt, states):
    """Everything a run reports along a motion, one jet per sample: body poses and twists
    into ``states`` (BodyStates, body_buffers; zero at a failed sample), generalised forces
    (T, nvirt) (motor torques, then pivot forces), kinetic and potential energy of
    ``bodies`` (BodyInertias) and the base wrench (T, 6); status per sample. One workspace
    serves every sample (allocating it per sample cost more than the physics)."""
    T = theta.shape[0]
    m, c, I = bodies
    gf = np.zeros((T, nvirt))
    kin = np.zeros(T)
    pot = np.zeros(T)
    wrench = np.zeros((T, 6))
    status = np.zeros(T, dtype=np.int64)
    sws = _sample_workspace()
    for n in range(T):
        st = _sample_forces(theta[n], thd[n], thdd[n], linkage, g, pi, sample_pose(states, n), sws)
        status[n] = st
        store_motion(st, sws.motion, states, n)
        if st == 0:
            gf[n] = sws.gf[:nvirt]
            kin[n], pot[n] = _body_mechanics(states.pos[n], states.rot[n], states.vel[n], states.omg[n],
                                             states.acc[n], states.alp[n], g, m, c, I, wrench[n])
    return gf, kin, pot, wrench, status


@njit(cache=True)
def regressor_traj(theta, thd, thdd, linkage, g, nvirt):
    """Regression matrices (T, nvirt, 40) along a prescribed motion; status per sample."""
    T = theta.shape[0]
    out = np.zeros((T, nvirt, N_KIND * PARAMS_PER_BODY))
    status = np.zeros(T, dtype=np.int64)
    for n in range(T):
        Y, _, st = regressor_sample(theta[n], thd[n], thdd[n], linkage, g, nvirt)
        status[n] = st
        out[n] = Y
    return out, status
