"""Output-error estimation (the paper's method): replay the experiment in closed loop on an
engine and fit simulated to measured encoder angles and torques by nonlinear least squares.

The replay reproduces the discrete drive of the sidecar exactly (sampling rate, zero-order
hold, backward-difference velocity with its low-pass); a continuous PD in its place biases
masses by 5-80 % (spec/engine-notes.md). The simulated encoder is *not* quantised inside the
fit: quantised angles make finite-difference Jacobians jump when a count flips.

Residuals are weighted by their noise, estimated from the data: first from the signals
themselves (the encoder resolution; the high-frequency torque jitter), then from the
residuals of a first fit (a second, reweighted fit starts from the first).

Jacobian: an engine that simulates parameter sets (the fast path) differentiates itself by
forward differences on its fixed-step RK4 (deterministic, so differences are clean);
another engine takes the exact engine's Jacobian at the same parameters ("exact") -- the
same physics, agreeing with the engine to its tested error -- so each iteration costs one
engine run; ``jacobian="engine"`` differences the engine itself (the baseline a user would write).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from deltabench import interrupt
from deltabench.engines.model import parameters as registry
from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.engines.model.engine import DriveSimulator, EngineError, ParameterSetSimulator, Refinable
from deltabench.engines.model.kinematics import KinematicsError
from deltabench.engines.model.scenario import PD, SampledMotion, Scenario
from deltabench.engines.registry import create, exact_engine

from .base_model import DEFAULT_DERIVED, BaseParameterModel
from .consistent import ConsistencyError
from .estimate import Estimate, EstimationError, assumptions_for, base_assumptions, residual_failure
from .idim import IDIM, held_prior_std
from .measurement import Measurement, channel_noise as a_priori_noise
from .prior import PriorUncertainty
from .uncertainty import analyse

# where the Jacobian comes from: auto, the exact engine's at the same parameters, or the
# fitted engine's own forward differences
JACOBIANS = ("auto", "exact", "engine")
PAPER_TOL = 1e-6  # the paper's tolerance, used for ftol, xtol and gtol
FD_STEP = 1e-6  # relative forward-difference step on the deterministic RK4 fast path
# ... and, from a warm start, this fraction of each parameter's std there: a step by its prior
# scale alone was 7e-10 std for a base parameter whose prior pins it (prior 2e-5, data 3e-2),
# which the replay's round-off (1e-11 per sample) swamped, and trf then crawled over the
# noise (13 evaluations instead of 4 on one 8 s file). At 1e-3 std the forward difference's
# truncation error is 1e-3 of the curvature over one std, its round-off ~1e-6.
FD_STEP_SIGMA = 1e-3
HAC_WINDOW_S = 0.05  # autocorrelation window of the closed-loop angle residuals
MASS_FLOOR = 1e-3  # a fitted mass stops at this fraction of its initial value (never zero)
# A Jacobian is reused while the parameters stay within this many of their scales (for base
# parameters a scale is the prior sigma) of where it was computed: the outputs are nearly
# linear in the parameters over such a move (the Jacobian changes by ~1e-3 of itself), so
# the optimum moves by ~1e-3 of its own sigma, while each reuse saves K + 1 replays.
JAC_REUSE = 0.02
# Stop when the Gauss-Newton step left is below this many standard deviations in every
# parameter: the estimate then moves by less than its noise would in one tenth of a repeat
# (1 % of its variance), and the Jacobian (the dearest part: one replay per parameter) that
# ftol alone would ask for next is saved.
GN_STEP_TOL_SIGMA = 0.1
REWEIGHT_CHANGE = 0.25  # refit when a channel's noise estimate moved by more than this (log ratio)


def replay_scenario(meas: Measurement) -> Scenario:
    """The closed-loop replay of a measurement: the sidecar's PD drive tracking the logged
    reference, from the first logged angles at rest."""
    ctrl = meas.controller
    if not ctrl or ctrl.get("type") != "pd":
        raise EstimationError(f"{meas.path}: sidecar field 'controller' must describe a 'pd' drive "
                              "for a closed-loop replay (output error)")
    if meas.qref is None:
        raise EstimationError(f"{meas.path}: columns qref1..qref3 are needed to replay the closed loop")
    for key in ("kp", "kd"):
        if len(set(ctrl[key])) != 1:
            raise EstimationError(f"{meas.path}: field 'controller.{key}': per-joint gains that differ "
                                  f"({ctrl[key]}) are not supported by the replay yet")
    vf = ctrl.get("velocity_filter")
    rate = float(ctrl.get("rate_hz") or meas.sample_rate_hz)
    t = meas.t - meas.t[0]
    drive = PD(SampledMotion(t, meas.qref, label=f"qref of {meas.path}"), kp=float(ctrl["kp"][0]),
               kd=float(ctrl["kd"][0]), rate_hz=rate, cutoff_hz=None if not vf else float(vf["cutoff_hz"]),
               counts_per_rev=0)
    # A robot that starts at rest on its reference reads it to within one encoder count:
    # start the replay there (exactly where the experiment started), else at the reading.
    counts = meas.meta.get("encoder_counts_per_rev")
    tol = 2 * np.pi / counts if counts else 1e-9
    q0 = meas.qref[0] if np.all(np.abs(meas.q[0] - meas.qref[0]) <= tol) else meas.q[0]
    return Scenario("replay", float(t[-1]), drive, initial_angles=tuple(map(float, q0)),
                    initial_velocities=(0.0, 0.0, 0.0))


class Replay:
    """Simulated outputs of one measurement on one engine."""

    def __init__(self, engine, meas: Measurement, half=None):
        self.engine, self.meas, self.half = engine, meas, half
        self.scenario = replay_scenario(meas)
        t_sim = self.scenario.times()
        # logged samples on the drive grid
        self.idx = np.rint((meas.t - meas.t[0]) * self.scenario.sample_rate_hz).astype(int)
        if self.idx[-1] >= len(t_sim):
            self.idx = self.idx[self.idx < len(t_sim)]
        self.n = len(self.idx)
        self.y = np.hstack([meas.q[: self.n], meas.tau[: self.n]])

    def outputs(self, engine=None) -> np.ndarray:
        eng = engine or self.engine
        if self.half is not None and eng is self.engine:
            # first-order engine: 2 y(h/2) - y(h) cancels the leading error term (measured:
            # replay angle error 5e-5 -> 3e-7 rad rms on Exudyn, 1e-6 on pybullet (its iterative
            # solver error at 70 passes is not a power of h), at 0.5 ms)
            self.half.set_description(eng.description)
            return 2.0 * self._simulate(self.half) - self._simulate(eng)
        return self._simulate(eng)

    def batch_outputs(self, engine, parameter_sets) -> np.ndarray:
        """outputs() for several parameter sets in one parallel call of a
        ParameterSetSimulator (no Richardson pair: the fast path is not first order)."""
        _, q, tau = engine.simulate_drive_batch(self.scenario, parameter_sets)
        return np.concatenate([q[:, self.idx], tau[:, self.idx]], axis=2)

    def _simulate(self, eng) -> np.ndarray:
        if isinstance(eng, DriveSimulator):
            _, q, _, tau = eng.simulate_drive(self.scenario)
        else:
            tr = eng.run(self.scenario)
            q, tau = tr.q, tr.tau
        if len(q) < self.idx[-1] + 1:
            raise EngineError(getattr(eng, "name", "engine"), float(len(q)) / self.scenario.sample_rate_hz,
                              "replay ended early")
        return np.hstack([q[self.idx], tau[self.idx]])


class _Direct:
    """Named parameters, the rest of the description held."""

    def __init__(self, view: ParameterView, desc: RobotDescription):
        self.view, self.desc, self.names = view, desc, view.names
        self.x0 = view.get(desc)
        lo, hi = registry.bounds(view.names)
        # never a zero mass: a mass stops at MASS_FLOOR of its prior value (and says so)
        for k, n in enumerate(view.names):
            if registry.parameter(n).family == "m":
                lo[k] = MASS_FLOOR * self.x0[k]
        self.bounds = (lo, hi)

    def apply(self, engine, x) -> None:
        if isinstance(engine, ParameterSetSimulator):
            engine.set_parameters(self.view.dynamic(self.desc, x))
        else:
            engine.set_description(self.view.set(self.desc, x))

    def parameter_set(self, x):
        return self.view.dynamic(self.desc, x)


class _Base:
    """The base parameters of the description's geometry (estimation/base_model.py)."""

    def __init__(self, bm: BaseParameterModel):
        self.bm, self.names, self.x0 = bm, bm.names, bm.beta0.copy()
        self.bounds = (np.full(bm.count, -np.inf), np.full(bm.count, np.inf))

    def apply(self, engine, x) -> None:
        self.bm.apply(engine, x)

    def parameter_set(self, x):
        return self.bm.dynamic_parameters(x)


