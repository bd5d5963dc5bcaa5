"""The discrepancy workflow: find where model and data disagree, name the missing effect,
add it, show the gap shrink.

Model: inverse dynamics along the filtered measured motion (the IDIM processing of
estimation/prepared.py: parallel low-pass, half-sample shift of a held torque, decimation to the
filter's Nyquist rate), from the engine-agnostic regressor, plus effects of the library,
each through its hook::

    joint     viscous_friction, coulomb_friction, rotor_inertia
    inertial  payload_mass (a point mass at the platform centre)
    gravity   gravity_tilt
    sensor    encoder_offset (true angle = reading - dq), torque_gain (applied = k x logged),
              time_delay (logged torque = applied torque d earlier)

Two nominal models (docs/formats/measurement.md, "nominal"):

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
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import signal, stats

from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.effects import EFFECTS

from .base_model import BaseParameterModel
from .diagnosis_result import DiagnosisResult
from .effect_model import (
    EffectFit,
    EffectModel,
    Term,
    fit_effects,
    held_rigid_covariance,
    log_p,
    separable,
    term_parameters,
)
from .estimator import settings_of
from .measurement import Measurement, lowpassed_noise_floor
from .prepared import DEFAULT_CUTOFF_HZ, Prepared, engine_torques, torque_timing
from .prior import PriorUncertainty
from .uncertainty import RCOND

ALPHA = 1e-3  # family-wise false-alarm level of one step (Bonferroni over the candidates)
MIN_DBIC = 10.0  # "very strong" evidence on the Kass-Raftery scale
FLOOR_STOP = 1.05  # stop once the gap is within 5 % of the noise floor
EXPLAINED_FACTOR = 3.0  # "explained" only within this many times the sensors' low-passed noise


@dataclass
class Candidate:
    """One candidate effect scored against the current model: its fit with the term added,
    the HAC Wald test of the term, and the change of BIC."""

    id: str
    fit: EffectFit
    term: Term
    W: float
    df: int
    p: float
    logp: float
    dbic: float
    gap: float

    def row(self) -> dict:
        """The candidate's line of a step's table."""
        return {"id": self.id, "W": float(self.W), "df": self.df, "p": float(self.p), "logp": float(self.logp),
                "dbic": float(self.dbic), "gap": float(self.gap)}


@dataclass
class Search:
    """What the steps of one diagnosis share: the prepared files, the torques, the rigid-body
    model, the candidates (their separable joint subsets and first term), and the state of
    the search (the terms in the model, the steps so far, the current fit)."""

    preps: list
    y: np.ndarray
    bm: BaseParameterModel
    rigid_free: bool
    allowed: dict  # candidate -> separable joint subsets (largest first)
    alike: dict  # candidate -> base parameters it moves with where not separable
    first: dict  # candidate -> its first term (on the largest separable subset)
    tick: Callable[[], None]  # progress: one step done
    current: EffectFit  # the model so far (first the nominal)
    terms: list = field(default_factory=list)  # the effect terms in it
    steps: list = field(default_factory=list)  # the steps' records
    library: EffectFit | None = None  # the whole library free at once (the noise floor's fit)

    @property
    def nr(self) -> int:
        return self.bm.count if self.rigid_free else 0

    @property
    def n_cand(self) -> int:
        return max(len(self.first), 1)

    def model(self, terms) -> EffectModel:
        return EffectModel(self.preps, self.bm, self.rigid_free, terms)

    def refit(self, terms) -> EffectFit:
        """The model with these terms, fitted from the current fit's rigid-body values."""
        m = self.model(terms)
        return fit_effects(m, self.y, m.initial(self.current.values[:self.nr] if self.nr else None))


