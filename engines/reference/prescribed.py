"""A prescribed motion (Python) as the compiled loop reads it: evaluated beforehand at the
stage times of a one-step-per-sample DOP853 run, the steps DOP853 takes at the reference's
tolerances, and read from a quintic Hermite table (REF_SUBSAMPLES points per sample, error
~1e-12 rad/s^2 in the accelerations) at any other time (a rejected step, the initial-step
probe)."""

from __future__ import annotations

import numpy as np
from numba import njit

from .tableau import N_STAGES, C
from .workspaces import Prescribed

REF_SUBSAMPLES = 16  # Hermite nodes per sample interval of a prescribed motion


def table(motion, t) -> Prescribed:
    """The prescribed ``motion`` (scenario.Motion) of a run with output times ``t``."""
    Ts = float(t[1] - t[0]) if len(t) > 1 else 1e-3
    dt = Ts / REF_SUBSAMPLES
    grid = t[0] + dt * np.arange(int(round((t[-1] - t[0]) / dt)) + 2)
    q, qd, qdd = motion.evaluate(grid)
    frac = np.concatenate([C, [1.0]])
    st = (t[:, None] + Ts * frac[None, :]).ravel()
    sq, sqd, sqdd = motion.evaluate(st)
    stage = np.stack([sq, sqd, sqdd], axis=1).reshape(len(t), len(frac), 3, 3)
    return Prescribed(np.ascontiguousarray(q), np.ascontiguousarray(qd), np.ascontiguousarray(qdd), float(t[0]),
                      float(dt), np.ascontiguousarray(stage), Ts)


def no_motion() -> Prescribed:
    """The empty table of a torque drive (of the same types: one compiled version serves both)."""
    return Prescribed(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)), 0.0, 1.0,
                      np.zeros((0, N_STAGES + 1, 3, 3)), 1.0)


@njit(cache=True)
def hermite5(motion, t):
    """(q, qd, qdd) (3, 3) at t from the quintic Hermite interpolant of the table rows."""
    tab_q, tab_qd, tab_qdd, t0, dt = motion.q, motion.qd, motion.qdd, motion.t0, motion.dt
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
def reference_at(motion, t):
    """The prescribed motion [[theta], [thetadot], [thetaddot]] (3, 3) at t: exactly from the
    stage table when t is a stage time t_n + C[s] Ts of a one-step-per-sample DOP853 run (what
    the integrator takes at these tolerances), else from the Hermite table."""
    stage_q, Ts, t0 = motion.stage, motion.Ts, motion.t0
    n = int(np.floor((t - t0) / Ts + 1e-9))
    if 0 <= n < stage_q.shape[0]:
        frac = (t - t0 - n * Ts) / Ts
        for s in range(N_STAGES):
            if abs(frac - C[s]) < 1e-9:
                return stage_q[n, s]
        if abs(frac - 1.0) < 1e-9:
            return stage_q[n, N_STAGES]
    return hermite5(motion, t)


@njit(cache=True)
def drive_reference(drive, t):
    """reference_at for a kinematic drive; zeros (unused) for a torque drive."""
    if drive.kinematic:
        return reference_at(drive.motion, t)
    return np.zeros((3, 3))
