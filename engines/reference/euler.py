"""Euler-parameter algebra of the reference DAE: the rotation matrix A(p), its Jacobian in p,
and G(p) (body angular velocity omega' = 2 G(p) pd), compiled, with batch versions for the
post-processing and the conversion from rotation matrices."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def rot(p):
    """A_h(p): the rotation matrix as a homogeneous quadratic in p (equal to the usual one on
    |p| = 1), so that d2/dt2 (A s) = d(A s)/dp pdd + 2 A_h(pd) s exactly."""
    e0, e1, e2, e3 = p[0], p[1], p[2], p[3]
    A = np.empty((3, 3))
    A[0, 0] = e0 * e0 + e1 * e1 - e2 * e2 - e3 * e3
    A[1, 1] = e0 * e0 - e1 * e1 + e2 * e2 - e3 * e3
    A[2, 2] = e0 * e0 - e1 * e1 - e2 * e2 + e3 * e3
    A[0, 1] = 2 * (e1 * e2 - e0 * e3)
    A[1, 0] = 2 * (e1 * e2 + e0 * e3)
    A[0, 2] = 2 * (e1 * e3 + e0 * e2)
    A[2, 0] = 2 * (e1 * e3 - e0 * e2)
    A[1, 2] = 2 * (e2 * e3 - e0 * e1)
    A[2, 1] = 2 * (e2 * e3 + e0 * e1)
    return A


@njit(cache=True)
def rot_jac(p, s):
    """d(A_h(p) s)/dp (3, 4)."""
    e0, e1, e2, e3 = p[0], p[1], p[2], p[3]
    s0, s1, s2 = s[0], s[1], s[2]
    es = e1 * s0 + e2 * s1 + e3 * s2
    J = np.empty((3, 4))
    # d/de0 = 2 e0 s + 2 e x s
    J[0, 0] = 2 * e0 * s0 + 2 * (e2 * s2 - e3 * s1)
    J[1, 0] = 2 * e0 * s1 + 2 * (e3 * s0 - e1 * s2)
    J[2, 0] = 2 * e0 * s2 + 2 * (e1 * s1 - e2 * s0)
    # d/de = -2 s e^T + 2 (e.s) 1 + 2 e s^T - 2 e0 [s]x
    e = (e1, e2, e3)
    sv = (s0, s1, s2)
    S = ((0.0, -s2, s1), (s2, 0.0, -s0), (-s1, s0, 0.0))
    for a in range(3):
        for b in range(3):
            v = -2 * sv[a] * e[b] + 2 * e[a] * sv[b] - 2 * e0 * S[a][b]
            if a == b:
                v += 2 * es
            J[a, 1 + b] = v
    return J


@njit(cache=True)
def gmat(p):
    """G(p) (3, 4): body angular velocity omega' = 2 G(p) pd."""
    e0, e1, e2, e3 = p[0], p[1], p[2], p[3]
    G = np.empty((3, 4))
    G[0, 0], G[0, 1], G[0, 2], G[0, 3] = -e1, e0, e3, -e2
    G[1, 0], G[1, 1], G[1, 2], G[1, 3] = -e2, -e3, e0, e1
    G[2, 0], G[2, 1], G[2, 2], G[2, 3] = -e3, e2, -e1, e0
    return G


# rot_many and gmat_many share their shape: a loop taking the per-sample kernel as an
# argument would dispatch through a function pointer at every sample (as jets.ik_traj/fk_traj).
@njit(cache=True)
def rot_many(P):
    out = np.empty((P.shape[0], 3, 3))
    for n in range(P.shape[0]):
        out[n] = rot(P[n])
    return out


@njit(cache=True)
def gmat_many(P):
    out = np.empty((P.shape[0], 3, 4))
    for n in range(P.shape[0]):
        out[n] = gmat(P[n])
    return out


def rotations(p):
    """A(p) for Euler parameters of any leading shape (..., 4) -> (..., 3, 3)."""
    p = np.asarray(p, float)
    return rot_many(np.ascontiguousarray(p.reshape(-1, 4))).reshape(p.shape[:-1] + (3, 3))


def g_matrices(p):
    """G(p) (..., 3, 4) for Euler parameters of any leading shape (..., 4)."""
    p = np.asarray(p, float)
    return gmat_many(np.ascontiguousarray(p.reshape(-1, 4))).reshape(p.shape[:-1] + (3, 4))


def quat_from_matrix(R):
    """Euler parameters (scalar first, e0 >= 0) of rotation matrices (..., 3, 3)."""
    from scipy.spatial.transform import Rotation

    x = Rotation.from_matrix(R).as_quat()  # scalar last
    p = np.concatenate([x[..., 3:], x[..., :3]], axis=-1)
    return p * np.sign(p[..., :1] + (p[..., :1] == 0))