@dataclass
class Diagnosis:
    """``fit(measurements)`` runs the search and returns a :class:`DiagnosisResult`.

    ``description``: the nominal model; ``rigid``: "base" re-identifies its rigid-body base
    parameters first (a CAD or file nominal), "held" holds them (a baseline identified on
    this robot); ``nominal``: what the result records of it ({"kind", "source"})."""

    description: RobotDescription | None = None
    rigid: str = "base"
    nominal: dict | None = None
    candidates: tuple = tuple(EFFECTS)
    cutoff_hz: float = DEFAULT_CUTOFF_HZ
    alpha: float = ALPHA
    min_dbic: float = MIN_DBIC
    max_effects: int = 4
    prior: PriorUncertainty | None = None  # of the rigid-body scales (default estimation/prior.py)
    # held rigid body: its base parameters' (names, covariance), a baseline estimate's: each
    # effect's std is then also given with what that uncertainty adds (std_with_baseline)
    baseline_cov: tuple | None = None

    def __post_init__(self) -> None:
        if self.rigid not in ("base", "held"):
            raise ValueError(f"rigid must be 'base' or 'held', got {self.rigid!r}")
        unknown = set(self.candidates) - set(EFFECTS)
        if unknown:
            raise ValueError(f"unknown effect ids {sorted(unknown)}; known: {sorted(EFFECTS)}")
        # a repeated id would enter the model twice (its parameters added or multiplied twice)
        self.candidates = tuple(dict.fromkeys(self.candidates))

    def fit(self, measurements, progress=None, verify_engine=None) -> DiagnosisResult:
        t0 = time.perf_counter()
        meas = list(measurements) if isinstance(measurements, (list, tuple)) else [measurements]
        desc = self.description or RobotDescription.default()
        search = self.prepare(meas, desc, progress)
        nominal = search.current
        floor = self.noise_floor(search, nominal)
        where = residual_analysis(nominal, floor)
        while len(search.terms) < self.max_effects and self.step(search, floor):
            pass
        res = self.result(search, meas, desc, nominal, floor, where)
        if verify_engine is not None:
            res.verification = verify(verify_engine, search.preps, search.current, search.y)
        res.wall_time_s = time.perf_counter() - t0
        if progress is not None:
            progress(1.0)
        return res

    # -- the steps ------------------------------------------------------------------------------
    def prepare(self, meas, desc, progress) -> Search:
        """The files prepared as for IDIM, the rigid-body model, each candidate's separable
        joint subsets, and the nominal model's fit (the search's start)."""
        preps = [Prepared(m, self.cutoff_hz, torque_timing(m, "auto"), None) for m in meas]
        bm = BaseParameterModel(desc, self.prior)
        rigid_free = self.rigid == "base"
        steps_total = 3 + len(self.candidates) * (self.max_effects + 1)
        done = [0]

        def tick():
            done[0] += 1
            if progress is not None:
                progress(min(0.99, done[0] / steps_total))

        allowed, alike = self.separable_terms(preps, bm, rigid_free)
        tick()
        first = {c: Term(c, allowed[c][0]) for c in self.candidates if allowed[c]}
        y = np.concatenate([p.tau for p in preps])
        none = EffectModel(preps, bm, rigid_free, [])
        nominal = fit_effects(none, y, none.initial())
        tick()
        return Search(preps, y, bm, rigid_free, allowed, alike, first, tick, nominal)

    def separable_terms(self, preps, bm, rigid_free):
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

    def noise_floor(self, search: Search, nominal: EffectFit) -> float:
        """The data's own floor: the rms residual with the whole library free (dof-corrected)."""
        full_model = search.model(list(search.first.values()))
        full = fit_effects(full_model, search.y, full_model.initial(nominal.values[:search.nr] if search.nr else None))
        search.library = full
        search.tick()
        dof = max(full.residual.size - len(full.values), 1)
        return float(np.sqrt(np.sum(full.residual**2) / dof))

    def step(self, search: Search, floor: float) -> bool:
        """One step of the search: score the candidates, add the best when it is decisive (on
        the joints the data demand), drop what it makes redundant. False when the search ends."""
        current = search.current
        if current.gap <= FLOOR_STOP * floor:
            search.steps.append({"stop": f"gap {current.gap:.4g} N m within {FLOOR_STOP} x the noise floor "
                                         f"{floor:.4g} N m"})
            return False
        scored = self.score_candidates(search)
        if not scored:
            return False
        best = scored[0]
        table = [s.row() for s in scored]
        if not (best.p < self.alpha / search.n_cand and best.dbic < -self.min_dbic):
            search.steps.append({"candidates": table, "stop": "no candidate is significant "
                                 f"(best {best.id}: p = {best.p:.3g}, dBIC = {best.dbic:.3g})"})
            return False
        if best.term.per_joint:
            best = self.choose_joints(search, best)
        alts = self.not_separable(search, best, scored)
        search.terms.append(best.term)
        before = current.gap
        search.current = best.fit
        step = {"added": best.term.id, "joints": list(best.term.joints), "gap_before": before,
                "gap_after": best.fit.gap, "W": best.W, "df": best.df, "p": best.p, "dbic": best.dbic,
                "candidates": table, "not_separable_from": alts, "removed": []}
        self.backward_elimination(search, best.term, step)
        step["gap_after"] = search.current.gap
        step["residual_after"] = search.current.residual[: len(search.preps[0].idx)].tolist()
        search.steps.append(step)
        return True

    def score_candidates(self, search: Search) -> list[Candidate]:
        """Every candidate not yet in the model, refitted with it; ranked by the evidence of
        the Wald test, in log p (strong effects' p underflow), then by BIC."""
        scored = []
        for c, term in search.first.items():
            if any(t.id == c for t in search.terms):
                continue
            f = search.refit(search.terms + [term])
            W, df, p = f.wald(term.names())
            scored.append(Candidate(c, f, term, W, df, p, log_p(W, df), f.bic() - search.current.bic(), f.gap))
            search.tick()
        scored.sort(key=lambda s: (s.logp, s.dbic))
        return scored

    def choose_joints(self, search: Search, best: Candidate) -> Candidate:
        """The joints the data demand: the separable subset with the lowest BIC (a gain on all
        three joints, for one, trades against the rigid-body parameters; on the joint that has
        it, it does not)."""
        term = best.term
        options = [(best.fit.bic(), len(term.joints), term, best.fit)]
        for joints in search.allowed[term.id]:
            if joints == term.joints:
                continue
            t_ = Term(term.id, joints)
            f_ = search.refit(search.terms + [t_])
            options.append((f_.bic(), len(joints), t_, f_))
        options.sort(key=lambda o: (o[0], o[1]))
        _, _, term, f = options[0]
        W, df, p = f.wald(term.names())
        return Candidate(best.id, f, term, W, df, p, best.logp, f.bic() - search.current.bic(), best.gap)

    def not_separable(self, search: Search, best: Candidate, scored) -> list[dict]:
        """Other significant candidates whose fits the BIC cannot tell from the best one's (a
        difference below "very strong" evidence)."""
        alts = []
        for s_ in scored[1:]:
            if s_.p < self.alpha / search.n_cand and s_.fit.bic() - best.fit.bic() < self.min_dbic:
                alts.append({"id": s_.id, "gap": s_.gap, "p": s_.p,
                             "bic_difference": float(s_.fit.bic() - best.fit.bic()),
                             "parameters": term_parameters(s_.fit, s_.term)})
        return alts

    def backward_elimination(self, search: Search, added: Term, step: dict) -> None:
        """An effect added earlier may only have stood in for the one just added: drop each
        that is no longer significant when the model without it has no higher BIC."""
        for old in list(search.terms[:-1]):
            W_o, df_o, p_o = search.current.wald(old.names())
            if p_o >= self.alpha / search.n_cand:
                rest = [t for t in search.terms if t is not old]
                f_ = search.refit(rest)
                if f_.bic() <= search.current.bic():
                    search.terms, search.current = rest, f_
                    step["removed"].append({"id": old.id, "p": p_o, "reason": f"no longer significant with {added.id}"})
                    search.steps[:] = [s_ for s_ in search.steps if s_.get("added") != old.id]

    # -- the result -----------------------------------------------------------------------------
    def effects(self, search: Search) -> list[dict]:
        """Every effect found, re-estimated with the others, with the evidence of its step."""
        effects = []
        held = None if self.baseline_cov is None or not search.terms else \
            held_rigid_covariance(search.current, *self.baseline_cov)
        for k, term in enumerate(search.terms):
            step = [s for s in search.steps if s.get("added") == term.id][0]
            pars = term_parameters(search.current, term)
            at = {n: search.current.model.names.index(n) for n in pars}
            extra = {} if held is None else {"std_with_baseline": {
                n: None if v["std"] is None else float(np.sqrt(v["std"] ** 2 + held[at[n], at[n]]))
                for n, v in pars.items()}}
            effects.append({"id": term.id, "joints": list(term.joints) if term.per_joint else [],
                            "parameters": {n: v["value"] for n, v in pars.items()},
                            "std": {n: v["std"] for n, v in pars.items()}, **extra,
                            "units": {n: EFFECTS[term.id].units[n] for n in pars},
                            "evidence": (f"step {k + 1}: rms gap {step['gap_before']:.4g} -> "
                                         f"{step['gap_after']:.4g} N m; "
                                         f"HAC Wald {step['W']:.3g} on {step['df']} dof (p = {step['p']:.2g}); "
                                         f"dBIC {step['dbic']:.3g}")
                            + ("; NOT SEPARABLE from " + ", ".join(a["id"] for a in step["not_separable_from"])
                               if step["not_separable_from"] else ""),
                            "not_separable_from": step["not_separable_from"]})
        return effects

    def result(self, search: Search, meas, desc, nominal: EffectFit, floor: float, where: dict) -> DiagnosisResult:
        current, effects = search.current, self.effects(search)
        rigid = self.rigid_block(search.bm, current, search.nr, search.alike)
        # the absolute floor: what the sensors' noise leaves after the same low-pass (the
        # data's own floor is the residual with the whole library free, which garbage data
        # also "reach")
        absolute = float(np.sqrt(np.mean([lowpassed_noise_floor(m, self.cutoff_hz) ** 2 for m in meas])))
        explained = current.gap <= EXPLAINED_FACTOR * absolute
        return DiagnosisResult(
            data=[m.path for m in meas],
            nominal=self.nominal or {"kind": "cad" if search.rigid_free else "file",
                                     "source": desc.source or desc.name},
            effects=effects, rigid_body_changes=rigid["changes"],
            gap={"metric": f"rms torque residual (low-passed at {self.cutoff_hz:g} Hz), N m",
                 "before": nominal.gap, "after": current.gap, "noise_floor": floor,
                 "after_over_floor": current.gap / floor if floor > 0 else None,
                 "absolute_floor": absolute,
                 "after_over_absolute_floor": current.gap / absolute if absolute > 0 else None},
            status="explained" if explained else "not explained",
            verdict=(f"the model{' with the effects found' if effects else ''} explains the data within the "
                     f"noise the sensors imply (gap {current.gap:.3g} N m, absolute floor {absolute:.3g})"
                     if explained else
                     f"the model does not explain the data: the gap left ({current.gap:.3g} N m) is "
                     f"{current.gap / absolute:.0f} x the noise the sensors imply ({absolute:.3g} N m); "
                     "wrong units, another robot, or an effect outside the library"),
            steps=search.steps, base_parameters=rigid["base_parameters"], where=where,
            not_separable_from_rigid_body={c: {"base_parameters": search.alike.get(c, []),
                                               "separable_joints": [list(j) for j in search.allowed[c]]}
                                           for c in self.candidates
                                           if len(search.allowed[c]) == 0 or c in search.alike},
            final_residual=current.residual[: len(search.preps[0].idx)].tolist(),
            library=library_sizes(search),
            settings={"alpha": self.alpha, "min_dbic": self.min_dbic, "rigid": self.rigid,
                      "joints": "separable subset with the lowest BIC", "candidates": list(self.candidates),
                      "cutoff_hz": self.cutoff_hz, "separability": f"rank test at RCOND {RCOND:g}",
                      "noise_floor": "rms residual with the whole library free (dof-corrected)",
                      "estimator": settings_of(self)})

    def rigid_block(self, bm, current: EffectFit, nr: int, alike: dict) -> dict:
        """The base parameters (re-identified or held) and the significant moves among them,
        each with the effects it could also be."""
        items, changes = [], []
        z_crit = stats.norm.isf(0.5 * self.alpha / max(bm.count, 1))  # Bonferroni, two-sided
        for k in range(bm.count):
            comb = bm.basis.combination(k)
            unit = bm.basis.units()[k]
            if nr:
                v, sd = float(current.values[k]), current.analysis.std[k]
            else:
                v, sd = float(bm.beta0[k]), None
            items.append({"name": bm.names[k], "combination": comb, "nominal": float(bm.beta0[k]), "value": v,
                          "std": sd, "unit": unit, "held": not nr})
            if nr and sd and abs(v - bm.beta0[k]) > z_crit * sd:
                changes.append({"name": bm.names[k], "combination": comb, "nominal": float(bm.beta0[k]), "value": v,
                                "std": sd, "unit": unit, "z": float((v - bm.beta0[k]) / sd),
                                "could_also_be": sorted(c for c, like in alike.items() if bm.names[k] in like)})
        return {"base_parameters": {"count": bm.count, "items": items, "held": not nr}, "changes": changes}


