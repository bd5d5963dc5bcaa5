"""The discrepancy workflow: find where model and data disagree, name the missing effect,
add it, show the gap shrink.

Model: inverse dynamics along the filtered measured motion (the IDIM processing of
estimation/idim.py: parallel low-pass, half-sample shift of a held torque, decimation to the
filter's Nyquist rate), with the base parameters (default: the four masses) and any effects
of the library, each through its hook:
    joint     viscous_friction, coulomb_friction, rotor_inertia  -> the fast path's joint terms
    inertial  payload_mass                                         -> the platform's inertia
    gravity   gravity_tilt                                         -> the gravity vector
    sensor    encoder_offset (true angle = reading - dq), torque_gain (applied = k x logged),
              time_delay (logged torque = applied torque d earlier)
Fits are nonlinear least squares (scipy) weighted per motor by the residual noise.

Loop: score every candidate not yet in the model by refitting with it; its evidence is a
Wald test with the autocorrelation-robust (HAC) covariance of uncertainty.analyse, valid
with coloured residuals, plus the change of BIC. The best candidate is added when both are
decisive (p below ``alpha`` / number of candidates, BIC lower by ``min_dbic``); per-joint
effects keep the subset of joints with the lowest BIC. Repeat until no candidate is
significant or the gap reaches the noise floor. The noise floor is the residual that
remains with the whole library free at once (what no effect can explain). Two candidates
whose fits the BIC cannot tell apart are reported together as not separable.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, signal, stats

from deltabench.engines.fastpath import FastPath
from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.engines.model.effects import EFFECTS, Effect

from .idim import DEFAULT_CUTOFF_HZ, Prepared, engine_torques, torque_timing
from .measurement import Measurement
from .uncertainty import analyse
from .virtual import MASSES

SENSOR = ("encoder_offset", "torque_gain", "time_delay")
# terms the model computes itself rather than through the description: the sensor hooks, and
# Coulomb friction, whose sign(velocity) must be low-passed *after* the nonlinearity
# (filtering the torque's square wave is not the sign of the filtered velocity)
OWN = SENSOR + ("coulomb_friction",)
SIGN_VELOCITY_CUTOFF_HZ = 100.0  # velocity whose sign is taken: above the motion, below the jitter
ALPHA = 1e-3  # family-wise false-alarm level of one step (Bonferroni over the candidates)
MIN_DBIC = 10.0  # "very strong" evidence on the Kass-Raftery scale
FLOOR_STOP = 1.05  # stop once the gap is within 5 % of the noise floor
# parameter scales for the finite-difference Jacobian and the starting point
SCALE = {"b": 1.0, "fc": 1.0, "J": 0.01, "m_payload": 0.1, "tilt_x": 0.01, "tilt_y": 0.01,
         "dq": 0.01, "k": 0.05, "delay": 1e-3}


def _scale(name: str) -> float:
    if name in SCALE:
        return SCALE[name]
    head = name.rstrip("123")
    return SCALE.get(head, 0.1)


@dataclass(frozen=True)
class Term:
    """One effect in the model, on the given joints (1-based)."""

    id: str
    joints: tuple = (1, 2, 3)

    @property
    def per_joint(self) -> bool:
        return EFFECTS[self.id][2]

    def names(self) -> list[str]:
        units = EFFECTS[self.id][1]
        if not self.per_joint:
            return list(units)
        return [n for n in units if int(n[-1]) in self.joints]


class Model:
    """Predicted (filtered, decimated) torques for base parameters + effect terms."""

    def __init__(self, preps: list[Prepared], description: RobotDescription, base_names, terms):
        self.preps, self.base_names, self.terms = preps, list(base_names), list(terms)
        dyn = [Effect(t.id) for t in self.terms if t.id not in OWN]
        self.desc = description.with_effects(*dyn)
        self.fp = FastPath(self.desc)
        self.dyn_names = [n for t in self.terms if t.id not in OWN for n in t.names()]
        self.sensor_names = [n for t in self.terms if t.id in OWN for n in t.names()]
        if any(t.id == "coulomb_friction" for t in self.terms):
            self.signs = [filtered_sign(pr) for pr in preps]
        self.view = ParameterView(self.base_names + self.dyn_names)
        self.names = self.base_names + self.dyn_names + self.sensor_names

    def initial(self, base_values=None) -> np.ndarray:
        p = self.view.get(self.desc)
        if base_values is not None:
            p[: len(self.base_names)] = base_values
        s = [1.0 if n[0] == "k" else 0.0 for n in self.sensor_names]
        return np.concatenate([p, s])

    def predict(self, x) -> np.ndarray:
        nb = len(self.base_names) + len(self.dyn_names)
        desc = self.view.set(self.desc, x[:nb])
        self.fp.set_description(desc)  # gravity (a tilt) included
        sens = dict(zip(self.sensor_names, x[nb:]))
        dq = np.array([sens.get(f"dq{i}", 0.0) for i in (1, 2, 3)])
        k = np.array([sens.get(f"k{i}", 1.0) for i in (1, 2, 3)])
        d = sens.get("delay", 0.0)
        fc = np.array([sens.get(f"fc{i}", 0.0) for i in (1, 2, 3)])
        out = []
        for j, pr in enumerate(self.preps):
            if d:
                q, qd, qdd = pr.motion.evaluate(pr.t_fit - d)
            else:
                q, qd, qdd = pr.q, pr.qd, pr.qdd
            tau = self.fp.inverse_dynamics(q - dq, qd, qdd)
            if fc.any():
                tau = tau + fc * self.signs[j]
            out.append(tau / k)
        return np.concatenate(out)


def filtered_sign(pr: Prepared) -> np.ndarray:
    """tanh(qd / scale) of the measured velocity, through the same zero-phase filter as the
    torque, at the fit samples (the held-torque shift included)."""
    from deltabench.engines.model.effects import COULOMB_VELOCITY_SCALE

    m = pr.meas
    sos_v = signal.butter(2, SIGN_VELOCITY_CUTOFF_HZ, fs=pr.rate, output="sos")
    qd = np.gradient(signal.sosfiltfilt(sos_v, m.q, axis=0), pr.t, axis=0)
    sgn = np.tanh(qd / COULOMB_VELOCITY_SCALE)
    sos = signal.butter(4, pr.cutoff_hz, fs=pr.rate, output="sos")
    sf = signal.sosfiltfilt(sos, sgn, axis=0)
    return np.column_stack([np.interp(pr.t_fit + pr.shift, pr.t, sf[:, i]) for i in range(3)])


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
        ref = np.array([1.0 if n[0] == "k" else 0.0 for n in names])
        th = self.values[idx] - ref
        try:
            W = float(th @ np.linalg.solve(cov, th))
        except np.linalg.LinAlgError:
            W = float(th @ np.linalg.pinv(cov) @ th)
        return W, len(idx), float(stats.chi2.sf(W, len(idx)))

    def z(self, name) -> float:
        k = self.model.names.index(name)
        std = self.analysis["std"][k]
        ref = 1.0 if name[0] == "k" else 0.0
        return float((self.values[k] - ref) / std) if std else 0.0


def fit(model: Model, y: np.ndarray, x0: np.ndarray, weights=None) -> Fit:
    if len(x0) == 0:  # the nominal model with nothing free: only its residual
        r = y - model.predict(x0)
        w = 1.0 / np.maximum(np.sqrt(np.mean(r**2, axis=0)), 1e-9)
        rw = (r * w[None, :]).ravel()
        return Fit(model, x0, r, w, {"std": [], "cov": [], "verdict": {}}, float(rw @ rw), rw.size)
    scale = np.array([abs(v) if (n in model.base_names and v) else _scale(n) for n, v in zip(model.names, x0)])
    w = np.ones(3) if weights is None else weights.copy()

    def res(xs, w):
        return ((y - model.predict(xs * scale)) * w[None, :]).ravel()

    lo, hi = _bounds(model, x0)
    # start a tenth of a scale inside a bound: trf's Coleman-Li scaling barely moves a
    # variable that starts on its bound (a payload started at 0 kg stayed there)
    inside = 0.1 * scale
    x0 = np.where(x0 - lo < inside, np.minimum(lo + inside, 0.5 * (lo + hi)), x0)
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


# bounds that keep a fit physical: friction dissipates, inertia and payload are not
# negative, a gain stays near one (a negative rotor inertia once stood in for a payload on
# 1.5 s of data)
BOUNDS = {"b": (0.0, 50.0), "fc": (0.0, 50.0), "J": (0.0, 1.0), "m_payload": (0.0, 10.0),
          "tilt_x": (-0.2, 0.2), "tilt_y": (-0.2, 0.2), "dq": (-0.2, 0.2), "k": (0.5, 2.0), "delay": (-0.02, 0.02)}


def _bounds(model, x0):
    lo, hi = [], []
    for n, v in zip(model.names, x0):
        if n in model.base_names:
            lo.append(1e-3 * abs(v) if n.startswith("m_") else -np.inf)
            hi.append(np.inf)
        else:
            a, b = BOUNDS.get(n, BOUNDS.get(n.rstrip("123"), (-np.inf, np.inf)))
            lo.append(a)
            hi.append(b)
    return np.array(lo), np.array(hi)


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
    fp = FastPath(fit_.model.view.set(fit_.model.desc, fit_.values[: len(fit_.model.view.names)]))
    grav = fp.inverse_dynamics(pr.q, np.zeros_like(pr.qd), np.zeros_like(pr.qdd))
    feats = {"velocity": pr.qd, "velocity sign": np.sign(pr.qd), "acceleration": pr.qdd,
             "gravity load": grav, "position": pr.q - pr.q.mean(axis=0)}
    out = {"motors": []}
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
        out["motors"].append({"motor": i + 1, "rms_Nm": float(np.sqrt(np.mean(ri**2))), "windows_above_2x_floor": windows,
                              "fraction_above": float(above.mean()), "correlation": corr,
                              "ljung_box_p": float(lb["lb_pvalue"].iloc[0]),
                              "spectrum": {"f_hz": f.tolist(), "psd": psd.tolist()}})
    out["t"] = t.tolist()
    out["residual"] = r.tolist()
    return out


@dataclass
class Diagnosis:
    """``fit(measurements)`` runs the loop; ``result_`` is the JSON of the contract."""

    # The platform only translates, so to the torques a payload at its centre and a heavier
    # platform are the same parameter: the platform's mass is held at the description's
    # value and a difference shows as payload_mass (estimating both would leave them
    # inseparable by construction).
    base_names: list = field(default_factory=lambda: [n for n in MASSES if n != "m_platform"])
    description: RobotDescription | None = None
    candidates: tuple = tuple(EFFECTS)
    cutoff_hz: float = DEFAULT_CUTOFF_HZ
    alpha: float = ALPHA
    min_dbic: float = MIN_DBIC
    max_effects: int = 4

    def fit(self, measurements, progress=None, verify_engine=None) -> dict:
        t0 = time.perf_counter()
        meas = list(measurements) if isinstance(measurements, (list, tuple)) else [measurements]
        desc = self.description or RobotDescription.default()
        preps = [Prepared(m, self.cutoff_hz, torque_timing(m, "auto"), None) for m in meas]
        y = np.concatenate([p.tau for p in preps])
        unknown = set(self.candidates) - set(EFFECTS)
        if unknown:
            raise ValueError(f"unknown effect ids {sorted(unknown)}; known: {sorted(EFFECTS)}")
        steps_total = 2 + len(self.candidates) * (self.max_effects + 1)
        done = [0]

        def tick():
            done[0] += 1
            if progress is not None:
                progress(min(0.99, done[0] / steps_total))

        nominal = fit(Model(preps, desc, self.base_names, []), y, Model(preps, desc, self.base_names, []).initial())
        tick()
        full_model = Model(preps, desc, self.base_names, [Term(c) for c in self.candidates])
        full = fit(full_model, y, full_model.initial(nominal.values))
        tick()
        dof = max(full.residual.size - len(full.values), 1)
        floor = float(np.sqrt(np.sum(full.residual**2) / dof))
        where = residual_analysis(nominal, floor)
        terms, current, steps = [], nominal, []
        n_cand = max(len(self.candidates), 1)
        while len(terms) < self.max_effects:
            if current.gap <= FLOOR_STOP * floor:
                steps.append({"stop": f"gap {current.gap:.4g} N m within {FLOOR_STOP} x the noise floor {floor:.4g} N m"})
                break
            scored = []
            for c in self.candidates:
                if any(t.id == c for t in terms):
                    continue
                term = Term(c)
                m = Model(preps, desc, self.base_names, terms + [term])
                f = fit(m, y, m.initial(current.values[: len(self.base_names)]))
                W, df, p = f.wald(term.names())
                scored.append({"id": c, "fit": f, "term": term, "W": W, "df": df, "p": p,
                               "logp": _log_p(W, df),
                               "dbic": f.bic() - current.bic(), "gap": f.gap})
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
                # keep the joints the data demand: the subset with the lowest BIC (a gain on all
                # three joints, for one, trades against the masses; on the joint that has it,
                # it does not)
                options = [(best["fit"].bic(), 3, term, best["fit"])]
                for joints in ((1,), (2,), (3,), (1, 2), (1, 3), (2, 3)):
                    t_ = Term(term.id, joints)
                    m = Model(preps, desc, self.base_names, terms + [t_])
                    f_ = fit(m, y, m.initial(current.values[: len(self.base_names)]))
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
                    m = Model(preps, desc, self.base_names, rest)
                    f_ = fit(m, y, m.initial(current.values[: len(self.base_names)]))
                    if f_.bic() <= current.bic():
                        terms, current = rest, f_
                        step["removed"].append({"id": old.id, "p": p_o, "reason": f"no longer significant with {term.id}"})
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
                            "units": {n: EFFECTS[term.id][1][n] for n in pars},
                            "evidence": (f"step {k + 1}: rms gap {step['gap_before']:.4g} -> {step['gap_after']:.4g} N m; "
                                         f"HAC Wald {step['W']:.3g} on {step['df']} dof (p = {step['p']:.2g}); "
                                         f"dBIC {step['dbic']:.3g}")
                            + ("; NOT SEPARABLE from " + ", ".join(a["id"] for a in step["not_separable_from"])
                               if step["not_separable_from"] else ""),
                            "not_separable_from": step["not_separable_from"]})
        base = {n: {"value": float(current.values[k]), "std": current.analysis["std"][k],
                    "initial": float(ParameterView(self.base_names).get(desc)[k])}
                for k, n in enumerate(self.base_names)}
        result = {
            "format": "deltabench.diagnosis/1", "data": [m.path for m in meas], "engine": "fastpath",
            "effects": effects,
            "gap": {"metric": f"rms torque residual (low-passed at {self.cutoff_hz:g} Hz), N m",
                    "before": nominal.gap, "after": current.gap, "noise_floor": floor,
                    "after_over_floor": current.gap / floor if floor > 0 else None},
            "steps": steps, "base_parameters": base, "where": where,
            "final_residual": current.residual[: len(preps[0].idx)].tolist(),
            "settings": {"alpha": self.alpha, "min_dbic": self.min_dbic, "joints": "subset with the lowest BIC",
                         "candidates": list(self.candidates), "cutoff_hz": self.cutoff_hz,
                         "noise_floor": "rms residual with the whole library free (dof-corrected)"},
            "wall_time_s": None,
        }
        if verify_engine is not None:
            result["verification"] = verify(verify_engine, preps, current, y)
        result["wall_time_s"] = time.perf_counter() - t0
        if progress is not None:
            progress(1.0)
        return result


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
    nb = len(m.base_names) + len(m.dyn_names)
    engine.set_description(m.view.set(m.desc, final.values[:nb]))
    sens = dict(zip(m.sensor_names, final.values[nb:]))
    if sens.get("delay") or any(sens.get(f"dq{i}") for i in (1, 2, 3)):
        return {"engine": engine.name, "skipped": "encoder offset / time delay are applied to the motion; "
                "verified on the fast path only"}
    k = np.array([sens.get(f"k{i}", 1.0) for i in (1, 2, 3)])
    r = y - np.concatenate([engine_torques(engine, pr) / k for pr in preps])
    return {"engine": engine.name, "gap_Nm": float(np.sqrt(np.mean(r**2))), "fastpath_gap_Nm": final.gap}


def diagnose(files, description=None, out=None, progress=None, verify_engine=None, **options) -> dict:
    """`deltabench diagnose`: load, run the loop, write diagnosis.json and a report."""
    from deltabench.engines.model.files import atomic_write_json
    from deltabench.reports import diagnosis_plots
    from deltabench.reports.report import write_report

    from .measurement import load_many

    meas = files if files and isinstance(files[0], Measurement) else load_many(files)
    res = Diagnosis(description=description, **options).fit(meas, progress=progress, verify_engine=verify_engine)
    if out is not None:
        from pathlib import Path

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / "diagnosis.json", res)
        figs = diagnosis_plots.figures(res, out)
        write_report(out, "deltabench diagnose", [diagnosis_plots.section(res, figs)], {"diagnosis": res})
    return res
