"""The small protocol every engine implements, so callers never branch on engine names."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .description import RobotDescription
from .scenario import Scenario
from .trajectory import Trajectory


class EngineError(RuntimeError):
    """An engine that cannot continue: names the engine, the time and the residual."""

    def __init__(self, engine: str, t: float, what: str, residual: float | None = None,
                 partial: Trajectory | None = None):
        self.engine, self.t, self.what, self.residual, self.partial = engine, t, what, residual, partial
        res = "" if residual is None else f" (residual {residual:.3g})"
        super().__init__(f"engine {engine} failed at t = {t:.6g} s: {what}{res}")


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


def require_same_geometry(engine: str, old: RobotDescription, new: RobotDescription) -> None:
    if old.geometry != new.geometry:
        raise ValueError(f"engine {engine}: set_description changes parameters, not geometry; "
                         "build a new engine for a new geometry")
