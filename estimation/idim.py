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

import time
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from deltabench.engines.model import parameters as registry
from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.engines.model.engine import InverseDynamics, Regressor
from deltabench.engines.registry import create, estimation_engine

from .base_model import DEFAULT_DERIVED, BaseParameterModel
from .consistent import MARGIN
from .design import analytic_design, consistency_margins, held_prior_std, prior_pseudo_factors, reweighted_step
from .estimate import Estimate, EstimationError, assumptions_for, base_assumptions, residual_failure
from .estimator import settings_of
from .measurement import lowpassed_noise_floor
from .parallel_runs import engine_runs, local_workers
from .prepared import DEFAULT_CUTOFF_HZ, FILTER_ORDER, Prepared, engine_torques, torque_timing
from .prior import PriorUncertainty
from .results import Analysis, IdimFitSummary, Note, NoteCode, notes_with
from .uncertainty import analyse

STEP_VS_STD = 1e-3  # a Gauss-Newton step below this fraction of the std ends the iteration


@dataclass
class BaseSolve:
    """The weighted linear solve of a base-parameter fit, before its consistent model."""

    bm: BaseParameterModel
    beta: np.ndarray
    analysis: Analysis
    base: np.ndarray  # the prior's torques at the fit samples
    y: np.ndarray  # measured (filtered) torques
    res: np.ndarray
    tau_fit: np.ndarray
    analytic: bool


SERIES_SAMPLES = 20_000  # at most this many samples of a fit's torques in its JSON (IDIM._series)


def _rms(r) -> float:
    return float(np.sqrt(np.mean(r ** 2)))


