"""Compiled step loop of the reference DAE (engines/reference.py): the accelerations of the
augmented system and the DOP853 integration between two samples, in numba.

The equations are those of reference.py (same assembly in dae_kernels, same kept rows, same
multipliers); what is compiled is the loop around them:

* ``accelerations``: the augmented matrix K = [[M, Phi_q^T], [Phi_q, 0]] solved by iterative
  refinement on an inverse of an earlier K (the state moves little between two stages, so
  each refinement gains ~3 digits at the cost of two matrix-vector products instead of an
  O(n^3) factorisation), started from the previous solve's solution. The refinement runs to
  the rounding level of the residual and the inverse is rebuilt whenever it contracts too
  slowly, so the result is the solution of the current K to working precision, as a fresh LU
  gives. The earlier K's inverse is kept by block elimination: per body the 8 x 8 block of
  its coordinates and its Euler-parameter normalisation, and the Schur complement over the
  joint rows (~95 x 95), so applying it costs a quarter of a dense inverse of K (~220 x
  220).
* ``dop853_segment``: scipy's DOP853 (solve_ivp) as it runs on one sample interval -- the
  same tableau, initial-step selection, error norm and step control (scipy 1.11+ rk.py) --
  so the compiled run takes the steps the Python one takes.
* a prescribed motion (Python) is evaluated beforehand at the stage times of a one-step-per-
  sample run, the steps DOP853 takes at these tolerances, and read from a quintic Hermite
  table (16 points per sample, error ~1e-12 rad/s^2 in the accelerations) at any other time
  (a rejected step, the initial-step probe).
"""

from __future__ import annotations

import numpy as np
from numba import njit
# The DOP853 tableau that solve_ivp uses (the Python loop takes the same steps): scipy keeps
# these coefficients in a private module only; they are data, read as they are.
from scipy.integrate._ivp import dop853_coefficients as _dop

from .dae_kernels import NB, NQ, assemble, assemble_into, gmat, mass_forces_into, rot
from .model.layout import COULOMB, COULOMB_SCALE, VISCOUS

REF_SUBSAMPLES = 16  # Hermite nodes per sample interval of a prescribed motion
LOCAL = 8  # a body's block in the elimination: its 7 coordinates and its normalisation multiplier
REFINE_TOL = 1e-13  # refinement stops when a correction is below this x |x| (rounding)
# A new inverse by blocks costs ~0.45 ms (the dense inverse of the 221 x 221 K took 1.8 ms;
# LAPACK's LU with triangular solves: 0.55 ms to factor but 16 us per iteration), an
# iteration a few us: the inverse is kept while the corrections shrink by REFINE_CONTRACTION
# per iteration. Each solve starts from the previous solve's solution (the stages of one step
# lie within a sample interval): 1 s of the paper path took 65.6k iterations and 8 rebuilds so,
# against 81.7k and 18 started from the earlier inverse applied to b. With that start,
# REBUILD_AFTER 5 took 58.1k iterations and 24 rebuilds, 4: 49.9k and 148, 6: 65.6k and 8;
# at ~4 us an iteration and 0.45 ms a rebuild, 5 is the cheapest.
REFINE_MAX = 40
REFINE_CONTRACTION = 0.8
REBUILD_AFTER = 5  # a solve that needed more iterations renews the inverse for the next
STAGNATION_TOL = 1e-12  # ... which is the rounding floor below this x |x|, else the inverse is rebuilt

# scipy's DOP853 (rk.py) and its step control
N_STAGES = _dop.N_STAGES
# dop853_segment's status (the integrator's own; kinematic statuses are layout.Status)
SEGMENT_OK, STEP_TOO_SMALL, STALLED = 0, 1, 2
A = np.ascontiguousarray(_dop.A[:N_STAGES, :N_STAGES])
B = np.ascontiguousarray(_dop.B)
C = np.ascontiguousarray(_dop.C[:N_STAGES])
E3 = np.ascontiguousarray(_dop.E3)
E5 = np.ascontiguousarray(_dop.E5)
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
ORDER_ERROR = 7  # DOP853.error_estimator_order
ERROR_EXPONENT = -1.0 / (ORDER_ERROR + 1)


