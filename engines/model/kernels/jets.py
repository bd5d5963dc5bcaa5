"""Exact kinematics: inverse and forward kinematics, and the pose of every body with its first
and second time derivatives (jets) propagated alongside, at one sample or along a trajectory."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..layout import (
    FIRST_FOREARM,
    FIRST_ROD,
    FOREARM_PARALLEL,
    N_BODIES,
    OK,
    OUT_OF_REACH,
    PLATFORM,
    RODS_SLOT,
    SINGULAR,
)
from .vec3 import add3, axpy3, dot3, inv3_into, put3, put_frame, scale3, sub3, tcross3, tuple3
from .workspaces import BodyStates, MotionWorkspace, Pose, RateInputs, Rates

SINGULAR_TOL = 1e-9


@njit(cache=True)
def ik_into(P, geo, E, theta):
    """Motor angles (elbow-out) for platform centre P into theta (3,); returns the status."""
    R, La, Lf, r = geo[0], geo[1], geo[2], geo[4]
    for i in range(3):
        d0 = P[0] + (r - R) * E[i, 0]
        d1 = P[1] + (r - R) * E[i, 1]
        d2 = P[2]
        A = d0 * E[i, 0] + d1 * E[i, 1]
        B = d2
        K = (La * La + d0 * d0 + d1 * d1 + d2 * d2 - Lf * Lf) / (2.0 * La)
        rho = np.sqrt(A * A + B * B)
        if rho == 0.0 or abs(K) > rho:
            return OUT_OF_REACH
        th = -np.arctan2(B, A) - np.arccos(K / rho)
        th = (th + np.pi) % (2.0 * np.pi) - np.pi
        theta[i] = th
    return OK


@njit(cache=True)
def elbows(theta, geo, E):
    """The three elbow points (3, 3) of motor angles theta: _arm's, for the engines' initial
    states."""
    b = np.empty((3, 3))
    for i in range(3):
        put3(b, i, _arm(theta[i], tuple3(E[i]), geo)[1])
    return b


@njit(cache=True)
def fk_point(theta, geo, E):
    """Platform centre from motor angles, the lower intersection of three spheres, as a
    tuple: (P, status) with P = 0 on failure. No allocation (it runs at every stage of the
    forward dynamics and every sample of a trajectory)."""
    Lf, r = geo[2], geo[4]
    # sphere centres: the elbows moved by -r e_i (the platform offset)
    e0, e1, e2 = tuple3(E[0]), tuple3(E[1]), tuple3(E[2])
    c0 = sub3(_arm(theta[0], e0, geo)[1], scale3(r, e0))
    c1 = sub3(_arm(theta[1], e1, geo)[1], scale3(r, e1))
    c2 = sub3(_arm(theta[2], e2, geo)[1], scale3(r, e2))
    zero = (0.0, 0.0, 0.0)
    d21 = sub3(c1, c0)
    d31 = sub3(c2, c0)
    d = np.sqrt(dot3(d21, d21))
    if d == 0.0:
        return zero, SINGULAR
    ex = (d21[0] / d, d21[1] / d, d21[2] / d)
    ii = dot3(ex, d31)
    ey = sub3(d31, scale3(ii, ex))
    ney = np.sqrt(dot3(ey, ey))
    if ney < SINGULAR_TOL:
        return zero, SINGULAR
    ey = (ey[0] / ney, ey[1] / ney, ey[2] / ney)
    ez = tcross3(ex, ey)
    jj = dot3(ey, d31)
    x = 0.5 * d
    y = (ii * ii + jj * jj - 2.0 * ii * x) / (2.0 * jj)
    z2 = Lf * Lf - x * x - y * y
    if z2 < 0.0:
        return zero, OUT_OF_REACH
    z = np.sqrt(z2)
    base = add3(add3(c0, scale3(x, ex)), scale3(y, ey))
    P1 = add3(base, scale3(z, ez))
    P2 = sub3(base, scale3(z, ez))
    return (P1, OK) if P1[2] < P2[2] else (P2, OK)


# jet_multi_into's workspace: per chain i (row i of each 3 x 3 slot) the elbow b_i, forearm
# vector D_i = P + r e_i - b_i, elbow rate directions T1_i = d b_i / d theta_i and T2_i =
# d T1_i / d theta_i, the closure inverse D^-1, the forearm frame (v_i, n_i, x_i), the rod's
# y axis ny_i, the last rate row's elbow velocity and acceleration (generalised_forces then
# keeps its adjoint there), |v_i x u_i| and scratch.
W_B, W_D, W_T1, W_T2, W_DINV, W_V, W_N, W_X, W_NY, W_BD, W_BDD, W_SCALARS = range(12)
JET_WORK = 12


@njit(cache=True)
def jet_work():
    return np.zeros((JET_WORK, 3, 3))


@njit(cache=True)
def _rates(c0, c1, c2, d0, d1, d2, dd0, dd1, dd2):
    """Angular velocity and acceleration (world) of the frame with columns c_k:
    omega = 1/2 sum_k c_k x c_k', alpha = 1/2 sum_k c_k x c_k''."""
    w = scale3(0.5, add3(add3(tcross3(c0, d0), tcross3(c1, d1)), tcross3(c2, d2)))
    a = scale3(0.5, add3(add3(tcross3(c0, dd0), tcross3(c1, dd1)), tcross3(c2, dd2)))
    return w, a


