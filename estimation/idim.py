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

The design matrix comes from the engine: an engine that offers ``regressor`` (the fast path)
supplies it analytically; any other engine supplies it column by column from kinematically
driven runs along the filtered motion (exact for parameters that enter linearly).
Parameters that are not linear (a mass together with its centre of mass) are handled by
Gauss-Newton iteration on the same design. Physical consistency (positive masses, inertia
about the centre of mass positive semi-definite with the triangle inequality) is enforced
by a constrained solve when the unconstrained one violates it.
"""

from __future__ import annotations

import time

import numpy as np
from scipy import optimize, signal

from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.engines.model.effects import joint_torque
from deltabench.engines.model.scenario import Kinematic, SampledMotion, Scenario
from deltabench.engines.registry import create

from .estimate import Estimate, EstimationError, assumptions_for
from .measurement import Measurement
from .uncertainty import RCOND, analyse

DEFAULT_CUTOFF_HZ = 20.0
FILTER_ORDER = 4
STEP_VS_STD = 1e-3  # a Gauss-Newton step below this fraction of the std ends the iteration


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
        sos = signal.butter(FILTER_ORDER, cutoff_hz, fs=rate, output="sos")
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


def standard_parameter_jacobian(view: ParameterView, desc: RobotDescription, p) -> tuple[np.ndarray, list]:
    """d pi / d p (40, P) of the standard parameters, and per parameter the pair of
    descriptions at p -/+ h: pi(p) is at most quadratic, so a central difference is exact up
    to rounding."""
    cols, pairs = [], []
    for k in range(len(p)):
        h = 1e-4 * max(1.0, abs(p[k]))
        pp, pm = np.array(p, float), np.array(p, float)
        pp[k] += h
        pm[k] -= h
        dp_, dm_ = view.set(desc, pp), view.set(desc, pm)
        cols.append((dp_.standard_parameters() - dm_.standard_parameters()) / (2 * h))
        pairs.append((dm_, dp_, h))
    return np.stack(cols, -1), pairs


def engine_torques(engine, prep: Prepared) -> np.ndarray:
    """Drive torques (S, 3) of the engine's current description along the prepared (filtered)
    motion at the fit samples: vectorised inverse dynamics where the engine has it, else a
    kinematically driven run."""
    if hasattr(engine, "inverse_dynamics"):
        return engine.inverse_dynamics(prep.q, prep.qd, prep.qdd)
    sc = Scenario("along_measured_motion", float(prep.t[-1]), Kinematic(prep.motion), output_rate_hz=prep.rate)
    return engine.run(sc).tau[prep.idx]


def _model_torques(engine, desc, view, p, prep: Prepared, analytic: bool):
    """tau(p) (S, 3) and d tau / dp (S, 3, P) at the fit samples."""
    P = len(p)
    d = view.set(desc, p)
    engine.set_description(d)
    if analytic:
        Y = engine.regressor(prep.q, prep.qd, prep.qdd)  # (S, 3, 40)
        tau0 = Y @ d.standard_parameters() + joint_torque(d.effects, prep.qd, prep.qdd)
        dpi, pairs = standard_parameter_jacobian(view, desc, p)
        A = Y @ dpi
        for k, (dm_, dp_, h) in enumerate(pairs):  # the joint effects are linear too
            A[..., k] += (joint_torque(dp_.effects, prep.qd, prep.qdd) - joint_torque(dm_.effects, prep.qd, prep.qdd)) / (2 * h)
        return tau0, A
    # any engine: kinematically driven runs along the filtered motion, one per parameter
    tau0 = engine_torques(engine, prep)
    A = np.empty(tau0.shape + (P,))
    for k in range(P):
        h = 0.05 * max(abs(p[k]), 1e-3)
        pp = p.copy()
        pp[k] += h
        engine.set_description(view.set(desc, pp))
        A[..., k] = (engine_torques(engine, prep) - tau0) / h
    return tau0, A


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


def linear_in_torque(names) -> bool:
    """True when the torque is affine in these parameters, so one linear solve is exact:
    a mass with its centre of mass and inertia about it held (m c and I_origin are then
    linear in m), inertia alone, joint effects, payload. A centre of mass (I_origin holds
    m |c|^2), a mass with its own inertia, or a gravity tilt needs Gauss-Newton."""
    kinds = {}
    for n in names:
        parts = n.split("_")
        if parts[0] in ("m", "c", "I") and len(parts) >= 2:
            kinds.setdefault(parts[1], set()).add(parts[0])
        elif n.startswith("tilt"):
            return False
    return all(v in ({"m"}, {"I"}) for v in kinds.values())


def _consistency_margins(view, desc, p):
    d = view.set(desc, p)
    out = []
    kinds = {n.split("_")[1] for n in view.names if n.split("_")[0] in ("m", "c", "I") and "_" in n}
    for k in sorted(kinds):
        b = d.bodies[k]
        ev = np.linalg.eigvalsh(b.inertia_matrix)
        out += [b.mass, ev[0], ev[0] + ev[1] - ev[2]]
    return np.array(out)


class IDIM:
    """Inverse-dynamics least squares on any engine.

    Parameters: ``params`` (names of the parameter view), ``engine`` (name or a built
    engine), ``cutoff_hz`` of the parallel filter, ``timing`` of the torque ("auto": held
    when the sidecar names a sampled PD drive, else instantaneous), ``consistency``.
    After :meth:`fit`: ``estimate_`` (an :class:`Estimate`)."""

    method = "idim"

    def __init__(self, params, engine="fastpath", description: RobotDescription | None = None,
                 cutoff_hz: float = DEFAULT_CUTOFF_HZ, timing: str = "auto", trim_s: float | None = None,
                 consistency: bool = True, max_iter: int = 10, tol: float = 1e-8, engine_settings=None):
        if timing not in ("auto", "zoh", "instant"):
            raise ValueError(f"timing must be 'auto', 'zoh' or 'instant', got {timing!r}")
        self.view = ParameterView(params)
        self.engine, self.engine_settings = engine, dict(engine_settings or {})
        self.description = description or RobotDescription.default()
        self.view.get(self.description)  # refuse parameters the description lacks now
        self.cutoff_hz, self.timing, self.trim_s = float(cutoff_hz), timing, trim_s
        self.consistency, self.max_iter, self.tol = consistency, int(max_iter), tol

    def _engine(self):
        if isinstance(self.engine, str):
            return create(self.engine, self.description, **self.engine_settings)
        return self.engine

    def fit(self, measurements, progress=None) -> Estimate:
        t0 = time.perf_counter()
        meas = list(measurements) if isinstance(measurements, (list, tuple)) else [measurements]
        preps = [Prepared(m, self.cutoff_hz, torque_timing(m, self.timing), self.trim_s) for m in meas]
        eng = self._engine()
        analytic = hasattr(eng, "regressor")
        desc, view = self.description, self.view
        p0 = view.get(desc)
        p = p0.copy()
        affine = linear_in_torque(view.names)
        history, weights = [], np.ones(3)
        y_all = np.concatenate([pr.tau for pr in preps])
        n_samp = len(y_all)
        converged, message = False, ""

        def design(pv):
            parts = [_model_torques(eng, desc, view, pv, pr, analytic) for pr in preps]
            return np.concatenate([a for a, _ in parts]), np.concatenate([b for _, b in parts])

        tau0, A = design(p)
        tau_initial = tau0[:len(preps[0].idx)].copy()
        cost0 = float(np.sqrt(np.mean((y_all - tau0) ** 2)))
        for it in range(self.max_iter):
            res = y_all - tau0
            history.append({"iteration": it, "values": p.tolist(), "rms_torque_residual": float(np.sqrt(np.mean(res**2)))})
            for _ in range(2):  # weights from the residual noise of each motor
                dp, std_iid = _weighted_step(A, res, weights)
                sig = np.sqrt(np.mean((res - A @ dp) ** 2, axis=0))
                weights = 1.0 / np.maximum(sig, 1e-12)
            p = p + dp
            if progress is not None:
                progress(min(1.0, (it + 1) / 3))
            if affine:
                # one linear solve is exact; the design holds at the solution (an engine's
                # design carries solver noise, which re-linearising would only chase)
                tau0 = tau0 + A @ dp
                converged = True
                break
            tau0, A = design(p)
            if np.max(np.abs(dp) / np.maximum(np.abs(p), 1e-9)) < self.tol or np.all(np.abs(dp) <= STEP_VS_STD * std_iid):
                converged = True
                break
        else:
            message = f"Gauss-Newton did not converge in {self.max_iter} iterations"
        consistency_note = "not needed"
        if self.consistency:
            margins = _consistency_margins(view, desc, p)
            if margins.size and margins.min() < 0:
                p, consistency_note = self._constrained(eng, desc, view, p, preps, analytic, y_all, weights)
                tau0, A = design(p)
        tau_fit = tau0
        res = y_all - tau_fit
        history.append({"iteration": len(history), "values": p.tolist(),
                        "rms_torque_residual": float(np.sqrt(np.mean(res**2)))})
        Aw = (A * weights[None, :, None]).reshape(-1, len(p))
        rw = (res * weights[None, :]).reshape(-1)
        ana = analyse(Aw, rw, view.names, p, n_samp)
        ana["noise_per_motor_Nm"] = (1.0 / weights).tolist()
        ana["consistency"] = consistency_note
        cond_design = ana["condition_number"]
        first = preps[0]
        series = {"t": first.t_fit.tolist(), "tau_measured_filtered": first.tau.tolist(),
                  "tau_model_final": tau_fit[:len(first.idx)].tolist()}
        series["tau_model_initial"] = tau_initial.tolist()
        if progress is not None:
            progress(1.0)
        est = Estimate(
            method=self.method, engine=getattr(eng, "name", str(self.engine)), names=view.names,
            initial=p0, values=p, analysis=ana, description=desc, data=[m.path for m in meas],
            fit={"metric": f"rms torque residual (low-passed at {self.cutoff_hz:g} Hz), N m",
                 "initial": cost0, "final": float(np.sqrt(np.mean(res**2))),
                 "per_motor_final": np.sqrt(np.mean(res**2, axis=0)).tolist(),
                 "samples_used": int(n_samp), "condition_number": cond_design},
            history=history, converged=converged, message=message or "converged",
            wall_time_s=time.perf_counter() - t0, assumptions=assumptions_for(view.names, desc) + [
                "Torque timing: " + ", ".join(sorted({pr.timing for pr in preps})) + " ('zoh': a held "
                "torque is compared with the model half a sample later; 'instant': at its sample).",
                f"Angles and torques low-passed at {self.cutoff_hz:g} Hz (Butterworth order {FILTER_ORDER}, "
                "zero phase); residuals decimated to that rate."],
            settings={"cutoff_hz": self.cutoff_hz, "timing": self.timing, "design": "analytic regressor"
                      if analytic else "kinematically driven engine runs", "decimation": [pr.step for pr in preps]},
            series=series)
        if not converged:
            raise EstimationError(f"IDIM on {est.engine}: {message}", partial=est)
        return est

    def _constrained(self, eng, desc, view, p, preps, analytic, y_all, weights):
        parts = [_model_torques(eng, desc, view, p, pr, analytic) for pr in preps]
        tau0 = np.concatenate([a for a, _ in parts])
        A = np.concatenate([b for _, b in parts])
        Aw = (A * weights[None, :, None]).reshape(-1, len(p))
        yw = ((y_all - tau0) * weights[None, :]).reshape(-1)

        def obj(x):
            r = yw - Aw @ (x - p)
            return 0.5 * r @ r

        def grad(x):
            return -Aw.T @ (yw - Aw @ (x - p))

        x0 = view.get(desc)
        sol = optimize.minimize(obj, x0, jac=grad, method="SLSQP",
                                constraints=[{"type": "ineq", "fun": lambda x: _consistency_margins(view, desc, x)}])
        active = int(np.sum(_consistency_margins(view, desc, sol.x) < 1e-9))
        return sol.x, f"enforced (SLSQP, {active} active constraint(s)): the unconstrained fit was not physical"