@njit(cache=True)
def hermite5(tab_q, tab_qd, tab_qdd, t0, dt, t):
    """(q, qd, qdd) (3,) at t from the quintic Hermite interpolant of the table rows."""
    G = tab_q.shape[0]
    k = int(np.floor((t - t0) / dt))
    if k < 0:
        k = 0
    if k > G - 2:
        k = G - 2
    s = (t - t0) / dt - k
    s2, s3, s4, s5 = s * s, s * s * s, s ** 4, s ** 5
    h00 = 1 - 10 * s3 + 15 * s4 - 6 * s5
    h10 = s - 6 * s3 + 8 * s4 - 3 * s5
    h20 = 0.5 * s2 - 1.5 * s3 + 1.5 * s4 - 0.5 * s5
    h01 = 10 * s3 - 15 * s4 + 6 * s5
    h11 = -4 * s3 + 7 * s4 - 3 * s5
    h21 = 0.5 * s3 - s4 + 0.5 * s5
    d00 = (-30 * s2 + 60 * s3 - 30 * s4) / dt
    d10 = (1 - 18 * s2 + 32 * s3 - 15 * s4) / dt
    d20 = (s - 4.5 * s2 + 6 * s3 - 2.5 * s4) / dt
    d01 = (30 * s2 - 60 * s3 + 30 * s4) / dt
    d11 = (-12 * s2 + 28 * s3 - 15 * s4) / dt
    d21 = (1.5 * s2 - 4 * s3 + 2.5 * s4) / dt
    e00 = (-60 * s + 180 * s2 - 120 * s3) / (dt * dt)
    e10 = (-36 * s + 96 * s2 - 60 * s3) / (dt * dt)
    e20 = (1 - 9 * s + 18 * s2 - 10 * s3) / (dt * dt)
    e01 = (60 * s - 180 * s2 + 120 * s3) / (dt * dt)
    e11 = (-24 * s + 84 * s2 - 60 * s3) / (dt * dt)
    e21 = (3 * s - 12 * s2 + 10 * s3) / (dt * dt)
    out = np.empty((3, 3))
    for i in range(3):
        y0, y1 = tab_q[k, i], tab_q[k + 1, i]
        v0, v1 = tab_qd[k, i] * dt, tab_qd[k + 1, i] * dt
        a0, a1 = tab_qdd[k, i] * dt * dt, tab_qdd[k + 1, i] * dt * dt
        out[0, i] = h00 * y0 + h10 * v0 + h20 * a0 + h01 * y1 + h11 * v1 + h21 * a1
        out[1, i] = d00 * y0 + d10 * v0 + d20 * a0 + d01 * y1 + d11 * v1 + d21 * a1
        out[2, i] = e00 * y0 + e10 * v0 + e20 * a0 + e01 * y1 + e11 * v1 + e21 * a1
    return out


@njit(cache=True)
def reference_at(tab_q, tab_qd, tab_qdd, tab_t0, tab_dt, stage_q, Ts, t):
    """The prescribed motion at t: exactly from ``stage_q`` (N, N_STAGES + 1, 3, 3) when t
    is a stage time t_n + C[s] Ts of a one-step-per-sample DOP853 run (what the integrator
    takes at these tolerances), else from the Hermite table."""
    n = int(np.floor((t - tab_t0) / Ts + 1e-9))
    if 0 <= n < stage_q.shape[0]:
        frac = (t - tab_t0 - n * Ts) / Ts
        for s in range(N_STAGES):
            if abs(frac - C[s]) < 1e-9:
                return stage_q[n, s]
        if abs(frac - 1.0) < 1e-9:
            return stage_q[n, N_STAGES]
    return hermite5(tab_q, tab_qd, tab_qdd, tab_t0, tab_dt, t)


@njit(cache=True)
def arm_rates(q, qd, E, U):
    """Motor angles and velocities read from the arms' coordinates (reference._arm_rates)."""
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
def _friction(joint, thd):
    out = np.empty(3)
    for i in range(3):
        out[i] = joint[VISCOUS + i] * thd[i] + joint[COULOMB + i] * np.tanh(thd[i] / joint[COULOMB_SCALE])
    return out


