"""What the data cannot tell: the prior (a CAD or any description) with a stated uncertainty,
and the values the data and the prior together give to every standard parameter.

The data determine only the base parameters beta = K pi (engines/model/base_parameters.py).
Every other direction of the standard parameters pi comes from the prior. The prior is
stated physically, per body kind, as one-sigma uncertainties of

    mass                  a fraction of the prior's mass (default 30 %: the paper's own CAD ->
                          estimate changes, Table 3, are 6, 18, 50 and 21 %, rms 29 %),
    centre of mass        a fraction of the body's length, per axis (default 20 %: a cable
                          run or a motor bracket moves it by 15 % in the acceptance case),
    inertia about it      a fraction of each diagonal entry, and of sqrt(I_ii I_jj) for a
                          product of inertia (default 30 %),
    linear joint effects  a fraction of max(|value|, the registry's scale) (default 100 %),

propagated to pi through the exact (quadratic) map, linearised at the prior. With the
estimate beta_hat and its covariance S_b, the Gaussian posterior of pi is

    pi = pi0 + S0 K^T (K S0 K^T + S_b)^-1 (beta_hat - K pi0),
    S  = S0 - S0 K^T (K S0 K^T + S_b)^-1 K S0,

and its variance splits into what the prior leaves (S at S_b = 0: the directions the data
cannot see) and what the data's noise adds. A derived value (a mass, a centre of mass)
reports both, so its std never hides the assumption it rests on.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from deltabench.engines.model import parameters as registry
from deltabench.engines.model.geometry import KINDS
from deltabench.engines.model.inertia import TENSOR_INDEX, entries, steiner, tensor
from deltabench.engines.model.layout import PARAMS_PER_BODY

NOT_IN_DATA = 0.99  # a derived value whose prior variance the data reduce by < 1 %: "not in the data"


@dataclass(frozen=True)
class PriorUncertainty:
    mass: float = 0.30
    com: float = 0.20
    inertia: float = 0.30
    effect: float = 1.0

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"prior uncertainty '{k}' must be a positive number, got {v!r}")

    def to_dict(self) -> dict:
        return {"mass_relative": self.mass, "com_fraction_of_body_length": self.com,
                "inertia_relative": self.inertia, "joint_effect_relative": self.effect,
                "meaning": "one-sigma uncertainty of the prior description, per body kind"}

    def physical_std(self, desc, kind: str) -> np.ndarray:
        """One sigma of [m, c (3), I_c (6 entries)] of one kind."""
        b = desc.effective_bodies()[kind]
        Ic = b.inertia_matrix
        d = np.sqrt(np.abs(np.diag(Ic)))
        six = [self.inertia * (abs(Ic[i, j]) if i == j else d[i] * d[j]) for i, j in TENSOR_INDEX.values()]
        return np.array([self.mass * b.mass] + [self.com * desc.geometry.body_length(kind)] * 3 + six)

    def covariance(self, desc, columns, known=()) -> np.ndarray:
        """S0 over ``columns`` (standard names and linear effect parameters). ``known``:
        parameters (physical or standard names) taken as known, their uncertainty left out --
        what remains is the spread of what an estimate of them holds fixed."""
        known = set(known)
        cols = list(columns)
        std_names = registry.standard_names()
        n = len(cols)
        S = np.zeros((n, n))
        bodies = desc.effective_bodies()
        for kind in desc.kinds:  # a robot without rods: its rod parameters are zero, not uncertain
            b = bodies[kind]
            phys = np.concatenate([[b.mass], b.com_vector, entries(b.inertia_matrix)])
            G = _standard_jacobian(phys)  # (10, 10)
            ps = self.physical_std(desc, kind)
            for i, nm in enumerate(_physical_names(kind)):
                if nm in known:
                    ps[i] = 0.0
            Sk = G @ np.diag(ps ** 2) @ G.T
            for i, nm in enumerate(std_names[KINDS.index(kind) * PARAMS_PER_BODY:
                                             (KINDS.index(kind) + 1) * PARAMS_PER_BODY]):
                if nm in known and nm not in _physical_names(kind):  # a standard name set directly
                    Sk[i, :] = Sk[:, i] = 0.0
            idx = [cols.index(nm) if nm in cols else -1
                   for nm in std_names[KINDS.index(kind) * PARAMS_PER_BODY:(KINDS.index(kind) + 1) * PARAMS_PER_BODY]]
            for a, ia in enumerate(idx):
                for c, ic in enumerate(idx):
                    if ia >= 0 and ic >= 0:
                        S[ia, ic] = Sk[a, c]
        for j, nm in enumerate(cols):
            p = registry.parameter(nm)
            if p.family == "effect" and nm not in known:
                zero = registry.neutral(nm)  # the registry's accessors: every effect has both
                v = desc.effect_value(nm, default=zero)
                S[j, j] = (self.effect * max(abs(v - zero), registry.scale(nm))) ** 2
        return S


def _physical_names(kind: str) -> list[str]:
    return [f"m_{kind}"] + [f"c_{kind}_{a}" for a in "xyz"] + [f"I_{kind}_{e}" for e in
                                                              ("xx", "xy", "xz", "yy", "yz", "zz")]


def standard_from_physical(phys) -> np.ndarray:
    """[m, c, I_c entries] (10,) -> [m, m c, I_o entries] (10,)."""
    m, c = phys[0], np.asarray(phys[1:4])
    return np.concatenate([[m], m * c, entries(tensor(phys[4:10]) + steiner(m, c))])


def _standard_jacobian(phys) -> np.ndarray:
    """d standard / d physical: pi is quadratic in (m, c, I_c), so the central difference
    is exact up to rounding."""
    G = np.zeros((PARAMS_PER_BODY, PARAMS_PER_BODY))
    for k in range(PARAMS_PER_BODY):
        h = 1e-6 * max(1.0, abs(phys[k]))
        e = np.zeros(PARAMS_PER_BODY)
        e[k] = h
        G[:, k] = (standard_from_physical(phys + e) - standard_from_physical(phys - e)) / (2 * h)
    return G


def value_of(name: str, pi, columns) -> float:
    """Any registry parameter (physical, standard or effect) from a standard vector over
    ``columns`` (which must hold its kind's ten standard parameters when it is physical)."""
    p = registry.parameter(name)
    cols = list(columns)
    if p.family == "effect" or p.family in ("m", "mc", "Io"):
        return float(pi[cols.index(name)])
    k = p.kind
    std = [cols.index(n) for n in registry.standard_names()[KINDS.index(k) * PARAMS_PER_BODY:
                                                              (KINDS.index(k) + 1) * PARAMS_PER_BODY]]
    s = np.asarray(pi, float)[std]
    m, c = s[0], s[1:4] / s[0]
    if p.family == "c":
        return float(c[p.slot])
    return float(entries(tensor(s[4:10]) - steiner(m, c))[p.slot])


@dataclass
class Posterior:
    """Gaussian posterior of the standard parameters over ``columns``."""

    columns: list
    prior_mean: np.ndarray
    prior_cov: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    cov_prior_part: np.ndarray  # what the prior leaves when the base parameters are exact

    def derived(self, name: str, at=None) -> dict:
        """Value (at ``at``, default the posterior mean), total std, its data and prior parts,
        the prior's own std and a verdict of what the value rests on."""
        at = self.mean if at is None else np.asarray(at, float)
        g = np.zeros(len(self.columns))
        for k in range(len(self.columns)):
            h = 1e-7 * max(1.0, abs(at[k]))
            e = np.zeros_like(at)
            e[k] = h
            g[k] = (value_of(name, at + e, self.columns) - value_of(name, at - e, self.columns)) / (2 * h)
        var = max(float(g @ self.cov @ g), 0.0)
        var_prior = min(max(float(g @ self.cov_prior_part @ g), 0.0), var)
        var0 = max(float(g @ self.prior_cov @ g), 0.0)
        value = value_of(name, at, self.columns)
        out = {"value": value, "std": np.sqrt(var), "std_data": np.sqrt(var - var_prior),
               "std_prior": np.sqrt(var_prior), "prior_value": value_of(name, self.prior_mean, self.columns),
               "prior_std": np.sqrt(var0)}
        out["verdict"] = verdict(out)
        return out


def verdict(d: dict) -> str:
    from .uncertainty import verdict as data_verdict

    if d["prior_std"] > 0 and d["std_prior"] ** 2 >= NOT_IN_DATA * d["prior_std"] ** 2:
        return "not in the data: the torques do not depend on it; value and std are the prior's"
    if d["std_prior"] > d["std_data"]:
        return (f"rests on the prior: the data narrow its +-{d['prior_std']:.3g} to +-{d['std']:.3g}, "
                f"{100 * d['std_prior'] ** 2 / max(d['std'] ** 2, 1e-300):.0f} % of the variance is the prior's")
    rel = d["std"] / abs(d["value"]) if d["value"] else np.inf
    return f"from the data ({data_verdict(rel, True)})"


def posterior(prior_mean, prior_cov, K, beta, cov_beta, columns) -> Posterior:
    S0 = np.asarray(prior_cov, float)
    K = np.asarray(K, float)
    A = K @ S0 @ K.T
    G = np.linalg.solve(A + cov_beta, K @ S0).T  # S0 K^T (A + S_b)^-1
    mean = prior_mean + G @ (np.asarray(beta, float) - K @ prior_mean)
    cov = S0 - G @ K @ S0
    G0 = np.linalg.lstsq(A, K @ S0, rcond=1e-12)[0].T
    cov_pp = S0 - G0 @ K @ S0
    sym = lambda M: 0.5 * (M + M.T)  # noqa: E731
    return Posterior(list(columns), np.asarray(prior_mean, float), S0, mean, sym(cov), sym(cov_pp))
