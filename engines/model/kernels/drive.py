"""The sampled drive of docs/formats/measurement.md and the forward dynamics under it (RK4 between
samples), one parameter set or a batch."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..layout import COULOMB, COULOMB_SCALE, ROTOR, SINGULAR, VISCOUS
from .dynamics import mass_bias_into, reduced_workspace
from .vec3 import inv3_into
from .workspaces import ParameterSet


@njit(cache=True)
def forward_rhs_into(theta, thd, tau, linkage, dyn, ws, out):
    """thdd of the exact reduction with joint effects into out (dyn: ParameterSet, its joint
    array [J_rotor(3), b_visc(3), f_coulomb(3), coulomb_velocity_scale]); ws from
    reduced_workspace. Returns the status."""
    joint = dyn.joint
    st = mass_bias_into(theta, thd, linkage, dyn.g, dyn.pi, ws)
    Mm, h, Minv = ws.M, ws.h, ws.Minv
    for i in range(3):
        Mm[i, i] += joint[ROTOR + i]
        fr = joint[VISCOUS + i] * thd[i]
        if joint[COULOMB + i] != 0.0:
            fr += joint[COULOMB + i] * np.tanh(thd[i] / joint[COULOMB_SCALE])
        h[i] += fr
    det = inv3_into(Mm, Minv)
    for r in range(3):
        out[r] = (Minv[r, 0] * (tau[0] - h[0]) + Minv[r, 1] * (tau[1] - h[1])
                  + Minv[r, 2] * (tau[2] - h[2]))
    if det == 0.0 and st == 0:
        st = SINGULAR
    return st


@njit(cache=True)
def forward_rhs(theta, thd, tau, linkage, dyn):
    """forward_rhs_into with its own workspace: (thdd, status)."""
    x = np.zeros(3)
    st = forward_rhs_into(theta, thd, tau, linkage, dyn, reduced_workspace(), x)
    return x, st


@njit(cache=True)
def quantise(q, counts):
    """Encoder reading: q rounded to 2 pi / counts (no rounding when counts <= 0), always a
    new array (pd_forward updates its state in place)."""
    if counts <= 0:
        return q.copy()
    step = 2.0 * np.pi / counts
    out = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        out[i] = np.floor(q[i] / step + 0.5) * step
    return out


@njit(cache=True)
def pd_update(q_true, qprev, vf, qref, qdref, ff, kp, kd, alpha_f, counts, Ts):
    """One sample of the drive of docs/formats/measurement.md: read the encoder, backward
    difference through the first-order low-pass, PD law. Returns (tau, q_read, vf_new);
    pass q_read and vf_new back as qprev and vf at the next sample."""
    qm = quantise(q_true, counts)
    vnew = np.empty(3)
    for i in range(3):
        raw = (qm[i] - qprev[i]) / Ts
        vnew[i] = vf[i] + alpha_f * (raw - vf[i])
    tau = kp * (qref - qm) + kd * (qdref - vnew) + ff
    return tau, qm, vnew


@njit(cache=True)
def _rk4_step(th, w, tau, h, linkage, dyn, ws, stages, first):
    """One classical RK4 step of length h from (th, w) under the held torque tau, in place;
    ``stages`` (8, 3): slopes K1..K4 of the velocity, stage velocities W2..W4, stage angles
    X. K1 is already evaluated at (th, w) when ``first`` (the sample's acceleration is the
    first stage of its first step). Returns the largest stage status."""
    K1, K2, K3, K4 = stages[0], stages[1], stages[2], stages[3]
    W2, W3, W4, X = stages[4], stages[5], stages[6], stages[7]
    s1 = 0 if first else forward_rhs_into(th, w, tau, linkage, dyn, ws, K1)
    for i in range(3):
        X[i] = th[i] + 0.5 * h * w[i]
        W2[i] = w[i] + 0.5 * h * K1[i]
    s2 = forward_rhs_into(X, W2, tau, linkage, dyn, ws, K2)
    for i in range(3):
        X[i] = th[i] + 0.5 * h * W2[i]
        W3[i] = w[i] + 0.5 * h * K2[i]
    s3 = forward_rhs_into(X, W3, tau, linkage, dyn, ws, K3)
    for i in range(3):
        X[i] = th[i] + h * W3[i]
        W4[i] = w[i] + h * K3[i]
    s4 = forward_rhs_into(X, W4, tau, linkage, dyn, ws, K4)
    if s1 + s2 + s3 + s4 != 0:
        return max(s1, s2, s3, s4)
    for i in range(3):  # in place: quantise and pd_update keep copies, nothing aliases th or w
        th[i] = th[i] + h / 6.0 * (w[i] + 2.0 * W2[i] + 2.0 * W3[i] + W4[i])
        w[i] = w[i] + h / 6.0 * (K1[i] + 2.0 * K2[i] + 2.0 * K3[i] + K4[i])
    return 0


@njit(cache=True)
def pd_forward(theta0, thd0, signals, law, linkage, dyn):
    """Forward dynamics under the sampled PD drive of docs/formats/measurement.md.

    At sample n (t = n Ts) the drive (``law``, DriveLaw) reads q_n (quantised to ``counts``
    per revolution when counts > 0), forms the backward-difference velocity through a
    first-order low-pass (alpha_f; 1 means unfiltered), computes tau_n = kp (qref_n - q_n)
    + kd (qdref_n - qd_n) + tau_ff_n and holds it over [t_n, t_n+1) where ``nsub``
    classical RK4 steps integrate. ``signals.tau_ext`` (N, 3) is added to the drive torque
    (zero for a pure PD run; a pure torque run uses kp = kd = 0). ``dyn``: ParameterSet.
    Returns (theta, thd, thdd, tau, status, n_done) at the samples.
    """
    qref, qdref, tau_ff, tau_ext = signals
    Ts, nsub, kp, kd, alpha_f, counts = law
    N = qref.shape[0]
    th = theta0.copy()
    w = thd0.copy()
    TH = np.zeros((N, 3))
    WD = np.zeros((N, 3))
    AC = np.zeros((N, 3))
    TAU = np.zeros((N, 3))
    qprev = th.copy()
    vf = np.zeros(3)
    h = Ts / nsub
    ws = reduced_workspace()
    stages = np.zeros((8, 3))
    K1 = stages[0]
    for n in range(N):
        if n == 0:
            qprev = quantise(th, counts)
        tau, qprev, vf = pd_update(th, qprev, vf, qref[n], qdref[n], tau_ff[n] + tau_ext[n],
                                   kp, kd, alpha_f, counts, Ts)
        TH[n] = th
        WD[n] = w
        TAU[n] = tau
        st = forward_rhs_into(th, w, tau, linkage, dyn, ws, K1)
        AC[n] = K1
        if st != 0:
            return TH, WD, AC, TAU, st, n
        if n == N - 1:
            break
        for sub in range(nsub):
            st = _rk4_step(th, w, tau, h, linkage, dyn, ws, stages, sub == 0)
            if st != 0:
                return TH, WD, AC, TAU, st, n
    return TH, WD, AC, TAU, 0, N


@njit(cache=True)
def pd_forward_batch(theta0, thd0, signals, law, linkage, G, PI, JOINT):
    """pd_forward for K parameter sets at once (rows of G, PI, JOINT: a ParameterSet each): the
    finite-difference columns of an output-error Jacobian in one call. Returns theta
    (K, N, 3), tau (K, N, 3), status (K,) and n_done (K,)."""
    K = PI.shape[0]
    N = signals.qref.shape[0]
    TH = np.zeros((K, N, 3))
    TAU = np.zeros((K, N, 3))
    ST = np.zeros(K, dtype=np.int64)
    ND = np.zeros(K, dtype=np.int64)
    for k in range(K):
        th, _, _, tau, st, nd = pd_forward(theta0, thd0, signals, law, linkage, ParameterSet(G[k], PI[k], JOINT[k]))
        TH[k] = th
        TAU[k] = tau
        ST[k] = st
        ND[k] = nd
    return TH, TAU, ST, ND