@njit(cache=True)
def _kmul(K, x, rows_bodies, nq):
    """K @ x for the augmented matrix's fixed pattern: the block-diagonal mass matrix and,
    per constraint row, the columns of the (at most two) bodies it touches."""
    n = K.shape[0]
    y = np.zeros(n)
    for b in range(NB):
        o = 7 * b
        for c in range(3):
            y[o + c] = K[o + c, o + c] * x[o + c]
        for r in range(4):
            acc = 0.0
            for c in range(4):
                acc += K[o + 3 + r, o + 3 + c] * x[o + 3 + c]
            y[o + 3 + r] = acc
    for r in range(n - nq):
        lam = x[nq + r]
        acc = 0.0
        for k in range(2):
            body = rows_bodies[r, k]
            if body < 0:
                continue
            for c in range(7 * body, 7 * body + 7):
                v = K[nq + r, c]
                acc += v * x[c]
                y[c] += v * lam
        y[nq + r] = acc
    return y


@njit(cache=True)
def _joint_blocks(row_bodies):
    """(joint row j, body) of every body each joint row (the kept rows after the NB
    normalisations) touches: the nonzero 7-column blocks of C."""
    nc = row_bodies.shape[0] - NB
    out = np.empty((2 * nc, 2), dtype=np.int64)
    n = 0
    for j in range(nc):
        for k in range(2):
            if row_bodies[NB + j, k] >= 0:
                out[n, 0], out[n, 1] = j, row_bodies[NB + j, k]
                n += 1
    return out[:n]


@njit(cache=True)
def _factor(K, Kold, Binv, Sinv, blocks):
    """Keep K (as Kold) and its inverse by block elimination: Binv (NB, 8, 8) the inverses of
    the bodies' blocks [[M_b, n_b^T], [n_b, 0]] (n_b: the body's normalisation row, the b-th
    kept row), Sinv the inverse of the Schur complement C B^-1 C^T over the joint rows
    (``blocks``: _joint_blocks)."""
    Kold[:, :] = K
    nc = K.shape[0] - NQ - NB
    L = np.zeros((LOCAL, LOCAL))
    for bd in range(NB):
        o = 7 * bd
        L[:7, :7] = K[o:o + 7, o:o + 7]
        L[:7, 7] = K[o:o + 7, NQ + bd]
        L[7, :7] = K[NQ + bd, o:o + 7]
        L[7, 7] = 0.0
        Binv[bd] = np.linalg.inv(L)
    Y = np.zeros((len(blocks), LOCAL))  # B^-1 C_jb^T of each block
    c = np.zeros(LOCAL)
    for p in range(len(blocks)):
        j, body = blocks[p, 0], blocks[p, 1]
        c[:7] = K[NQ + NB + j, 7 * body:7 * body + 7]
        Y[p] = Binv[body] @ c
    S = np.zeros((nc, nc))  # S_ij = sum over the bodies both rows touch of C_ib B_b^-1 C_jb^T
    for p in range(len(blocks)):
        j, bj = blocks[p, 0], blocks[p, 1]
        for p2 in range(len(blocks)):
            if blocks[p2, 1] != bj:
                continue
            i = blocks[p2, 0]
            acc = 0.0
            for cc in range(7):
                acc += K[NQ + NB + i, 7 * bj + cc] * Y[p, cc]
            S[i, j] += acc
    Sinv[:, :] = np.linalg.inv(S)


