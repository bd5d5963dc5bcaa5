"""The model a diagnosis fits, and its fit: inverse dynamics along the filtered measured
motion (estimation/prepared.py) from the engine-agnostic regressor, the rigid bodies' base
parameters free or held, plus effect terms of the library, each through its hook; the
separability test of a term against the rigid-body columns; the weighted nonlinear least
squares with its evidence (BIC, HAC Wald test).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from scipy import optimize, stats

from deltabench.engines.model import parameters as registry
from deltabench.engines.model import regressor
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.effects import (
    EFFECTS,
    Effect,
    SensorTransform,
    coulomb_friction,
    gravity_with,
    joint_array,
    joint_array_torque,
)

from .base_model import BaseParameterModel
from .compressed_lsq import CompressedProblem
from .prepared import Prepared
from .results import Analysis
from .uncertainty import RCOND, analyse

# a fit whose Jacobian has more elements than this (32 MB a copy) runs on its QR factor: below
# it the rows themselves, the Jacobian only at accepted points (two 8 s diagnoses 2.1 s, as before
# the factor; 2.7-2.9 s on it)
COMPRESS_ABOVE = 4_000_000
MOTION_CACHE = 2  # regressors kept per prepared file: the base point's and the column's being differenced


@dataclass(frozen=True)
class Term:
    """One effect in the model, on the given joints (1-based)."""

    id: str
    joints: tuple = (1, 2, 3)

    @property
    def per_joint(self) -> bool:
        return EFFECTS[self.id].per_joint

    def names(self) -> list[str]:
        units = EFFECTS[self.id].units
        if not self.per_joint:
            return list(units)
        return [n for n in units if int(n[-1]) in self.joints]


class EffectModel:
    """Predicted (filtered, decimated) torques at the fit samples: the rigid bodies (their
    base parameters free, or the nominal's held) plus effect terms."""

    def __init__(self, preps: list[Prepared], bm: BaseParameterModel, rigid_free: bool, terms):
        self.preps, self.bm, self.rigid_free, self.terms = preps, bm, rigid_free, list(terms)
        self.nominal = bm.prior
        self._motion: OrderedDict = OrderedDict()  # the last regressors by what moves the motion
        self.rigid_names = list(bm.names) if rigid_free else []
        self.effect_names = [n for t in self.terms for n in t.names()]
        self.names = self.rigid_names + self.effect_names
        self._platform = bm.columns.index("m_platform")

    def initial(self, rigid_values=None) -> np.ndarray:
        rig = (self.bm.beta0 if rigid_values is None else np.asarray(rigid_values, float)) if self.rigid_free \
            else np.zeros(0)
        return np.concatenate([rig, [registry.neutral(n) for n in self.effect_names]])

    def scales(self, x) -> np.ndarray:
        rig = np.sqrt(np.einsum("ki,ij,kj->k", self.bm.basis.K, self.bm.cov0, self.bm.basis.K)) \
            if self.rigid_free else np.zeros(0)
        return np.concatenate([rig, [registry.scale(n) for n in self.effect_names]])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        nr = len(self.rigid_names)
        lo, hi = registry.bounds(self.effect_names)
        return np.concatenate([np.full(nr, -np.inf), lo]), np.concatenate([np.full(nr, np.inf), hi])

    def _columns(self, pr: Prepared, q, qd, qdd, g, moved: bool, names=None) -> np.ndarray:
        return pr.columns(self.bm.columns if names is None else names, self.nominal.geometry, g,
                          (q, qd, qdd) if moved else None)

    def effects(self, x) -> list[Effect]:
        """The effect terms at x, as Effects (every hook: sensor ones included)."""
        e = dict(zip(self.effect_names, x[len(self.rigid_names):]))
        return [Effect(t.id, {n: e[n] for n in t.names()}, t.joints) for t in self.terms]

    def predict(self, x) -> np.ndarray:
        beta = x[:len(self.rigid_names)]
        effs = self.effects(x)
        sensor = SensorTransform.of(effs)
        g = gravity_with(self.nominal.gravity_vector(), effs)
        ja = joint_array(effs)
        mp = sum(e.parameters["m_payload"] for e in effs if e.id == "payload_mass")
        out = []
        for k, pr in enumerate(self.preps):
            rigid, platform, qd, qdd = self.motion_terms(k, pr, sensor, g)
            tau = rigid @ beta if self.rigid_free else rigid
            if mp:
                tau = tau + mp * platform
            sign = pr.coulomb_sign() if np.any(coulomb_friction(ja)) else 0.0
            out.append(sensor.logged(tau + joint_array_torque(ja, qd, qdd, sign)))
        return np.concatenate(out)

    def motion_columns(self, pr: Prepared, sensor: SensorTransform, g, names=None) -> tuple:
        """(Y, qd, qdd) along the motion as an encoder offset, a delay and the gravity move it;
        Y over ``names`` (default: every column of the rigid-body model)."""
        d = sensor.delay
        q, qd, qdd = pr.motion.evaluate(pr.t_fit - d) if d else (pr.q, pr.qd, pr.qdd)
        return self._columns(pr, sensor.true_angles(q), qd, qdd, g, moved=sensor.moves_angles, names=names), qd, qdd

    def design_names(self) -> list[str]:
        """The columns of the base parameters' design: their representatives'."""
        return [self.bm.columns[j] for j in self.bm.basis.independent]

    def forget(self) -> None:
        """Drop the kept regressors (a finished fit's model predicts again from scratch)."""
        self._motion.clear()

    def motion_terms(self, k: int, pr: Prepared, sensor: SensorTransform, g) -> tuple:
        """(rigid-body part, payload column, qd, qdd) along the moved motion: the base
        parameters' design (rigid body free) or the held rigid body's torques, and the
        platform's column. The last MOTION_CACHE are kept by what moves the motion (offset,
        delay, gravity): the regressor is most of a prediction's cost, and every
        finite-difference column of a parameter that enters linearly (a base parameter, a
        friction, a payload, a gain) moves none of them, so it reads the base point's (the same
        numbers). Kept reduced, not as the regressor (a fortieth of it for a held rigid body)."""
        key = (k, sensor.offset.tobytes(), float(sensor.delay), np.asarray(g, float).tobytes())
        hit = self._motion.get(key)
        if hit is not None:
            self._motion.move_to_end(key)
            return hit
        if self.rigid_free:  # only the representatives' columns (the design) and the platform's
            Y, qd, qdd = self.motion_columns(pr, sensor, g, self.design_names() + [self.bm.columns[self._platform]])
            rigid, platform = np.ascontiguousarray(Y[:, :, :-1]), Y[:, :, -1].copy()
        else:
            Y, qd, qdd = self.motion_columns(pr, sensor, g)
            rigid, platform = Y @ self.bm.pi0, Y[:, :, self._platform].copy()
        hit = (rigid, platform, qd, qdd)
        self._motion[key] = hit
        while len(self._motion) > MOTION_CACHE * len(self.preps):
            self._motion.popitem(last=False)
        return hit

    def gravity_load(self, pr: Prepared) -> np.ndarray:
        """The nominal's static torque along the motion: a feature of the residual analysis."""
        z = np.zeros_like(pr.qd)
        Y = regressor.regressor(self.bm.columns, pr.q, z, z, self.nominal.geometry, self.nominal.gravity_vector())
        return Y @ self.bm.pi0

    def description(self, x) -> RobotDescription:
        """A physical description of x for another engine: the consistent model of the base
        parameters (or the nominal) with the dynamic effects found."""
        nr = len(self.rigid_names)
        desc = self.bm.realise(x[:nr]).description if self.rigid_free else self.nominal
        return desc.with_merged_effects(*(e for e in self.effects(x) if e.hook != "sensor"))


def separable(preps, bm, rigid_free: bool, term: Term, y=None) -> tuple[bool, list]:
    """Whether the term's linearised torque columns add their full rank to the rigid-body
    columns (RCOND, as uncertainty.analyse), and for each direction they do not add, the
    base parameters it moves with (by weight in the null vector)."""
    m = EffectModel(preps, bm, rigid_free, [term])
    x0 = m.initial()
    nr = len(m.rigid_names)
    base = m.predict(x0)
    At = np.empty((len(m.names), base.size))
    for j in range(len(m.names)):
        h = 1e-6 * max(m.scales(x0)[j], 1e-9)
        xp = x0.copy()
        xp[j] += h
        At[j] = ((m.predict(xp) - base).ravel()) / h
    A = At.T
    norms = np.linalg.norm(A, axis=0)
    if np.any(norms[nr:] == 0):
        return False, []
    An = A / np.where(norms > 0, norms, 1.0)
    _, s, Vt = np.linalg.svd(An, full_matrices=False)
    null = Vt[s < RCOND * s[0]]
    alike = []
    for v in null:
        w = np.abs(v[:nr])
        if w.size and w.max() > 0:
            alike += [bm.names[k] for k in np.flatnonzero(w > 0.1 * w.max())]
    ok = not any(np.linalg.norm(v[nr:]) > 1e-3 for v in null)
    return ok, sorted(set(alike), key=bm.names.index)


@dataclass
class EffectFit:
    model: EffectModel
    values: np.ndarray
    residual: np.ndarray  # (S, 3)
    weights: np.ndarray
    analysis: Analysis
    rss_w: float
    n: int

    @property
    def gap(self) -> float:
        return float(np.sqrt(np.mean(self.residual**2)))

    def bic(self) -> float:
        """Gaussian BIC with a noise variance per motor (the fit's weighting)."""
        S = self.residual.shape[0]
        ll = S * np.sum(np.log(np.mean(self.residual**2, axis=0)))
        return float(ll + len(self.values) * np.log(self.n))

    def wald(self, names) -> tuple[float, int, float]:
        idx = [self.model.names.index(n) for n in names]
        cov = np.asarray(self.analysis.cov)[np.ix_(idx, idx)]
        ref = np.array([registry.neutral(n) for n in names])
        th = self.values[idx] - ref
        try:
            W = float(th @ np.linalg.solve(cov, th))
        except np.linalg.LinAlgError:
            W = float(th @ np.linalg.pinv(cov) @ th)
        return W, len(idx), float(stats.chi2.sf(W, len(idx)))


def fit_effects(model: EffectModel, y: np.ndarray, x0: np.ndarray, weights=None) -> EffectFit:
    """Weighted nonlinear least squares of the model to the torques y from x0 (per-motor
    weights from the residual noise, two passes), with its analysis."""
    if len(x0) == 0:  # the nominal model with nothing free: only its residual
        r = y - model.predict(x0)
        model.forget()
        w = 1.0 / np.maximum(np.sqrt(np.mean(r**2, axis=0)), 1e-9)
        rw = (r * w[None, :]).ravel()
        return EffectFit(model, x0, r, w, Analysis.empty(), float(rw @ rw), rw.size)
    scale = model.scales(x0)
    w = np.ones(3) if weights is None else weights.copy()

    def res(xs, w):
        return ((y - model.predict(xs * scale)) * w[None, :]).ravel()

    lo, hi = model.bounds()
    # start a tenth of a scale inside a bound: trf's Coleman-Li scaling barely moves a
    # variable that starts on its bound (a payload started at 0 kg stayed there)
    inside = 0.1 * scale
    near = np.isfinite(lo) & (x0 - lo < inside)
    x0 = x0.copy()
    x0[near] = np.minimum(lo[near] + inside[near], 0.5 * (lo[near] + hi[near]))
    xs = x0 / scale
    bounds = (lo / scale, hi / scale)
    for _ in range(2):  # per-motor weights from the residual noise
        # a large Jacobian on the QR factor of [J | r] (estimation/compressed_lsq.py): the rows'
        # own steps without trf's copies of the Jacobian (an hour: 0.6 GB)
        prob = CompressedProblem(res, bounds, diff_step=1e-6, compress=y.size * len(xs) > COMPRESS_ABOVE)
        sol = optimize.least_squares(prob.fun, xs, jac=prob.jac, args=(w,), method="trf", x_scale=1.0,
                                     bounds=bounds, ftol=1e-10, xtol=1e-10, gtol=1e-10, max_nfev=200)
        xs = sol.x
        r = y - model.predict(xs * scale)
        w = 1.0 / np.maximum(np.sqrt(np.mean(r**2, axis=0)), 1e-9)
    x = xs * scale
    rw = (r * w[None, :]).ravel()
    # the Jacobian of the final weighted residual, in the parameters' own units
    Jw = weighted_jacobian(model, x, scale, w)
    ana = analyse(Jw, rw, model.names, x, len(y))
    model.forget()  # a search keeps many finished fits: none keeps its regressors
    return EffectFit(model, x, r, w, ana, float(rw @ rw), rw.size)


def weighted_jacobian(model, x, scale, w):
    """d (weighted residual) / dx by forward differences of 1e-6 of each scale."""
    base = model.predict(x)
    Jt = np.empty((len(x), base.size))  # row by row: a list of columns held it twice
    for k in range(len(x)):
        h = 1e-6 * scale[k]
        xp = x.copy()
        xp[k] += h
        Jt[k] = ((model.predict(xp) - base) * w[None, :]).ravel() / h
    return Jt.T


def held_rigid_sensitivity(fit: EffectFit) -> np.ndarray:
    """d x / d beta: how the fit's parameters move when the held base parameters move, to
    first order: -(J^T J)^+ J^T (-D) with J the fit's weighted Jacobian and D the base
    parameters' weighted torque columns along the fitted motion."""
    m = fit.model
    x = fit.values
    J = weighted_jacobian(m, x, m.scales(x), fit.weights)
    effs = m.effects(x)
    sensor = SensorTransform.of(effs)
    g = gravity_with(m.nominal.gravity_vector(), effs)
    D = np.concatenate([(m.motion_columns(pr, sensor, g, m.design_names())[0] / sensor.gain[None, :, None]
                         * fit.weights[None, :, None]).reshape(-1, m.bm.count) for pr in m.preps])
    A, *_ = np.linalg.lstsq(J, D, rcond=None)
    return -A


def held_rigid_covariance(fit: EffectFit, names, cov) -> np.ndarray | None:
    """The covariance the held rigid body's own uncertainty adds to the fit's parameters (a
    consider covariance, A C A^T with A = held_rigid_sensitivity). ``names``, ``cov``: the
    base parameters' covariance as the baseline's estimate gives it; None when the rigid
    body is free or it does not cover every base parameter of the model."""
    m = fit.model
    if m.rigid_free or any(n not in names for n in m.bm.names):
        return None
    order = [list(names).index(n) for n in m.bm.names]
    A = held_rigid_sensitivity(fit)
    return A @ np.asarray(cov, float)[np.ix_(order, order)] @ A.T


def log_p(W: float, df: int) -> float:
    """log of the chi-square tail, finite where scipy's underflows (asymptotic form)."""
    lp = float(stats.chi2.logsf(W, df))
    if np.isfinite(lp):
        return lp
    from scipy.special import gammaln

    return float(-0.5 * W + (0.5 * df - 1.0) * np.log(0.5 * W) - gammaln(0.5 * df))


def term_parameters(f: EffectFit, term: Term) -> dict:
    """Value and std of each of the term's parameters in the fit."""
    out = {}
    for n in term.names():
        k = f.model.names.index(n)
        out[n] = {"value": float(f.values[k]), "std": f.analysis.std[k]}
    return out
