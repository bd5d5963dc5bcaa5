"""The output-error problem: noise-weighted residuals of closed-loop replays and their
Jacobian, in scaled parameters, with the replays cached.

Residuals are the simulated minus the logged encoder angles and torques, each channel
divided by its noise (the weights ``sig`` a caller passes: estimated from the signals, then
from the residuals of a fit). The problem keeps the last replay of the fitted engine by
parameter values (the residual at the solution, the noise estimate there and the final
outputs are the same replay) and the last Jacobian, reused while the parameters stay within
``jacobian_reuse`` of where it was taken.

Jacobian: an engine that simulates parameter sets (the fast path) differentiates itself by
forward differences on its fixed-step RK4 (deterministic, so differences are clean);
another engine takes the exact engine's Jacobian at the same parameters ("exact") -- the
same physics, agreeing with the engine to its tested error -- so each iteration costs one
engine run; ``jacobian="engine"`` differences the engine itself (the baseline a user would write).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from deltabench import interrupt
from deltabench.engines.model import parameters as registry
from deltabench.engines.model import regressor
from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.engines.model.engine import EngineError, ParameterSetSimulator
from deltabench.engines.model.kinematics import KinematicsError

from .base_model import BaseParameterModel
from .consistent import ConsistencyError
from .prepared import DEFAULT_CUTOFF_HZ, Prepared, torque_timing
from .replay import Replay

FD_STEP = 1e-6  # relative forward-difference step on the deterministic RK4 fast path
# ... and, from a warm start, this fraction of each parameter's std there: a step by its prior
# scale alone was 7e-10 std for a base parameter whose prior pins it (prior 2e-5, data 3e-2),
# which the replay's round-off (1e-11 per sample) swamped, and trf then crawled over the
# noise (13 evaluations instead of 4 on one 8 s file). At 1e-3 std the forward difference's
# truncation error is 1e-3 of the curvature over one std, its round-off ~1e-6.
FD_STEP_SIGMA = 1e-3
MASS_FLOOR = 1e-3  # a fitted mass stops at this fraction of its initial value (never zero)
# A Jacobian is reused while the parameters stay within this many of their scales (for base
# parameters a scale is the prior sigma) of where it was computed: the outputs are nearly
# linear in the parameters over such a move (the Jacobian changes by ~1e-3 of itself), so
# the optimum moves by ~1e-3 of its own sigma, while each reuse saves K + 1 replays.
JAC_REUSE = 0.02
# ... or, in base parameters, while the model's torque along the logged motion moved by at most
# this fraction of its rms. The outputs depend on the base parameters through that torque, and
# the Jacobian changes by as much: measured on a 300 s log between the IDIM start and the
# optimum, torque 2.6e-5, Jacobian 2.6e-5 of itself, the linearity defect along the step
# 2.5e-5; the prior-scale rule refused that step (10 scales of a base parameter the prior
# pins, whose torque is nothing). Holding the start's Jacobian there moved the Gauss-Newton
# step by at most 1.5e-3 sigma and the stds by 1e-5 (the normalised Jacobian's condition 457
# bounds the move by 460 x the change: 0.05 sigma at this bound).
JAC_REUSE_TORQUE = 1e-4
TORQUE_WINDOWS = 6  # windows of each file's motion, spread over it, for the torque rule ...
TORQUE_WINDOW_S = 10.0  # ... of this length (a shorter file: the whole of it) ...
TORQUE_SAMPLES = 2000  # ... at about this many samples in all

# a replay that fails: what the engine, the kinematics or the consistent model raise
REPLAY_ERRORS = (EngineError, KinematicsError, ConsistencyError, ValueError)


class DirectParameters:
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

    def scale(self) -> np.ndarray:
        """Each parameter's scale (its value, the registry's scale, at least 1e-3)."""
        return np.array([max(abs(v), registry.scale(n, v) if n in registry.REGISTRY else 0.0, 1e-3)
                         for n, v in zip(self.names, self.x0)])

    def apply(self, engine, x) -> None:
        if isinstance(engine, ParameterSetSimulator):
            engine.set_parameters(self.view.dynamic(self.desc, x))
        else:
            engine.set_description(self.view.set(self.desc, x))

    def parameter_set(self, x):
        return self.view.dynamic(self.desc, x)

    def payload(self, engine, x):
        """What apply(engine, x) gives the engine: its parameter set, or a description."""
        return self.parameter_set(x) if isinstance(engine, ParameterSetSimulator) else self.view.set(self.desc, x)


class BaseParameters:
    """The base parameters of the description's geometry (estimation/base_model.py)."""

    def __init__(self, bm: BaseParameterModel):
        self.bm, self.names, self.x0 = bm, bm.names, bm.beta0.copy()
        self.bounds = (np.full(bm.count, -np.inf), np.full(bm.count, np.inf))

    def scale(self) -> np.ndarray:
        """Each base parameter's prior sigma (at least 1e-6)."""
        bm = self.bm
        return np.maximum(np.sqrt(np.einsum("ki,ij,kj->k", bm.basis.K, bm.cov0, bm.basis.K)), 1e-6)

    def apply(self, engine, x) -> None:
        self.bm.apply(engine, x)

    def warm_start(self, start_std) -> None:
        """Trial points are realised within the start's uncertainty (BaseParameterModel)."""
        self.bm.trial_std = np.asarray(start_std, float)
        self.bm._last = None

    def parameter_set(self, x):
        return self.bm.dynamic_parameters(x)

    def payload(self, engine, x):
        """What apply(engine, x) gives the engine: its parameter set, or a description."""
        return self.parameter_set(x) if isinstance(engine, ParameterSetSimulator) else self.bm.realise(x).description