@njit(cache=True)
def _apply_inverse(Kold, Binv, Sinv, blocks, r):
    """Kold^-1 r by block elimination (_factor): z = B^-1 (r1 - C^T mu), mu = S^-1 (C B^-1 r1 - r2)."""
    n = Kold.shape[0]
    W = np.zeros((NB, LOCAL))  # small products written out: a BLAS call per 8 x 8 block costs more
    for bd in range(NB):
        o = 7 * bd
        for i in range(LOCAL):
            acc = Binv[bd, i, 7] * r[NQ + bd]
            for cc in range(7):
                acc += Binv[bd, i, cc] * r[o + cc]
            W[bd, i] = acc
    t = -r[NQ + NB:]  # C w - r2
    for p in range(len(blocks)):
        j, body = blocks[p, 0], blocks[p, 1]
        for cc in range(7):
            t[j] += Kold[NQ + NB + j, 7 * body + cc] * W[body, cc]
    mu = Sinv @ t
    G = np.zeros((NB, LOCAL))  # C^T mu
    for p in range(len(blocks)):
        j, body = blocks[p, 0], blocks[p, 1]
        for cc in range(7):
            G[body, cc] += Kold[NQ + NB + j, 7 * body + cc] * mu[j]
    x = np.empty(n)
    for bd in range(NB):
        for i in range(LOCAL):
            acc = W[bd, i]
            for cc in range(7):
                acc -= Binv[bd, i, cc] * G[bd, cc]
            if i < 7:
                x[7 * bd + i] = acc
            else:
                x[NQ + bd] = acc
    x[NQ + NB:] = mu
    return x


def workspace(row_bodies, n_assembled: int) -> tuple:
    """The solves' state for one run over kept rows with these bodies (reference._kept) and
    ``n_assembled`` rows of Phi_q: (earlier K, flags [valid, rebuilds, iterations, has a
    previous solution], K, the bodies' block inverses, the Schur complement's inverse, the
    zeroed Phi_q buffer of assemble_into, the joint blocks (_joint_blocks), fixed for the run,
    the previous solve's solution)."""
    nk = NQ + len(row_bodies)
    nc = len(row_bodies) - NB
    return (np.zeros((nk, nk)), np.zeros(4), np.zeros((nk, nk)), np.zeros((NB, LOCAL, LOCAL)), np.zeros((nc, nc)),
            np.zeros((n_assembled, NQ)), _joint_blocks(row_bodies), np.zeros(nk))


@njit(cache=True)
def _refined_solve(K, b, state, row_bodies):
    """x with K x = b by iterative refinement on the inverse of an earlier K, rebuilt when
    needed, from the previous solution (state: workspace()'s earlier K, block inverses, Schur
    inverse, flags, joint blocks and previous solution, as accelerations passes them)."""
    Kold, Binv, Sinv, flags, blocks, xprev = state
    for attempt in range(2):
        if flags[0] == 0.0:
            _factor(K, Kold, Binv, Sinv, blocks)
            flags[0] = 1.0
            flags[1] += 1.0
        if flags[3] == 1.0 and attempt == 0:
            x = xprev.copy()  # the previous solve's solution: closer than Kold^-1 b (see above)
        else:
            x = _apply_inverse(Kold, Binv, Sinv, blocks, b)
        prev = np.inf
        ok = False
        for it in range(REFINE_MAX):
            flags[2] += 1.0
            dx = _apply_inverse(Kold, Binv, Sinv, blocks, b - _kmul(K, x, row_bodies, NQ))
            x += dx
            nd = np.abs(dx).max()
            nx = np.abs(x).max()
            if nd <= REFINE_TOL * nx:
                ok = True
                break
            if nd > REFINE_CONTRACTION * prev and it > 0:
                # no longer contracting: at the rounding floor of the residual (done), or the
                # inverse is too far from this K (rebuild)
                ok = nd <= STAGNATION_TOL * nx
                break
            prev = nd
        if ok and it + 1 > REBUILD_AFTER:
            flags[0] = 0.0  # converged, but slowly: the next call starts from a new inverse
        if ok or attempt == 1:
            if ok and np.isfinite(x).all():
                xprev[:] = x
                flags[3] = 1.0
            else:
                flags[3] = 0.0  # no start from a solution that is not one (a rejected trial's NaN)
            return x
        flags[0] = 0.0  # contracting too slowly: a new inverse of this K
    return x


