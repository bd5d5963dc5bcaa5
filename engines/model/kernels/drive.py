"""The sampled drive of measurement-format.md and the forward dynamics under it (RK4 between
samples), one parameter set or a batch in parallel threads."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..layout import COULOMB, COULOMB_SCALE, ROTOR, SINGULAR, VISCOUS
from .vec3 import solve3
from .dynamics import mass_bias


@njit(cache=True)
def forward_rhs(theta, thd, tau, geo, E, U, g, pi, joint):
    """thdd of the exact reduction with joint effects: joint = [J_rotor(3), b_visc(3),
    f_coulomb(3), coulomb_velocity_scale]."""
    Mm, h, st = mass_bias(theta, thd, geo, E, U, g, pi)
    for i in range(3):
        Mm[i, i] += joint[ROTOR + i]
        fr = joint[VISCOUS + i] * thd[i]
        if joint[COULOMB + i] != 0.0:
            fr += joint[COULOMB + i] * np.tanh(thd[i] / joint[COULOMB_SCALE])
        h[i] += fr
    x, det = solve3(Mm, tau - h)
    if det == 0.0:
        st = SINGULAR
    return x, st


@njit(cache=True)
def quantise(q, counts):
    """Encoder reading: q rounded to 2 pi / counts (no rounding when counts <= 0)."""
    if counts <= 0:
        return q.copy()
    step = 2.0 * np.pi / counts
    out = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        out[i] = np.floor(q[i] / step + 0.5) * step
    return out


@njit(cache=True)
def pd_update(q_true, qprev, vf, qref, qdref, ff, kp, kd, alpha_f, counts, Ts):
    """One sample of the drive of measurement-format.md: read the encoder, backward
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
def pd_forward(theta0, thd0, qref, qdref, tau_ff, Ts, nsub, kp, kd, alpha_f, counts,
               geo, E, U, g, pi, joint, tau_ext):
    """Forward dynamics under the sampled PD drive of measurement-format.md.

    At sample n (t = n Ts) the drive reads q_n (quantised to ``counts`` per revolution when
    counts > 0), forms the backward-difference velocity through a first-order low-pass
    (alpha_f; 1 means unfiltered), computes tau_n = kp (qref_n - q_n) + kd (qdref_n - qd_n)
    + tau_ff_n and holds it over [t_n, t_n+1) where ``nsub`` classical RK4 steps integrate.
    ``tau_ext`` (N, 3) is added to the drive torque (zero for a pure PD run; a pure torque
    run uses kp = kd = 0). Returns (theta, thd, thdd, tau, status, n_done) at the samples.
    """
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
    for n in range(N):
        if n == 0:
            qprev = quantise(th, counts)
        tau, qprev, vf = pd_update(th, qprev, vf, qref[n], qdref[n], tau_ff[n] + tau_ext[n],
                                   kp, kd, alpha_f, counts, Ts)
        TH[n] = th
        WD[n] = w
        TAU[n] = tau
        a0, st = forward_rhs(th, w, tau, geo, E, U, g, pi, joint)
        AC[n] = a0
        if st != 0:
            return TH, WD, AC, TAU, st, n
        if n == N - 1:
            break
        for sub in range(nsub):
            if sub == 0:
                k1, s1 = a0, 0  # the sample's acceleration is the first stage
            else:
                k1, s1 = forward_rhs(th, w, tau, geo, E, U, g, pi, joint)
            k2, s2 = forward_rhs(th + 0.5 * h * w, w + 0.5 * h * k1, tau, geo, E, U, g, pi, joint)
            w2 = w + 0.5 * h * k1
            k3, s3 = forward_rhs(th + 0.5 * h * w2, w + 0.5 * h * k2, tau, geo, E, U, g, pi, joint)
            w3 = w + 0.5 * h * k2
            k4, s4 = forward_rhs(th + h * w3, w + h * k3, tau, geo, E, U, g, pi, joint)
            w4 = w + h * k3
            if s1 + s2 + s3 + s4 != 0:
                return TH, WD, AC, TAU, max(s1, s2, s3, s4), n
            th = th + h / 6.0 * (w + 2.0 * w2 + 2.0 * w3 + w4)
            w = w + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return TH, WD, AC, TAU, 0, N


@njit(cache=True, parallel=True)
def pd_forward_batch(theta0, thd0, qref, qdref, tau_ff, Ts, nsub, kp, kd, alpha_f, counts,
                     geo, E, U, G, PI, JOINT, tau_ext):
    """pd_forward for K parameter sets at once (rows of G, PI, JOINT), one thread each:
    the finite-difference columns of an output-error Jacobian. Returns theta (K, N, 3),
    tau (K, N, 3), status (K,) and n_done (K,)."""
    K = PI.shape[0]
    N = qref.shape[0]
    TH = np.zeros((K, N, 3))
    TAU = np.zeros((K, N, 3))
    ST = np.zeros(K, dtype=np.int64)
    ND = np.zeros(K, dtype=np.int64)
    for k in prange(K):
        th, _, _, tau, st, nd = pd_forward(theta0, thd0, qref, qdref, tau_ff, Ts, nsub, kp, kd, alpha_f,
                                           counts, geo, E, U, G[k], PI[k], JOINT[k], tau_ext)
        TH[k] = th
        TAU[k] = tau
        ST[k] = st
        ND[k] = nd
    return TH, TAU, ST, ND
