"""A physically consistent full model that reproduces identified base parameters.

Choice: pseudo-inertia LMIs in cvxpy (convex; a global optimum with a solver certificate),
not the log-Cholesky parameterisation in scipy (unconstrained but non-convex, so local
optima and starting points). The metric is the prior's own Mahalanobis distance
(estimation/prior.py), the same one that gives the derived values their uncertainties, so
when no constraint is active the model is exactly the posterior mean at exact base
parameters. The entropic (log-det) divergence of Lee, Wensing and Park (2020) was
considered: it is coordinate-free but has no stated uncertainty behind it, and the reported
stds would then describe a different estimator than the reported values.

    minimise    (pi - pi0)^T S0^-1 (pi - pi0)
    subject to  K pi = beta_hat                   (the identified base parameters)
                J_k(pi) >= MARGIN J_k(pi0)         (pseudo-inertia of every kind, in the LMI sense)
                effect parameters within their registry bounds

MARGIN keeps every body strictly physical (at least 1e-3 of the prior's mass distribution in
every direction: never a zero mass). When the identified values admit no physical robot
(noise on a poorly determined base parameter), the equality becomes a penalty in the base
parameters' own covariance (the maximum a posteriori physical model) and the note says how
many sigma they had to move.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from deltabench.engines.model import parameters as registry
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.geometry import KINDS
from deltabench.engines.model.inertia import pseudo_inertia
from deltabench.engines.model.layout import PARAMS_PER_BODY

MARGIN = 1e-3
SOLVER = "CLARABEL"


class ConsistencyError(RuntimeError):
    """The convex problem could not be solved (solver failure, not infeasibility)."""


@dataclass
class Realisation:
    pi: np.ndarray  # over the columns of the base parameters
    description: RobotDescription
    exact: bool  # the base parameters are reproduced exactly
    moved_sigma: float  # largest move of a base parameter, in its sigmas (0 when exact)
    note: str
    active: list = field(default_factory=list)  # kinds whose consistency constraint is active


def _psd_blocks(x, pi0, columns, cp):
    cons, kinds = [], []
    cols = list(columns)
    std = registry.standard_names()
    for i, k in enumerate(KINDS):
        idx = [cols.index(n) for n in std[PARAMS_PER_BODY * i:PARAMS_PER_BODY * (i + 1)]]
        if not np.any(pseudo_inertia(np.asarray(pi0)[idx])):
            continue  # a kind the robot does not have (the rods of a robot without rods)
        p = [x[j] for j in idx]
        Io = cp.bmat([[p[4], p[5], p[6]], [p[5], p[7], p[8]], [p[6], p[8], p[9]]])
        tr = p[4] + p[7] + p[9]
        S = 0.5 * tr * np.eye(3) - Io
        h = cp.hstack([p[1], p[2], p[3]])
        J = cp.bmat([[S, cp.reshape(h, (3, 1), order="F")], [cp.reshape(h, (1, 3), order="F"),
                                                              cp.reshape(p[0], (1, 1), order="F")]])
        J0 = pseudo_inertia(np.asarray(pi0)[idx])
        cons.append(0.5 * (J + J.T) - MARGIN * J0 >> 0)
        kinds.append(k)
    for j, n in enumerate(cols):
        pr = registry.parameter(n)
        if pr.family == "effect":
            if np.isfinite(pr.lower):
                cons.append(x[j] >= pr.lower)
            if np.isfinite(pr.upper):
                cons.append(x[j] <= pr.upper)
    return cons, kinds


def realise(basis, beta, cov_beta, prior_desc, prior_pi, prior_cov) -> Realisation:
    """The physical full model closest to the prior that has base parameters ``beta``."""
    import warnings

    import cvxpy as cp

    cols = list(basis.columns)
    n = len(cols)
    w, V = np.linalg.eigh(0.5 * (prior_cov + prior_cov.T))
    w = np.maximum(w, 1e-12 * w.max())
    Linv = (V / np.sqrt(w)).T  # S0^-1 = Linv^T Linv
    x = cp.Variable(n)
    prior_cost = cp.sum_squares(Linv @ (x - prior_pi))
    cons, kinds = _psd_blocks(x, prior_pi, cols, cp)
    Kb = basis.K
    sb = np.sqrt(np.clip(np.diag(cov_beta), 1e-300, None))
    exact = True
    try:
        prob = cp.Problem(cp.Minimize(prior_cost), cons + [Kb @ x == beta])
        with warnings.catch_warnings():  # an inaccurate solve is said in the note instead
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=SOLVER)
    except cp.error.SolverError as exc:
        raise ConsistencyError(f"consistent model: {exc}") from None
    if prob.status not in ("optimal", "optimal_inaccurate") or x.value is None:
        # no physical robot has exactly these values: move them, weighted by their covariance
        exact = False
        wb, Vb = np.linalg.eigh(0.5 * (cov_beta + cov_beta.T))
        wb = np.maximum(wb, 1e-12 * max(wb.max(), 1e-300))
        Lb = (Vb / np.sqrt(wb)).T
        # the maximum a posteriori model: the base parameters' own covariance against the
        # prior's (both terms at unit weight: a large weight on the first leaves the
        # directions only the prior fixes below the solver's tolerance)
        prob = cp.Problem(cp.Minimize(cp.sum_squares(Lb @ (Kb @ x - beta)) + prior_cost), cons)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver=SOLVER)
        except cp.error.SolverError as exc:
            raise ConsistencyError(f"consistent model: {exc}") from None
        if prob.status not in ("optimal", "optimal_inaccurate") or x.value is None:
            raise ConsistencyError(f"consistent model: solver status {prob.status}")
    pi = np.asarray(x.value, float)
    moved = 0.0 if exact else float(np.max(np.abs(Kb @ pi - beta) / sb))
    active = [k for k, m in lmi_margins(pi, prior_pi, cols).items() if m <= 2 * MARGIN]
    inaccurate = prob.status == "optimal_inaccurate"
    desc = description_of(prior_desc, pi, cols)
    if exact and not active:
        note = "physically consistent as identified (no constraint active)"
    elif exact:
        note = (f"consistency constraint active for the {', '.join(active)}: the base parameters are "
                "reproduced exactly by a body at the edge of what a mass distribution allows")
    else:
        note = (f"no physical robot has the identified base parameters exactly: they were moved by up to "
                f"{moved:.2g} sigma to the nearest physical ones")
    if inaccurate:
        note += " (the convex solver reports its solution as inaccurate)"
    return Realisation(pi, desc, exact, moved, note, active)


def lmi_margins(pi, prior_pi, columns) -> dict:
    """kind -> smallest eigenvalue of L0^-1 J(pi) L0^-T (J(prior) = L0 L0^T): 1 at the prior,
    MARGIN on the constraint J >= MARGIN J0, 0 at the edge of physical consistency."""
    cols = list(columns)
    std = registry.standard_names()
    out = {}
    for i, k in enumerate(KINDS):
        idx = [cols.index(n) for n in std[PARAMS_PER_BODY * i:PARAMS_PER_BODY * (i + 1)]]
        if not np.any(pseudo_inertia(np.asarray(prior_pi)[idx])):
            continue  # a kind the robot does not have
        Linv = np.linalg.inv(np.linalg.cholesky(pseudo_inertia(np.asarray(prior_pi)[idx])))
        out[k] = float(np.linalg.eigvalsh(Linv @ pseudo_inertia(np.asarray(pi)[idx]) @ Linv.T)[0])
    return out


def description_of(prior_desc, pi, columns):
    """The description with the bodies of pi (over ``columns``) and its linear effect
    parameters; an inertial effect (payload) is merged into the platform, so it is dropped."""
    cols = list(columns)
    std = registry.standard_names()
    full = prior_desc.standard_parameters()
    for j, nm in enumerate(std):
        if nm in cols:
            full[j] = pi[cols.index(nm)]
    effects = tuple(e for e in prior_desc.effects if e.hook != "inertial")
    d = replace(prior_desc, effects=effects).with_standard_parameters(full, "estimated (physically consistent)")
    eff = [n for n in cols if registry.parameter(n).family == "effect"]
    if eff:
        from deltabench.engines.model.description import ParameterView

        d = ParameterView(eff).set(d, [pi[cols.index(n)] for n in eff])
    return d