@dataclass(eq=False)
class IDIM:
    """Inverse-dynamics least squares on any engine.

    ``params``: None (default) estimates the base parameters of the description's geometry
    and reports ``derive`` (default the four masses) as derived values resting on the prior
    ``prior`` (estimation/prior.py); a list of names estimates exactly those, the rest held
    at the description (their prior uncertainty is added to the std). ``engine``: name or a
    built engine; ``cutoff_hz`` of the parallel filter; ``timing`` of the torque ("auto":
    held when the sidecar names a sampled PD drive, else instantaneous); ``consistency``
    (direct mode) enforces physical bodies. :meth:`fit` returns an :class:`Estimate`."""

    params: list | None = None
    engine: object = field(default_factory=estimation_engine)
    description: RobotDescription = None  # type: ignore[assignment]  # None: RobotDescription.default()
    cutoff_hz: float = DEFAULT_CUTOFF_HZ
    timing: str = "auto"
    trim_s: float | None = None
    consistency: bool = True
    max_iter: int = 10
    tol: float = 1e-8
    engine_settings: dict = None  # type: ignore[assignment]  # None: no settings
    prior: PriorUncertainty = None  # type: ignore[assignment]  # None: PriorUncertainty()
    derive: tuple = DEFAULT_DERIVED
    workers: int | None = 1  # a regressor-free engine's design runs on this many local processes (None: all cores)

    method = "idim"

    def __post_init__(self) -> None:
        if self.timing not in ("auto", "zoh", "instant"):
            raise ValueError(f"timing must be 'auto', 'zoh' or 'instant', got {self.timing!r}")
        self.description = self.description or RobotDescription.default()
        self.params = None if self.params is None else registry.check_names(self.params, "IDIM parameters")
        self.view = None if self.params is None else ParameterView(self.params)
        if self.view is not None:
            self.view.get(self.description)  # refuse parameters the description lacks now
        self.engine_settings = dict(self.engine_settings or {})
        self.cutoff_hz, self.max_iter = float(self.cutoff_hz), int(self.max_iter)
        self.prior = self.prior or PriorUncertainty()
        self.derive = tuple(self.derive)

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
        est.fit.noise_floor = floor
        est.failure = residual_failure(est.fit, {"final": ("low-passed rms torque residual (N m)", floor)})
        edge = notes_with(est.notes, NoteCode.CONSISTENCY_EDGE)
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
                    fit=IdimFitSummary(metric=f"rms torque residual (low-passed at {self.cutoff_hz:g} Hz), N m", **fit),
                    settings={"cutoff_hz": self.cutoff_hz, "timing": self.timing,
                              "decimation": [pr.step for pr in preps], **settings, "estimator": settings_of(self)})

    def _timing_assumptions(self, preps) -> list[str]:
        return ["Torque timing: " + ", ".join(sorted({pr.timing for pr in preps})) + " ('zoh': a held "
                "torque is compared with the model half a sample later; 'instant': at its sample).",
                f"Angles and torques low-passed at {self.cutoff_hz:g} Hz (Butterworth order {FILTER_ORDER}, "
                "zero phase); residuals decimated to that rate."]

    @staticmethod
    def _series(first: Prepared, tau_final, tau_initial) -> dict:
        """The first file's torques for the report: every fit sample up to SERIES_SAMPLES, every
        k-th beyond (an hour's 144 000 would make the JSON 100 MB, its plots no clearer)."""
        n = len(first.idx)
        k = max(1, -(-n // SERIES_SAMPLES))
        return {"t": first.t_fit[::k].tolist(), "tau_measured_filtered": first.tau[::k].tolist(),
                "tau_model_final": tau_final[:n:k].tolist(), "tau_model_initial": tau_initial[:n:k].tolist()}

    # -- base parameters ----------------------------------------------------------------------
    def start(self, measurements) -> tuple[np.ndarray, np.ndarray]:
        """Values and std (NaN where not identified) of the fit, without its consistent model,
        derived parameters or failure checks: a warm start for output error (the consistent
        model's convex program is most of a base-parameter fit's time)."""
        if self.params is not None:
            est = self.fit(measurements)
            return est.values, np.array([np.nan if v is None else v for v in est.std], float)
        sol = self._solve_base(self._engine(), self.prepare(measurements), None)
        return sol.beta, np.array([np.nan if v is None else v for v in sol.analysis.std], float)

    def _base_design(self, eng, bm, preps, analytic):
        """The prior's torques and the design in the base parameters, over all files."""
        geo, g = self.description.geometry, self.description.gravity_vector()
        if analytic:
            A = np.concatenate([bm.design_from_regressor(pr.columns(bm.columns, geo, g)) for pr in preps])
            return A @ bm.beta0, A
        parts = []
        workers = self._design_workers(eng, bm)
        for pr in preps:
            def torques(d, pr=pr):
                eng.set_description(d)
                return engine_torques(eng, pr)

            def many(descs, pr=pr):
                return engine_runs(str(self.engine), self.engine_settings, self.description, pr, descs, workers)
            parts.append(bm.design_from_runs(torques, many if workers > 1 else None))
        eng.set_description(self.description)
        return np.concatenate([b for b, _ in parts]), np.concatenate([a for _, a in parts])

    def _design_workers(self, eng, bm) -> int:
        """Local processes for the design's runs: ``workers`` (None: the cores this process may
        use); one when the engine is given built (no name to build it again from) or has
        inverse dynamics (Pinocchio's 14 evaluations take less than starting a worker)."""
        if not isinstance(self.engine, str) or isinstance(eng, InverseDynamics):
            return 1
        n = local_workers() if self.workers is None else int(self.workers)
        return max(1, min(n, bm.count + 1))

    def _solve_base(self, eng, preps, progress) -> BaseSolve:
        bm = BaseParameterModel(self.description, self.prior, self.derive)
        analytic = isinstance(eng, Regressor)
        base, A = self._base_design(eng, bm, preps, analytic)
        if progress is not None:
            progress(0.5)
        y = np.concatenate([pr.tau for pr in preps])
        dbeta, _, weights = reweighted_step(A, y - base, np.ones(3))
        beta = bm.beta0 + dbeta
        tau_fit = base + A @ dbeta
        res = y - tau_fit
        Aw = (A * weights[None, :, None]).reshape(-1, bm.count)
        ana = analyse(Aw, (res * weights[None, :]).reshape(-1), bm.names, beta, len(y))
        ana.noise_per_motor_Nm = (1.0 / weights).tolist()
        return BaseSolve(bm, beta, ana, base, y, res, tau_fit, analytic)

    def _fit_base(self, eng, preps, progress) -> Estimate:
        sol = self._solve_base(eng, preps, progress)
        bm, beta, ana, y, res = sol.bm, sol.beta, sol.analysis, sol.y, sol.res
        fin = bm.finish(beta, np.asarray(ana.cov), ana)
        est = Estimate(
            method=self.method, names=bm.names, initial=bm.beta0, values=beta, analysis=ana,
            history=[{"iteration": 0, "values": bm.beta0.tolist(), "rms_torque_residual": _rms(y - sol.base)},
                     {"iteration": 1, "values": beta.tolist(), "rms_torque_residual": _rms(res)}],
            converged=True, message="converged (linear least squares in the base parameters)",
            assumptions=base_assumptions(fin, self.description) + self._timing_assumptions(preps),
            series=self._series(preps[0], sol.tau_fit, sol.base),
            base=fin, base_mode=True, **self._common(preps, eng, {
                "initial": _rms(y - sol.base), "final": _rms(res),
                "per_motor_final": np.sqrt(np.mean(res**2, axis=0)).tolist(),
                "samples_used": int(len(y)), "condition_number": ana.condition_number},
                {"design": "analytic regressor" if sol.analytic else "kinematically driven engine runs",
                 "parameters": "base parameters"}))
        note = fin.consistency_note()
        if note is not None:
            est.notes.append(note)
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

    def _gauss_newton(self, eng, view, preps, analytic, y, progress):
        """Gauss-Newton on the design from the description's values: (p, tau, A, weights,
        history, converged, message, the torques at the start)."""
        p = view.get(self.description).copy()
        affine = registry.affine(view.names)
        history, weights = [], np.ones(3)
        converged, message = False, ""
        tau0, A = self._design(eng, view, p, preps, analytic)
        tau_start = tau0.copy()
        for it in range(self.max_iter):
            res = y - tau0
            history.append({"iteration": it, "values": p.tolist(), "rms_torque_residual": _rms(res)})
            dp, std_iid, weights = reweighted_step(A, res, weights)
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
        return p, tau0, A, weights, history, converged, message, tau_start

    def _fit_direct(self, eng, preps, progress) -> Estimate:
        desc, view = self.description, self.view
        if view is None:
            raise ValueError("IDIM: a direct fit needs named parameters")
        analytic = isinstance(eng, Regressor)
        p0 = view.get(desc)
        y = np.concatenate([pr.tau for pr in preps])
        p, tau0, A, weights, history, converged, message, tau_initial = self._gauss_newton(
            eng, view, preps, analytic, y, progress)
        consistency_note, notes = "not needed", []
        if self.consistency and consistency_margins(view, desc, p).min() < 0:
            p, consistency_note, notes = self._constrained(view, p, tau0, A, y, weights)
            tau0, A = self._design(eng, view, p, preps, analytic)
        res = y - tau0
        history.append({"iteration": len(history), "values": p.tolist(), "rms_torque_residual": _rms(res)})
        Aw = (A * weights[None, :, None]).reshape(-1, len(p))
        ana = analyse(Aw, (res * weights[None, :]).reshape(-1), view.names, p, len(y))
        ana.noise_per_motor_Nm = (1.0 / weights).tolist()
        ana.consistency = consistency_note
        return Estimate(
            method=self.method, names=view.names, initial=p0, values=p, analysis=ana, history=history,
            converged=converged, message=message or "converged", notes=notes,
            prior_std=held_prior_std(view, desc, self.prior, p, preps, weights),
            assumptions=assumptions_for(view.names, desc) + [
                "Each std adds to the data's the spread that the prior uncertainty of the held parameters "
                "would cause (a consider covariance through the inverse-dynamics design)."]
                        + self._timing_assumptions(preps),
            series=self._series(preps[0], tau0, tau_initial),
            **self._common(preps, eng, {
                "initial": _rms(y - tau_initial), "final": _rms(res),
                "per_motor_final": np.sqrt(np.mean(res**2, axis=0)).tolist(), "samples_used": int(len(y)),
                "condition_number": ana.condition_number},
                {"design": "analytic regressor" if analytic else "kinematically driven engine runs",
                 "parameters": list(view.names)}))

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
        active = [Note(NoteCode.CONSISTENCY_EDGE,
                       f"the {k} is held at the edge of physical consistency (its pseudo-inertia at {MARGIN:g} of the "
                       "prior's: the unconstrained fit gave a body that cannot exist)")
                  for k, m in zip(kinds, margins) if m < 1e-6]
        active += [Note(NoteCode.AT_BOUND, note) for n, v in zip(view.names, sol.x)
                   if (note := registry.parameter(n).clip_note(v))]
        return (sol.x, f"enforced (SLSQP, {len(active)} active constraint(s)): the unconstrained fit was not physical",
                active)