@njit(cache=True)
def _arm_poses(theta, P, linkage, pose, work):
    """Arm poses, the platform's, and the closure quantities of every chain (b, D, T1, T2,
    D^-1 into work); returns the status (SINGULAR when D is)."""
    geo, E, U = linkage
    R, La, Lf, r = geo[0], geo[1], geo[2], geo[4]
    pos, Rm = pose
    zhat = (0.0, 0.0, 1.0)
    b, D, T1, T2, Dinv = work[W_B], work[W_D], work[W_T1], work[W_T2], work[W_DINV]
    Pv = tuple3(P)
    for i in range(3):
        c, sn = np.cos(theta[i]), np.sin(theta[i])
        e = tuple3(E[i])
        u = tuple3(U[i])
        xa = sub3(scale3(c, e), scale3(sn, zhat))
        za = add3(scale3(sn, e), scale3(c, zhat))
        a = scale3(R, e)
        bi = axpy3(La, xa, a)
        put3(b, i, bi)
        put3(D, i, sub3(axpy3(r, e, Pv), bi))
        put3(T1, i, scale3(La, sub3(scale3(-sn, e), scale3(c, zhat))))
        put3(T2, i, scale3(-La, xa))
        put3(pos, i, a)
        put_frame(Rm, i, xa, u, za)
    det = inv3_into(D, Dinv)
    if abs(det) < SINGULAR_TOL * Lf * Lf * Lf:
        return SINGULAR
    put3(pos, PLATFORM, Pv)
    for k in range(3):
        for k2 in range(3):
            Rm[PLATFORM, k, k2] = 1.0 if k == k2 else 0.0
    return OK


@njit(cache=True)
def _forearm_poses(linkage, pose, work):
    """Forearm and rod poses, and their frames (v, n, x, ny, |v x u|) into work; returns the
    status (FOREARM_PARALLEL when a forearm is parallel to its motor axis)."""
    geo, _, U = linkage
    Lf, w, s = geo[2], geo[3], geo[5]
    pos, Rm = pose
    inv = 1.0 / Lf
    b, D = work[W_B], work[W_D]
    V_, N_, X_, NY, SM = work[W_V], work[W_N], work[W_X], work[W_NY], work[W_SCALARS, 0]
    for i in range(3):
        u = tuple3(U[i])
        v = scale3(inv, tuple3(D[i]))
        m = tcross3(v, u)
        sm = np.sqrt(dot3(m, m))
        if sm < SINGULAR_TOL:
            return FOREARM_PARALLEL
        n = scale3(1.0 / sm, m)
        x = tcross3(v, n)
        ny = tcross3(n, u)
        put3(V_, i, v)
        put3(N_, i, n)
        put3(X_, i, x)
        put3(NY, i, ny)
        SM[i] = sm
        bi = tuple3(b[i])
        for j in range(2):
            f = FIRST_FOREARM + 2 * i + j
            sg = -0.5 * w if j == 0 else 0.5 * w
            put3(pos, f, axpy3(0.5 * Lf, v, axpy3(sg, u, bi)))
            put_frame(Rm, f, x, v, n)
        for kk in range(2):
            rr = FIRST_ROD + 2 * i + kk
            put3(pos, rr, axpy3(s if kk == 0 else Lf - s, v, bi))
            put_frame(Rm, rr, u, ny, n)
    return OK


