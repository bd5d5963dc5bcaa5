"""The inverse-dynamics design and its solves: the weighted (and reweighted) least-squares
step, the analytic design of named parameters, the margins of physical consistency and the
consider covariance of held parameters (used by the IDIM fit and by output error).
"""

from __future__ import annotations

import numpy as np

from deltabench.engines.model import parameters as registry
from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.engines.model.geometry import KINDS
from deltabench.engines.model.inertia import pseudo_inertia
from deltabench.engines.model.layout import PARAMS_PER_BODY

from .consistent import MARGIN
from .prepared import DEFAULT_CUTOFF_HZ, Prepared, torque_timing
from .prior import PriorUncertainty
from .uncertainty import RCOND


def standard_parameter_jacobian(view: ParameterView, desc: RobotDescription, p) -> np.ndarray:
    """d pi / d p (40, P) of the standard parameters: pi(p) is at most quadratic, so a central
    difference is exact up to rounding. Any values (a negative mass included)."""
    cols = []
    for k in range(len(p)):
        h = 1e-4 * max(1.0, abs(p[k]))
        pp, pm = np.array(p, float), np.array(p, float)
        pp[k] += h
        pm[k] -= h
        cols.append((view.dynamic(desc, pp).pi - view.dynamic(desc, pm).pi) / (2 * h))
    return np.stack(cols, -1)

def weighted_step(A, res, weights):
    """Weighted least-squares step on column-normalised design (directions below the
    identifiability threshold are left alone) and its iid standard deviations."""
    P = A.shape[-1]
    Aw = (A * weights[None, :, None]).reshape(-1, P)
    rw = (res * weights[None, :]).reshape(-1)
    norms = np.linalg.norm(Aw, axis=0)
    norms[norms == 0] = 1.0
    x, *_ = np.linalg.lstsq(Aw / norms, rw, rcond=RCOND)
    dp = x / norms
    r = rw - Aw @ dp
    s2 = float(r @ r) / max(r.size - P, 1)
    std = np.sqrt(np.clip(np.diag(np.linalg.pinv(Aw.T @ Aw, rcond=RCOND**2)) * s2, 0, None))
    return dp, std


def reweighted_step(A, res, weights):
    """Two passes: the step, then per-motor weights from the residual noise of each motor."""
    for _ in range(2):
        dp, std_iid = weighted_step(A, res, weights)
        sig = np.sqrt(np.mean((res - A @ dp) ** 2, axis=0))
        weights = 1.0 / np.maximum(sig, 1e-12)
    return dp, std_iid, weights


def consistency_margins(view: ParameterView, desc: RobotDescription, p, prior_factors=None) -> np.ndarray:
    """Per kind the view touches: the smallest eigenvalue of its pseudo-inertia in units of
    the prior's (L^-1 J(p) L^-T with J(prior) = L L^T, which is 1 at the prior and 0 at the
    edge of physical consistency) minus MARGIN; per effect parameter its distance inside the
    registry bounds. All >= 0 for a physically consistent, admissible estimate; continuous in
    p (no body is built), so a constrained solver can use it at any trial point."""
    dp = view.dynamic(desc, p)
    factors = prior_factors or prior_pseudo_factors(view, desc)
    out = []
    for k, Linv in factors.items():
        i = KINDS.index(k) * PARAMS_PER_BODY
        J = pseudo_inertia(dp.pi[i:i + PARAMS_PER_BODY])
        out.append(np.linalg.eigvalsh(Linv @ J @ Linv.T)[0] - MARGIN)
    for n, v in zip(view.names, p):
        pr = registry.parameter(n)
        if pr.family == "effect":
            out += [v - pr.lower if np.isfinite(pr.lower) else 1.0, pr.upper - v if np.isfinite(pr.upper) else 1.0]
    return np.array(out)


def prior_pseudo_factors(view: ParameterView, desc: RobotDescription) -> dict:
    """kind -> L^-1 of the prior's pseudo-inertia J = L L^T, for the kinds the view touches."""
    out = {}
    pi = desc.standard_parameters()
    for k in registry.kinds_of(view.names):
        i = KINDS.index(k) * PARAMS_PER_BODY
        out[k] = np.linalg.inv(np.linalg.cholesky(pseudo_inertia(pi[i:i + PARAMS_PER_BODY])))
    return out


def analytic_design(view: ParameterView, desc: RobotDescription, p, preps):
    """tau(p) (S, 3) and d tau / dp (S, 3, P) over all files from the regressor, for any p
    (central differences: exact for the at most quadratic inertial map)."""
    geo = desc.geometry
    taus, As = [], []
    for pr in preps:
        tau0 = pr.torques(view.dynamic(desc, p), geo)
        A = np.empty(tau0.shape + (len(p),))
        for k in range(len(p)):
            h = 1e-4 * max(1.0, abs(p[k]))
            pp, pm = np.array(p, float), np.array(p, float)
            pp[k] += h
            pm[k] -= h
            A[..., k] = (pr.torques(view.dynamic(desc, pp), geo) - pr.torques(view.dynamic(desc, pm), geo)) / (2 * h)
        taus.append(tau0)
        As.append(A)
    return np.concatenate(taus), np.concatenate(As)


def held_prior_std(view: ParameterView, desc: RobotDescription, prior: PriorUncertainty, p, data,
                   weights=None) -> list:
    """What the prior uncertainty of the held parameters moves each fitted value by (a
    consider covariance): the fitted values absorb a change of the held standard parameters
    through the weighted least-squares map Aw^+ Y_w along the measured motion. ``data``:
    Prepared files or measurements; ``weights`` per motor (default: from the residuals)."""
    preps = [d if isinstance(d, Prepared) else Prepared(d, DEFAULT_CUTOFF_HZ, torque_timing(d, "auto"), None)
             for d in data]
    tau, A = analytic_design(view, desc, p, preps)
    if weights is None:
        y = np.concatenate([pr.tau for pr in preps])
        weights = 1.0 / np.maximum(np.sqrt(np.mean((y - tau) ** 2, axis=0)), 1e-12)
    cols = registry.standard_names()
    S_h = prior.covariance(desc, cols, known=view.names)
    Y = np.concatenate([pr.standard_regressor(desc.geometry, desc.gravity_vector()) for pr in preps])
    Aw = (A * weights[None, :, None]).reshape(-1, len(p))
    Yw = (Y * weights[None, :, None]).reshape(-1, len(cols))
    B = np.linalg.lstsq(Aw, Yw, rcond=None)[0]  # (P, 40)
    return np.sqrt(np.clip(np.diag(B @ S_h @ B.T), 0, None)).tolist()