@njit(cache=True)
def accelerations(q, qd, t, kinematic, tau, tab_q, tab_qd, tab_qdd, tab_t0, tab_dt, stage_q, Ts, pt_i, pt_si, pt_j,
                  pt_sj, dt_i, dt_h, dt_j, dt_f, rows, row_bodies, m, Jb, g, U, E, joint, state):
    """(qdd (NQ,), lambda) of the augmented system at (q, qd, t), as reference._solve.
    ``row_bodies`` (rows, 2): the bodies each kept row touches (-1: none), the only columns
    of Phi_q it can fill; ``state``: workspace()."""
    Kold, flags, K, Binv, Sinv, Jbuf, blocks, xprev = state
    if kinematic:
        ref = reference_at(tab_q, tab_qd, tab_qdd, tab_t0, tab_dt, stage_q, Ts, t)
        phi, Jf, gam, _ = assemble_into(q, qd, pt_i, pt_si, pt_j, pt_sj, dt_i, dt_h, dt_j, dt_f, True, ref, E, Jbuf)
        tm = np.zeros(3)
    else:
        ref = np.zeros((3, 3))
        phi, Jf, gam, _ = assemble_into(q, qd, pt_i, pt_si, pt_j, pt_sj, dt_i, dt_h, dt_j, dt_f, False, ref, E, Jbuf)
        _, thd = arm_rates(q, qd, E, U)
        tm = tau - _friction(joint, thd)
    nr = rows.shape[0]
    n = NQ + nr
    b = np.empty(n)
    mass_forces_into(K, b, q, qd, m, Jb, g, tm, U)
    for r in range(nr):
        row = rows[r]
        for k in range(2):
            body = row_bodies[r, k]
            if body < 0:
                continue
            for c in range(7 * body, 7 * body + 7):
                v = Jf[row, c]
                K[NQ + r, c] = v
                K[c, NQ + r] = v
        b[NQ + r] = gam[row]
    x = _refined_solve(K, b, (Kold, Binv, Sinv, flags, blocks, xprev), row_bodies)
    return x[:NQ].copy(), x[NQ:].copy()


@njit(cache=True)
def _rhs(t, y, kinematic, tau, tab_q, tab_qd, tab_qdd, tab_t0, tab_dt, stage_q, Ts, pt_i, pt_si, pt_j, pt_sj, dt_i,
         dt_h, dt_j, dt_f, rows, row_bodies, m, Jb, g, U, E, joint, state):
    a, _ = accelerations(y[:NQ], y[NQ:], t, kinematic, tau, tab_q, tab_qd, tab_qdd, tab_t0, tab_dt, stage_q, Ts, pt_i,
                         pt_si, pt_j, pt_sj, dt_i, dt_h, dt_j, dt_f, rows, row_bodies, m, Jb, g, U, E, joint, state)
    out = np.empty(2 * NQ)
    out[:NQ] = y[NQ:]
    out[NQ:] = a
    return out


@njit(cache=True)
def _rms(x):
    return np.sqrt(np.sum(x * x) / x.size)