@njit(cache=True)
def _platform_rates(kd, second, U, inputs, rates, work):
    """Rate row kd of the arms (elbow rates bd, bdd into work) and of the platform, by the
    differentiated closure D Pd = (D_i . bd_i); returns (Pd, Pdd) of the row."""
    thd, thdd = inputs.thd[kd], inputs.thdd[kd]
    apd, apdd = inputs.apd[kd], inputs.apdd[kd]
    vel, omg, acc, alp = rates.vel[kd], rates.omg[kd], rates.acc[kd], rates.alp[kd]
    D, T1, T2, Dinv = work[W_D], work[W_T1], work[W_T2], work[W_DINV]
    bd, bdd, rhs = work[W_BD], work[W_BDD], work[W_SCALARS, 1]
    z3 = (0.0, 0.0, 0.0)
    for i in range(3):
        t1 = tuple3(T1[i])
        bdi = axpy3(thd[i], t1, tuple3(apd[i]))
        bddi = axpy3(thd[i] * thd[i], tuple3(T2[i]), axpy3(thdd[i], t1, tuple3(apdd[i]))) if second else z3
        put3(bd, i, bdi)
        put3(bdd, i, bddi)
        rhs[i] = dot3(D[i], bdi)
        u = tuple3(U[i])
        put3(vel, i, tuple3(apd[i]))
        put3(acc, i, tuple3(apdd[i]) if second else z3)
        put3(omg, i, scale3(thd[i], u))
        put3(alp, i, scale3(thdd[i], u) if second else z3)
    Pdv = (dot3(Dinv[0], rhs), dot3(Dinv[1], rhs), dot3(Dinv[2], rhs))
    Pddv = z3
    if second:
        for i in range(3):
            rel = sub3(Pdv, tuple3(bd[i]))
            rhs[i] = dot3(D[i], bdd[i]) - dot3(rel, rel)
        Pddv = (dot3(Dinv[0], rhs), dot3(Dinv[1], rhs), dot3(Dinv[2], rhs))
    put3(rates.pd, kd, Pdv)
    put3(rates.pdd, kd, Pddv)
    put3(vel, PLATFORM, Pdv)
    put3(acc, PLATFORM, Pddv)
    put3(omg, PLATFORM, z3)  # the platform keeps its orientation
    put3(alp, PLATFORM, z3)
    return Pdv, Pddv


