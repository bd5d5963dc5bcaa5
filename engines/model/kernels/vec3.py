"""Small fixed-size linear algebra on 3-vectors held as tuples (registers, no allocation) and
3x3 arrays. Plain compiled functions, not numba's IR-level inline="always": LLVM inlines
callees this small anyway, while IR inlining made numba type and lower them again inside
every caller, which cost most of the kernels' compile time."""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def matvec3(R, v):
    """R v, v a tuple."""
    return (R[0, 0] * v[0] + R[0, 1] * v[1] + R[0, 2] * v[2],
            R[1, 0] * v[0] + R[1, 1] * v[1] + R[1, 2] * v[2],
            R[2, 0] * v[0] + R[2, 1] * v[1] + R[2, 2] * v[2])


@njit(cache=True)
def tmatvec3(R, v):
    """R^T v, v a tuple."""
    return (R[0, 0] * v[0] + R[1, 0] * v[1] + R[2, 0] * v[2],
            R[0, 1] * v[0] + R[1, 1] * v[1] + R[2, 1] * v[2],
            R[0, 2] * v[0] + R[1, 2] * v[1] + R[2, 2] * v[2])


@njit(cache=True)
def inv3_into(A, inv):
    """Inverse by the adjugate written into inv (3, 3), zero when singular; returns the
    determinant."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    if det == 0.0:
        inv[:] = 0.0
        return det
    inv[0, 0] = c00 / det
    inv[1, 0] = c01 / det
    inv[2, 0] = c02 / det
    inv[0, 1] = (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) / det
    inv[1, 1] = (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) / det
    inv[2, 1] = (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) / det
    inv[0, 2] = (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) / det
    inv[1, 2] = (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) / det
    inv[2, 2] = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) / det
    return det


# Small vectors are tuples (stack values in compiled code): the kinematics below would
# otherwise spend most of its time allocating 3-element arrays.
@njit(cache=True)
def tuple3(a):
    return (a[0], a[1], a[2])


@njit(cache=True)
def add3(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(cache=True)
def sub3(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(cache=True)
def scale3(s, a):
    return (s * a[0], s * a[1], s * a[2])


@njit(cache=True)
def axpy3(s, a, b):
    """s a + b"""
    return (s * a[0] + b[0], s * a[1] + b[1], s * a[2] + b[2])


@njit(cache=True)
def tcross3(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True)
def put3(out, k, a):
    out[k, 0] = a[0]
    out[k, 1] = a[1]
    out[k, 2] = a[2]


@njit(cache=True)
def put_frame(Rm, k, c0, c1, c2):
    for r in range(3):
        Rm[k, r, 0] = c0[r]
        Rm[k, r, 1] = c1[r]
        Rm[k, r, 2] = c2[r]
