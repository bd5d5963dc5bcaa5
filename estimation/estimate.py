"""The result of an estimation, and the model it defines.

``Estimate.to_json()`` holds the keys of spec/measurement-format.md ("What an estimation
writes") plus the evidence a user needs to trust it: uncertainty with the covariance
method, identifiability verdicts, iteration history, the assumptions the numbers rest on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.engines.model.effects import EFFECTS

UNITS = {"m": "kg", "c": "m", "I": "kg m^2"}


class EstimationError(RuntimeError):
    """Estimation that could not finish; ``partial`` holds what it reached (an Estimate)."""

    def __init__(self, message: str, partial=None):
        super().__init__(message)
        self.partial = partial


def unit_of(name: str) -> str:
    head = name.split("_")[0]
    if head in UNITS and len(name.split("_")) >= 2:
        return UNITS[head]
    for _, (_, units, _) in EFFECTS.items():
        if name in units:
            return units[name]
    return ""


def assumptions_for(names, description: RobotDescription) -> list[str]:
    """What every estimated number rests on (the physics the data cannot see)."""
    out = []
    kinds_m = [n.split("_")[1] for n in names if n.startswith("m_")]
    for kind in kinds_m:
        has_c = any(n.startswith(f"c_{kind}_") for n in names)
        has_I = any(n.startswith(f"I_{kind}_") for n in names)
        what = []
        if not has_c:
            what.append("centre of mass")
        if not has_I:
            what.append("inertia about the centre of mass")
        if what:
            out.append(f"m_{kind} is estimated with the {' and '.join(what)} of the {kind} fixed at "
                       f"the values of the description {description.name!r}.")
    if "m_arm" in names:
        out.append("The arm turns about the fixed motor axis, so the torques see only its first "
                   "moment m_arm c_arm and its inertia about the axis: m_arm rests on the assumed "
                   "centre of mass (a 1 % error in c_arm is a 1 % error in m_arm).")
    fixed = [e.id for e in description.effects]
    out.append("Effects in the model: " + (", ".join(fixed) if fixed else "none (rigid bodies, "
               "ideal joints, no friction)") + ".")
    return out


@dataclass
class Estimate:
    method: str
    engine: str
    names: list
    initial: np.ndarray
    values: np.ndarray
    analysis: dict
    description: RobotDescription
    data: list
    fit: dict
    history: list = field(default_factory=list)  # [{"iteration", "values", "cost"}]
    converged: bool = True
    message: str = ""
    wall_time_s: float = 0.0
    assumptions: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    series: dict = field(default_factory=dict)  # residual/fit time series for the report
    workspace: dict = field(default_factory=dict, repr=False)  # arrays for callers, not saved

    @property
    def std(self):
        return self.analysis.get("std", [None] * len(self.names))

    def model(self) -> RobotDescription:
        return ParameterView(self.names).set(self.description, self.values)

    def parameter_table(self) -> dict:
        out = {}
        for k, n in enumerate(self.names):
            out[n] = {"value": float(self.values[k]), "std": self.std[k], "initial": float(self.initial[k]),
                      "unit": unit_of(n), "verdict": self.analysis.get("verdict", {}).get(n)}
        return out

    def to_json(self) -> dict:
        return {
            "format": "deltabench.estimate/1",
            "data": list(self.data), "engine": self.engine, "method": self.method,
            "parameters": self.parameter_table(), "fit": self.fit,
            "wall_time_s": self.wall_time_s, "converged": self.converged, "message": self.message,
            "identifiability": {k: v for k, v in self.analysis.items() if k not in ("std",)},
            "history": self.history, "assumptions": self.assumptions, "settings": self.settings,
            "model": self.model().to_dict(), "series": self.series,
        }


def model_from_json(record: dict, base: RobotDescription | None = None) -> RobotDescription:
    """The estimated model of an estimate JSON: its stored description, or ``base`` with
    the estimated parameter values."""
    if base is None:
        model = record.get("model")
        if not model:
            raise ValueError("estimate JSON has no 'model'; give the base description")
        base = RobotDescription.from_dict(model)
    names = list(record["parameters"])
    vals = [record["parameters"][n]["value"] for n in names]
    try:
        return ParameterView(names).set(base, np.asarray(vals, float))
    except KeyError:
        return base