@njit(cache=True)
def dop853_segment(t0, t1, y0, rtol, atol, max_nfev, kinematic, tau, tab_q, tab_qd, tab_qdd, tab_t0, tab_dt,
                   stage_q, Ts, pt_i, pt_si, pt_j, pt_sj, dt_i, dt_h, dt_j, dt_f, rows, row_bodies, m, Jb, g, U, E,
                   joint, state):
    """solve_ivp(method="DOP853", rtol, atol) from t0 to t1 (one sample interval).
    Returns (y(t1), nfev, status): SEGMENT_OK, STEP_TOO_SMALL, or STALLED after more than
    max_nfev evaluations (the reference's stall guard)."""
    args = (kinematic, tau, tab_q, tab_qd, tab_qdd, tab_t0, tab_dt, stage_q, Ts, pt_i, pt_si, pt_j, pt_sj, dt_i,
            dt_h, dt_j, dt_f, rows, row_bodies, m, Jb, g, U, E, joint, state)
    n = y0.size
    y = y0.copy()
    t = t0
    f = _rhs(t, y, *args)
    nfev = 1
    # select_initial_step (scipy _ivp/common.py)
    interval = abs(t1 - t0)
    scale = atol + np.abs(y) * rtol
    d0 = _rms(y / scale)
    d1 = _rms(f / scale)
    if d0 < 1e-5 or d1 < 1e-5:
        h0 = 1e-6
    else:
        h0 = 0.01 * d0 / d1
    h0 = min(h0, interval)
    f1 = _rhs(t0 + h0, y + h0 * f, *args)
    nfev += 1
    d2 = _rms((f1 - f) / scale) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / (ORDER_ERROR + 1))
    h_abs = min(100 * h0, h1, interval)
    K = np.empty((N_STAGES + 1, n))
    while True:
        if t == t1:
            return y, nfev, SEGMENT_OK
        min_step = 10 * abs(np.nextafter(t, np.inf) - t)
        if h_abs < min_step:
            h_abs = min_step
        accepted, rejected = False, False
        while not accepted:
            if h_abs < min_step:
                return y, nfev, STEP_TOO_SMALL
            t_new = t + h_abs
            if t_new - t1 > 0:
                t_new = t1
            h = t_new - t
            h_abs = abs(h)
            K[0] = f
            for s in range(1, N_STAGES):
                dy = np.zeros(n)
                for j in range(s):
                    dy += K[j] * A[s, j]
                K[s] = _rhs(t + C[s] * h, y + dy * h, *args)
                nfev += 1
            yb = np.zeros(n)
            for j in range(N_STAGES):
                yb += K[j] * B[j]
            y_new = y + h * yb
            f_new = _rhs(t + h, y_new, *args)
            nfev += 1
            K[N_STAGES] = f_new
            if nfev > max_nfev:
                return y, nfev, STALLED
            sc = atol + np.maximum(np.abs(y), np.abs(y_new)) * rtol
            e5 = np.zeros(n)
            e3 = np.zeros(n)
            for j in range(N_STAGES + 1):
                e5 += K[j] * E5[j]
                e3 += K[j] * E3[j]
            e5 /= sc
            e3 /= sc
            n5 = np.sum(e5 * e5)
            n3 = np.sum(e3 * e3)
            if n5 == 0 and n3 == 0:
                err = 0.0
            else:
                err = abs(h) * n5 / np.sqrt((n5 + 0.01 * n3) * n)
            if err < 1:
                if err == 0:
                    factor = MAX_FACTOR
                else:
                    factor = min(MAX_FACTOR, SAFETY * err ** ERROR_EXPONENT)
                if rejected:
                    factor = min(1.0, factor)
                h_abs *= factor
                accepted = True
            else:
                h_abs *= max(MIN_FACTOR, SAFETY * err ** ERROR_EXPONENT)
                rejected = True
        t = t_new
        y = y_new
        f = f_new
        if t - t1 >= 0:
            return y, nfev, SEGMENT_OK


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
    """G x = b for the symmetric positive definite Gram matrix by Cholesky, as
    reference._project (cho_factor): 57 us against 109 us for np.linalg.solve's LU at 112 x 112
    (measured), the triangular solves written out."""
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
def project(q, qd, t, kinematic, tab_q, tab_qd, tab_qdd, tab_t0, tab_dt, stage_q, Ts, pt_i, pt_si, pt_j, pt_sj,
            dt_i, dt_h, dt_j, dt_f, rows, row_bodies, E, projection_tol):
    """reference._project: Newton onto the position constraints of the kept rows, then the
    velocity projection; residuals over the full row set. Returns (q, qd, res_pos, res_vel)."""
    ref = reference_at(tab_q, tab_qd, tab_qdd, tab_t0, tab_dt, stage_q, Ts, t) if kinematic else np.zeros((3, 3))
    q = q.copy()
    moved = True  # q changed since the last assembly
    for _ in range(20):
        phi, Jf, _, phit = assemble(q, qd, pt_i, pt_si, pt_j, pt_sj, dt_i, dt_h, dt_j, dt_f, kinematic, ref, E)
        Jm = Jf[rows]
        pm = phi[rows]
        moved = False
        if np.abs(pm).max() < projection_tol:
            break
        q = q - Jm.T @ _spd_solve(_gram(Jm, row_bodies), pm)
        moved = True
    if moved:  # the Newton steps ran out: the velocity projection needs Phi_q at the last q
        phi, Jf, _, phit = assemble(q, qd, pt_i, pt_si, pt_j, pt_sj, dt_i, dt_h, dt_j, dt_f, kinematic, ref, E)
        Jm = Jf[rows]
    qd = qd - Jm.T @ _spd_solve(_gram(Jm, row_bodies), Jm @ qd + phit[rows])
    phi, Jf, _, phit = assemble(q, qd, pt_i, pt_si, pt_j, pt_sj, dt_i, dt_h, dt_j, dt_f, kinematic, ref, E)
    vres = Jf @ qd + phit
    return q, qd, np.abs(phi).max(), np.abs(vres).max()


