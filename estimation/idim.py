"""Inverse-dynamics identification (IDIM): torque is linear in the inertial parameters
under prescribed motion, so the fit is a (weighted) linear least-squares problem.

Processing of each file, and why:
* zero-phase low-pass (Butterworth, ``cutoff_hz``) of the encoder angles *and* of the
  torques ("parallel filtering"): the PD drive turns encoder quantisation into torque
  jitter of ~1 N m that the robot really feels; filtering both sides of tau = Y(q) p with the
  same filter keeps the equation and removes the jitter;
* derivatives from a quintic spline through the filtered angles;
* the model is evaluated half a sample late when the torque was held (zero-order hold): a
  held torque acts over [t_n, t_n+1), centred on t_n + Ts/2; without this shift the masses
  of an 8 s log are biased by 2-3 sigma (measured, tests/test_estimation.py);
* decimation to the filter's Nyquist rate, so residuals are close to white, then
  per-motor weights from the residual noise (two passes).

What is fitted: by default the base parameters of the closed chain (one weighted linear
solve; estimation/base_model.py turns them into derived values resting on a stated prior and
a physically consistent model); or named parameters with the rest held at the description.
The design comes from the engine-agnostic regressor when the engine declares the Regressor
ability (the fast path), else from any engine column by column (kinematically driven runs
along the filtered motion, exact for parameters that enter linearly). Named parameters that
are not linear (a mass together with its centre of mass) take Gauss-Newton on the same
design; physical consistency (every touched body's pseudo-inertia inside the LMI margin of
estimation/consistent.py) is enforced by a constrained solve when the unconstrained one
violates it, with a note naming the body.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy import optimize, signal

from deltabench.engines.model import parameters as registry
from deltabench.engines.model import regressor
from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.engines.model.effects import COULOMB_VELOCITY_SCALE, coulomb_friction, joint_array_torque
from deltabench.engines.model.description import DynamicParameters
from deltabench.engines.model.engine import InverseDynamics, Refinable, Regressor
from deltabench.engines.model.geometry import KINDS
from deltabench.engines.model.inertia import pseudo_inertia
from deltabench.engines.model.layout import PARAMS_PER_BODY
from deltabench.engines.model.scenario import Kinematic, SampledMotion, Scenario
from deltabench.engines.registry import create

from .base_model import DEFAULT_DERIVED, BaseParameterModel
from .consistent import MARGIN
from .estimate import Estimate, EstimationError, assumptions_for, base_assumptions, residual_failure
from .measurement import Measurement, lowpassed_noise_floor
from .prior import PriorUncertainty
from .uncertainty import RCOND, analyse

DEFAULT_CUTOFF_HZ = 20.0
FILTER_ORDER = 4
STEP_VS_STD = 1e-3  # a Gauss-Newton step below this fraction of the std ends the iteration
SIGN_VELOCITY_CUTOFF_HZ = 100.0  # velocity whose sign is taken: above the motion, below the jitter


def torque_timing(meas: Measurement, setting: str) -> str:
    if setting != "auto":
        return setting
    ctrl = meas.controller or {}
    return "zoh" if ctrl.get("type") == "pd" else "instant"


class Prepared:
    """One file made ready for inverse dynamics: filtered motion and torque at the samples
    used by the fit."""

    def __init__(self, meas: Measurement, cutoff_hz: float, timing: str, trim_s: float | None):
        self.meas = meas
        rate = meas.sample_rate_hz
        if not cutoff_hz < 0.5 * rate:
            raise ValueError(f"{meas.path}: cutoff {cutoff_hz} Hz is not below the Nyquist rate "
                             f"{0.5 * rate} Hz of the data")
        Ts = 1.0 / rate
        self.sos = sos = signal.butter(FILTER_ORDER, cutoff_hz, fs=rate, output="sos")
        qf = signal.sosfiltfilt(sos, meas.q, axis=0)
        tf = signal.sosfiltfilt(sos, meas.tau, axis=0)
        self.shift = 0.5 * Ts if timing == "zoh" else 0.0
        t = meas.t - meas.t[0]
        self.motion = SampledMotion(t, qf, shift=self.shift, label=f"filtered encoder of {meas.path}")
        step = max(1, int(np.floor(rate / (2.0 * cutoff_hz))))
        trim = trim_s if trim_s is not None else max(0.1, 3.0 / cutoff_hz)
        lo, hi = int(np.ceil(trim * rate)), len(t) - int(np.ceil(trim * rate)) - 1
        if hi - lo < 10 * step:
            raise ValueError(f"{meas.path}: {meas.n} samples are too few for a {cutoff_hz} Hz filter "
                             f"(trim {trim} s at each end)")
        self.idx = np.arange(lo, hi, step)
        self.t = t
        self.t_fit = t[self.idx]
        self.q, self.qd, self.qdd = self.motion.evaluate(self.t_fit)
        self.tau = tf[self.idx]
        self.rate, self.timing, self.step, self.cutoff_hz = rate, timing, step, cutoff_hz
        self._sign: np.ndarray | None = None
        self._Y: dict[tuple, np.ndarray] = {}


    def coulomb_sign(self) -> np.ndarray:
        """tanh(qd / scale) of the measured velocity through the same zero-phase filter as the
        torque, at the fit samples (held-torque shift included): the Coulomb column. The sign
        is taken before filtering (a filtered square wave is not the sign of the filtered
        velocity: without this a 1.5 N m Coulomb friction left 0.27 N m where the floor is 0.03)."""
        if self._sign is None:
            m = self.meas
            sos_v = signal.butter(2, min(SIGN_VELOCITY_CUTOFF_HZ, 0.4 * self.rate), fs=self.rate, output="sos")
            qd = np.gradient(signal.sosfiltfilt(sos_v, m.q, axis=0), self.t, axis=0)
            sf = signal.sosfiltfilt(self.sos, np.tanh(qd / COULOMB_VELOCITY_SCALE), axis=0)
            self._sign = np.column_stack([np.interp(self.t_fit + self.shift, self.t, sf[:, i]) for i in range(3)])
        return self._sign

    def standard_regressor(self, geometry, gravity) -> np.ndarray:
        """Y (S, 3, 40) at the fit samples (the last two gravity vectors cached: a diagnosis
        fitting a tilt asks for a new one at every trial)."""
        key = tuple(np.round(np.asarray(gravity, float), 15))
        if key not in self._Y:
            if len(self._Y) >= 2:
                self._Y.pop(next(iter(self._Y)))
            self._Y[key] = regressor.standard_regressor(self.q, self.qd, self.qdd, geometry, gravity)
        return self._Y[key]

    def columns(self, names, geometry, gravity, motion=None) -> np.ndarray:
        """(S, 3, n) regressor over standard and linear joint-effect parameter names at the fit
        samples, or along ``motion`` = (q, qd, qdd) there (an encoder offset, a delay), the
        Coulomb columns from the filtered sign."""
        std = registry.standard_names()
        if motion is None:
            Y = self.standard_regressor(geometry, gravity)
            qd, qdd = self.qd, self.qdd
        else:
            q, qd, qdd = motion
            Y = regressor.standard_regressor(q, qd, qdd, geometry, gravity)
        out = []
        for n in names:
            if n in std:
                out.append(Y[:, :, std.index(n)])
            elif n.startswith("fc"):
                col = np.zeros_like(self.qd)
                j = registry.parameter(n).slot
                col[:, j] = self.coulomb_sign()[:, j]
                out.append(col)
            else:
                out.append(regressor.joint_effect_column(n, qd, qdd))
        return np.stack(out, axis=-1)

    def torques(self, dp: DynamicParameters, geometry) -> np.ndarray:
        """Drive torques (S, 3) of dynamic parameters at the fit samples: the model side of
        tau = Y(q) p, the joint effects with the filtered Coulomb sign."""
        sign = self.coulomb_sign() if np.any(coulomb_friction(dp.joint)) else 0.0
        return self.standard_regressor(geometry, dp.gravity) @ dp.pi + joint_array_torque(dp.joint, self.qd, self.qdd,
                                                                                         sign)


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


def engine_torques(engine, prep: Prepared) -> np.ndarray:
    """Drive torques (S, 3) of the engine's current description along the prepared (filtered)
    motion at the fit samples: vectorised inverse dynamics where the engine has it, else a
    kinematically driven run."""
    if isinstance(engine, InverseDynamics):
        return engine.inverse_dynamics(prep.q, prep.qd, prep.qdd)
    # A kinematically driven run does not depend on its future: it stops one output interval
    # after the last fit sample (Exudyn's last sample of a run differs by 2e-9 N m) and returns
    # the coarsest grid that holds every fit sample and keeps the engine's steps. Against the
    # full-rate run to the end of the file (0.6 and 2 s of table3 data at 1 kHz): pybullet and
    # Exudyn bitwise equal, the reference DAE within 3e-12 N m (its steps between samples are
    # its own); 1.3-1.6x faster on pybullet and Exudyn, 4-5x on the reference.
    stride = output_stride(engine, prep)
    # the grid is k / rate, as the fit's samples are counted
    n_end = min(int(prep.idx[-1]) + stride, len(prep.t) - 1)
    n_end -= n_end % stride
    sc = Scenario("along_measured_motion", n_end / prep.rate, Kinematic(prep.motion), output_rate_hz=prep.rate / stride)
    return engine.run(sc).tau[prep.idx // stride]


def output_stride(engine, prep: Prepared) -> int:
    """Every how many samples an engine run along the prepared motion needs to return one: the
    largest that divides the first fit index and the decimation (so the grid holds every fit
    sample), and 1 for an engine of fixed step (Refinable) unless a sample interval is a whole
    number of its steps -- it splits each output interval into round(Ts / step) steps, which a
    longer interval would change (at 1 kHz, 0.5 ms and 1 ms steps: unchanged)."""
    stride = math.gcd(int(prep.idx[0]), int(prep.step))
    if stride > 1 and isinstance(engine, Refinable):
        per_sample = 1.0 / (prep.rate * engine.step)
        if abs(per_sample - round(per_sample)) > 1e-9 * per_sample:
            return 1
    return stride


def _weighted_step(A, res, weights):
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


def _reweighted_step(A, res, weights):
    """Two passes: the step, then per-motor weights from the residual noise of each motor."""
    for _ in range(2):
        dp, std_iid = _weighted_step(A, res, weights)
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


class IDIM:
    """Inverse-dynamics least squares on any engine.

    ``params``: None (default) estimates the base parameters of the description's geometry
    and reports ``derive`` (default the four masses) as derived values resting on the prior
    ``prior`` (estimation/prior.py); a list of names estimates exactly those, the rest held
    at the description (their prior uncertainty is added to the std). ``engine``: name or a
    built engine; ``cutoff_hz`` of the parallel filter; ``timing`` of the torque ("auto":
    held when the sidecar names a sampled PD drive, else instantaneous); ``consistency``
    (direct mode) enforces physical bodies. :meth:`fit` returns an :class:`Estimate`."""

    method = "idim"

    def __init__(self, params=None, engine="fastpath", description: RobotDescription | None = None,
                 cutoff_hz: float = DEFAULT_CUTOFF_HZ, timing: str = "auto", trim_s: float | None = None,
                 consistency: bool = True, max_iter: int = 10, tol: float = 1e-8, engine_settings=None,
                 prior: PriorUncertainty | None = None, derive=DEFAULT_DERIVED):
        if timing not in ("auto", "zoh", "instant"):
            raise ValueError(f"timing must be 'auto', 'zoh' or 'instant', got {timing!r}")
        self.description = description or RobotDescription.default()
        self.params = None if params is None else registry.check_names(params, "IDIM parameters")
        self.view = None if params is None else ParameterView(self.params)
        if self.view is not None:
            self.view.get(self.description)  # refuse parameters the description lacks now
        self.engine, self.engine_settings = engine, dict(engine_settings or {})
        self.cutoff_hz, self.timing, self.trim_s = float(cutoff_hz), timing, trim_s
        self.consistency, self.max_iter, self.tol = consistency, int(max_iter), tol
        self.prior = prior or PriorUncertainty()
        self.derive = tuple(derive)

    def _engine(self):
        if isinstance(self.engine, str):
            return create(self.engine, self.description, **self.engine_settings)
        return self.engine

    def prepare(self, measurements) -> list[Prepared]:
        meas = list(measurements) if isinstance(measurements, (list, tuple)) else [measurements]
        return [Prepared(m, self.cutoff_hz, torque_timing(m, self.timing), self.trim_s) for m in meas]

    def fit(self, measurements, progress=None) -> Estimate:
        t0 = time.perf_counter()
        preps = self.prepare(measurements)
        eng = self._engine()
        if self.params is None:
            est = self._fit_base(eng, preps, progress)
        else:
            est = self._fit_direct(eng, preps, progress)
        est.wall_time_s = time.perf_counter() - t0
        if progress is not None:
            progress(1.0)
        if not est.converged:
            raise EstimationError(f"IDIM on {est.engine}: {est.message}", partial=est)
        floor = float(np.sqrt(np.mean([lowpassed_noise_floor(pr.meas, self.cutoff_hz) ** 2 for pr in preps])))
        est.fit["noise_floor"] = floor
        est.failure = residual_failure(est.fit, {"final": ("low-passed rms torque residual (N m)", floor)})
        edge = [n for n in est.notes if "edge of physical consistency" in n]
        if not est.failure and self.params is not None and edge:
            # a body held at the edge of consistency: the data wanted one that cannot exist, so
            # what is held is wrong (an effect at its bound, zero friction, is only a note)
            est.failure = ("the fit sits on a bound: " + "; ".join(edge) + " -- fit the base parameters (the "
                           "default) or free what is held")
        if est.failure:
            raise EstimationError(f"IDIM on {est.engine}: {est.failure}", partial=est)
        return est

    def _common(self, preps, eng, fit: dict, settings: dict) -> dict:
        return dict(engine=getattr(eng, "name", str(self.engine)), data=[pr.meas.path for pr in preps],
                    description=self.description,
                    fit={"metric": f"rms torque residual (low-passed at {self.cutoff_hz:g} Hz), N m", **fit},
                    settings={"cutoff_hz": self.cutoff_hz, "timing": self.timing,
                              "decimation": [pr.step for pr in preps], **settings})

    def _timing_assumptions(self, preps) -> list[str]:
        return ["Torque timing: " + ", ".join(sorted({pr.timing for pr in preps})) + " ('zoh': a held "
                "torque is compared with the model half a sample later; 'instant': at its sample).",
                f"Angles and torques low-passed at {self.cutoff_hz:g} Hz (Butterworth order {FILTER_ORDER}, "
                "zero phase); residuals decimated to that rate."]

    # -- base parameters ----------------------------------------------------------------------
    def start(self, measurements) -> tuple[np.ndarray, np.ndarray]:
        """Values and std (NaN where not identified) of the fit, without its consistent model,
        derived parameters or failure checks: a warm start for output error (the consistent
        model's convex program is most of a base-parameter fit's time)."""
        if self.params is not None:
            est = self.fit(measurements)
            return est.values, np.array([np.nan if v is None else v for v in est.std], float)
        sol = self._solve_base(self._engine(), self.prepare(measurements), None)
        return sol["beta"], np.array([np.nan if v is None else v for v in sol["ana"]["std"]], float)

    def _solve_base(self, eng, preps, progress) -> dict:
        bm = BaseParameterModel(self.description, self.prior, self.derive)
        geo, g = self.description.geometry, self.description.gravity_vector()
        analytic = isinstance(eng, Regressor)
        if analytic:
            A = np.concatenate([bm.design_from_regressor(pr.columns(bm.columns, geo, g)) for pr in preps])
            base = A @ bm.beta0
        else:
            parts = []
            for pr in preps:
                def torques(d, pr=pr):
                    eng.set_description(d)
                    return engine_torques(eng, pr)
                parts.append((torques(self.description), bm.design_from_runs(torques)))
            base = np.concatenate([b for b, _ in parts])
            A = np.concatenate([a for _, a in parts])
            eng.set_description(self.description)
        if progress is not None:
            progress(0.5)
        y = np.concatenate([pr.tau for pr in preps])
        dbeta, _, weights = _reweighted_step(A, y - base, np.ones(3))
        beta = bm.beta0 + dbeta
        tau_fit = base + A @ dbeta
        res = y - tau_fit
        Aw = (A * weights[None, :, None]).reshape(-1, bm.count)
        ana = analyse(Aw, (res * weights[None, :]).reshape(-1), bm.names, beta, len(y))
        ana["noise_per_motor_Nm"] = (1.0 / weights).tolist()
        return dict(bm=bm, beta=beta, ana=ana, base=base, y=y, res=res, tau_fit=tau_fit, analytic=analytic)

    def _fit_base(self, eng, preps, progress) -> Estimate:
        sol = self._solve_base(eng, preps, progress)
        bm, beta, ana, base, y, res, tau_fit = (sol[k] for k in ("bm", "beta", "ana", "base", "y", "res", "tau_fit"))
        analytic = sol["analytic"]
        fin = bm.finish(beta, np.asarray(ana["cov"]), ana)
        first = len(preps[0].idx)
        rms = lambda r: float(np.sqrt(np.mean(r ** 2)))  # noqa: E731
        est = Estimate(
            method=self.method, names=bm.names, initial=bm.beta0, values=beta, analysis=ana,
            history=[{"iteration": 0, "values": bm.beta0.tolist(), "rms_torque_residual": rms(y - base)},
                     {"iteration": 1, "values": beta.tolist(), "rms_torque_residual": rms(res)}],
            converged=True, message="converged (linear least squares in the base parameters)",
            assumptions=base_assumptions(fin, self.description) + self._timing_assumptions(preps),
            series={"t": preps[0].t_fit.tolist(), "tau_measured_filtered": preps[0].tau.tolist(),
                    "tau_model_final": tau_fit[:first].tolist(), "tau_model_initial": base[:first].tolist()},
            base=fin, base_mode=True, **self._common(preps, eng, {
                "initial": rms(y - base), "final": rms(res),
                "per_motor_final": np.sqrt(np.mean(res**2, axis=0)).tolist(),
                "samples_used": int(len(y)), "condition_number": ana["condition_number"]},
                {"design": "analytic regressor" if analytic else "kinematically driven engine runs",
                 "parameters": "base parameters"}))
        if not fin["consistency_exact"]:
            est.notes.append(fin["consistency"])
        return est

    # -- named parameters, the rest held ----------------------------------------------------------
    def _design(self, eng, view, p, preps, analytic):
        """tau(p) (S, 3) and d tau / dp (S, 3, P) over all files."""
        desc = self.description
        if analytic:
            return analytic_design(view, desc, p, preps)
        # any engine: kinematically driven runs along the filtered motion, one per parameter
        try:
            d0 = view.set(desc, p)
        except ValueError as exc:
            raise EstimationError(f"IDIM on {eng.name}: the parameters {dict(zip(view.names, np.round(p, 6)))} "
                                  f"describe no physical robot ({exc}); the engine cannot run them") from None
        taus, As = [], []
        for pr in preps:
            eng.set_description(d0)
            tau0 = engine_torques(eng, pr)
            A = np.empty(tau0.shape + (len(p),))
            for k in range(len(p)):
                h = 0.05 * max(abs(p[k]), 1e-3)
                pp = p.copy()
                pp[k] += h
                eng.set_description(view.set(desc, pp))
                A[..., k] = (engine_torques(eng, pr) - tau0) / h
            taus.append(tau0)
            As.append(A)
        return np.concatenate(taus), np.concatenate(As)

    def _fit_direct(self, eng, preps, progress) -> Estimate:
        desc, view = self.description, self.view
        if view is None:
            raise ValueError("IDIM: a direct fit needs named parameters")
        analytic = isinstance(eng, Regressor)
        p0 = view.get(desc)
        p = p0.copy()
        affine = registry.affine(view.names)
        history, weights = [], np.ones(3)
        y = np.concatenate([pr.tau for pr in preps])
        converged, message, notes = False, "", []
        tau0, A = self._design(eng, view, p, preps, analytic)
        tau_initial = tau0[:len(preps[0].idx)].copy()
        cost0 = float(np.sqrt(np.mean((y - tau0) ** 2)))
        for it in range(self.max_iter):
            res = y - tau0
            history.append({"iteration": it, "values": p.tolist(),
                            "rms_torque_residual": float(np.sqrt(np.mean(res**2)))})
            dp, std_iid, weights = _reweighted_step(A, res, weights)
            p = p + dp
            if progress is not None:
                progress(min(0.9, (it + 1) / 3))
            if affine:
                # one linear solve is exact; the design holds at the solution (an engine's
                # design carries solver noise, which re-linearising would only chase)
                tau0 = tau0 + A @ dp
                converged = True
                break
            tau0, A = self._design(eng, view, p, preps, analytic)
            if (np.max(np.abs(dp) / np.maximum(np.abs(p), 1e-9)) < self.tol
                    or np.all(np.abs(dp) <= STEP_VS_STD * std_iid)):
                converged = True
                break
        else:
            message = f"Gauss-Newton did not converge in {self.max_iter} iterations"
        consistency_note = "not needed"
        if self.consistency and consistency_margins(view, desc, p).min() < 0:
            p, consistency_note, active = self._constrained(view, p, tau0, A, y, weights)
            notes += active
            tau0, A = self._design(eng, view, p, preps, analytic)
        res = y - tau0
        history.append({"iteration": len(history), "values": p.tolist(),
                        "rms_torque_residual": float(np.sqrt(np.mean(res**2)))})
        Aw = (A * weights[None, :, None]).reshape(-1, len(p))
        ana = analyse(Aw, (res * weights[None, :]).reshape(-1), view.names, p, len(y))
        ana["noise_per_motor_Nm"] = (1.0 / weights).tolist()
        ana["consistency"] = consistency_note
        prior_std = held_prior_std(view, desc, self.prior, p, preps, weights)
        first = preps[0]
        est = Estimate(
            method=self.method, names=view.names, initial=p0, values=p, analysis=ana, history=history,
            converged=converged, message=message or "converged", notes=notes, prior_std=prior_std,
            assumptions=assumptions_for(view.names, desc) + [
                "Each std adds to the data's the spread that the prior uncertainty of the held parameters "
                "would cause (a consider covariance through the inverse-dynamics design)."]
                        + self._timing_assumptions(preps),
            series={"t": first.t_fit.tolist(), "tau_measured_filtered": first.tau.tolist(),
                    "tau_model_final": tau0[:len(first.idx)].tolist(), "tau_model_initial": tau_initial.tolist()},
            **self._common(preps, eng, {
                "initial": cost0, "final": float(np.sqrt(np.mean(res**2))),
                "per_motor_final": np.sqrt(np.mean(res**2, axis=0)).tolist(), "samples_used": int(len(y)),
                "condition_number": ana["condition_number"]},
                {"design": "analytic regressor" if analytic else "kinematically driven engine runs",
                 "parameters": list(view.names)}))
        return est

    def _constrained(self, view, p, tau0, A, y, weights):
        """The physically consistent least-squares solution of the linearised problem (SLSQP,
        margins of consistency_margins), and one-line notes of the active constraints."""
        desc = self.description
        Aw = (A * weights[None, :, None]).reshape(-1, len(p))
        yw = ((y - tau0) * weights[None, :]).reshape(-1)
        factors = prior_pseudo_factors(view, desc)

        # in variables scaled by the design's column norms (masses, inertias and friction
        # differ by orders of magnitude; unscaled, SLSQP's line search fails)
        norms = np.linalg.norm(Aw, axis=0)
        norms[norms == 0] = 1.0
        An = Aw / norms

        def obj(z):
            r = yw - An @ (z - p * norms)
            return 0.5 * r @ r

        def grad(z):
            return -An.T @ (yw - An @ (z - p * norms))

        z0 = view.get(desc) * norms
        sol = optimize.minimize(obj, z0, jac=grad, method="SLSQP", options={"maxiter": 500, "ftol": 1e-12},
                                constraints=[{"type": "ineq",
                                              "fun": lambda z: consistency_margins(view, desc, z / norms, factors)}])
        sol.x = sol.x / norms
        margins = consistency_margins(view, desc, sol.x, factors)
        if not sol.success or margins.min() < -1e-6:
            raise EstimationError(f"IDIM: the fit is not physically consistent and the constrained solve failed "
                                  f"({sol.message}); fit the base parameters instead (the default) or free the "
                                  "centres of mass and inertias")
        kinds = list(factors)
        active = [f"the {k} is held at the edge of physical consistency (its pseudo-inertia at {MARGIN:g} of the "
                  "prior's: the unconstrained fit gave a body that cannot exist)"
                  for k, m in zip(kinds, margins) if m < 1e-6]
        active += [note for n, v in zip(view.names, sol.x) if (note := registry.parameter(n).clip_note(v))]
        return (sol.x, f"enforced (SLSQP, {len(active)} active constraint(s)): the unconstrained fit was not physical",
                active)
