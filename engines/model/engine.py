"""The small protocol every engine implements, so callers never branch on engine names, and
the optional abilities an engine may declare (checked with ``isinstance``)."""

from __future__ import annotations

from typing import Callable, NamedTuple, Protocol, runtime_checkable

import numpy as np

from .description import DynamicParameters, RobotDescription
from .scenario import Scenario
from .trajectory import Trajectory


class EngineError(RuntimeError):
    """An engine that cannot continue: names the engine, the time and the residual."""

    def __init__(self, engine: str, t: float, what: str, residual: float | None = None,
                 partial: Trajectory | None = None):
        self.engine, self.t, self.what, self.residual, self.partial = engine, t, what, residual, partial
        res = "" if residual is None else f" (residual {residual:.3g})"
        super().__init__(f"engine {engine} failed at t = {t:.6g} s: {what}{res}")

    def __reduce__(self):
        # raised in a worker process (a long log's segment): it crosses back by pickle, without
        # the partial trajectory
        return (EngineError, (self.engine, self.t, self.what, self.residual))


def check_drift(engine: str, traj: Trajectory, geometry, limit: float) -> None:
    """Raise EngineError at the first sample whose joint closure gap (checks.closure_residual,
    from the body poses alone) exceeds ``limit``; the trajectory up to there is kept. The
    largest gap goes into the trajectory's diagnostics."""
    from .checks import closure_residual

    gap = closure_residual(traj, geometry)
    if gap is None:
        return
    traj.diagnostics["closure_residual_max_m"] = float(gap.max())  # reports read it from here
    if not (gap > limit).any():
        return
    n = int(np.argmax(gap > limit))
    raise EngineError(engine, float(traj.t[n]), f"constraint drift past the bound {limit:g} m", float(gap[n]),
                      partial=traj.slice(slice(0, n)))


class AccuracySweep(NamedTuple):
    """How an engine's accuracy setting is swept in the convergence study
    (benchmarks/convergence.py): the setting's label, its values, the constructor keywords of
    a value, the study's cases where it shows (None: all), and whether an order of the error
    in the setting is fitted (not for an iteration count)."""
    setting: str
    values: tuple
    keywords: Callable[[float], dict]
    cases: tuple | None = None
    fit_order: bool = True


# What an engine says of itself, as class attributes (registry.trait reads them, with these
# defaults), so that no caller compares engine names:
TRAITS = {
    "exact": False,  # closed-form kinematics, dynamics to round-off: the yardstick of the others
    "virtual_data_rank": 0,  # preference as the source of virtual data (the highest available)
    "estimation_settings": {},  # method -> constructor settings of the engine's estimation runs
    "accuracy_sweeps": {},  # label -> AccuracySweep
    "speed_ratio_target": None,  # the exact engine is to be at least this much faster (issue 14)
    "paper_path_target_s": None,  # wall-time target of the 3 s paper path (issue 4)
    "sampled_drive_order": None,  # order of the error in the step under a held torque (1: Richardson)
    # a torque-driven run may start from any angles and velocities (a long log's replay in
    # segments, estimation/replay_segments.py), not only from home at rest
    "driven_from_any_state": False,
    # the machine's speed yardstick (issue 14): this engine's 3 s paper path (kinematic) took
    # this many seconds on the machine the budgets are stated for; elsewhere they scale with it
    "yardstick_paper_s": None,
    "s_per_simulated_s_budget": None,  # wall s per simulated s at the budgets' machine (issue 14)
    # numba kernels that compile on first use: engines.compile.precompile compiles them ahead,
    # in a process per engine
    "compiles": False,
    # where its kernels' cache lives, (folder, group) of model.compiled_cache: a precompile is
    # only worth its processes while the group is not warm
    "kernel_cache": None,
    # Table 3 on every engine (estimation/table3.py): per plan ("full", "quick"), the runs of
    # (method, seconds of the virtual file it fits), sized to the engine's speed
    "table3_runs": {},
    # the model file format the engine is built from and writes (deltabench export): its text is
    # the engine's ``model_text``, ``model_file=PATH`` builds the engine from such a file, and
    # ``model_settings()`` names the settings the file holds
    "model_format": None,
    # quantity -> the largest error the engine is held to on 0.5 s of the paper path (its tests;
    # an exported model file is checked against it)
    "known_error": None,
}


@runtime_checkable
class Engine(Protocol):
    """Built once from a description (the expensive part); parameters change in place with
    :meth:`set_description` (same geometry); :meth:`run` returns a Trajectory."""

    name: str
    description: RobotDescription

    def set_description(self, description: RobotDescription) -> None: ...

    def run(self, scenario: Scenario, progress=None) -> Trajectory:
        """``progress``, if given, is called with the fraction done (0..1) as the run goes."""
        ...


@runtime_checkable
class InverseDynamics(Protocol):
    def inverse_dynamics(self, q, qd, qdd, t=None) -> np.ndarray:
        """Drive torques (T, 3) along a motion, joint effects included."""
        ...


@runtime_checkable
class Regressor(Protocol):
    def regressor(self, q, qd, qdd, t=None, reactions: bool = False) -> np.ndarray:
        """Y (T, 3, 40): rigid-body torques = Y @ standard parameters."""
        ...


@runtime_checkable
class DriveSimulator(Protocol):
    def simulate_drive(self, scenario: Scenario) -> tuple:
        """(t, q, qd, tau) of a sampled-drive run at the samples, without body poses."""
        ...


@runtime_checkable
class ParameterSetSimulator(Protocol):
    def set_parameters(self, parameters: DynamicParameters) -> None:
        """Dynamic parameters without a physical description (see DynamicParameters)."""
        ...

    def simulate_drive_batch(self, scenario: Scenario, parameter_sets) -> tuple:
        """(t, q (K, N, 3), tau (K, N, 3)) for K DynamicParameters at once."""
        ...


@runtime_checkable
class Warmable(Protocol):
    def warm_up(self, uses=None) -> None:
        """Call, once on tiny inputs, every compiled path that runs and the estimators use, so
        that the first run of a process compiles (or loads) them where it is timed apart;
        ``uses`` (names of the engine's WARM_USES, None: all) restricts it to those paths."""
        ...


@runtime_checkable
class Refinable(Protocol):
    """An engine whose error under a sampled drive is of order ``sampled_drive_order`` in its
    step, and which can build a copy at a finer step (Richardson extrapolation)."""

    sampled_drive_order: int
    step: float

    def refined(self, factor: int = 2) -> "Engine": ...


def require_same_geometry(engine: str, old: RobotDescription, new: RobotDescription) -> None:
    if old.geometry != new.geometry:
        raise ValueError(f"engine {engine}: set_description changes parameters, not geometry; "
                         "build a new engine for a new geometry")
