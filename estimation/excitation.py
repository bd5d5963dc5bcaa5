"""Exciting trajectories: Fourier-series motor motions optimised for the condition number
of the identification matrix, inside the workspace and the torque limit.

The criterion is the condition number of the design d tau / d p scaled by the parameter
values (so a 1 % change of every parameter counts the same), over one period of the motion
on a coarse grid (the motion is periodic after its fade-in). Workspace (transmission and
platform measures with a margin above the engines' refusal limits) and peak torque enter
as penalties; scipy's Powell search runs from several seeded random starts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import optimize

from deltabench.engines.model import kinematics
from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.engines.model.engine import Regressor
from deltabench.engines.model.kinematics import KinematicsError
from deltabench.engines.model.scenario import FourierMotion
from deltabench.engines.registry import create, exact_engine

if TYPE_CHECKING:
    from .base_model import BaseParameterModel

# The random excitation of our virtual experiments and estimation studies: four harmonics of
# 0.8 Hz, 0.15 rad for the first (the paths stay inside the workspace with margin), falling
# as 1/k; the optimiser starts from the same family.
AMPLITUDE = kinematics.EXCITATION_AMPLITUDE_RAD
HARMONICS = 4


def random_motion(seed: int, **kw) -> FourierMotion:
    """A random excitation of that family (``kw``: FourierMotion's, e.g. ``fade``)."""
    kw.setdefault("amplitude", AMPLITUDE)
    kw.setdefault("harmonics", HARMONICS)
    return FourierMotion.random(seed, **kw)

TORQUE_LIMIT = 150.0  # N m, peak motor torque allowed for an excitation (drive rating)
WORKSPACE_MARGIN = kinematics.EXCITATION_MARGIN  # x the engines' minimum transmission / platform measures
GRID_HZ = 50.0


@dataclass(frozen=True)
class Limits:
    """What an excitation may ask of the robot, per motor (a user sets them to their robot's
    joint travel and drive ratings; the defaults hold the D3S-800 well inside its workspace)."""

    angle_rad: float = 0.6  # |q - home|
    velocity_rad_s: float = 3.0
    acceleration_rad_s2: float = 40.0
    torque_Nm: float = TORQUE_LIMIT

    def __post_init__(self) -> None:
        for name, v in self.to_dict().items():
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"limit {name} must be positive and finite, got {v!r}")

    def to_dict(self) -> dict:
        return {"angle_rad": self.angle_rad, "velocity_rad_s": self.velocity_rad_s,
                "acceleration_rad_s2": self.acceleration_rad_s2, "torque_Nm": self.torque_Nm}

    def excess(self, q, qd, qdd, tau, home) -> float:
        """The largest relative excess over a limit along a motion (0 when all are held)."""
        ratios = (np.abs(q - home).max() / self.angle_rad, np.abs(qd).max() / self.velocity_rad_s,
                  np.abs(qdd).max() / self.acceleration_rad_s2, np.abs(tau).max() / self.torque_Nm)
        return float(max(0.0, max(ratios) - 1.0))


@dataclass
class ExcitationResult:
    motion: FourierMotion
    condition_number: float
    initial_condition_number: float
    peak_torque: float
    seed: int
    evaluations: int

    def to_dict(self) -> dict:
        return {"motion": self.motion.describe(), "condition_number": self.condition_number,
                "initial_condition_number": self.initial_condition_number,
                "peak_torque_Nm": self.peak_torque, "torque_limit_Nm": TORQUE_LIMIT, "seed": self.seed,
                "evaluations": self.evaluations, "criterion": "cond(d tau/d p diag(p)) over one period"}


