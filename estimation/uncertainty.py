"""Uncertainty and identifiability of a least-squares fit, from its Jacobian and residuals.

Both estimators end in a weighted least-squares problem: residuals r (rows grouped by
sample time) and their Jacobian J with respect to the parameters. From these:

* identifiable directions: SVD of J with columns scaled to unit norm (so units do not
  matter); a direction whose singular value is below ``RCOND`` x the largest is one the data
  do not determine, and every parameter with weight in it is flagged, not given a number;
* covariance: the Newey-West (HAC) sandwich B^+ S B^+ with B = J^T J and S the
  autocorrelation-robust covariance of the per-sample scores (statsmodels), so residuals that
  are coloured (filtered torques, closed-loop angle errors) do not make intervals too narrow;
* a verdict per parameter from its relative standard deviation.
"""

from __future__ import annotations

import numpy as np
from statsmodels.stats.sandwich_covariance import S_hac_simple

from .results import Analysis

RCOND = 1e-7  # singular value ratio below which a direction is not identified
WELL_DETERMINED = 0.003  # relative std: a 1 % error is then more than 3 sigma
DETERMINED = 0.10


def verdict(rel_std: float | None, identifiable: bool) -> str:
    if not identifiable or rel_std is None or not np.isfinite(rel_std):
        return "not identifiable"
    if rel_std <= WELL_DETERMINED:
        return "well determined"
    if rel_std <= DETERMINED:
        return "determined"
    return "poorly determined"


def analyse(J, r, names, values, n_samples: int, nlags: int | None = None) -> Analysis:
    """J (rows, P) and r (rows,) of the weighted problem, rows ordered sample-major
    (``n_samples`` blocks of equal size). Returns std, cov, corr, singular values, null
    directions and a verdict per parameter."""
    J = np.asarray(J, float)
    r = np.asarray(r, float)
    P = J.shape[1]
    rows = J.shape[0]
    per = rows // max(n_samples, 1)
    if per * n_samples != rows:
        per, n_samples = 1, rows
    # per sample the scores summed over its rows, one row offset at a time: (J * r) whole was
    # another copy of J, 110 MB for an hour's diagnosis
    scores = np.zeros((n_samples, P))
    for c in range(per):
        scores += J[c::per] * r[c::per, None]
    if nlags is None:
        nlags = int(np.floor(4 * (n_samples / 100.0) ** (2.0 / 9.0)))
    S = S_hac_simple(scores, nlags=nlags)
    # rms of normalised_sensitivity per column, without forming it
    sens = np.abs(np.asarray(values, float)) * np.sqrt(np.einsum("ij,ij->j", J, J) / rows)
    return from_statistics(J, S, float(r @ r), rows, names, values, nlags, sens)


def from_statistics(A, S, rr: float, rows: int, names, values, nlags: int, sensitivity) -> Analysis:
    """The analysis from the fit's sufficient statistics: ``A`` the weighted Jacobian or any
    matrix with its singular values and right vectors (its R factor: a fit that never holds
    the Jacobian whole, estimation/replay_segments.py), ``S`` the Newey-West sum of its
    scores, ``rr`` = r^T r over ``rows`` residuals, ``sensitivity`` the rms normalised
    sensitivity per parameter."""
    A = np.asarray(A, float)
    P = A.shape[1]
    values = np.asarray(values, float)
    norms = np.linalg.norm(A, axis=0)
    norms[norms == 0] = 1.0
    An = A / norms
    if An.shape[0] > 2 * P:  # a tall matrix: the singular values and right vectors of its R factor
        An = np.linalg.qr(An, mode="r")  # (no Q: U of the whole Jacobian is never needed)
    s, Vt = np.linalg.svd(An, full_matrices=False)[1:]
    smax = s[0] if s.size and s[0] > 0 else 1.0
    keep = s > RCOND * smax
    null = Vt[~keep]
    # a parameter is unidentified when its own direction has weight in the null space
    # (a basis-independent test: the norm of its projection)
    unident = np.linalg.norm(null, axis=0) > 1e-3 if null.size else np.zeros(P, bool)
    # pseudo-inverse of B = J^T J on the identified subspace, in the original units
    Binv = (Vt[keep].T / s[keep] ** 2) @ Vt[keep]
    Binv = Binv / norms[:, None] / norms[None, :]
    dof = max(rows - int(keep.sum()), 1)
    cov = Binv @ S @ Binv * rows / dof
    cov_iid = Binv * rr / dof
    std = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    rel = np.where(values != 0, std / np.abs(values), np.inf)
    out_std, verdicts = [], []
    for k in range(P):
        ok = not unident[k]
        out_std.append(float(std[k]) if ok else None)
        verdicts.append(verdict(float(rel[k]) if ok else None, ok))
    return Analysis(
        names=list(names), std=out_std, cov=cov.tolist(), cov_iid=cov_iid.tolist(),
        corr=np.nan_to_num(corr).tolist(), relative_std=[float(x) if np.isfinite(x) else None for x in rel],
        verdict=dict(zip(names, verdicts)),
        singular_values_normalised=s.tolist(), condition_number=float(smax / s[keep][-1]) if keep.any() else None,
        null_directions=[dict(zip(names, map(float, v))) for v in null],
        hac_lags=nlags, covariance="Newey-West HAC sandwich (statsmodels), Bartlett weights",
        sensitivity_rms=dict(zip(names, np.asarray(sensitivity, float).tolist())),
        sensitivity_meaning="rms change of the weighted residual (noise sigmas) per 100 % change of each parameter",
    )


def normalised_sensitivity(J, values, noise=1.0) -> np.ndarray:
    """d(output / noise) / d(log parameter): how many noise sigmas a 100 % change moves each
    output sample (columns of J scaled by the parameter values)."""
    return np.asarray(J, float) * np.asarray(values, float)[None, :] / noise