@njit(cache=True)
def _forearm_rates(kd, second, Pdv, Pddv, linkage, rates, work):
    """Rate row kd of the forearms and rods from the elbow and platform rates: the forearm
    direction v = (P + r e - b) / Lf and the rod normal n = unit(v x u) differentiated."""
    geo, _, U = linkage
    Lf, s = geo[2], geo[5]
    rods = geo[RODS_SLOT] > 0.5
    inv = 1.0 / Lf
    vel, omg, acc, alp = rates.vel[kd], rates.omg[kd], rates.acc[kd], rates.alp[kd]
    z3 = (0.0, 0.0, 0.0)
    for i in range(3):
        u = tuple3(U[i])
        v, n, x = tuple3(work[W_V, i]), tuple3(work[W_N, i]), tuple3(work[W_X, i])
        ny, sm = tuple3(work[W_NY, i]), work[W_SCALARS, 0, i]
        bdi, bddi = tuple3(work[W_BD, i]), tuple3(work[W_BDD, i])
        vd = scale3(inv, sub3(Pdv, bdi))
        md = tcross3(vd, u)
        # n = m / |m| differentiated twice (|m|' = n . m')
        sd = dot3(n, md)
        nd = scale3(1.0 / sm, sub3(md, scale3(sd, n)))
        xd = add3(tcross3(vd, n), tcross3(v, nd))
        if second:
            vdd = scale3(inv, sub3(Pddv, bddi))
            mdd = tcross3(vdd, u)
            sdd = dot3(nd, md) + dot3(n, mdd)
            ndd = scale3(1.0 / sm, sub3(sub3(mdd, scale3(2.0 * sd, nd)), scale3(sdd, n)))
            xdd = add3(add3(tcross3(vdd, n), scale3(2.0, tcross3(vd, nd))), tcross3(v, ndd))
            wf, af = _rates(x, v, n, xd, vd, nd, xdd, vdd, ndd)
            wr, ar = _rates(u, ny, n, z3, tcross3(nd, u), nd, z3, tcross3(ndd, u), ndd)
        else:
            vdd = z3
            wf = scale3(0.5, add3(add3(tcross3(x, xd), tcross3(v, vd)), tcross3(n, nd)))
            wr = scale3(0.5, add3(tcross3(ny, tcross3(nd, u)), tcross3(n, nd)))
            af = ar = z3
        if not rods:  # no spin: omega = v x v', alpha = v x v'' (v . v' = 0 keeps it normal to v)
            wf = tcross3(v, vd)
            af = tcross3(v, vdd) if second else z3
        for j in range(2):
            f = FIRST_FOREARM + 2 * i + j
            put3(vel, f, axpy3(0.5 * Lf, vd, bdi))
            put3(acc, f, axpy3(0.5 * Lf, vdd, bddi))
            put3(omg, f, wf)
            put3(alp, f, af)
        for kk in range(2):
            rr = FIRST_ROD + 2 * i + kk
            ds = s if kk == 0 else Lf - s
            put3(vel, rr, axpy3(ds, vd, bdi))
            put3(acc, rr, axpy3(ds, vdd, bddi))
            put3(omg, rr, wr)
            put3(alp, rr, ar)


@njit(cache=True)
def jet_multi_into(theta, P, linkage, inputs, pose, rates, acc_rows, work):
    """Pose of all 16 bodies at motor angles theta, and their velocities and accelerations
    for K sets of input rates at once (the pose-dependent part is computed once).

    ``inputs`` (RateInputs): the K rate sets; P: platform centre consistent with theta
    (fk_point). Writes ``pose`` (Pose) and ``rates`` (Rates, K rows) -- every entry, so
    the outputs may be reused workspace -- and returns the status (jet_multi allocates
    them). Accelerations are computed for the first ``acc_rows`` rate sets only (zero for
    the others: a partial velocity needs none; an int64, not a literal, so that every
    caller shares one compilation). ``work`` (jet_work()): the pose-dependent per-chain
    quantities, left there for generalised_forces (its layout: the W_* indices).
    """
    st = _arm_poses(theta, P, linkage, pose, work)
    if st != OK:
        return st
    st = _forearm_poses(linkage, pose, work)
    if st != OK:
        return st
    for kd in range(inputs.thd.shape[0]):
        second = kd < acc_rows  # accelerations wanted for this row (partial-velocity rows need none)
        Pdv, Pddv = _platform_rates(kd, second, linkage.U, inputs, rates, work)
        _forearm_rates(kd, second, Pdv, Pddv, linkage, rates, work)
    return OK


@njit(cache=True)
def jet_multi(theta, P, linkage, inputs):
    """jet_multi_into with fresh outputs, accelerations of every rate set: (pose, rates,
    status)."""
    K = inputs.thd.shape[0]
    pose = Pose(np.zeros((N_BODIES, 3)), np.zeros((N_BODIES, 3, 3)))
    rates = rate_buffers(K)
    st = jet_multi_into(theta, P, linkage, inputs, pose, rates, K, jet_work())
    return pose, rates, st