def design(fp: Regressor, view, desc: RobotDescription, motion, t) -> tuple[np.ndarray, np.ndarray]:
    """The scaled design over a period: d tau / d p diag(p) for named parameters, or for the
    base parameters (``view`` a BaseParameterModel) d tau / d beta diag(prior sigma of beta),
    so that a change of every parameter by its own typical size counts the same."""
    from .design import standard_parameter_jacobian

    q, qd, qdd = motion.evaluate(t)
    Y = fp.regressor(q, qd, qdd)
    tau = Y @ desc.standard_parameters()
    if isinstance(view, ParameterView):
        p = view.get(desc)
        A = (Y @ standard_parameter_jacobian(view, desc, p)) * p[None, None, :]
    else:
        A = (view.basis.design(Y)
             * np.sqrt(np.einsum("ki,ij,kj->k", view.basis.K, view.cov0, view.basis.K))[None, None, :])
    return A.reshape(-1, A.shape[-1]), tau


def condition(fp, view, desc, motion, t) -> tuple[float, float]:
    A, tau = design(fp, view, desc, motion, t)
    s = np.linalg.svd(A, compute_uv=False)
    return float(s[0] / max(s[-1], 1e-300)), float(np.abs(tau).max())


def optimise(params=None, description: RobotDescription | None = None, harmonics: int = HARMONICS,
             base_frequency: float = 0.8, amplitude: float = AMPLITUDE, seed: int = 0, starts: int = 4,
             maxiter: int = 400, progress=None, limits: Limits | None = None) -> ExcitationResult:
    """``params``: names, or None for the base parameters of the description (the default).
    ``limits``: the angle, velocity, acceleration and torque limits (penalties; default the
    torque limit alone, as before)."""
    desc = description or RobotDescription.default()
    home = kinematics.home_angles(desc.geometry)
    view: BaseParameterModel | ParameterView
    if params is None:
        from .base_model import BaseParameterModel

        view = BaseParameterModel(desc)
    else:
        view = ParameterView(params)
    fp = create(exact_engine(), desc)  # the exact engine has the regressor
    period = 1.0 / base_frequency
    t = 1.0 + np.arange(0.0, period, 1.0 / GRID_HZ)  # after the fade-in
    rng = np.random.default_rng(seed)
    n = 3 * harmonics
    scale = amplitude / np.arange(1, harmonics + 1)

    def motion_of(x):
        a = (x[:n].reshape(3, harmonics) * scale)
        b = (x[n:].reshape(3, harmonics) * scale)
        return FourierMotion(tuple(map(tuple, a)), tuple(map(tuple, b)), base_frequency, geometry=desc.geometry)

    evals = [0]

    def cost(x):
        evals[0] += 1
        m = motion_of(x)
        q, qd, qdd = m.evaluate(t)
        try:
            tr, pl = kinematics.singularity_measures(q, desc.geometry)
        except KinematicsError:
            return 1e6
        pen = 0.0
        pen += 1e3 * max(0.0, WORKSPACE_MARGIN * kinematics.MIN_TRANSMISSION - tr.min())
        pen += 1e3 * max(0.0, WORKSPACE_MARGIN * kinematics.MIN_PLATFORM_MEASURE - pl.min())
        if pen > 0:
            return 100.0 + pen
        try:
            c, peak = condition(fp, view, desc, m, t)
        except KinematicsError:
            return 1e6
        if limits is None:
            return np.log(c) + 10.0 * max(0.0, peak / TORQUE_LIMIT - 1.0)
        return np.log(c) + 10.0 * limits.excess(q, qd, qdd, np.array([peak]), home)

    best, best_x, first = np.inf, None, None
    for k in range(starts):
        x0 = rng.uniform(-1, 1, 2 * n)
        if first is None:
            first = motion_of(x0)
        sol = optimize.minimize(cost, x0, method="Powell", bounds=[(-1.5, 1.5)] * (2 * n),
                                options={"maxiter": maxiter, "xtol": 1e-3, "ftol": 1e-4})
        if sol.fun < best:
            best, best_x = sol.fun, sol.x
        if progress is not None:
            progress((k + 1) / starts)
    m = motion_of(best_x)
    c, peak = condition(fp, view, desc, m, t)
    c0, _ = condition(fp, view, desc, first, t)
    return ExcitationResult(m, c, c0, peak, seed, evals[0])
