"""The result of an estimation, and the model it defines.

``Estimate.to_json()`` holds the keys of docs/formats/measurement.md ("What an estimation
writes", "Identifiability contract") plus the evidence a user needs to trust it:
uncertainty with the covariance method, identifiability verdicts, iteration history, the
assumptions the numbers rest on.

Two modes. *Base parameters* (the default): the fit's own parameters are the base
parameters (``names`` are their words, ``values`` their estimates); ``parameters`` in the
JSON are derived values (default the four masses) whose std includes what the prior can
move them by, and the model is a physically consistent full model reproducing them.
*Direct* (named parameters, the others held at the description): ``parameters`` are the
fitted values, with a std that adds to the data's the spread the held parameters' prior
uncertainty would cause (a consider covariance).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from deltabench.engines.model import parameters as registry
from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.formats import format_id

from .results import Analysis, BaseBlock

FORMAT = format_id("estimate")


FAIL_FACTOR = 10.0  # a final residual this many times the noise the data imply is not an answer


def residual_failure(fit, floors: dict) -> str | None:
    """Why a fit is no answer, or None: its final residuals against the noise floors the data's
    own high-frequency content implies (``floors``: fit summary field -> (what it is, floor))."""
    for key, (label, floor) in floors.items():
        v = getattr(fit, key, None)
        if v is not None and floor > 0 and v > FAIL_FACTOR * floor:
            return (f"the final {label} {v:.3g} is {v / floor:.0f} x the noise floor {floor:.3g} the data "
                    f"imply (more than {FAIL_FACTOR:g} x): the model does not explain the data -- wrong units, a "
                    "missing effect (deltabench diagnose) or another robot")
    return None


class EstimationError(RuntimeError):
    """Estimation that could not finish; ``partial`` holds what it reached (an Estimate)."""

    def __init__(self, message: str, partial=None):
        super().__init__(message)
        self.partial = partial


def assumptions_for(names, description: RobotDescription) -> list[str]:
    """What every estimated number rests on (the physics the data cannot see)."""
    out = []
    params = [registry.parameter(n) for n in names]
    for kind in registry.kinds_of(names):
        fams = {p.family for p in params if p.kind == kind}
        if "m" not in fams:
            continue
        if fams & {"mc", "Io"}:
            held = [w for f, w in (("mc", "first moment"), ("Io", "inertia about the origin")) if f not in fams]
        else:
            held = [w for f, w in (("c", "centre of mass"), ("I", "inertia about the centre of mass")) if f not in fams]
        if held:
            out.append(f"m_{kind} is estimated with the {' and '.join(held)} of the {kind} fixed at "
                       f"the values of the description {description.name!r}.")
    if "m_arm" in names:
        out.append("The arm turns about the fixed motor axis, so the torques see only its first "
                   "moment m_arm c_arm and its inertia about the axis: m_arm rests on the assumed "
                   "centre of mass (a 1 % error in c_arm is a 1 % error in m_arm).")
    fixed = [e.id for e in description.effects]
    out.append("Effects in the model: " + (", ".join(fixed) if fixed else "none (rigid bodies, "
               "ideal joints, no friction)") + ".")
    return out


def base_assumptions(base: BaseBlock, description: RobotDescription) -> list[str]:
    pr = base.prior["uncertainty"]
    fixed = [e.id for e in description.effects]
    return [f"Base parameters: {base.base_parameters['count']} combinations of the standard parameters "
            "are in the data (engines/model/base_parameters.py); they are estimated, nothing else.",
            f"Derived values rest on the prior {base.prior['source']} with one-sigma uncertainty: mass "
            f"{100 * pr['mass_relative']:.0f} %, centre of mass {100 * pr['com_fraction_of_body_length']:.0f} % of "
            f"the body's length, inertia {100 * pr['inertia_relative']:.0f} %; each std includes the prior's part.",
            f"Model: {base.consistency}.",
            "Effects in the model: " + (", ".join(fixed) if fixed else "none (rigid bodies, ideal joints, "
                                        "no friction)") + "."]


@dataclass
class Estimate:
    method: str
    engine: str
    names: list
    initial: np.ndarray
    values: np.ndarray
    analysis: Analysis | None  # None when the fit stopped before its final residuals
    description: RobotDescription
    data: list
    fit: Any  # IdimFitSummary (IDIM) or ReplayFitSummary (output error); None: as analysis
    history: list = field(default_factory=list)  # [{"iteration", "values", "cost"}]
    converged: bool = True
    message: str = ""
    wall_time_s: float = 0.0
    assumptions: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    series: dict = field(default_factory=dict)  # residual/fit time series for the report
    workspace: Any = field(default=None, repr=False)  # arrays for callers, not saved (output error's)
    base: BaseBlock | None = None  # base-parameter mode: BaseParameterModel.finish()
    prior_std: list | None = None  # direct mode: the held parameters' part of each std
    notes: list = field(default_factory=list)  # Notes (their codes for code): bounds hit, constraints
    failure: str | None = None  # why the result is not an answer (residual far above the noise, ...)
    base_mode: bool = False  # fitted the base parameters (``base`` is None when the fit stopped early)
    warnings: list = field(default_factory=list)  # plausibility checks a forced run failed

    @property
    def status(self) -> str:
        return "failed" if (self.failure or not self.converged) else "ok"

    @property
    def mode(self) -> str:
        return "base_parameters" if (self.base is not None or self.base_mode) else "direct"

    @property
    def std(self):
        """One sigma of each fitted value from the data (the HAC analysis)."""
        return [None] * len(self.names) if self.analysis is None else self.analysis.std

    @property
    def std_total(self):
        """Direct mode: the data's std with the held parameters' prior part added."""
        if self.prior_std is None:
            return self.std
        return [None if s is None else float(np.hypot(s, p)) for s, p in zip(self.std, self.prior_std)]

    def model(self) -> RobotDescription:
        if self.base is not None:
            return self.base.model
        if self.base_mode:  # stopped before a model was formed: the prior is all there is
            return self.description
        return ParameterView(self.names).set(self.description, self.values)

    def parameter_table(self) -> dict:
        if self.base is not None:
            return {n: dict(v) for n, v in self.base.parameters.items()}
        if self.base_mode:
            return {}
        out = {}
        tot = self.std_total
        for k, n in enumerate(self.names):
            ps = None if self.prior_std is None else self.prior_std[k]
            v = None if self.analysis is None else self.analysis.verdict.get(n)
            if ps is not None and self.std[k] is not None and ps > self.std[k]:
                v = (f"rests on the prior: the held parameters' uncertainty moves it by +-{ps:.3g}, more "
                     f"than the data's +-{self.std[k]:.3g}")
            out[n] = {"value": float(self.values[k]), "std": tot[k], "std_data": self.std[k], "std_prior": ps,
                      "initial": float(self.initial[k]), "unit": registry.unit(n), "verdict": v}
        return out

    def to_json(self) -> dict:
        rec = {
            "format": FORMAT, "mode": self.mode,
            "data": list(self.data), "engine": self.engine, "method": self.method,
            "parameters": self.parameter_table(), "fit": {} if self.fit is None else self.fit.to_json(),
            "wall_time_s": self.wall_time_s, "status": self.status, "converged": self.converged,
            "message": self.message, "failure": self.failure, "notes": list(self.notes),
            "warnings": list(self.warnings),
            "identifiability": {} if self.analysis is None else self.analysis.to_json(),
            "history": self.history, "assumptions": self.assumptions, "settings": self.settings,
            "model": self.model().to_dict(), "series": self.series,
        }
        if self.base is not None:
            rec["base_parameters"] = self.base.base_parameters
            rec["prior"] = self.base.prior
            rec["consistency"] = self.base.consistency
        elif self.base_mode:
            rec["base_parameters"] = {"count": len(self.names), "items": [
                {"name": n, "value": float(v), "std": None, "unit": "", "combination": {}, "initial": float(i)}
                for n, v, i in zip(self.names, self.values, self.initial)]}
            rec["prior"] = {"source": self.description.source, "description": self.description.to_dict()}
        return rec


def base_covariance_from_json(record: dict) -> tuple | None:
    """(names, covariance) of an estimate's base parameters, when it fitted them and every
    entry is a number (a diagnosis against it as a baseline adds it to each effect's std)."""
    ident = record.get("identifiability") or {}
    names, cov = ident.get("names"), ident.get("cov")
    if record.get("mode") != "base_parameters" or not names or not cov:
        return None
    arr = np.array(cov, dtype=float) if all(v is not None for row in cov for v in row) else None
    if arr is None or arr.shape != (len(names), len(names)) or not np.all(np.isfinite(arr)):
        return None
    return list(names), arr


def model_from_json(record: dict, where: str = "estimate") -> RobotDescription:
    """The estimated model of an estimate JSON (its stored, physically consistent model)."""
    model = record.get("model")
    if not isinstance(model, dict):
        raise ValueError(f"{where}: field 'model' missing: not an estimate written by deltabench estimate")
    return RobotDescription.from_dict(model, f"{where}: field 'model'")


def initial_from_json(record: dict, model: RobotDescription, where: str = "estimate") -> RobotDescription:
    """The model the estimation started from: the stored prior values of the parameters."""
    params = record.get("parameters") or {}
    if record.get("mode") == "base_parameters":
        prior = (record.get("prior") or {}).get("description")
        if not isinstance(prior, dict):
            raise ValueError(f"{where}: field 'prior.description' missing")
        return RobotDescription.from_dict(prior, f"{where}: field 'prior.description'")
    names = list(params)
    try:
        return ParameterView(names).set(model, np.array([params[n]["initial"] for n in names], float))
    except (KeyError, ValueError, TypeError) as exc:
        raise ValueError(f"{where}: field 'parameters': {exc}") from None
