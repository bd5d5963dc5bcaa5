"""The augmented system of the reference DAE, compiled: K = [[M, Phi_q^T], [Phi_q, 0]] solved
for the accelerations and multipliers.

The solve is iterative refinement on an inverse of an earlier K (the state moves little
between two stages, so each refinement gains ~3 digits at the cost of two matrix-vector
products instead of an O(n^3) factorisation), started from the previous solve's solution.
The refinement runs to the rounding level of the residual and the inverse is rebuilt whenever
it contracts too slowly, so the result is the solution of the current K to working
precision, as a fresh LU gives. The earlier K's inverse is kept by block elimination: per
body the 8 x 8 block of its coordinates and its Euler-parameter normalisation, and the Schur
complement over the joint rows (~95 x 95), so applying it costs a quarter of a dense inverse
of K (~220 x 220).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..model.layout import N_BODIES as NB
from .assembly import assemble_into, mass_forces_into
from .motors import arm_rates, friction
from .prescribed import drive_reference
from .workspaces import HAS_PREVIOUS, ITERATIONS, NQ, REBUILDS, VALID, Solver

LOCAL = 8  # a body's block in the elimination: its 7 coordinates and its normalisation multiplier
REFINE_TOL = 1e-13  # refinement stops when a correction is below this x |x| (rounding)
# A new inverse by blocks costs a quarter of the dense inverse of K and less than LAPACK's LU
# with triangular solves (cheaper to factor, but each solve costs several iterations here); an
# iteration costs about a hundredth of a rebuild: the inverse is kept while the corrections
# shrink by REFINE_CONTRACTION per iteration. Each solve starts from the previous solve's
# solution (the stages of one step lie within a sample interval): 1 s of the paper path took
# 65.6k iterations and 8 rebuilds so, against 81.7k and 18 started from the earlier inverse
# applied to b. With that start, REBUILD_AFTER 5 took 58.1k iterations and 24 rebuilds, 4:
# 49.9k and 148, 6: 65.6k and 8; at the measured costs of an iteration and a rebuild
# (docs/performance.md), 5 is the cheapest.
REFINE_MAX = 40
REFINE_CONTRACTION = 0.8
REBUILD_AFTER = 5  # a solve that needed more iterations renews the inverse for the next
STAGNATION_TOL = 1e-12  # ... which is the rounding floor below this x |x|, else the inverse is rebuilt


def new_solver(row_bodies, n_assembled: int) -> Solver:
    """The solves' workspace for one run over kept rows touching these bodies (Rows.bodies)
    with ``n_assembled`` rows of Phi_q."""
    nk = NQ + len(row_bodies)
    nc = len(row_bodies) - NB
    return Solver(K=np.zeros((nk, nk)), K_old=np.zeros((nk, nk)), block_inv=np.zeros((NB, LOCAL, LOCAL)),
                  schur_inv=np.zeros((nc, nc)), jacobian=np.zeros((n_assembled, NQ)),
                  blocks=joint_blocks(row_bodies), x_prev=np.zeros(nk), counters=np.zeros(4))


@njit(cache=True)
def joint_blocks(row_bodies):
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
def _kmul(K, x, rows_bodies):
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
    for r in range(n - NQ):
        lam = x[NQ + r]
        acc = 0.0
        for k in range(2):
            body = rows_bodies[r, k]
            if body < 0:
                continue
            for c in range(7 * body, 7 * body + 7):
                v = K[NQ + r, c]
                acc += v * x[c]
                y[c] += v * lam
        y[NQ + r] = acc
    return y


@njit(cache=True)
def _factor(ws):
    """Keep K (as K_old) and its inverse by block elimination: block_inv (NB, 8, 8) the inverses
    of the bodies' blocks [[M_b, n_b^T], [n_b, 0]] (n_b: the body's normalisation row, the b-th
    kept row), schur_inv the inverse of the Schur complement C B^-1 C^T over the joint rows."""
    K, Binv, blocks = ws.K, ws.block_inv, ws.blocks
    ws.K_old[:, :] = K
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
    ws.schur_inv[:, :] = np.linalg.inv(S)


@njit(cache=True)
def _apply_inverse(ws, r):
    """K_old^-1 r by block elimination (_factor): z = B^-1 (r1 - C^T mu), mu = S^-1 (C B^-1 r1 - r2)."""
    Kold, Binv, blocks = ws.K_old, ws.block_inv, ws.blocks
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
    mu = ws.schur_inv @ t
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


@njit(cache=True)
def refined_solve(ws, b, row_bodies):
    """x with ws.K x = b by iterative refinement on the inverse of an earlier K, rebuilt when
    needed, from the previous solution (the workspace's counters say which)."""
    K, flags, xprev = ws.K, ws.counters, ws.x_prev
    for attempt in range(2):
        if flags[VALID] == 0.0:
            _factor(ws)
            flags[VALID] = 1.0
            flags[REBUILDS] += 1.0
        if flags[HAS_PREVIOUS] == 1.0 and attempt == 0:
            x = xprev.copy()  # the previous solve's solution: closer than K_old^-1 b (see above)
        else:
            x = _apply_inverse(ws, b)
        prev = np.inf
        ok = False
        for it in range(REFINE_MAX):
            flags[ITERATIONS] += 1.0
            dx = _apply_inverse(ws, b - _kmul(K, x, row_bodies))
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
            flags[VALID] = 0.0  # converged, but slowly: the next call starts from a new inverse
        if ok or attempt == 1:
            if ok and np.isfinite(x).all():
                xprev[:] = x
                flags[HAS_PREVIOUS] = 1.0
            else:
                flags[HAS_PREVIOUS] = 0.0  # no start from a solution that is not one (a rejected trial's NaN)
            return x
        flags[VALID] = 0.0  # contracting too slowly: a new inverse of this K
    return x


@njit(cache=True)
def accelerations(q, qd, t, drive, model, ws):
    """(qdd (NQ,), lambda) of the augmented system at (q, qd, t) over the kept rows
    (model.rows), with the driving rows of a kinematic drive or its torques otherwise
    (friction taken off here); ``ws``: the run's Solver."""
    ref = drive_reference(drive, t)
    phi, Jf, gam, _ = assemble_into(q, qd, model.joints, drive.kinematic, ref, model.motors.e, ws.jacobian)
    if drive.kinematic:
        tm = np.zeros(3)
    else:
        _, thd = arm_rates(q, qd, model.motors)
        tm = drive.tau - friction(model.motors.joint, thd)
    rows, row_bodies = model.rows.kept, model.rows.bodies
    K = ws.K
    nr = rows.shape[0]
    b = np.empty(NQ + nr)
    mass_forces_into(K, b, q, qd, model.bodies, tm, model.motors.u)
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
    x = refined_solve(ws, b, row_bodies)
    return x[:NQ].copy(), x[NQ:].copy()
