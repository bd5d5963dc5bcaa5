"""Estimation in base parameters: what IDIM and output error share.

A :class:`BaseParameterModel` holds the prior (a description with its uncertainty), the base
parameters of its geometry (engines/model/base_parameters.py) over the 40 standard
parameters plus the linear joint effects the prior carries (J, b, fc), and turns an
estimate of the base parameters into

* the contract's ``base_parameters`` items (value, HAC std, combination, unit, verdict),
* derived standard or physical parameters (default the four masses) with a std that
  includes what the prior can move them by (estimation/prior.py),
* a physically consistent full model reproducing them (estimation/consistent.py), written
  as a mass-properties file.

It also gives an engine the dynamics of any base-parameter vector: directly (a realisation
that need not be physical) to engines that integrate the reduced equations
(ParameterSetSimulator), through the consistent model to any other.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from deltabench.engines.model import base_parameters as bp
from deltabench.engines.model import parameters as registry
from deltabench.engines.model.description import DynamicParameters, ParameterView, RobotDescription
from deltabench.engines.model.effects import JOINT_SLOTS
from deltabench.engines.model.engine import ParameterSetSimulator
from deltabench.engines.model.geometry import KINDS
from deltabench.engines.model.parameters import N_STANDARD

from . import consistent
from .prior import PriorUncertainty, posterior
from .results import Analysis, BaseBlock
from .uncertainty import verdict as data_verdict

DEFAULT_DERIVED = ("m_arm", "m_forearm", "m_rod", "m_platform")
# the physical margin at which an engine's design columns are taken (design_from_runs): a tenth
# of each body's own inertia added on its diagonal
WIDEN = 0.1


def joint_effect_columns(desc: RobotDescription) -> list[str]:
    """The linear joint-effect parameters a description carries (they join the columns)."""
    out = []
    for e in desc.effects:
        if e.id in JOINT_SLOTS:
            out += [n for n in e.parameters if n not in out]
    return out


RESOLVE = 1e-3  # how closely a trial point's realisation holds its base parameters (x the prior's std)


class BaseParameterModel:
    def __init__(self, prior: RobotDescription, uncertainty: PriorUncertainty | None = None,
                 derive=DEFAULT_DERIVED):
        self.prior = prior
        self.uncertainty = uncertainty or PriorUncertainty()
        derive = prior.own(derive) if tuple(derive) == DEFAULT_DERIVED else tuple(derive)  # no rod: no m_rod
        absent = [n for n in derive if n not in prior.own(derive)]
        if absent:
            raise ValueError(f"derived parameters {absent}: the robot {prior.robot_name} has no connecting rods")
        self.derive = registry.check_names(derive, "derived parameters")
        self.effect_columns = joint_effect_columns(prior)
        self.basis = bp.for_description(prior, self.effect_columns)
        self.columns = list(self.basis.columns)
        missing = [n for n in self.derive if registry.parameter(n).family == "effect" and n not in self.columns]
        if missing:
            raise ValueError(f"derived parameters {missing}: effect parameters the prior does not carry (its "
                             f"effects: {[e.id for e in prior.effects] or 'none'})")
        self.pi0 = np.concatenate([prior.standard_parameters(),
                                   [prior.effect_value(n) for n in self.effect_columns]])
        self.cov0 = self.uncertainty.covariance(prior, self.columns)
        self.beta0 = self.basis.values(self.pi0)
        self.names = list(self.basis.names)
        # (beta, realisation) of the last consistent realisation
        self._last: tuple[tuple, consistent.Realisation] | None = None
        self.trial_std: np.ndarray | None = None  # the start's std of each base parameter (trial_covariance)

    @property
    def count(self) -> int:
        return self.basis.count

    # -- dynamics of a base-parameter vector ------------------------------------------------
    def dynamic_parameters(self, beta) -> DynamicParameters:
        """The reduced dynamics of beta: the prior with only the representatives moved."""
        pi = self.basis.realise(beta, self.pi0)
        joint = self.prior.joint_effects().copy()
        for j, n in enumerate(self.effect_columns):
            joint[registry.parameter(n).joint_array_index] = pi[N_STANDARD + j]
        return DynamicParameters(pi[:N_STANDARD], self.prior.gravity_vector(), joint)

    def apply(self, engine, beta, cov_beta=None) -> None:
        """Give ``engine`` the dynamics of beta."""
        if isinstance(engine, ParameterSetSimulator):
            engine.set_parameters(self.dynamic_parameters(beta))
            return
        engine.set_description(self.realise(beta, cov_beta).description)

    def realise(self, beta, cov_beta=None) -> consistent.Realisation:
        beta = np.asarray(beta, float)
        key = (beta.tobytes(), None if cov_beta is None else np.asarray(cov_beta, float).tobytes())
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        cov = self.trial_covariance() if cov_beta is None else cov_beta
        r = consistent.realise(self.basis, beta, cov, self.prior, self.pi0, self.cov0)
        self._last = (key, r)
        return r

    def trial_covariance(self) -> np.ndarray:
        """The metric a trial point without a covariance of its own (a replay's) is realised in
        when no physical robot has it exactly: the start's std where it has one (an output-error
        fit started from IDIM: the nearest physical robot within the start's own uncertainty),
        else RESOLVE of the prior's. A diagonal of 1e-6 |beta| weighed the base parameters 1e12
        over the prior and the convex solver called the problem infeasible (every output-error
        fit in base parameters on an engine without reduced dynamics ended there); RESOLVE of
        the prior alone made IDIM's start realisable only by bodies at the edge of the physical
        set (a platform of 1 g, which pybullet's replay did not survive)."""
        K = self.basis.K
        var = (RESOLVE ** 2) * np.einsum("ki,ij,kj->k", K, self.cov0, K)
        if self.trial_std is not None:
            s = np.asarray(self.trial_std, float)
            known = np.isfinite(s) & (s > 0)
            var = np.where(known, np.where(known, s, 0.0) ** 2, var)
        return np.diag(var)

    def design_from_regressor(self, Y_columns) -> np.ndarray:
        """(S, 3, r) from a regressor over the columns (S, 3, n)."""
        return self.basis.design(Y_columns)

    def design_from_runs(self, torques, many=None) -> tuple[np.ndarray, np.ndarray]:
        """(the prior's torques (S, 3), the design (S, 3, r)) from an engine, column by column:
        ``torques(description)`` gives the drive torques (S, 3) of a physical description, and
        ``many(descriptions)`` (optional) those of several at once (parallel_runs). The prior
        has a run of its own: moved along the design from the widened point instead, Exudyn's
        estimate on 1 s of data went from 2.9 to 3.2 sigma off the fast path's (its error is
        not the same at both points). Base parameter k's column is the torque's
        derivative along its representative alone (``design`` takes the representatives'
        columns); the torque is linear in the standard parameters, so that derivative is the
        same at every point, and is taken as the difference of two runs at a point of ample
        physical margin: the prior with WIDEN of its own size added to every body's
        inertia about its centre of mass (a slender forearm's inertia about its axis is 1e-3
        of its others, so on the prior itself an inertia step had to stay below 7e-5 kg m^2 to
        keep the triangle inequality, and the column drowned in the engine's own error). No
        base-parameter vector has to be realised as bodies."""
        wide = self._widened()
        steps = [self._stepped(wide, j) for j in self.basis.independent]
        descs = [self.prior, wide] + [d for d, _ in steps]
        runs = many(descs) if many is not None else [torques(d) for d in descs]
        at = runs[1]
        return runs[0], np.stack([(run - at) / h for run, (_, h) in zip(runs[2:], steps)], axis=-1)

    def _widened(self) -> RobotDescription:
        """The prior, each body's inertia about its centre of mass plus WIDEN x its half trace
        on the diagonal: every eigenvalue and every triangle-inequality margin grows by it."""
        bodies = {}
        for k, b in self.prior.bodies.items():
            extra = WIDEN * float(np.trace(b.inertia_matrix)) / 2.0
            bodies[k] = replace(b, inertia=tuple(map(tuple, b.inertia_matrix + extra * np.eye(3))))
        return replace(self.prior, bodies=bodies)

    def _stepped(self, at: RobotDescription, j: int) -> tuple[RobotDescription, float]:
        """``at`` with column j alone moved, by a step of a quarter of WIDEN of its body's own
        size (mass, inertia, their geometric mean for a first moment), either sign, halved
        while a body would not be physical."""
        name = self.columns[j]
        if j < N_STANDARD:
            raw = np.concatenate([at.kind_standard(k) for k in KINDS])  # no inertial effects
            body = at.bodies[registry.parameter(name).kind]
            size_i = float(np.trace(body.inertia_matrix)) / 2.0
            size = {"kg": body.mass, "kg m": np.sqrt(body.mass * size_i), "kg m^2": size_i}[registry.unit(name)]

            def move(h):
                pi = raw.copy()
                pi[j] += h
                return at.with_standard_parameters(pi)
        else:
            view = ParameterView([name])
            v0 = float(view.get(at)[0])
            size = registry.scale(name, v0)

            def move(h):
                return view.set(at, [v0 + h])
        for h in (sign * 0.25 * WIDEN * size * 0.5 ** i for i in range(40) for sign in (1.0, -1.0)):
            try:
                stepped = move(h)
            except ValueError:  # a mass stepped through zero
                continue
            if all(b.physically_consistent() for b in stepped.bodies.values()):
                return stepped, h
        raise consistent.ConsistencyError(f"design column of '{name}': no step of it keeps the bodies physical")

    # -- results ------------------------------------------------------------------------------
    def finish(self, beta, cov_beta, analysis: Analysis) -> BaseBlock:
        """Base-parameter items, derived parameters, the consistent model and its note."""
        beta = np.asarray(beta, float)
        cov_beta = np.asarray(cov_beta, float)
        std = analysis.std or [None] * self.count
        verdicts = analysis.verdict
        # a base parameter the data did not identify enters with its prior variance only
        cb = cov_beta.copy()
        for k, s in enumerate(std):
            if s is None:
                cb[k, :] = cb[:, k] = 0.0
                cb[k, k] = float(self.basis.K[k] @ self.cov0 @ self.basis.K[k]) * 1e6
        post = posterior(self.pi0, self.cov0, self.basis.K, beta, cb, self.columns)
        real = self.realise(beta, cb)
        derived = {}
        for n in self.derive:
            d = post.derived(n, at=real.pi)
            derived[n] = {"value": d["value"], "std": d["std"], "std_data": d["std_data"], "std_prior": d["std_prior"],
                          "initial": d["prior_value"], "prior_std": d["prior_std"], "unit": registry.unit(n),
                          "verdict": d["verdict"]}
        items = self.basis.items(beta, std, extra={
            "initial": self.beta0.tolist(),
            "verdict": [verdicts.get(nm, data_verdict(None, False)) for nm in self.names]})
        return BaseBlock(
            base_parameters={"count": self.count, "items": items, "tolerance": self.basis.tolerance,
                             "unidentifiable": self.basis.unidentifiable, "method": self.basis.to_json()["method"]},
            parameters=derived, model=real.description, consistency=real.note, consistency_exact=real.exact,
            posterior=post, prior={"source": self.prior.source or self.prior.name,
                                   "uncertainty": self.uncertainty.to_dict(), "description": self.prior.to_dict()})