@njit(cache=True)
def rate_buffers(K):
    """Zeroed Rates of K rate rows for jet_multi_into (K an int64: see jet_multi_into)."""
    return Rates(np.zeros((K, N_BODIES, 3)), np.zeros((K, N_BODIES, 3)), np.zeros((K, N_BODIES, 3)),
                 np.zeros((K, N_BODIES, 3)), np.zeros((K, 3)), np.zeros((K, 3)))


def body_buffers(T: int) -> BodyStates:
    """Poses, rotations and the four rate arrays of all bodies over T samples, for the
    trajectory kernels to fill: C-contiguous views of one NumPy block, uninitialised (the
    kernels write every entry). Why one block: glibc raises its mmap and trim thresholds to
    the largest block freed, so six separate arrays (the largest 3.5 MB of the 9 MB for the
    3 s paper path) were given back to the system after every run and page-faulted in again
    (measured: several times slower a run); numba's own allocation of them cost the same."""
    n3 = T * N_BODIES * 3
    block = np.empty(12 * n3)
    pos = block[:n3].reshape(T, N_BODIES, 3)
    Rm = block[n3:4 * n3].reshape(T, N_BODIES, 3, 3)
    rates = tuple(block[(4 + k) * n3:(5 + k) * n3].reshape(T, N_BODIES, 3) for k in range(4))
    return BodyStates(pos, Rm, *rates)


@njit(cache=True)
def rate_inputs(K):
    """Zeroed RateInputs of K rows."""
    return RateInputs(np.zeros((K, 3)), np.zeros((K, 3)), np.zeros((K, 3, 3)), np.zeros((K, 3, 3)))


@njit(cache=True)
def motion_workspace():
    """Workspace of motion_jet: one rate row (the motion itself), no pivot motion."""
    one = np.int64(1)
    return MotionWorkspace(rate_inputs(one), rate_buffers(one), jet_work())


@njit(cache=True)
def motion_jet(theta, thd, thdd, linkage, pose, mws):
    """Poses (into pose) and the motion's rates (row 0 of mws.rates) at one sample of a
    motor-angle motion; returns the status."""
    P, st = fk_point(theta, linkage.geo, linkage.E)
    if st != OK:
        return st
    mws.inputs.thd[0] = thd
    mws.inputs.thdd[0] = thdd
    return jet_multi_into(theta, P, linkage, mws.inputs, pose, mws.rates, np.int64(1), mws.work)


@njit(cache=True)
def store_motion(st, mws, states, n):
    """One sample's rates from motion_jet's workspace into row n of a trajectory's
    BodyStates; every row of the sample zero when its status is not OK."""
    if st == OK:
        r = mws.rates
        states.vel[n], states.omg[n], states.acc[n], states.alp[n] = r.vel[0], r.omg[0], r.acc[0], r.alp[0]
    else:
        states.pos[n], states.rot[n], states.vel[n] = 0.0, 0.0, 0.0
        states.omg[n], states.acc[n], states.alp[n] = 0.0, 0.0, 0.0


@njit(cache=True)
def sample_pose(states, n):
    """Row n of a trajectory's BodyStates as the Pose jet_multi_into writes into."""
    return Pose(states.pos[n], states.rot[n])


@njit(cache=True)
def bodies_traj(theta, thd, thdd, linkage, states):
    """Poses and twists of all bodies along a motor-angle trajectory into ``states``
    (BodyStates, body_buffers; zero at a sample whose status is not OK), one workspace for
    all samples. Returns the status."""
    T = theta.shape[0]
    status = np.zeros(T, dtype=np.int64)
    mws = motion_workspace()
    for n in range(T):
        st = motion_jet(theta[n], thd[n], thdd[n], linkage, sample_pose(states, n), mws)
        status[n] = st
        store_motion(st, mws, states, n)
    return status


# ik_traj and fk_traj share their shape (a per-sample loop with a status): a loop that took the
# sample kernel as an argument would dispatch through a function pointer at every sample.
@njit(cache=True)
def ik_traj(P, geo, E):
    T = P.shape[0]
    out = np.zeros((T, 3))
    status = np.zeros(T, dtype=np.int64)
    for n in range(T):
        status[n] = ik_into(P[n], geo, E, out[n])
    return out, status


