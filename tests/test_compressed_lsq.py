"""The diagnosis' least squares on the QR factor of [J | r] (estimation/compressed_lsq.py):
the problem scipy's trust region sees has the full problem's cost at every point and reaches
its optimum."""

import numpy as np
import pytest
from scipy import optimize

from deltabench.estimation.compressed_lsq import CompressedProblem

TRF = dict(method="trf", x_scale=1.0, ftol=1e-10, xtol=1e-10, gtol=1e-10, max_nfev=200)


def _problem(rank_deficient=False, seed=1):
    rng = np.random.default_rng(seed)
    m, n = 4000, 6
    A = rng.normal(size=(m, n))
    if rank_deficient:
        A[:, 5] = 2.0 * A[:, 4]
    t = np.linspace(0.0, 1.0, m)
    noise = 0.01 * rng.normal(size=m)

    def res(x, w):
        return w * (A @ x + 0.3 * np.sin(3.0 * x[0] * t) + x[1] ** 2 * t - np.cos(t) + noise)

    return res, n


def test_cost_and_gradient_are_the_rows_own():
    """|f| = |r| at every point, and J_f^T f = J^T r with J the rows' 2-point Jacobian."""
    for deficient in (False, True):
        res, n = _problem(deficient)
        p = CompressedProblem(res, (np.full(n, -np.inf), np.full(n, np.inf)))
        x = np.linspace(0.1, 0.6, n)
        f, Jf = p.fun(x, 1.3), p.jac(x, 1.3)
        r = res(x, 1.3)
        assert Jf.shape == (n + 1, n) and f.shape == (n + 1,)
        assert abs(f @ f - r @ r) < 1e-11 * (r @ r)
        h = p.steps(x)
        J = np.array([(res(x + h[k] * np.eye(n)[k], 1.3) - r) / h[k] for k in range(n)]).T
        assert np.allclose(Jf.T @ f, J.T @ r, rtol=1e-9, atol=1e-9 * np.abs(J.T @ r).max())


def test_the_fit_is_the_rows_fit():
    """Bounds active (x2 >= 0.05): the same optimum as least_squares on the 4000 rows (measured
    9e-7 apart, both ending on xtol, costs 1e-11 apart: their difference steps differ, 1e-6
    max(1, |x|) here and 1e-6 |x| in scipy; with scipy's steps the two were 3e-10 apart)."""
    res, n = _problem()
    lo, hi = np.full(n, -2.0), np.full(n, 2.0)
    lo[2] = 0.05
    x0 = np.full(n, 0.1)
    rows = optimize.least_squares(res, x0, args=(1.3,), diff_step=1e-6, bounds=(lo, hi), **TRF)
    p = CompressedProblem(res, (lo, hi))
    comp = optimize.least_squares(p.fun, x0, jac=p.jac, args=(1.3,), bounds=(lo, hi), **TRF)
    assert comp.x[2] == pytest.approx(0.05, abs=1e-12) and rows.x[2] == pytest.approx(0.05, abs=1e-12)
    assert np.max(np.abs(comp.x - rows.x)) < 1e-5
    assert abs(comp.cost - rows.cost) < 1e-9 * rows.cost


def test_steps_are_a_millionth_of_a_scale_turned_back_or_shrunk_at_a_bound():
    """1e-6 max(1, |x|) (scipy's 1e-6 |x| was 1.5e-8 of a scale at x = 0, whose round-off stalled
    the diagnosis' fits); turned back where only the other side fits; shrunk to the larger
    distance where neither does (as scipy); and a problem of fewer rows than columns."""
    p = CompressedProblem(lambda x: x, (np.array([0.0, -1.0, 0.0, -np.inf]), np.array([1.0, 1.0, 1e-7, np.inf])))
    h = p.steps(np.array([1.0, 0.5, 0.0, -3.0]))
    assert h[0] == pytest.approx(-1e-6) and h[1] == pytest.approx(1e-6) and h[2] == pytest.approx(1e-7)
    assert h[3] == pytest.approx(-3e-6)
    short = CompressedProblem(lambda x: np.array([x[0] + x[1] ** 2]), (np.full(2, -np.inf), np.full(2, np.inf)))
    f = short.fun(np.array([1.0, 2.0]))
    assert f.shape == (3,) and abs(f @ f - 25.0) < 1e-9 and short.jac(np.array([1.0, 2.0])).shape == (3, 2)



def test_the_rows_with_the_same_steps_reach_the_same_fit():
    """compress=False (a small problem): trf on the rows with the factor's difference steps, the
    Jacobian only at accepted points; the same optimum as on the factor (xtol, bounds active)."""
    res, n = _problem()
    lo, hi = np.full(n, -2.0), np.full(n, 2.0)
    lo[2] = 0.05
    fits = []
    for compress in (True, False):
        p = CompressedProblem(res, (lo, hi), compress=compress)
        fits.append(optimize.least_squares(p.fun, np.full(n, 0.1), jac=p.jac, args=(1.3,), bounds=(lo, hi), **TRF))
    print("rows vs factor", np.max(np.abs(fits[0].x - fits[1].x)), fits[0].nfev, fits[1].nfev)
    assert np.max(np.abs(fits[0].x - fits[1].x)) < 1e-5
    assert abs(fits[0].cost - fits[1].cost) < 1e-9 * fits[1].cost