@njit(cache=True)
def reactions(q, qdd_lam, lam, Jf_rows, motor_rows, kinematic, tau, thd, joint, c_arm, U):
    """reference._reactions for the kept-row multipliers: motor torque, base -> arm force and
    moment about the motor joint per chain. ``motor_rows`` (3, k): kept-row indices of each
    motor joint (-1 padding); in kinematic mode the chain's driving row is the last kept
    row block (appended here)."""
    nr = Jf_rows.shape[0]
    F = np.zeros((3, 3))
    Mom = np.zeros((3, 3))
    taus = np.zeros(3)
    fr = _friction(joint, thd)
    for i in range(3):
        gen = np.zeros(7)
        for k in range(motor_rows.shape[1] + 1):
            if k < motor_rows.shape[1]:
                r = motor_rows[i, k]
                if r < 0:
                    continue
            else:
                if not kinematic:
                    continue
                r = nr - 3 + i
            for c in range(7):
                gen[c] -= Jf_rows[r, 7 * i + c] * lam[r]
        p = q[7 * i + 3:7 * i + 7]
        Ai = rot(p)
        n_com = Ai @ (0.5 * (gmat(p) @ gen[3:]))
        Fi = gen[:3]
        s = Ai @ (-c_arm[i])
        cr = np.array([s[1] * Fi[2] - s[2] * Fi[1], s[2] * Fi[0] - s[0] * Fi[2], s[0] * Fi[1] - s[1] * Fi[0]])
        Mi = n_com - cr
        if kinematic:
            taus[i] = Mi[0] * U[i, 0] + Mi[1] * U[i, 1] + Mi[2] * U[i, 2] + fr[i]
        else:
            taus[i] = tau[i]
            Mi = Mi + (tau[i] - fr[i]) * U[i]
        F[i] = Fi
        Mom[i] = Mi
    return taus, F, Mom


@njit(cache=True)
def sample_outputs(q, qd, t, kinematic, tau, tab_q, tab_qd, tab_qdd, tab_t0, tab_dt, stage_q, Ts, pt_i, pt_si, pt_j,
                   pt_sj, dt_i, dt_h, dt_j, dt_f, rows, row_bodies, motor_rows, m, Jb, g, U, E, joint, c_arm,
                   c_platform, state):
    """What a sample records (reference._solve + _reactions + _record): qdd of the state,
    motor angles, rates and accelerations, torques, base -> arm forces and moments, platform
    centre position and velocity."""
    qdd, lam = accelerations(q, qd, t, kinematic, tau, tab_q, tab_qd, tab_qdd, tab_t0, tab_dt, stage_q, Ts, pt_i,
                             pt_si, pt_j, pt_sj, dt_i, dt_h, dt_j, dt_f, rows, row_bodies, m, Jb, g, U, E, joint,
                             state)
    ref = reference_at(tab_q, tab_qd, tab_qdd, tab_t0, tab_dt, stage_q, Ts, t) if kinematic else np.zeros((3, 3))
    _, Jf, _, _ = assemble(q, qd, pt_i, pt_si, pt_j, pt_sj, dt_i, dt_h, dt_j, dt_f, kinematic, ref, E)
    th, thd = arm_rates(q, qd, E, U)
    taus, F, Mom = reactions(q, qdd, lam, Jf[rows], motor_rows, kinematic, tau, thd, joint, c_arm, U)
    thdd = np.empty(3)
    for i in range(3):
        p = q[7 * i + 3:7 * i + 7]
        wd = rot(p) @ (2.0 * (gmat(p) @ qdd[7 * i + 3:7 * i + 7]))
        thdd[i] = wd[0] * U[i, 0] + wd[1] * U[i, 1] + wd[2] * U[i, 2]
    o = 7 * (NB - 1)
    P = q[o:o + 3] - rot(q[o + 3:o + 7]) @ c_platform
    return qdd, th, thd, thdd, taus, F, Mom, P, qd[o:o + 3].copy()