@njit(cache=True)
def fk_traj(theta, geo, E):
    T = theta.shape[0]
    out = np.zeros((T, 3))
    status = np.zeros(T, dtype=np.int64)
    for n in range(T):
        p, st = fk_point(theta[n], geo, E)
        out[n, 0], out[n, 1], out[n, 2] = p
        status[n] = st
    return out, status


@njit(cache=True)
def _arm(theta_i, e, geo):
    """Arm axis xa, elbow b and the elbow's rate direction t1 = d b / d theta of one chain
    (e: its azimuth unit vector as a tuple)."""
    R, La = geo[0], geo[1]
    c, sn = np.cos(theta_i), np.sin(theta_i)
    xa = (c * e[0], c * e[1], c * e[2] - sn)
    b = axpy3(La, xa, scale3(R, e))
    t1 = (-La * sn * e[0], -La * sn * e[1], -La * (sn * e[2] + c))
    return xa, b, t1


@njit(cache=True)
def motor_rates_traj(P, Pd, Pdd, theta, geo, E):
    """Motor velocities and accelerations for a platform path (P, Pd, Pdd) with IK angles
    theta: differentiated closure d_i . (P - b_i) terms, exact."""
    La, Lf, r = geo[1], geo[2], geo[4]
    T = P.shape[0]
    thd = np.zeros((T, 3))
    thdd = np.zeros((T, 3))
    status = np.zeros(T, dtype=np.int64)
    for n in range(T):
        Pn, Pdn, Pddn = tuple3(P[n]), tuple3(Pd[n]), tuple3(Pdd[n])
        for i in range(3):
            e = tuple3(E[i])
            xa, b, t1 = _arm(theta[n, i], e, geo)
            t2 = scale3(-La, xa)
            d = sub3(axpy3(r, e, Pn), b)
            dt = dot3(d, t1)
            if abs(dt) < SINGULAR_TOL * Lf * La:
                status[n] = SINGULAR
                break
            w = dot3(d, Pdn) / dt
            rel = sub3(Pdn, scale3(w, t1))
            thd[n, i] = w
            thdd[n, i] = (dot3(d, Pddn) + dot3(rel, rel) - w * w * dot3(d, t2)) / dt
    return thd, thdd, status


@njit(cache=True)
def singularity_traj(theta, geo, E):
    """kinematics.singularity_measures along a trajectory: transmission (T, 3) =
    |d_i . t_i| / (L_f L_a) and platform (T,) = |det(D / L_f)| of the forearm vectors d_i =
    P + r e_i - b_i, with P from fk_point; status per sample (FK's)."""
    La, Lf, r = geo[1], geo[2], geo[4]
    T = theta.shape[0]
    tr = np.zeros((T, 3))
    pl = np.zeros(T)
    status = np.zeros(T, dtype=np.int64)
    for n in range(T):
        Pn, st = fk_point(theta[n], geo, E)
        status[n] = st
        if st != OK:
            continue
        e0, e1, e2 = tuple3(E[0]), tuple3(E[1]), tuple3(E[2])
        _, b0, t0 = _arm(theta[n, 0], e0, geo)
        _, b1, t1 = _arm(theta[n, 1], e1, geo)
        _, b2, t2 = _arm(theta[n, 2], e2, geo)
        d0, d1, d2 = sub3(axpy3(r, e0, Pn), b0), sub3(axpy3(r, e1, Pn), b1), sub3(axpy3(r, e2, Pn), b2)
        tr[n, 0] = abs(dot3(d0, t0)) / (Lf * La)
        tr[n, 1] = abs(dot3(d1, t1)) / (Lf * La)
        tr[n, 2] = abs(dot3(d2, t2)) / (Lf * La)
        pl[n] = abs(dot3(d0, tcross3(d1, d2))) / (Lf * Lf * Lf)
    return tr, pl, status
