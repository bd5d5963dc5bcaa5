"""The discrepancy workflow: find where model and data disagree, name the missing effect,
add it, show the gap shrink.

Model: inverse dynamics along the filtered measured motion (the IDIM processing of
estimation/idim.py: parallel low-pass, half-sample shift of a held torque, decimation to the
filter's Nyquist rate), from the engine-agnostic regressor, plus effects of the library,
each through its hook:
    joint     viscous_friction, coulomb_friction, rotor_inertia
    inertial  payload_mass (a point mass at the platform centre)
    gravity   gravity_tilt
    sensor    encoder_offset (true angle = reading - dq), torque_gain (applied = k x logged),
              time_delay (logged torque = applied torque d earlier)

Two nominal models (spec/measurement-format.md, "nominal"):
* a description (the CAD, or a mass-properties file): the identifiable rigid-body base
  parameters are re-identified first, and their moves are reported as
  ``rigid_body_changes``; an effect the data cannot tell apart from them -- a payload from
  the platform-end mass, a rotor inertia on all three joints from the arm's inertia about
  its axis, a torque gain on all three from a common scale -- is named in their
  ``could_also_be``, never in ``effects``;
* a baseline (a model estimated earlier on this robot): its rigid-body parameters are
  held, so the same discrepancies are named as effects with their size.

Separability is the rank test of uncertainty.analyse on the fit's own design: an effect (on
a set of joints) is a candidate only when its linearised torque columns add rank to the
rigid-body columns at the tolerance RCOND.

Fits are nonlinear least squares (scipy) weighted per motor by the residual noise. Loop:
score every candidate not yet in the model by refitting with it; its evidence is a Wald test
with the autocorrelation-robust (HAC) covariance of uncertainty.analyse, plus the change of
BIC. The best candidate is added when both are decisive (p below ``alpha`` / number of
candidates, BIC lower by ``min_dbic``); per-joint effects keep the separable subset of
joints with the lowest BIC. Repeat until no candidate is significant or the gap reaches the
noise floor (the residual with the whole library free at once). Two candidates whose fits
the BIC cannot tell apart are reported together as not separable.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np
from scipy import optimize, signal, stats

from deltabench.engines.model import parameters as registry
from deltabench.engines.model import regressor
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.effects import (EFFECTS, Effect, SensorTransform, coulomb_friction, gravity_with,
                                              joint_array, joint_array_torque)

from .base_model import BaseParameterModel
from .idim import DEFAULT_CUTOFF_HZ, Prepared, engine_torques, torque_timing
from .measurement import Measurement, lowpassed_noise_floor
from .prior import PriorUncertainty
from .uncertainty import RCOND, analyse

ALPHA = 1e-3  # family-wise false-alarm level of one step (Bonferroni over the candidates)
MIN_DBIC = 10.0  # "very strong" evidence on the Kass-Raftery scale
FLOOR_STOP = 1.05  # stop once the gap is within 5 % of the noise floor
EXPLAINED_FACTOR = 3.0  # "explained" only within this many times the sensors' low-passed noise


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


class Model:
    """Predicted (filtered, decimated) torques at the fit samples: the rigid bodies (their
    base parameters free, or the nominal's held) plus effect terms."""

    def __init__(self, preps: list[Prepared], bm: BaseParameterModel, rigid_free: bool, terms):
        self.preps, self.bm, self.rigid_free, self.terms = preps, bm, rigid_free, list(terms)
        self.nominal = bm.prior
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

    def _columns(self, pr: Prepared, q, qd, qdd, g, moved: bool) -> np.ndarray:
        return pr.columns(self.bm.columns, self.nominal.geometry, g, (q, qd, qdd) if moved else None)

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
        for pr in self.preps:
            d = sensor.delay
            q, qd, qdd = pr.motion.evaluate(pr.t_fit - d) if d else (pr.q, pr.qd, pr.qdd)
            Y = self._columns(pr, sensor.true_angles(q), qd, qdd, g, moved=sensor.moves_angles)
            tau = self.bm.basis.design(Y) @ beta if self.rigid_free else Y @ self.bm.pi0
            if mp:
                tau = tau + mp * Y[:, :, self._platform]
            sign = pr.coulomb_sign() if np.any(coulomb_friction(ja)) else 0.0
            out.append(sensor.logged(tau + joint_array_torque(ja, qd, qdd, sign)))
        return np.concatenate(out)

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
    m = Model(preps, bm, rigid_free, [term])
    x0 = m.initial()
    nr = len(m.rigid_names)
    base = m.predict(x0)
    cols = []
    for j in range(len(m.names)):
        h = 1e-6 * max(m.scales(x0)[j], 1e-9)
        xp = x0.copy()
        xp[j] += h
        cols.append(((m.predict(xp) - base).ravel()) / h)
    A = np.array(cols).T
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
class Fit:
    model: Model
    values: np.ndarray
    residual: np.ndarray  # (S, 3)
    weights: np.ndarray
    analysis: dict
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
        cov = np.asarray(self.analysis["cov"])[np.ix_(idx, idx)]
        ref = np.array([registry.neutral(n) for n in names])
        th = self.values[idx] - ref
        try:
            W = float(th @ np.linalg.solve(cov, th))
        except np.linalg.LinAlgError:
            W = float(th @ np.linalg.pinv(cov) @ th)
        return W, len(idx), float(stats.chi2.sf(W, len(idx)))


def fit(model: Model, y: np.ndarray, x0: np.ndarray, weights=None) -> Fit:
    if len(x0) == 0:  # the nominal model with nothing free: only its residual
        r = y - model.predict(x0)
        w = 1.0 / np.maximum(np.sqrt(np.mean(r**2, axis=0)), 1e-9)
        rw = (r * w[None, :]).ravel()
        return Fit(model, x0, r, w, {"std": [], "cov": [], "verdict": {}}, float(rw @ rw), rw.size)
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
    for _ in range(2):  # per-motor weights from the residual noise
        sol = optimize.least_squares(res, xs, args=(w,), method="trf", x_scale=1.0, diff_step=1e-6,
                                     bounds=(lo / scale, hi / scale), ftol=1e-10, xtol=1e-10, gtol=1e-10,
                                     max_nfev=200)
        xs = sol.x
        r = y - model.predict(xs * scale)
        w = 1.0 / np.maximum(np.sqrt(np.mean(r**2, axis=0)), 1e-9)
    x = xs * scale
    rw = (r * w[None, :]).ravel()
    # the Jacobian of the final weighted residual, in the parameters' own units
    Jw = _jacobian(model, x, scale, w)
    ana = analyse(Jw, rw, model.names, x, len(y))
    return Fit(model, x, r, w, ana, float(rw @ rw), rw.size)


def _jacobian(model, x, scale, w):
    base = model.predict(x)
    cols = []
    for k in range(len(x)):
        h = 1e-6 * scale[k]
        xp = x.copy()
        xp[k] += h
        cols.append(((model.predict(xp) - base) * w[None, :]).ravel() / h)
    return np.array(cols).T


def residual_analysis(fit_: Fit, floor: float) -> dict:
    """Where the nominal model disagrees: per motor, windows above the noise floor, the
    residual's correlation with the motion, its whiteness and spectrum."""
    from statsmodels.stats.diagnostic import acorr_ljungbox

    pr = fit_.model.preps[0]
    n0 = len(pr.idx)
    r = fit_.residual[:n0]
    t = pr.t_fit
    fs = 1.0 / np.median(np.diff(t))
    grav = fit_.model.gravity_load(pr)
    feats = {"velocity": pr.qd, "velocity sign": np.sign(pr.qd), "acceleration": pr.qdd,
             "gravity load": grav, "position": pr.q - pr.q.mean(axis=0)}
    out: dict[str, list] = {"motors": []}
    win = max(3, int(round(0.25 * fs)))
    for i in range(3):
        ri = r[:, i]
        rms_local = np.sqrt(np.convolve(ri**2, np.ones(win) / win, mode="same"))
        above = rms_local > 2.0 * floor
        windows = []
        k = 0
        while k < len(above):
            if above[k]:
                j = k
                while j < len(above) and above[j]:
                    j += 1
                windows.append([float(t[k]), float(t[j - 1])])
                k = j
            k += 1
        corr = {}
        for name, f in feats.items():
            fi = f[:, i]
            corr[name] = float(np.corrcoef(ri, fi)[0, 1]) if np.std(fi) > 0 and np.std(ri) > 0 else 0.0
        lb = acorr_ljungbox(ri, lags=[min(10, len(ri) // 5)], return_df=True)
        f, psd = signal.welch(ri, fs=fs, nperseg=min(128, len(ri)))
        out["motors"].append({"motor": i + 1, "rms_Nm": float(np.sqrt(np.mean(ri**2))),
                              "windows_above_2x_floor": windows, "fraction_above": float(above.mean()),
                              "correlation": corr,
                              "ljung_box_p": float(lb["lb_pvalue"].iloc[0]),
                              "spectrum": {"f_hz": f.tolist(), "psd": psd.tolist()}})
    out["t"] = t.tolist()
    out["residual"] = r.tolist()
    return out


@dataclass
class Diagnosis:
    """``fit(measurements)`` runs the loop and returns the JSON of the contract.

    ``description``: the nominal model; ``rigid``: "base" re-identifies its rigid-body base
    parameters first (a CAD or file nominal), "held" holds them (a baseline identified on
    this robot); ``nominal``: what the JSON records of it ({"kind", "source"})."""

    description: RobotDescription | None = None
    rigid: str = "base"
    nominal: dict | None = None
    candidates: tuple = tuple(EFFECTS)
    cutoff_hz: float = DEFAULT_CUTOFF_HZ
    alpha: float = ALPHA
    min_dbic: float = MIN_DBIC
    max_effects: int = 4
    prior: PriorUncertainty | None = None  # of the rigid-body scales (default estimation/prior.py)

    def __post_init__(self) -> None:
        if self.rigid not in ("base", "held"):
            raise ValueError(f"rigid must be 'base' or 'held', got {self.rigid!r}")
        unknown = set(self.candidates) - set(EFFECTS)
        if unknown:
            raise ValueError(f"unknown effect ids {sorted(unknown)}; known: {sorted(EFFECTS)}")
        # a repeated id would enter the model twice (its parameters added or multiplied twice)
        self.candidates = tuple(dict.fromkeys(self.candidates))

    def _terms(self, preps, bm, rigid_free):
        """Per candidate: the separable joint subsets (largest first) and, for what is not
        separable, the base parameters it moves with."""
        allowed, alike = {}, {}
        for c in self.candidates:
            spec = EFFECTS[c]
            if spec.per_joint:
                subsets = [j for r in (3, 2, 1) for j in itertools.combinations((1, 2, 3), r)]
            else:
                subsets = [(1, 2, 3)]
            ok = []
            for js in subsets:
                sep, like = separable(preps, bm, rigid_free, Term(c, js))
                if sep:
                    ok.append(js)
                elif like and c not in alike:
                    alike[c] = like
                if sep and len(js) == 3:
                    break  # the whole term is separable: so is every subset
            if ok and len(ok[0]) == 3 and spec.per_joint:
                ok = subsets
            allowed[c] = ok
        return allowed, alike

    def fit(self, measurements, progress=None, verify_engine=None) -> dict:
        t0 = time.perf_counter()
        meas = list(measurements) if isinstance(measurements, (list, tuple)) else [measurements]
        desc = self.description or RobotDescription.default()
        preps = [Prepared(m, self.cutoff_hz, torque_timing(m, "auto"), None) for m in meas]
        y = np.concatenate([p.tau for p in preps])
        bm = BaseParameterModel(desc, self.prior)
        rigid_free = self.rigid == "base"
        nr = bm.count if rigid_free else 0
        steps_total = 3 + len(self.candidates) * (self.max_effects + 1)
        done = [0]

        def tick():
            done[0] += 1
            if progress is not None:
                progress(min(0.99, done[0] / steps_total))

        allowed, alike = self._terms(preps, bm, rigid_free)
        tick()
        cands = [c for c in self.candidates if allowed[c]]
        first = {c: Term(c, allowed[c][0]) for c in cands}

        def model(terms):
            return Model(preps, bm, rigid_free, terms)

        nominal = fit(model([]), y, model([]).initial())
        tick()
        full_model = model([first[c] for c in cands])
        full = fit(full_model, y, full_model.initial(nominal.values[:nr] if nr else None))
        tick()
        dof = max(full.residual.size - len(full.values), 1)
        floor = float(np.sqrt(np.sum(full.residual**2) / dof))
        where = residual_analysis(nominal, floor)
        terms: list[Term] = []
        steps: list[dict] = []
        current = nominal
        n_cand = max(len(cands), 1)
        rig = lambda f: f.values[:nr] if nr else None  # noqa: E731
        while len(terms) < self.max_effects:
            if current.gap <= FLOOR_STOP * floor:
                steps.append({"stop": f"gap {current.gap:.4g} N m within {FLOOR_STOP} x the noise floor "
                                      f"{floor:.4g} N m"})
                break
            scored = []
            for c in cands:
                if any(t.id == c for t in terms):
                    continue
                term = first[c]
                m = model(terms + [term])
                f = fit(m, y, m.initial(rig(current)))
                W, df, p = f.wald(term.names())
                scored.append({"id": c, "fit": f, "term": term, "W": W, "df": df, "p": p,
                               "logp": _log_p(W, df), "dbic": f.bic() - current.bic(), "gap": f.gap})
                tick()
            if not scored:
                break
            # rank by the evidence of the Wald test, in log p (strong effects' p underflow)
            scored.sort(key=lambda s: (s["logp"], s["dbic"]))
            best = scored[0]
            table = [{k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in s.items()
                      if k in ("id", "W", "df", "p", "logp", "dbic", "gap")} for s in scored]
            decisive = best["p"] < self.alpha / n_cand and best["dbic"] < -self.min_dbic
            if not decisive:
                steps.append({"candidates": table, "stop": "no candidate is significant "
                              f"(best {best['id']}: p = {best['p']:.3g}, dBIC = {best['dbic']:.3g})"})
                break
            term = best["term"]
            if term.per_joint:
                # keep the joints the data demand: the separable subset with the lowest BIC (a
                # gain on all three joints, for one, trades against the rigid-body parameters;
                # on the joint that has it, it does not)
                options = [(best["fit"].bic(), len(term.joints), term, best["fit"])]
                for joints in allowed[term.id]:
                    if joints == term.joints:
                        continue
                    t_ = Term(term.id, joints)
                    m = model(terms + [t_])
                    f_ = fit(m, y, m.initial(rig(current)))
                    options.append((f_.bic(), len(joints), t_, f_))
                options.sort(key=lambda o: (o[0], o[1]))
                _, _, term, best["fit"] = options[0]
                best["W"], best["df"], best["p"] = best["fit"].wald(term.names())
                best["dbic"] = best["fit"].bic() - current.bic()
            # not separable: another significant candidate whose fit the BIC cannot tell from
            # the best one's (a difference below "very strong" evidence)
            alts = []
            for s_ in scored[1:]:
                if s_["p"] < self.alpha / n_cand and s_["fit"].bic() - best["fit"].bic() < self.min_dbic:
                    alts.append({"id": s_["id"], "gap": s_["gap"], "p": s_["p"],
                                 "bic_difference": float(s_["fit"].bic() - best["fit"].bic()),
                                 "parameters": _params(s_["fit"], s_["term"])})
            terms.append(term)
            before = current.gap
            current = best["fit"]
            step = {"added": term.id, "joints": list(term.joints), "gap_before": before, "gap_after": current.gap,
                    "W": best["W"], "df": best["df"], "p": best["p"], "dbic": best["dbic"],
                    "candidates": table, "not_separable_from": alts, "removed": []}
            # backward check: an effect added earlier may only have stood in for this one
            for old in list(terms[:-1]):
                W_o, df_o, p_o = current.wald(old.names())
                if p_o >= self.alpha / n_cand:
                    rest = [t for t in terms if t is not old]
                    m = model(rest)
                    f_ = fit(m, y, m.initial(rig(current)))
                    if f_.bic() <= current.bic():
                        terms, current = rest, f_
                        step["removed"].append({"id": old.id, "p": p_o,
                                                "reason": f"no longer significant with {term.id}"})
                        steps[:] = [s_ for s_ in steps if s_.get("added") != old.id]
            step["gap_after"] = current.gap
            step["residual_after"] = current.residual[: len(preps[0].idx)].tolist()
            steps.append(step)
        # final: every parameter re-estimated with the effects found
        effects = []
        for k, term in enumerate(terms):
            step = [s for s in steps if s.get("added") == term.id][0]
            pars = _params(current, term)
            effects.append({"id": term.id, "joints": list(term.joints) if term.per_joint else [],
                            "parameters": {n: v["value"] for n, v in pars.items()},
                            "std": {n: v["std"] for n, v in pars.items()},
                            "units": {n: EFFECTS[term.id].units[n] for n in pars},
                            "evidence": (f"step {k + 1}: rms gap {step['gap_before']:.4g} -> "
                                         f"{step['gap_after']:.4g} N m; "
                                         f"HAC Wald {step['W']:.3g} on {step['df']} dof (p = {step['p']:.2g}); "
                                         f"dBIC {step['dbic']:.3g}")
                            + ("; NOT SEPARABLE from " + ", ".join(a["id"] for a in step["not_separable_from"])
                               if step["not_separable_from"] else ""),
                            "not_separable_from": step["not_separable_from"]})
        rigid = self._rigid(bm, current, nr, alike)
        # the absolute floor: what the sensors' noise leaves after the same low-pass (the
        # data's own floor above is the residual with the whole library free, which garbage
        # data also "reach")
        absolute = float(np.sqrt(np.mean([lowpassed_noise_floor(m, self.cutoff_hz) ** 2 for m in meas])))
        explained = current.gap <= EXPLAINED_FACTOR * absolute
        result = {
            "format": "deltabench.diagnosis/1", "data": [m.path for m in meas], "engine": "regressor",
            "nominal": self.nominal or {"kind": "cad" if rigid_free else "file", "source": desc.source or desc.name},
            "effects": effects, "rigid_body_changes": rigid["changes"],
            "gap": {"metric": f"rms torque residual (low-passed at {self.cutoff_hz:g} Hz), N m",
                    "before": nominal.gap, "after": current.gap, "noise_floor": floor,
                    "after_over_floor": current.gap / floor if floor > 0 else None,
                    "absolute_floor": absolute,
                    "after_over_absolute_floor": current.gap / absolute if absolute > 0 else None},
            "status": "explained" if explained else "not explained",
            "verdict": (f"the model{' with the effects found' if effects else ''} explains the data within the "
                        f"noise the sensors imply (gap {current.gap:.3g} N m, absolute floor {absolute:.3g})"
                        if explained else
                        f"the model does not explain the data: the gap left ({current.gap:.3g} N m) is "
                        f"{current.gap / absolute:.0f} x the noise the sensors imply ({absolute:.3g} N m); "
                        "wrong units, another robot, or an effect outside the library"),
            "steps": steps, "base_parameters": rigid["base_parameters"], "where": where,
            "not_separable_from_rigid_body": {c: {"base_parameters": alike.get(c, []),
                                                  "separable_joints": [list(j) for j in allowed[c]]}
                                              for c in self.candidates if len(allowed[c]) == 0 or c in alike},
            "final_residual": current.residual[: len(preps[0].idx)].tolist(),
            "settings": {"alpha": self.alpha, "min_dbic": self.min_dbic, "rigid": self.rigid,
                         "joints": "separable subset with the lowest BIC", "candidates": list(self.candidates),
                         "cutoff_hz": self.cutoff_hz, "separability": f"rank test at RCOND {RCOND:g}",
                         "noise_floor": "rms residual with the whole library free (dof-corrected)"},
            "wall_time_s": None,
        }
        if verify_engine is not None:
            result["verification"] = verify(verify_engine, preps, current, y)
        result["wall_time_s"] = time.perf_counter() - t0
        if progress is not None:
            progress(1.0)
        return result

    def _rigid(self, bm, current: Fit, nr: int, alike: dict) -> dict:
        """The base parameters (re-identified or held) and the significant moves among them,
        each with the effects it could also be."""
        items, changes = [], []
        z_crit = stats.norm.isf(0.5 * self.alpha / max(bm.count, 1))  # Bonferroni, two-sided
        for k in range(bm.count):
            comb = bm.basis.combination(k)
            unit = bm.basis.units()[k]
            if nr:
                v, sd = float(current.values[k]), current.analysis["std"][k]
            else:
                v, sd = float(bm.beta0[k]), None
            items.append({"name": bm.names[k], "combination": comb, "nominal": float(bm.beta0[k]), "value": v,
                          "std": sd, "unit": unit, "held": not nr})
            if nr and sd and abs(v - bm.beta0[k]) > z_crit * sd:
                changes.append({"name": bm.names[k], "combination": comb, "nominal": float(bm.beta0[k]), "value": v,
                                "std": sd, "unit": unit, "z": float((v - bm.beta0[k]) / sd),
                                "could_also_be": sorted(c for c, like in alike.items() if bm.names[k] in like)})
        return {"base_parameters": {"count": bm.count, "items": items, "held": not nr}, "changes": changes}


def _log_p(W: float, df: int) -> float:
    """log of the chi-square tail, finite where scipy's underflows (asymptotic form)."""
    lp = float(stats.chi2.logsf(W, df))
    if np.isfinite(lp):
        return lp
    from scipy.special import gammaln

    return float(-0.5 * W + (0.5 * df - 1.0) * np.log(0.5 * W) - gammaln(0.5 * df))


def _params(f: Fit, term: Term) -> dict:
    out = {}
    for n in term.names():
        k = f.model.names.index(n)
        out[n] = {"value": float(f.values[k]), "std": f.analysis["std"][k]}
    return out


def verify(engine, preps, final: Fit, y) -> dict:
    """The final model's gap predicted on another engine (kinematically driven along the
    filtered motion; the sensor terms applied as in the fit)."""
    m = final.model
    engine.set_description(m.description(final.values))
    sens = dict(zip(m.names, final.values))
    if sens.get("delay") or any(sens.get(f"dq{i}") for i in (1, 2, 3)):
        return {"engine": engine.name, "skipped": "encoder offset / time delay are applied to the motion; "
                "verified on the fast path only"}
    k = np.array([sens.get(f"k{i}", 1.0) for i in (1, 2, 3)])
    r = y - np.concatenate([engine_torques(engine, pr) / k for pr in preps])
    return {"engine": engine.name, "gap_Nm": float(np.sqrt(np.mean(r**2))), "regressor_gap_Nm": final.gap}


def diagnose(files, description=None, progress=None, verify_engine=None, **options) -> dict:
    """Load (or take loaded measurements) and run the loop; the verbs write the results."""
    from .measurement import load_many

    meas = files if files and isinstance(files[0], Measurement) else load_many(files)
    return Diagnosis(description=description, **options).fit(meas, progress=progress, verify_engine=verify_engine)