def library_sizes(search: Search) -> dict:
    """Every candidate's parameters in the fit with the whole library free: the same model on
    every log, so a fleet's logs are compared quantity by quantity whether or not a step named
    the effect."""
    if search.library is None:
        return {}
    return {t.id: {n: {**v, "unit": EFFECTS[t.id].units[n]} for n, v in term_parameters(search.library, t).items()}
            for t in search.first.values()}


def residual_analysis(nominal: EffectFit, floor: float) -> dict:
    """Where the nominal model disagrees: per motor, windows above the noise floor, the
    residual's correlation with the motion, its whiteness and spectrum."""
    from statsmodels.stats.diagnostic import acorr_ljungbox

    pr = nominal.model.preps[0]
    n0 = len(pr.idx)
    r = nominal.residual[:n0]
    t = pr.t_fit
    fs = 1.0 / np.median(np.diff(t))
    grav = nominal.model.gravity_load(pr)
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


def verify(engine, preps, final: EffectFit, y) -> dict:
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


def diagnose(files, description=None, progress=None, verify_engine=None, **options) -> DiagnosisResult:
    """Load (or take loaded measurements) and run the search; the verbs write the results."""
    from .measurement import load_many

    meas = files if files and isinstance(files[0], Measurement) else load_many(files)
    return Diagnosis(description=description, **options).fit(meas, progress=progress, verify_engine=verify_engine)