class OutputError:
    """Closed-loop output-error fit on any engine.

    ``params``: None (default) fits the base parameters (started from the fast IDIM estimate
    when ``start`` is "idim") and reports ``derive`` as derived values; a list of names fits
    exactly those, the rest held at the description. ``engine``: name or built engine;
    ``jacobian``: "auto" (the engine's own differences if it simulates parameter sets, else
    the exact engine's), "exact" or "engine"; ``outputs``: which logged signals enter ("q", "tau").
    :meth:`fit` returns an :class:`Estimate`."""

    method = "output_error"

    def __init__(self, params=None, engine="fastpath", description: RobotDescription | None = None,
                 jacobian: str = "auto", outputs=("q", "tau"), tol: float = PAPER_TOL, max_nfev: int = 40,
                 reweight: bool = True, richardson: bool = True, engine_settings=None,
                 prior: PriorUncertainty | None = None, derive=DEFAULT_DERIVED, start: str = "idim",
                 jacobian_reuse: float | None = None, reuse_replays: bool = True, reweight_always: bool = False,
                 step_tol_sigma: float = GN_STEP_TOL_SIGMA):
        """``start``, ``jacobian_reuse`` (default JAC_REUSE), ``reuse_replays``,
        ``reweight_always`` and ``step_tol_sigma`` (the Gauss-Newton stop; 0: ftol/xtol/gtol
        alone) choose the speed measures; start="prior", jacobian_reuse=0, reuse_replays=False,
        reweight_always=True, step_tol_sigma=0 is the algorithm before them (the benchmark
        runs both)."""
        if jacobian not in JACOBIANS:
            raise ValueError(f"jacobian must be one of {', '.join(map(repr, JACOBIANS))}, got {jacobian!r}")
        bad = set(outputs) - {"q", "tau"}
        if bad or not outputs:
            raise ValueError(f"outputs must be some of 'q', 'tau', got {outputs!r}")
        if start not in ("idim", "prior"):
            raise ValueError(f"start must be 'idim' or 'prior', got {start!r}")
        self.description = description or RobotDescription.default()
        self.params = None if params is None else registry.check_names(params, "output-error parameters")
        self.view = None if params is None else ParameterView(self.params)
        if self.view is not None:
            self.view.get(self.description)
        self.engine, self.engine_settings = engine, dict(engine_settings or {})
        self.jacobian, self.outputs, self.tol, self.max_nfev = jacobian, tuple(outputs), tol, int(max_nfev)
        self.reweight, self.richardson = reweight, richardson
        self.prior, self.derive, self.start = prior or PriorUncertainty(), tuple(derive), start
        self.jacobian_reuse = JAC_REUSE if jacobian_reuse is None else float(jacobian_reuse)
        self.reuse_replays, self.reweight_always = bool(reuse_replays), bool(reweight_always)
        if not step_tol_sigma >= 0:
            raise ValueError(f"step_tol_sigma must be >= 0, got {step_tol_sigma!r}")
        self.step_tol_sigma = float(step_tol_sigma)

    def fit(self, measurements, progress=None) -> Estimate:
        t_start = time.perf_counter()
        meas = list(measurements) if isinstance(measurements, (list, tuple)) else [measurements]
        eng = (create(self.engine, self.description, **self.engine_settings) if isinstance(self.engine, str)
               else self.engine)
        desc = self.description
        view, bm = self.view, None
        par: _Base | _Direct
        if view is None:
            bm = BaseParameterModel(desc, self.prior, self.derive)
            par = _Base(bm)
        else:
            par = _Direct(view, desc)
        own_fd = isinstance(eng, ParameterSetSimulator)
        half = None
        if self.richardson and isinstance(eng, Refinable) and eng.sampled_drive_order == 1:
            half = eng.refined(2)
        extrapolated = half is not None
        mode = self.jacobian if self.jacobian != "auto" else ("engine" if own_fd else "exact")
        jac_eng = eng if mode == "engine" else create(exact_engine(), desc)
        replays = [Replay(eng, m, half) for m in meas]
        jac_replays = [Replay(jac_eng, m) for m in meas] if jac_eng is not eng else replays
        cols = ([0, 1, 2] if "q" in self.outputs else []) + ([3, 4, 5] if "tau" in self.outputs else [])
        sigma = [(a_priori_noise(m))[cols] for m in meas]
        p0 = par.x0.copy()
        x_start = p0.copy()
        start_note = "the prior"
        start_std = None
        if self.start == "idim":
            try:  # the fast IDIM estimate of the same parameters (fast path) as the starting point
                x_start, start_std = IDIM(self.params, description=desc, prior=self.prior,
                                          derive=self.derive).start(meas)
                start_note = "the IDIM estimate (fast path)"
            except (EstimationError, ValueError, KinematicsError) as exc:
                start_note = f"the prior (IDIM could not start it: {str(exc)[:120]})"
        lo, hi = par.bounds
        scale = np.array([max(abs(v), registry.scale(n, v) if n in registry.REGISTRY else 0.0, 1e-3)
                          for n, v in zip(par.names, p0)]) if bm is None else \
            np.maximum(np.sqrt(np.einsum("ki,ij,kj->k", bm.basis.K, bm.cov0, bm.basis.K)), 1e-6)
        # the path starts at the prior (and, warm-started, the IDIM estimate is its next point)
        history = [{"iteration": 0, "values": p0.tolist(), "cost": None, "point": "prior"}]
        state = _FitState(last_good=p0.copy())

        cache: dict[tuple, list] = {}  # the last replay of the engine, by parameter values: the residual at the
        # solution, the noise estimate there and the final outputs are the same replay

        def outputs(p, engine, reps):
            key = (id(engine), np.asarray(p, float).tobytes())
            if key in cache:
                return cache[key]
            par.apply(engine, p)
            out = [r.outputs() for r in reps]
            if engine is eng and self.reuse_replays:
                cache.clear()
                cache[key] = out
            return out

        def resid(x, sig):
            p = x * scale
            try:
                out = outputs(p, eng, replays)
            except (EngineError, KinematicsError, ConsistencyError, ValueError) as exc:
                interrupt.reraise_if_requested(exc)  # Exudyn turns a Ctrl-C in its callbacks into an error
                if state.last is None:  # the starting point itself cannot be replayed
                    raise _Stop(p, f"replay failed at {dict(zip(par.names, p.round(6)))}: {exc}") from None
                # a trial point the engine cannot simulate: a cost far above the last one,
                # so the trust region rejects the step and shrinks
                state.failed_trials.append({"values": p.tolist(), "error": str(exc)[:200]})
                n = sum(rp.n for rp in replays) * len(cols)
                return np.full(n, np.sqrt(2.0 * max(state.last[1], 1.0) * 1e3 / n))
            state.nfev += 1
            state.last_good = p.copy()
            if progress is not None:
                progress(min(0.99, state.nfev / self.max_nfev))
            r = np.concatenate([((o - r.y)[:, cols] / s).ravel() for o, r, s in zip(out, replays, sig)])
            state.last = (x.copy(), float(0.5 * r @ r))
            return r

        def jac(x, sig):
            held = state.J
            if held is not None and held[2] is sig and self.jacobian_reuse > 0:
                if np.max(np.abs(x - held[0])) < self.jacobian_reuse:
                    state.jac_reused += 1
                    state.J_at = x.copy()
                    return held[1]
            p = x * scale
            steps = fd_steps
            points = [p] + [p + steps[k] * np.eye(len(p))[k] for k in range(len(p))]
            if isinstance(jac_eng, ParameterSetSimulator):  # all columns in one parallel call
                sets = [par.parameter_set(pk) for pk in points]
                runs = [rp.batch_outputs(jac_eng, sets) for rp in jac_replays]
                outs = [[run[k] for run in runs] for k in range(len(points))]
            else:
                outs = [outputs(pk, jac_eng, jac_replays) for pk in points]
            base = outs[0]
            J = np.array([np.concatenate([((a - b)[:, cols] / s).ravel() for a, b, s in zip(outs[k + 1], base, sig)])
                          / steps[k] * scale[k] for k in range(len(p))]).T
            last = state.last
            cost = last[1] if last is not None and np.array_equal(last[0], x) else None
            history.append({"iteration": len(history), "values": p.tolist(), "cost": cost})
            state.J = (x.copy(), J, sig)
            state.J_at = x.copy()
            state.jacobians += 1
            return J

        x = np.clip(x_start, lo, hi) / scale
        # the trust region in units of the warm start's own std: its first radius then spans
        # the distance to the optimum, instead of growing to it by doublings (one Jacobian each)
        ls_scale = np.ones(len(x))
        fd_steps = FD_STEP * scale
        if start_std is not None:  # per parameter: one the start did not identify keeps the prior's
            known = np.isfinite(start_std) & (start_std > 0)
            ls_scale[known] = start_std[known] / scale[known]
            fd_steps = np.where(known, FD_STEP_SIGMA * np.where(known, start_std, 0.0), fd_steps)
        sol, message, converged = None, "", True
        Jw_final = None

        def small_step(intermediate_result):
            """least_squares' per-iteration callback (the Jacobian at the new point is already
            computed): StopIteration once the Gauss-Newton step left is statistically nothing."""
            held, at = state.J, state.J_at
            if self.step_tol_sigma == 0 or held is None or at is None or not np.array_equal(at, intermediate_result.x):
                return
            u, sv, vt = np.linalg.svd(held[1], full_matrices=False)
            keep = sv > sv[0] * 1e-12
            step = -(vt[keep].T @ ((u[:, keep].T @ intermediate_result.fun) / sv[keep]))
            std = np.sqrt(np.sum((vt[keep] / sv[keep, None]) ** 2, axis=0))
            if np.all(np.abs(step) < self.step_tol_sigma * std):
                raise StopIteration

        def noise_at(xs):
            out = outputs(xs * scale, eng, replays)
            return [np.maximum(np.sqrt(np.mean(((o - r.y)[:, cols]) ** 2, axis=0)), 1e-12)
                    for o, r in zip(out, replays)]

        prior_out = None
        if isinstance(eng, ParameterSetSimulator) and half is None and self.reuse_replays \
                and not np.array_equal(x * scale, p0):
            # the start's replay (its residual sets the first weights) and the prior's (the
            # "before" of the report) in one parallel call
            try:
                sets = [par.parameter_set(pk) for pk in (x * scale, p0)]
                runs = [rp.batch_outputs(eng, sets) for rp in replays]
                cache[(id(eng), (x * scale).tobytes())] = [run[0] for run in runs]
                prior_out = [run[1] for run in runs]
            except (EngineError, KinematicsError, ConsistencyError, ValueError):
                pass  # each replayed alone below, where a failure is reported

        try:
            if self.reweight and start_note.startswith("the IDIM") and not self.reweight_always:
                # a start this close to the optimum already shows each channel's noise
                sigma = noise_at(x)
            for _pass in range(2 if self.reweight else 1):
                sig = sigma
                sol = optimize.least_squares(resid, x, jac=jac, bounds=(lo / scale, hi / scale), args=(sig,),
                                             method="trf", ftol=self.tol, xtol=self.tol, gtol=self.tol,
                                             max_nfev=self.max_nfev, x_scale=ls_scale, callback=small_step)
                x = sol.x
                Jw_final = sol.jac
                state.termination = "Gauss-Newton step below {:g} sigma".format(self.step_tol_sigma) \
                    if sol.status == -2 else sol.message
                if sol.status == 0 or (not sol.success and sol.status != -2):
                    converged, message = False, f"least_squares stopped: {sol.message}"
                    break
                if not self.reweight:
                    break
                new = noise_at(x)  # noise per channel from the residuals of this fit
                changed = max(float(np.max(np.abs(np.log(a / b)))) for a, b in zip(new, sigma))
                sigma = new
                if changed < REWEIGHT_CHANGE and not self.reweight_always:
                    break  # the weights hold: refitting would not move the estimate
                Jw_final = None
        except _Stop as stop:
            converged, message = False, stop.message
            x = stop.p / scale
        p = x * scale
        if state.failed_trials and np.allclose(p, x_start):
            converged = False
            message = (f"every trial step failed to replay on {getattr(eng, 'name', eng)} "
                       f"({len(state.failed_trials)} failures, first: {state.failed_trials[0]['error']})")
        # final residuals and Jacobian (weighted, unscaled parameters) for the uncertainty
        try:
            out = outputs(p, eng, replays)
            out0 = prior_out if prior_out is not None else outputs(p0, eng, replays)
        except (EngineError, KinematicsError, ConsistencyError, ValueError) as exc:
            out = out0 = None
            message += f"; final replay failed: {exc}"
        ana, fit, series = {}, {}, {}
        if out is not None and out0 is not None:
            r = np.concatenate([((o - rp.y)[:, cols] / s).ravel() for o, rp, s in zip(out, replays, sigma)])
            if Jw_final is not None and sol is not None and np.array_equal(sol.x, x):
                # least_squares' Jacobian at its solution (or within JAC_REUSE of it), with the
                # last pass's weights
                scale_sig = np.concatenate([np.tile(s_old / s_new, rp.n) for s_old, s_new, rp in
                                            zip(sig, sigma, replays)])
                Jw = np.asarray(Jw_final) * scale_sig[:, None] / scale[None, :]
            else:
                Jw = jac(x, sigma) / scale[None, :]
                history.pop()
            n_samp = sum(rp.n for rp in replays)
            rate = replays[0].scenario.sample_rate_hz
            ana = analyse(Jw, r, par.names, p, n_samp, nlags=max(int(np.ceil(HAC_WINDOW_S * rate)), 1))
            ana["noise_per_channel"] = [s.tolist() for s in sigma]
            tau_res = np.concatenate([(o - rp.y)[:, 3:] for o, rp in zip(out, replays)])
            tau_res0 = np.concatenate([(o - rp.y)[:, 3:] for o, rp in zip(out0, replays)])
            q_res = np.concatenate([(o - rp.y)[:, :3] for o, rp in zip(out, replays)])
            q_res0 = np.concatenate([(o - rp.y)[:, :3] for o, rp in zip(out0, replays)])
            fit = {"metric": "rms torque residual, N m", "initial": float(np.sqrt(np.mean(tau_res0**2))),
                   "final": float(np.sqrt(np.mean(tau_res**2))),
                   "angle_rms_initial_rad": float(np.sqrt(np.mean(q_res0**2))),
                   "angle_rms_final_rad": float(np.sqrt(np.mean(q_res**2))),
                   "weighted_cost_final": float(0.5 * r @ r), "nfev": state.nfev,
                   "jacobians": state.jacobians, "jacobians_reused": state.jac_reused,
                   "termination": state.termination,
                   "failed_trial_points": state.failed_trials}
            step = max(1, replays[0].n // 2000)
            rp = replays[0]
            series = {"t": (rp.meas.t[: rp.n:step] - rp.meas.t[0]).tolist(),
                      "q_measured": rp.y[::step, :3].tolist(), "q_model_final": out[0][::step, :3].tolist(),
                      "q_model_initial": out0[0][::step, :3].tolist(),
                      "tau_measured": rp.y[::step, 3:].tolist(), "tau_model_final": out[0][::step, 3:].tolist(),
                      "tau_model_initial": out0[0][::step, 3:].tolist()}
        history.append({"iteration": len(history), "values": p.tolist(),
                        "cost": fit.get("weighted_cost_final")})
        notes = [note for n, v in zip(par.names, p) if n in registry.REGISTRY
                 and (note := registry.parameter(n).clip_note(v))]
        # a body parameter on its bound is a body that cannot exist (a failure); an effect at
        # its bound (zero friction) is only a note
        bounds_hit = [f"{n} = {v:.6g} stopped at its floor {lo[k]:.3g} ({MASS_FLOOR:g} x its initial value): the "
                       "fit wanted less, which no physical body has" for k, (n, v) in enumerate(zip(par.names, p))
                       if bm is None and registry.parameter(n).family == "m" and v <= lo[k] * (1 + 1e-4)]
        notes += bounds_hit
        base = prior_std = None
        if bm is not None and ana:
            base = bm.finish(p, np.asarray(ana["cov"]), ana)
            if not base["consistency_exact"]:
                notes.append(base["consistency"])
            assumptions = base_assumptions(base, desc)
        else:
            assumptions = assumptions_for(par.names, desc)
            if ana and view is not None:
                try:
                    prior_std = held_prior_std(view, desc, self.prior, p, meas)
                    assumptions.append("Each std adds to the data's the spread that the prior uncertainty of the "
                                       "held parameters would cause (a consider covariance, linearised through the "
                                       "inverse-dynamics design along the measured motion).")
                except ValueError as exc:  # too short for the filtered design
                    notes.append(f"the held parameters' prior part of the std was not computed ({exc}): each std "
                                 "is the data's alone and hides what the held parameters can move it by")
        est = Estimate(
            method=self.method, engine=getattr(eng, "name", str(self.engine)), names=par.names, initial=p0,
            values=p, analysis=ana, description=desc, data=[m.path for m in meas], fit=fit, history=history,
            converged=converged, message=message or (sol.message if sol is not None else ""),
            wall_time_s=time.perf_counter() - t_start, base=base, base_mode=bm is not None, prior_std=prior_std,
            notes=notes,
            assumptions=assumptions + [
                "Closed-loop replay of the sidecar's discrete PD drive (sampling, hold, filtered "
                "backward-difference velocity) from the first logged angles at rest; simulated "
                "encoder not quantised.",
                f"Outputs fitted: {', '.join(self.outputs)}, each weighted by its noise estimated from "
                "the residuals.", f"Started from {start_note}.",
                *(["Engine replays extrapolated from steps h and h/2 (Richardson; the engine is first "
                   "order under a held torque)."] if extrapolated else []),
                "Jacobian: " + ("forward differences on " + jac_eng.name if mode == "engine"
                                else f"{jac_eng.name} (exact, same physics) at the same parameters") + "."],
            settings={"jacobian": mode, "richardson": extrapolated, "outputs": list(self.outputs), "tol": self.tol,
                      "max_nfev": self.max_nfev, "reweight": self.reweight, "step_tol_sigma": self.step_tol_sigma,
                      "hac_window_s": HAC_WINDOW_S,
                      "parameters": "base parameters" if bm is not None else list(par.names), "start": self.start})
        est.series = series
        if out is not None:
            est.workspace = {"jacobian_weighted": Jw, "sigma": sigma, "columns": cols}
        if progress is not None:
            progress(1.0)
        if not converged:
            raise EstimationError(f"output error on {est.engine} did not converge: {message}", partial=est)
        if fit:
            noise = np.array([a_priori_noise(m) for m in meas])
            est.failure = residual_failure(fit, {
                "final": ("rms torque residual (N m)", float(np.sqrt(np.mean(noise[:, 3:] ** 2)))),
                "angle_rms_final_rad": ("rms angle residual (rad)", float(np.sqrt(np.mean(noise[:, :3] ** 2))))})
            if not est.failure and bounds_hit:
                est.failure = ("the fit sits on a bound: " + "; ".join(bounds_hit) + " -- fit the base parameters (the "
                               "default) or free what is held")
            if est.failure:
                raise EstimationError(f"output error on {est.engine}: {est.failure}", partial=est)
        return est


@dataclass
class _FitState:
    """What the residual, Jacobian and stop callbacks of one fit share."""

    last_good: np.ndarray  # the last parameter values the engine replayed
    nfev: int = 0
    last: tuple[np.ndarray, float] | None = None  # (scaled x, cost) of the last replay
    failed_trials: list[dict] = field(default_factory=list)
    J: tuple[np.ndarray, np.ndarray, object] | None = None  # (x, J, the weights it was taken with)
    J_at: np.ndarray | None = None  # where least_squares last asked for the Jacobian
    jacobians: int = 0
    jac_reused: int = 0
    termination: str | None = None


class _Stop(Exception):
    def __init__(self, p, message):
        super().__init__(message)
        self.p, self.message = p, message


def propagated_deviation(est: Estimate, delta_outputs) -> np.ndarray:
    """The parameter change an output error ``delta_outputs`` (list of (n, 6) arrays, one per
    file: what an engine adds to the exact replay) causes in a converged fit, to first
    order: -(J^T J)^-1 J^T (delta / sigma). The expected deviation of an engine's estimate
    from its known simulation error."""
    ws = est.workspace
    d = np.concatenate([(np.asarray(dl)[:, ws["columns"]] / s).ravel() for dl, s in zip(delta_outputs, ws["sigma"])])
    step, *_ = np.linalg.lstsq(ws["jacobian_weighted"], -d, rcond=None)
    return step
