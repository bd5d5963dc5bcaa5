"""A tall least-squares problem handed to scipy's trust region as its QR factor.

``least_squares(method="trf")`` with a finite-difference Jacobian of m rows and n columns
holds the Jacobian, its scaled copy, an augmented copy and the SVD's factors at once: five
or six m x n arrays (an hour's diagnosis, m = 432 000 and n = 32: 110 MB each). Here each
evaluation at x takes the forward-difference Jacobian J (as scipy's "2-point" takes it:
step h = diff_step max(1, |x|), turned back at a bound) and the QR factorisation of [J | r]
without Q, whose last column is [z; rho] with z = Q^T r and rho the norm of r outside J's
range. The problem trf sees is f = [z; rho], J_f = [R; 0]: for every step d,
|r + J d| = |f + J_f d|, so its steps, gradient, Gauss-Newton matrix and cost are the full
problem's (rank-deficient J included), on n + 1 rows. Each evaluation costs n + 1 residuals
(a rejected trial's Jacobian is not used).
"""

from __future__ import annotations

import numpy as np


class CompressedProblem:
    """``fun`` and ``jac`` for least_squares from the residual function ``res(x, *args)``,
    with ``bounds`` (lo, hi) as least_squares takes them."""

    def __init__(self, res, bounds, diff_step: float = 1e-6):
        self.res, self.diff_step = res, float(diff_step)
        self.lo, self.hi = (np.asarray(b, float) for b in bounds)
        self._at: tuple[np.ndarray, np.ndarray] | None = None  # (x, J_f) of the last evaluation

    def steps(self, x) -> np.ndarray:
        """scipy's 2-point steps: diff_step sign(x) max(1, |x|), negated where x + h leaves the
        bounds and x - h does not, rounded to what x + h represents."""
        h = self.diff_step * np.where(x >= 0, 1.0, -1.0) * np.maximum(1.0, np.abs(x))
        out = (x + h < self.lo) | (x + h > self.hi)
        back = out & (x - h >= self.lo) & (x - h <= self.hi)
        h = np.where(back, -h, h)
        return (x + h) - x

    def fun(self, x, *args) -> np.ndarray:
        x = np.asarray(x, float)
        r = self.res(x, *args)
        n = x.size
        At = np.empty((n + 1, r.size))  # [J | r] transposed, filled row by row
        for k, h in enumerate(self.steps(x)):
            xp = x.copy()
            xp[k] += h
            At[k] = (self.res(xp, *args) - r) / h
        At[n] = r
        R = np.asarray(np.linalg.qr(At.T, mode="r"))
        del At
        self._at = (x.copy(), np.vstack([R[:n, :n], np.zeros((1, n))]))
        return np.concatenate([R[:n, n], [abs(R[n, n])]])

    def jac(self, x, *args) -> np.ndarray:
        x = np.asarray(x, float)
        if self._at is None or not np.array_equal(self._at[0], x):
            self.fun(x, *args)
        return self._at[1]  # type: ignore[index]
