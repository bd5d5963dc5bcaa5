"""scipy's DOP853 (solve_ivp) as it runs on one sample interval, compiled: the same tableau,
initial-step selection, error norm and step control (scipy 1.11+ rk.py), so the compiled run
takes the steps solve_ivp takes, over the right-hand side of the augmented system."""

from __future__ import annotations

import numpy as np
from numba import njit

from .solve import accelerations
from .tableau import E3, E5, ERROR_EXPONENT, MAX_FACTOR, MIN_FACTOR, N_STAGES, ORDER_ERROR, SAFETY, A, B, C
from .workspaces import NQ

# dop853_segment's status (the integrator's own; kinematic statuses are layout.Status)
SEGMENT_OK, STEP_TOO_SMALL, STALLED = 0, 1, 2


# The integrator calls solve.accelerations itself, and its helpers do arithmetic only: numba
# re-optimises a callee's machine code inside every compiled function that calls it, so each
# wrapper around the right-hand side would compile the whole augmented solve once more.
@njit(cache=True)
def _rate(y, a):
    """d/dt (q, qd) of the DAE as an ODE: (qd, qdd = a)."""
    out = np.empty(2 * NQ)
    out[:NQ] = y[NQ:]
    out[NQ:] = a
    return out


@njit(cache=True)
def _rms(x):
    return np.sqrt(np.sum(x * x) / x.size)


@njit(cache=True)
def _first_probe(y, f, tol, interval):
    """select_initial_step (scipy _ivp/common.py) up to its probe: (scale, h0, d1)."""
    scale = tol.atol + np.abs(y) * tol.rtol
    d0 = _rms(y / scale)
    d1 = _rms(f / scale)
    if d0 < 1e-5 or d1 < 1e-5:
        h0 = 1e-6
    else:
        h0 = 0.01 * d0 / d1
    return scale, min(h0, interval), d1


@njit(cache=True)
def _initial_step(f, f1, scale, h0, d1, interval):
    """select_initial_step from the probe's rate f1 at h0."""
    d2 = _rms((f1 - f) / scale) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / (ORDER_ERROR + 1))
    return min(100 * h0, h1, interval)


@njit(cache=True)
def _stage_state(h, y, K, s):
    """The state at which stage s (1 <= s < N_STAGES) of a trial step of size h evaluates."""
    dy = np.zeros(y.size)
    for j in range(s):
        dy += K[j] * A[s, j]
    return y + dy * h


@njit(cache=True)
def _advanced(h, y, K):
    """The trial step's new state from its stages."""
    yb = np.zeros(y.size)
    for j in range(N_STAGES):
        yb += K[j] * B[j]
    return y + h * yb


@njit(cache=True)
def _error_norm(K, h, y, y_new, tol):
    """DOP853's combined 5th/3rd-order error estimate of a trial step, scaled by the tolerances."""
    n = y.size
    sc = tol.atol + np.maximum(np.abs(y), np.abs(y_new)) * tol.rtol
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
        return 0.0
    return abs(h) * n5 / np.sqrt((n5 + 0.01 * n3) * n)


@njit(cache=True)
def dop853_segment(t0, t1, y0, tol, drive, model, ws):
    """solve_ivp(method="DOP853", rtol, atol) from t0 to t1 (one sample interval; ``tol``:
    workspaces.Tolerances). Returns (y(t1), nfev, status): SEGMENT_OK, STEP_TOO_SMALL, or
    STALLED after more than tol.max_nfev evaluations (the reference's stall guard)."""
    y = y0.copy()
    t = t0
    a, _ = accelerations(y[:NQ], y[NQ:], t, drive, model, ws)
    f = _rate(y, a)
    scale, h0, d1 = _first_probe(y, f, tol, abs(t1 - t0))
    y1 = y + h0 * f
    a, _ = accelerations(y1[:NQ], y1[NQ:], t0 + h0, drive, model, ws)
    h_abs = _initial_step(f, _rate(y1, a), scale, h0, d1, abs(t1 - t0))
    nfev = 2
    K = np.empty((N_STAGES + 1, y0.size))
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
                ys = _stage_state(h, y, K, s)
                a, _ = accelerations(ys[:NQ], ys[NQ:], t + C[s] * h, drive, model, ws)
                K[s] = _rate(ys, a)
            y_new = _advanced(h, y, K)
            a, _ = accelerations(y_new[:NQ], y_new[NQ:], t + h, drive, model, ws)
            f_new = _rate(y_new, a)
            K[N_STAGES] = f_new
            nfev += N_STAGES
            if nfev > tol.max_nfev:
                return y, nfev, STALLED
            err = _error_norm(K, h, y, y_new, tol)
            if err < 1:
                factor = MAX_FACTOR if err == 0 else min(MAX_FACTOR, SAFETY * err ** ERROR_EXPONENT)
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