class TorqueChange:
    """The rms change of the rigid-body model's torque between two base-parameter vectors along
    a sample of the logged motion (TORQUE_WINDOWS windows spread over each file, filtered as
    for IDIM), over the logged torque's rms there: what the Jacobian-reuse rule reads."""

    def __init__(self, bm: BaseParameterModel, meas):
        desc = bm.prior
        windows = [w for m in meas for w in self.windows(m)]
        per = max(1, TORQUE_SAMPLES // len(windows))
        designs, taus = [], []
        for m in windows:
            pr = Prepared(m, DEFAULT_CUTOFF_HZ, torque_timing(m, "auto"), None)
            k = slice(None, None, max(1, len(pr.t_fit) // per))
            Y = regressor.regressor(bm.columns, pr.q[k], pr.qd[k], pr.qdd[k], desc.geometry, desc.gravity_vector())
            designs.append(bm.design_from_regressor(Y).reshape(-1, bm.count))
            taus.append(pr.tau[k].ravel())
        self.design = np.vstack(designs)
        self.rms = float(np.sqrt(np.mean(np.concatenate(taus) ** 2)))

    @staticmethod
    def windows(m) -> list:
        """TORQUE_WINDOWS windows of TORQUE_WINDOW_S spread evenly over the file (the whole
        file when it is no longer than them together)."""
        n = int(round(TORQUE_WINDOW_S * m.sample_rate_hz))
        if m.n <= TORQUE_WINDOWS * n:
            return [m]
        starts = np.linspace(0, m.n - n, TORQUE_WINDOWS).astype(int)
        return [m.sliced(slice(int(a), int(a) + n), m.path) for a in starts]

    @classmethod
    def of(cls, par, meas) -> TorqueChange | None:
        """The rule's torque for base parameters (None: named parameters, or a log too short or
        out of reach for the sample)."""
        bm = getattr(par, "bm", None)
        if bm is None:
            return None
        try:
            return cls(bm, meas)
        except (ValueError, KinematicsError):
            return None

    def __call__(self, beta_a, beta_b) -> float:
        d = self.design @ (np.asarray(beta_a, float) - np.asarray(beta_b, float))
        return float(np.sqrt(np.mean(d ** 2)) / max(self.rms, 1e-12))


def reusable(problem, x, held, sig) -> bool:
    """Whether the held Jacobian (x_J, J, weights) serves at x: taken with these weights, reuse
    on (jacobian_reuse > 0), and x within jacobian_reuse scales of x_J or, in base parameters,
    the model's torque within JAC_REUSE_TORQUE of x_J's."""
    if held is None or held[2] is not sig or problem.jacobian_reuse <= 0:
        return False
    if np.max(np.abs(x - held[0])) < problem.jacobian_reuse:
        return True
    tc = problem.torque_change
    return tc is not None and tc(x * problem.scale, held[0] * problem.scale) <= JAC_REUSE_TORQUE


class ReplayStop(Exception):
    """The starting point itself cannot be replayed: the fit ends at ``p``."""

    def __init__(self, p, message):
        super().__init__(message)
        self.p, self.message = p, message


@dataclass
class Counters:
    """What the fit cost and how it ended (the fit summary reports them)."""

    nfev: int = 0
    jacobians: int = 0
    jac_reused: int = 0
    failed_trials: list[dict] = field(default_factory=list)
    termination: str | None = None


class ReplayProblem:
    """Weighted residuals r(x, sig) and Jacobian J(x, sig) of closed-loop replays, in scaled
    parameters x = p / scale.

    ``engine`` replays the fit (with ``half``, its refined twin, for Richardson
    extrapolation); ``jac_engine`` gives the Jacobian (the same engine, or the exact one);
    ``par`` is the parameterisation (DirectParameters or BaseParameters); ``cols`` the output
    columns fitted (0-2 angles, 3-5 torques). The Jacobian is reused by ``reusable``."""

    def __init__(self, engine, jac_engine, half, measurements, par, cols, *, jacobian_reuse=JAC_REUSE,
                 reuse_replays=True, step_tol_sigma=0.0, max_nfev=40, progress=None):
        self.engine, self.jac_engine, self.half, self.par, self.cols = engine, jac_engine, half, par, list(cols)
        self.replays = [Replay(engine, m, half) for m in measurements]
        self.jac_replays = [Replay(jac_engine, m) for m in measurements] if jac_engine is not engine else self.replays
        self.p0 = par.x0.copy()
        self.scale = par.scale()
        self.fd_steps = FD_STEP * self.scale
        self.ls_scale = np.ones(len(self.scale))  # trust-region scale of x (see warm_start)
        self.jacobian_reuse, self.reuse_replays = jacobian_reuse, reuse_replays
        self.torque_change = TorqueChange.of(par, measurements) if jacobian_reuse > 0 else None
        self.step_tol_sigma, self.max_nfev, self.progress = step_tol_sigma, max_nfev, progress
        self.counters = Counters()
        # the path starts at the prior (and, warm-started, the IDIM estimate is its next point)
        self.history = [{"iteration": 0, "values": self.p0.tolist(), "cost": None, "point": "prior"}]
        self._cache: dict[tuple, list] = {}  # the last replay of the fitted engine, by parameter values
        self._last: tuple[np.ndarray, float] | None = None  # (x, cost) of the last replay
        self._held: tuple[np.ndarray, np.ndarray, object] | None = None  # (x, J, the weights it was taken with)
        self._asked_at: np.ndarray | None = None  # where least_squares last asked for the Jacobian
        self.prior_outputs: list | None = None  # the prior's replay, when prefetch had it

    @property
    def n_samples(self) -> int:
        return sum(rp.n for rp in self.replays)

    def warm_start(self, start_std) -> None:
        """Per parameter the start identified (finite std): the trust region in units of that
        std (its first radius then spans the distance to the optimum, instead of growing to
        it by doublings, one Jacobian each) and a difference step of FD_STEP_SIGMA of it; one
        the start did not identify keeps the prior's."""
        warm_start(self, start_std)

    # -- replays ----------------------------------------------------------------------------
    def outputs(self, p, engine=None, replays=None) -> list:
        """Simulated (n, 6) outputs per file at parameters p (the fitted engine's cached)."""
        engine = engine or self.engine
        key = (id(engine), np.asarray(p, float).tobytes())
        if key in self._cache:
            return self._cache[key]
        self.par.apply(engine, p)
        out = [r.outputs() for r in (replays or self.replays)]
        if engine is self.engine and self.reuse_replays:
            self._cache.clear()
            self._cache[key] = out
        return out

    def prefetch(self, x) -> None:
        """The start's replay (cached: its residual sets the first weights) and the prior's
        (``prior_outputs``: the "before" of the report) in one compiled call, where the engine
        simulates parameter sets; nothing where it does not or either fails (each is then
        replayed alone, where a failure is reported)."""
        p = x * self.scale
        if not (isinstance(self.engine, ParameterSetSimulator) and self.half is None and self.reuse_replays
                and not np.array_equal(p, self.p0)):
            return
        try:
            sets = [self.par.parameter_set(pk) for pk in (p, self.p0)]
            runs = [rp.batch_outputs(self.engine, sets) for rp in self.replays]
        except REPLAY_ERRORS:
            return
        self._cache[(id(self.engine), p.tobytes())] = [run[0] for run in runs]
        self.prior_outputs = [run[1] for run in runs]

    def weighted(self, out, sig) -> np.ndarray:
        """The residual vector of outputs ``out``: each channel over its noise."""
        return np.concatenate([((o - rp.y)[:, self.cols] / s).ravel() for o, rp, s in zip(out, self.replays, sig)])

    def noise_at(self, x) -> list:
        """Per file the rms residual of each fitted channel at x: the next weights."""
        out = self.outputs(x * self.scale)
        return [np.maximum(np.sqrt(np.mean(((o - r.y)[:, self.cols]) ** 2, axis=0)), 1e-12)
                for o, r in zip(out, self.replays)]

    # -- what least_squares calls -----------------------------------------------------------
    def residuals(self, x, sig) -> np.ndarray:
        p = x * self.scale
        try:
            out = self.outputs(p)
        except REPLAY_ERRORS as exc:
            interrupt.reraise_if_requested(exc)  # Exudyn turns a Ctrl-C in its callbacks into an error
            if self._last is None:  # the starting point itself cannot be replayed
                raise ReplayStop(p, f"replay failed at {dict(zip(self.par.names, p.round(6)))}: {exc}") from None
            # a trial point the engine cannot simulate: a cost far above the last one,
            # so the trust region rejects the step and shrinks
            self.counters.failed_trials.append({"values": p.tolist(), "error": str(exc)[:200]})
            n = self.n_samples * len(self.cols)
            return np.full(n, np.sqrt(2.0 * max(self._last[1], 1.0) * 1e3 / n))
        self.counters.nfev += 1
        if self.progress is not None:
            self.progress(min(0.99, self.counters.nfev / self.max_nfev))
        r = self.weighted(out, sig)
        self._last = (x.copy(), float(0.5 * r @ r))
        return r

    def jacobian(self, x, sig) -> np.ndarray:
        """least_squares' Jacobian: weighted_jacobian, each new one a point of the history."""
        J, fresh = self.weighted_jacobian(x, sig)
        if fresh:
            last = self._last
            cost = last[1] if last is not None and np.array_equal(last[0], x) else None
            self.history.append({"iteration": len(self.history), "values": (x * self.scale).tolist(), "cost": cost})
        return J

    def weighted_jacobian(self, x, sig) -> tuple[np.ndarray, bool]:
        """d r / d x at x with weights sig, and whether it was computed (else reused: the held
        one, taken with the same weights within jacobian_reuse of x)."""
        self._asked_at = x.copy()
        held = self._held
        if held is not None and reusable(self, x, held, sig):
            self.counters.jac_reused += 1
            return held[1], False
        p = x * self.scale
        steps = self.fd_steps
        points = [p] + [p + steps[k] * np.eye(len(p))[k] for k in range(len(p))]
        if isinstance(self.jac_engine, ParameterSetSimulator):  # all columns in one compiled call
            sets = [self.par.parameter_set(pk) for pk in points]
            runs = [rp.batch_outputs(self.jac_engine, sets) for rp in self.jac_replays]
            outs = [[run[k] for run in runs] for k in range(len(points))]
        else:
            outs = [self.outputs(pk, self.jac_engine, self.jac_replays) for pk in points]
        base = outs[0]
        J = np.array([np.concatenate([((a - b)[:, self.cols] / s).ravel() for a, b, s in zip(outs[k + 1], base, sig)])
                      / steps[k] * self.scale[k] for k in range(len(p))]).T
        self._held = (x.copy(), J, sig)
        self.counters.jacobians += 1
        return J, True

    def small_step(self, intermediate_result) -> None:
        """least_squares' per-iteration callback (the Jacobian at the new point is already
        computed): StopIteration once the Gauss-Newton step left is statistically nothing
        (below step_tol_sigma standard deviations in every parameter)."""
        stop_when_step_is_small(self._held, self._asked_at, intermediate_result, self.step_tol_sigma)


def warm_start(problem, start_std) -> None:
    """A replay problem's warm start (ReplayProblem.warm_start's rule, shared by the segmented
    problem): trust region and difference steps in units of the start's std where it has one."""
    known = np.isfinite(start_std) & (start_std > 0)
    if hasattr(problem.par, "warm_start"):
        problem.par.warm_start(start_std)
    problem.ls_scale[known] = start_std[known] / problem.scale[known]
    problem.fd_steps = np.where(known, FD_STEP_SIGMA * np.where(known, start_std, 0.0), problem.fd_steps)


def stop_when_step_is_small(held, asked_at, intermediate_result, tol_sigma: float) -> None:
    """StopIteration when the Gauss-Newton step left at least_squares' current point, by the
    Jacobian ``held`` = (x, J, weights) taken there, is below ``tol_sigma`` standard deviations
    in every parameter (0: never)."""
    if tol_sigma == 0 or held is None or asked_at is None or not np.array_equal(asked_at, intermediate_result.x):
        return
    u, sv, vt = np.linalg.svd(held[1], full_matrices=False)
    keep = sv > sv[0] * 1e-12
    step = -(vt[keep].T @ ((u[:, keep].T @ intermediate_result.fun) / sv[keep]))
    std = np.sqrt(np.sum((vt[keep] / sv[keep, None]) ** 2, axis=0))
    if np.all(np.abs(step) < tol_sigma * std):
        raise StopIteration
