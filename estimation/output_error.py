"""Output-error estimation (the paper's method): replay the experiment in closed loop on an
engine and fit simulated to measured encoder angles and torques by nonlinear least squares.

The replay (estimation/replay.py) reproduces the discrete drive of the sidecar exactly
(sampling rate, zero-order hold, backward-difference velocity with its low-pass); a
continuous PD in its place biases masses by 5-80 % (docs/engines.md). The problem --
weighted residuals, Jacobian, cache of replays -- is estimation/replay_problem.py; this
module holds the estimator: where the fit starts, the loop of least-squares passes, and the
result.

Residuals are weighted by their noise, estimated from the data: first from the signals
themselves (the encoder resolution; the high-frequency torque jitter), then from the
residuals of a first fit (a second, reweighted fit starts from the first).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize

from deltabench.engines.model import parameters as registry
from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.engines.model.engine import ParameterSetSimulator, Refinable
from deltabench.engines.model.kinematics import KinematicsError
from deltabench.engines.registry import available, create, estimation_engine, exact_engine, installed, trait

from .base_model import DEFAULT_DERIVED, BaseParameterModel
from .design import held_prior_std
from .estimate import Estimate, EstimationError, assumptions_for, base_assumptions, residual_failure
from .estimator import settings_of
from .idim import IDIM
from .measurement import channel_noise as a_priori_noise
from .prior import PriorUncertainty
from .replay import drive_rate
from .replay_problem import (
    JAC_REUSE,
    MASS_FLOOR,
    REPLAY_ERRORS,
    BaseParameters,
    DirectParameters,
    ReplayProblem,
    ReplayStop,
)
from .replay_segments import LONG_LOG_S, SEGMENT_S, SETTLE_S, engine_spec
from .results import Analysis, Note, NoteCode, ReplayFitSummary, notes_with
from .segmented_problem import SegmentedProblem
from .uncertainty import analyse, from_statistics

# where the Jacobian comes from: auto, the exact engine's at the same parameters, or the
# fitted engine's own forward differences
JACOBIANS = ("auto", "exact", "engine")
PAPER_TOL = 1e-6  # the paper's tolerance, used for ftol, xtol and gtol
HAC_WINDOW_S = 0.05  # autocorrelation window of the closed-loop angle residuals
# Stop when the Gauss-Newton step left is below this many standard deviations in every
# parameter: the estimate then moves by less than its noise would in one tenth of a repeat
# (1 % of its variance), and the Jacobian (the dearest part: one replay per parameter) that
# ftol alone would ask for next is saved.
GN_STEP_TOL_SIGMA = 0.1
REWEIGHT_CHANGE = 0.25  # refit when a channel's noise estimate moved by more than this (log ratio)


@dataclass
class Start:
    """Where the fit starts: values, their std (None: the prior's scales), and from what."""

    values: np.ndarray
    std: np.ndarray | None
    note: str  # for the assumptions ("Started from ...")
    from_idim: bool


@dataclass
class FitRun:
    """What the least-squares passes reached."""

    x: np.ndarray  # scaled parameters
    sol: Any  # the last pass's least_squares result (None: none finished)
    jac: np.ndarray | None  # its Jacobian, when it is the one at x with the last pass's weights
    sig: list  # the last pass's weights
    sigma: list  # the noise estimate after it
    converged: bool
    message: str


@dataclass
class ReplayWorkspace:
    """Arrays a caller needs after a fit (not saved): the weighted Jacobian at the solution in
    the parameters' own units, the noise per file and the columns fitted."""

    jacobian_weighted: np.ndarray
    sigma: list
    columns: list


@dataclass(eq=False)
class OutputError:
    """Closed-loop output-error fit on any engine.

    ``params``: None (default) fits the base parameters (started from the fast IDIM estimate
    when ``start`` is "idim") and reports ``derive`` as derived values; a list of names fits
    exactly those, the rest held at the description. ``engine``: name or built engine;
    ``jacobian``: "auto" (the engine's own differences if it simulates parameter sets, else
    the exact engine's), "exact" or "engine"; ``outputs``: which logged signals enter ("q", "tau").

    ``start``, ``jacobian_reuse`` (default JAC_REUSE), ``reuse_replays``, ``reweight_always``
    and ``step_tol_sigma`` (the Gauss-Newton stop; 0: ftol/xtol/gtol alone) choose the speed
    measures; start="prior", jacobian_reuse=0, reuse_replays=False, reweight_always=True,
    step_tol_sigma=0 is the algorithm before them (the benchmark runs both).
    :meth:`fit` returns an :class:`Estimate`."""

    params: list | None = None
    engine: object = field(default_factory=estimation_engine)
    description: RobotDescription = None  # type: ignore[assignment]  # None: RobotDescription.default()
    jacobian: str = "auto"
    outputs: tuple = ("q", "tau")
    tol: float = PAPER_TOL
    max_nfev: int = 40
    reweight: bool = True
    richardson: bool = True
    engine_settings: dict = None  # type: ignore[assignment]  # None: no settings
    prior: PriorUncertainty = None  # type: ignore[assignment]  # None: PriorUncertainty()
    derive: tuple = DEFAULT_DERIVED
    start: str = "idim"
    jacobian_reuse: float | None = None
    reuse_replays: bool = True
    reweight_always: bool = False
    step_tol_sigma: float = GN_STEP_TOL_SIGMA
    segment_s: float | None = None  # None: segments of SEGMENT_S for a file past LONG_LOG_S; 0: one whole replay
    executor: object = None  # where segments run (map(fn, tasks) -> (task, result)); None: this process
    cache_dir: str | None = None  # finished segment evaluations, read back by a rerun (resume)

    method = "output_error"

    def __post_init__(self) -> None:
        if self.jacobian not in JACOBIANS:
            raise ValueError(f"jacobian must be one of {', '.join(map(repr, JACOBIANS))}, got {self.jacobian!r}")
        bad = set(self.outputs) - {"q", "tau"}
        if bad or not self.outputs:
            raise ValueError(f"outputs must be some of 'q', 'tau', got {self.outputs!r}")
        if self.start not in ("idim", "prior"):
            raise ValueError(f"start must be 'idim' or 'prior', got {self.start!r}")
        self.description = self.description or RobotDescription.default()
        self.params = None if self.params is None else registry.check_names(self.params, "output-error parameters")
        self.view = None if self.params is None else ParameterView(self.params)
        if self.view is not None:
            self.view.get(self.description)
        self.engine_settings = dict(self.engine_settings or {})
        self.outputs, self.max_nfev = tuple(self.outputs), int(self.max_nfev)
        self.prior, self.derive = self.prior or PriorUncertainty(), tuple(self.derive)
        self.jacobian_reuse = JAC_REUSE if self.jacobian_reuse is None else float(self.jacobian_reuse)
        self.reuse_replays, self.reweight_always = bool(self.reuse_replays), bool(self.reweight_always)
        if not self.step_tol_sigma >= 0:
            raise ValueError(f"step_tol_sigma must be >= 0, got {self.step_tol_sigma!r}")
        self.step_tol_sigma = float(self.step_tol_sigma)
        if self.segment_s is not None and not (self.segment_s == 0 or SETTLE_S < self.segment_s < np.inf):
            raise ValueError(f"segment_s must be 0 (one whole replay) or longer than the {SETTLE_S:g} s settling "
                             f"window, got {self.segment_s!r}")

    @property
    def columns(self) -> list:
        """Output columns fitted: 0-2 the angles, 3-5 the torques."""
        return ([0, 1, 2] if "q" in self.outputs else []) + ([3, 4, 5] if "tau" in self.outputs else [])

    def fit(self, measurements, progress=None) -> Estimate:
        t_start = time.perf_counter()
        meas = list(measurements) if isinstance(measurements, (list, tuple)) else [measurements]
        problem = self.problem(meas, progress)
        start = self.starting_point(meas, problem.p0)
        if start.std is not None:
            problem.warm_start(start.std)
        run = self.run(problem, meas, start)
        est = self.result(problem, run, meas, start, t_start)
        if progress is not None:
            progress(1.0)
        if not run.converged:
            raise EstimationError(f"output error on {est.engine} did not converge: {run.message}", partial=est)
        self.check(est, meas)
        return est

    # -- the problem and its start ----------------------------------------------------------------
    def problem(self, meas, progress=None) -> ReplayProblem | SegmentedProblem:
        """The replay problem on the engine, with the Jacobian's engine and Richardson's twin."""
        eng = (create(self.engine, self.description, **self.engine_settings) if isinstance(self.engine, str)
               else self.engine)
        par = BaseParameters(BaseParameterModel(self.description, self.prior, self.derive)) if self.view is None \
            else DirectParameters(self.view, self.description)
        half = None
        if self.richardson and isinstance(eng, Refinable) and eng.sampled_drive_order == 1:
            half = eng.refined(2)
        own_fd = isinstance(eng, ParameterSetSimulator)
        mode = self.jacobian if self.jacobian != "auto" else ("engine" if own_fd else "exact")
        jac_eng = eng if mode == "engine" else create(exact_engine(), self.description)
        seg = self.segment_length(meas)
        if seg and not getattr(eng, "driven_from_any_state", False):
            name = getattr(eng, "name", eng)
            anywhere = ", ".join(n for n in installed(available()) if trait(n, "driven_from_any_state"))
            raise EstimationError(
                f"output error on {name}: a log of {max(float(m.t[-1] - m.t[0]) for m in meas):.0f} s is replayed in "
                f"segments of {seg:g} s, each started from the measured state, and {name} starts a torque-driven run "
                "only from home at rest; replay it whole (--segment 0: memory grows with the log, about 6.7 KB a "
                f"sample) or fit on an engine that starts anywhere ({anywhere})")
        if seg and self.executor is not None and not isinstance(self.engine, str):
            raise ValueError("output error's segments on workers need the engine by its name (each worker builds "
                             f"its own), not a built {type(self.engine).__name__}")
        if seg:
            specs = (engine_spec(eng, self.description, self.engine_settings),
                     engine_spec(jac_eng, self.description, {} if jac_eng is not eng else self.engine_settings))
            rate = drive_rate(meas[0])
            return SegmentedProblem(eng, jac_eng, half, meas, par, self.columns, specs, segment_s=seg,
                                    jacobian_reuse=self.jacobian_reuse, step_tol_sigma=self.step_tol_sigma,
                                    max_nfev=self.max_nfev, progress=progress, executor=self.executor,
                                    cache=self.cache_dir, nlags=max(int(np.ceil(HAC_WINDOW_S * rate)), 1))
        return ReplayProblem(eng, jac_eng, half, meas, par, self.columns, jacobian_reuse=self.jacobian_reuse,
                             reuse_replays=self.reuse_replays, step_tol_sigma=self.step_tol_sigma,
                             max_nfev=self.max_nfev, progress=progress)

    def segment_length(self, meas) -> float:
        """Seconds per segment (0: one whole replay per file)."""
        if self.segment_s is not None:
            return float(self.segment_s)
        longest = max(float(m.t[-1] - m.t[0]) for m in meas)
        return SEGMENT_S if longest > LONG_LOG_S else 0.0

    def starting_point(self, meas, prior_values) -> Start:
        """The fast IDIM estimate of the same parameters (fast path) when ``start`` is "idim"
        and it can be had, else the prior (``prior_values``)."""
        x0 = np.array(prior_values, float)
        if self.start != "idim":
            return Start(x0, None, "the prior", False)
        try:
            values, std = IDIM(self.params, description=self.description, prior=self.prior,
                               derive=self.derive).start(meas)
        except (EstimationError, ValueError, KinematicsError) as exc:
            return Start(x0, None, f"the prior (IDIM could not start it: {str(exc)[:120]})", False)
        return Start(values, std, "the IDIM estimate (fast path)", True)

    # -- the fit loop ---------------------------------------------------------------------------------
    def run(self, problem: ReplayProblem | SegmentedProblem, meas, start: Start) -> FitRun:
        """Least-squares passes: the first with the weights the signals imply (or, warm-started,
        the residuals at the start), a second when the weights from its residuals moved."""
        lo, hi = problem.par.bounds
        scale = problem.scale
        x = np.clip(start.values, lo, hi) / scale
        problem.prefetch(x)
        sigma = [a_priori_noise(m)[problem.cols] for m in meas]
        sol, jac, sig = None, None, sigma
        try:
            if self.reweight and start.from_idim and not self.reweight_always:
                sigma = problem.noise_at(x)  # a start this close to the optimum already shows each channel's noise
            for _pass in range(2 if self.reweight else 1):
                sig = sigma
                sol = optimize.least_squares(problem.residuals, x, jac=problem.jacobian, args=(sig,),
                                             bounds=(lo / scale, hi / scale), method="trf", ftol=self.tol,
                                             xtol=self.tol, gtol=self.tol, max_nfev=self.max_nfev,
                                             x_scale=problem.ls_scale, callback=problem.small_step)
                x, jac = sol.x, sol.jac
                problem.counters.termination = ("Gauss-Newton step below {:g} sigma".format(self.step_tol_sigma)
                                                if sol.status == -2 else sol.message)
                if sol.status == 0 or (not sol.success and sol.status != -2):
                    return FitRun(x, sol, jac, sig, sigma, False, f"least_squares stopped: {sol.message}")
                if not self.reweight:
                    break
                new = problem.noise_at(x)  # noise per channel from the residuals of this fit
                changed = max(float(np.max(np.abs(np.log(a / b)))) for a, b in zip(new, sigma))
                sigma = new
                if changed < REWEIGHT_CHANGE and not self.reweight_always:
                    break  # the weights hold: refitting would not move the estimate
                jac = None
        except ReplayStop as stop:
            return FitRun(stop.p / scale, sol, jac, sig, sigma, False, stop.message)
        return FitRun(x, sol, jac, sig, sigma, True, "")

    # -- the result ---------------------------------------------------------------------------------
    def final_jacobian(self, problem: ReplayProblem, run: FitRun) -> np.ndarray:
        """The weighted Jacobian at the solution in the parameters' own units, with the final
        weights: least_squares' own (at its solution, or held there by replay_problem.reusable)
        rescaled from the last pass's weights, else one taken there."""
        scale = problem.scale
        if run.jac is not None and run.sol is not None and np.array_equal(run.sol.x, run.x):
            scale_sig = np.concatenate([np.tile(s_old / s_new, rp.n) for s_old, s_new, rp in
                                        zip(run.sig, run.sigma, problem.replays)])
            return np.asarray(run.jac) * scale_sig[:, None] / scale[None, :]
        return problem.weighted_jacobian(run.x, run.sigma)[0] / scale[None, :]

    def summary(self, problem: ReplayProblem, run: FitRun, out, out0):
        """The analysis, the fit summary, the report's series and the workspace of the final replay."""
        p = run.x * problem.scale
        Jw = self.final_jacobian(problem, run)
        r = problem.weighted(out, run.sigma)
        reps = problem.replays
        rate = reps[0].scenario.sample_rate_hz
        ana = analyse(Jw, r, problem.par.names, p, problem.n_samples, nlags=max(int(np.ceil(HAC_WINDOW_S * rate)), 1))
        ana.noise_per_channel = [s.tolist() for s in run.sigma]
        res = [np.concatenate([(o - rp.y)[:, sl] for o, rp in zip(outs, reps)])
               for outs in (out, out0) for sl in (slice(3, None), slice(None, 3))]
        rms = [float(np.sqrt(np.mean(x ** 2))) for x in res]  # tau final, q final, tau initial, q initial
        c = problem.counters
        fit = ReplayFitSummary(initial=rms[2], final=rms[0], angle_rms_initial_rad=rms[3], angle_rms_final_rad=rms[1],
                               weighted_cost_final=float(0.5 * r @ r), nfev=c.nfev, jacobians=c.jacobians,
                               jacobians_reused=c.jac_reused, termination=c.termination,
                               failed_trial_points=c.failed_trials)
        rp, step = reps[0], max(1, reps[0].n // 2000)
        series = {"t": (rp.meas.t[: rp.n:step] - rp.meas.t[0]).tolist(),
                  "q_measured": rp.y[::step, :3].tolist(), "q_model_final": out[0][::step, :3].tolist(),
                  "q_model_initial": out0[0][::step, :3].tolist(),
                  "tau_measured": rp.y[::step, 3:].tolist(), "tau_model_final": out[0][::step, 3:].tolist(),
                  "tau_model_initial": out0[0][::step, 3:].tolist()}
        return ana, fit, series, ReplayWorkspace(Jw, run.sigma, problem.cols)

    def segmented_summary(self, problem: SegmentedProblem, run: FitRun):
        """summary() from the segments' statistics (no Jacobian or residual held whole)."""
        p = run.x * problem.scale
        fin = problem.final(run.x, run.sigma)
        rows = fin["rows"]
        sens = np.sqrt(np.sum(fin["R"] ** 2, axis=0) * p ** 2 / rows)
        rate = drive_rate(problem.meas[0])
        ana = from_statistics(fin["R"], fin["S"], fin["rr"], rows, problem.par.names, p,
                              max(int(np.ceil(HAC_WINDOW_S * rate)), 1), sens)
        ana.noise_per_channel = [s.tolist() for s in run.sigma]
        final, initial = fin["rms"]
        c = problem.counters
        fit = ReplayFitSummary(initial=initial["tau"], final=final["tau"], angle_rms_initial_rad=initial["q"],
                               angle_rms_final_rad=final["q"], weighted_cost_final=float(0.5 * fin["rr"]),
                               nfev=c.nfev, jacobians=c.jacobians, jacobians_reused=c.jac_reused,
                               termination=c.termination, failed_trial_points=c.failed_trials)
        return ana, fit, fin["series"]

    def bound_notes(self, problem: ReplayProblem | SegmentedProblem, p) -> tuple[list, list]:
        """Notes of parameters on their bounds, and those of masses at their floor (a body
        parameter on its bound is a body that cannot exist: a failure; an effect at its
        bound, zero friction, is only a note)."""
        names, lo = problem.par.names, problem.par.bounds[0]
        notes = [Note(NoteCode.AT_BOUND, note) for n, v in zip(names, p) if n in registry.REGISTRY
                 and (note := registry.parameter(n).clip_note(v))]
        floor = [Note(NoteCode.MASS_AT_FLOOR, f"{n} = {v:.6g} stopped at its floor {lo[k]:.3g} ({MASS_FLOOR:g} x its "
                      "initial value): the fit wanted less, which no physical body has")
                 for k, (n, v) in enumerate(zip(names, p))
                 if self.view is not None and registry.parameter(n).family == "m" and v <= lo[k] * (1 + 1e-4)]
        return notes, floor

    def assumptions(self, problem: ReplayProblem | SegmentedProblem, start: Start, base) -> list[str]:
        """What the numbers rest on, the method's own part."""
        jac_eng = problem.jac_engine
        engine_fd = jac_eng is problem.engine
        return [
            "Closed-loop replay of the sidecar's discrete PD drive (sampling, hold, filtered "
            "backward-difference velocity) from the first logged angles at rest; simulated "
            "encoder not quantised.",
            f"Outputs fitted: {', '.join(self.outputs)}, each weighted by its noise estimated from "
            "the residuals.", f"Started from {start.note}.",
            *(["Engine replays extrapolated from steps h and h/2 (Richardson; the engine is first "
               "order under a held torque)."] if problem.half is not None else []),
            *([f"Replayed in {len(problem.segments)} segments of {self.segment_length(problem.meas):g} s, each "
               f"from the measured state {SETTLE_S:g} s before it (replayed, not fitted: the residual is then the "
               "whole replay's to round-off); the fit reduced to each segment's QR statistics."]
              if isinstance(problem, SegmentedProblem) else []),
            "Jacobian: " + ("forward differences on " + jac_eng.name if engine_fd
                            else f"{jac_eng.name} (exact, same physics) at the same parameters") + "."]

    def result(self, problem: ReplayProblem | SegmentedProblem, run: FitRun, meas, start: Start,
               t_start: float) -> Estimate:
        desc, par, p0 = self.description, problem.par, problem.p0
        p = run.x * problem.scale
        converged, message = run.converged, run.message
        if problem.counters.failed_trials and np.allclose(p, start.values):
            converged = False
            message = (f"every trial step failed to replay on {getattr(problem.engine, 'name', problem.engine)} "
                       f"({len(problem.counters.failed_trials)} failures, first: "
                       f"{problem.counters.failed_trials[0]['error']})")
        ana: Analysis | None = None
        fit: ReplayFitSummary | None = None
        workspace: ReplayWorkspace | None = None
        series: dict = {}
        out: list | None = None
        out0: list | None = None
        try:
            if isinstance(problem, SegmentedProblem):  # nothing whole to hold: the segments' statistics
                ana, fit, series = self.segmented_summary(problem, run)
            else:
                out = problem.outputs(p)
                out0 = problem.prior_outputs if problem.prior_outputs is not None else problem.outputs(p0)
        except REPLAY_ERRORS as exc:
            message += f"; final replay failed: {exc}"
        if out is not None and out0 is not None and isinstance(problem, ReplayProblem):
            ana, fit, series, workspace = self.summary(problem, run, out, out0)
        problem.history.append({"iteration": len(problem.history), "values": p.tolist(),
                                "cost": None if fit is None else fit.weighted_cost_final})
        notes, floor = self.bound_notes(problem, p)
        notes += floor
        base = prior_std = None
        is_base = isinstance(par, BaseParameters)
        if is_base and ana is not None:
            base = par.bm.finish(p, np.asarray(ana.cov), ana)
            if (note := base.consistency_note()) is not None:
                notes.append(note)
            assumptions = base_assumptions(base, desc)
        else:
            assumptions = assumptions_for(par.names, desc)
            if ana is not None and self.view is not None:
                try:
                    prior_std = held_prior_std(self.view, desc, self.prior, p, meas)
                    assumptions.append("Each std adds to the data's the spread that the prior uncertainty of the "
                                       "held parameters would cause (a consider covariance, linearised through the "
                                       "inverse-dynamics design along the measured motion).")
                except ValueError as exc:  # too short for the filtered design
                    notes.append(Note(NoteCode.PRIOR_STD_MISSING,
                                      f"the held parameters' prior part of the std was not computed ({exc}): each std "
                                      "is the data's alone and hides what the held parameters can move it by"))
        mode = "engine" if problem.jac_engine is problem.engine else "exact"
        return Estimate(
            method=self.method, engine=getattr(problem.engine, "name", str(self.engine)), names=par.names, initial=p0,
            values=p, analysis=ana, description=desc, data=[m.path for m in meas], fit=fit, history=problem.history,
            converged=converged, message=message or (run.sol.message if run.sol is not None else ""),
            wall_time_s=time.perf_counter() - t_start, base=base, base_mode=is_base, prior_std=prior_std,
            notes=notes, assumptions=assumptions + self.assumptions(problem, start, base), series=series,
            workspace=workspace,
            settings={"jacobian": mode, "richardson": problem.half is not None, "outputs": list(self.outputs),
                      "tol": self.tol, "max_nfev": self.max_nfev, "reweight": self.reweight,
                      "step_tol_sigma": self.step_tol_sigma, "hac_window_s": HAC_WINDOW_S,
                      "parameters": "base parameters" if is_base else list(par.names), "start": self.start,
                      "segments": (None if not isinstance(problem, SegmentedProblem) else
                                   {"count": len(problem.segments), "segment_s": self.segment_length(meas),
                                    "settle_s": SETTLE_S,
                                    "executor": getattr(self.executor, "name", "this process"),
                                    "largest_worker_mib": (round(problem.worker_peak_bytes / 2**20, 1)
                                                           if problem.worker_peak_bytes else None)}),
                      "estimator": settings_of(self)})

    def check(self, est: Estimate, meas) -> None:
        """EstimationError when the final residuals are far above the noise, or a mass sits at
        its floor (the estimate is then the error's ``partial``)."""
        if est.fit is None:
            return
        noise = np.array([a_priori_noise(m) for m in meas])
        est.failure = residual_failure(est.fit, {
            "final": ("rms torque residual (N m)", float(np.sqrt(np.mean(noise[:, 3:] ** 2)))),
            "angle_rms_final_rad": ("rms angle residual (rad)", float(np.sqrt(np.mean(noise[:, :3] ** 2))))})
        floor = notes_with(est.notes, NoteCode.MASS_AT_FLOOR)
        if not est.failure and floor:
            est.failure = ("the fit sits on a bound: " + "; ".join(floor) + " -- fit the base parameters (the "
                           "default) or free what is held")
        if est.failure:
            raise EstimationError(f"output error on {est.engine}: {est.failure}", partial=est)


def propagated_deviation(est: Estimate, delta_outputs) -> np.ndarray:
    """The parameter change an output error ``delta_outputs`` (list of (n, 6) arrays, one per
    file: what an engine adds to the exact replay) causes in a converged fit, to first
    order: -(J^T J)^-1 J^T (delta / sigma). The expected deviation of an engine's estimate
    from its known simulation error."""
    ws = est.workspace
    d = np.concatenate([(np.asarray(dl)[:, ws.columns] / s).ravel() for dl, s in zip(delta_outputs, ws.sigma)])
    step, *_ = np.linalg.lstsq(ws.jacobian_weighted, -d, rcond=None)
    return step
