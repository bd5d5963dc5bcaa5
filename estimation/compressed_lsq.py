"""A tall least-squares problem handed to scipy's trust region as its QR factor.

``least_squares(method="trf")`` with a finite-difference Jacobian of m rows and n columns
holds the Jacobian, its scaled copy, an augmented copy and the SVD's factors at once: five
or six m x n arrays (an hour's diagnosis, m = 432 000 and n = 32: 110 MB each). Here each
evaluation at x takes the forward-difference Jacobian J and the QR factorisation of [J | r]
without Q, whose last column is [z; rho] with z = Q^T r and rho the norm of r outside J's
range. The problem trf sees is f = [z; rho], J_f = [R; 0]: for every step d,
|r + J d| = |f + J_f d|, so its steps, gradient, Gauss-Newton matrix and cost are the full
problem's (rank-deficient J included), on n + 1 rows. Each evaluation costs n + 1 residuals
(a rejected trial's Jacobian is not used).

The difference step is diff_step max(1, |x|) in the caller's scaled variables (at least
diff_step of a parameter's scale), where scipy's "2-point" takes diff_step |x| (and
sqrt(eps) max(1, |x|) at x = 0): for a parameter whose nominal is zero (a product of
inertia, a first moment across a body) scipy's step was 1.5e-8 of its scale, and the
column's round-off stalled trf (on a 60 s log the diagnosis' nominal fit, linear in its
base parameters, ended on xtol 0.7 std from its least-squares solution; with this step 1e-5
std). Bounds as scipy treats them: the step turned back where only the other side fits,
shrunk to the larger distance where neither does. trf's rank threshold (EPS m s_max) sees
m = n + 1 rows here: a Jacobian whose singular values span 1e-14 to 1e-10 of the largest
is full rank to it here, not on the rows.
"""

from __future__ import annotations

import numpy as np


class CompressedProblem:
    """``fun`` and ``jac`` for least_squares from the residual function ``res(x, *args)``,
    with ``bounds`` (lo, hi) as least_squares takes them. ``compress=False`` gives trf the rows
    themselves with the same difference steps (the Jacobian then only at accepted points: a
    small problem, whose copies cost nothing, is faster so)."""

    def __init__(self, res, bounds, diff_step: float = 1e-6, compress: bool = True):
        self.res, self.diff_step, self.compress = res, float(diff_step), bool(compress)
        self.lo, self.hi = (np.asarray(b, float) for b in bounds)
        self._at: tuple[np.ndarray, np.ndarray] | None = None  # (x, J_f) of the last evaluation
        self._r: tuple[np.ndarray, np.ndarray] | None = None  # (x, r) of the last rows' evaluation

    def steps(self, x) -> np.ndarray:
        """diff_step sign(x) max(1, |x|), turned back where x + h leaves the bounds and the
        other side fits, else shrunk to the larger distance to a bound (scipy's adjustment),
        rounded to what x + h represents."""
        h = self.diff_step * np.where(x >= 0, 1.0, -1.0) * np.maximum(1.0, np.abs(x))
        lower, upper = x - self.lo, self.hi - x
        fits = np.abs(h) <= np.maximum(lower, upper)
        out = (x + h < self.lo) | (x + h > self.hi)
        h = np.where(out & fits, -h, h)
        h = np.where(fits, h, np.where(upper >= lower, upper, -lower))
        return (x + h) - x

    def _differenced(self, x, r, args) -> np.ndarray:
        """[J | r] transposed, (n + 1, m), filled row by row."""
        n = x.size
        At = np.empty((n + 1, r.size))
        for k, h in enumerate(self.steps(x)):
            xp = x.copy()
            xp[k] += h
            At[k] = (self.res(xp, *args) - r) / h
        At[n] = r
        return At

    def fun(self, x, *args) -> np.ndarray:
        x = np.asarray(x, float)
        r = self.res(x, *args)
        if not self.compress:
            self._r = (x.copy(), r)
            return r
        n = x.size
        At = self._differenced(x, r, args)
        R = np.asarray(np.linalg.qr(At.T, mode="r"))
        del At
        if R.shape[0] < n + 1:  # fewer rows than columns: R is short, its missing rows zero
            R = np.vstack([R, np.zeros((n + 1 - R.shape[0], n + 1))])
        self._at = (x.copy(), np.vstack([R[:n, :n], np.zeros((1, n))]))
        return np.concatenate([R[:n, n], [abs(R[n, n])]])

    def jac(self, x, *args) -> np.ndarray:
        x = np.asarray(x, float)
        if not self.compress:
            r = self._r[1] if self._r is not None and np.array_equal(self._r[0], x) else self.res(x, *args)
            return self._differenced(x, r, args)[:-1].T
        if self._at is None or not np.array_equal(self._at[0], x):
            self.fun(x, *args)
        return self._at[1]  # type: ignore[index]
