"""The parts of an estimation's result, as typed records: the uncertainty analysis, the fit
summary (one per method), the base-parameter block and the notes.

Each part has ``to_json()``, which writes the keys (and their order) that
docs/formats/measurement.md names; code reads the attributes. A note carries a code
(:class:`NoteCode`) that code tests, and its sentence, which is for people.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np


class NoteCode(str, enum.Enum):
    """What a note says, for code (the note's text says it for people)."""

    AT_BOUND = "at_bound"  # a registry parameter (an effect, say zero friction) sits on its bound
    CONSISTENCY_EDGE = "consistency_edge"  # a body held at the edge of physical consistency
    MODEL_CONSTRAINED = "model_constrained"  # the consistent model is not the exact posterior mean
    MASS_AT_FLOOR = "mass_at_floor"  # a fitted mass stopped at its floor above zero
    PRIOR_STD_MISSING = "prior_std_missing"  # the held parameters' part of the std was not computed


class Note(str):
    """A one-line note: the sentence (it is a ``str``, written as such) and its ``code``."""

    code: NoteCode

    def __new__(cls, code: NoteCode, text: str) -> "Note":
        note = super().__new__(cls, text)
        note.code = NoteCode(code)
        return note

    @property
    def text(self) -> str:
        return str.__str__(self)

    def __reduce__(self):  # pickled with its code (str's own reduction would drop it)
        return (Note, (self.code, self.text))


def notes_with(notes, code: NoteCode) -> list[Note]:
    """The notes of one code (notes without a code -- plain strings -- have none)."""
    return [n for n in notes if getattr(n, "code", None) is code]


def _json_value(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


@dataclass
class Analysis:
    """uncertainty.analyse of a weighted least-squares problem: std (None where not
    identified), covariances, verdicts, identifiability, sensitivities; plus what a method
    adds (its noise estimate, the consistency step of a direct IDIM fit)."""

    names: list
    std: list
    cov: list
    cov_iid: list
    corr: list
    relative_std: list
    verdict: dict
    singular_values_normalised: list
    condition_number: float | None
    null_directions: list
    hac_lags: int
    covariance: str
    sensitivity_rms: dict
    sensitivity_meaning: str
    # what a method adds (written only when set)
    noise_per_motor_Nm: list | None = None
    consistency: str | None = None
    noise_per_channel: list | None = None

    OPTIONAL = ("noise_per_motor_Nm", "consistency", "noise_per_channel")

    @classmethod
    def empty(cls) -> "Analysis":
        """Nothing free: no parameter to analyse."""
        return cls([], [], [], [], [], [], {}, [], None, [], 0, "", {}, "")

    def to_json(self) -> dict:
        """The "identifiability" record (every field but ``std``, which the parameters carry)."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if f.name != "std" and not (f.name in self.OPTIONAL and getattr(self, f.name) is None)}


@dataclass
class IdimFitSummary:
    """How well an IDIM fit explains the data (low-passed, decimated torque residuals)."""

    metric: str
    initial: float
    final: float
    per_motor_final: list
    samples_used: int
    condition_number: float | None
    noise_floor: float | None = None  # set once the fit is complete

    def to_json(self) -> dict:
        out = {f.name: _json_value(getattr(self, f.name)) for f in fields(self)}
        if out["noise_floor"] is None:
            del out["noise_floor"]
        return out


@dataclass
class ReplayFitSummary:
    """How well an output-error fit explains the data (closed-loop replay residuals) and what
    the fit cost."""

    initial: float
    final: float
    angle_rms_initial_rad: float
    angle_rms_final_rad: float
    weighted_cost_final: float
    nfev: int
    jacobians: int
    jacobians_reused: int
    termination: str | None
    failed_trial_points: list = field(default_factory=list)
    metric: str = "rms torque residual, N m"

    def to_json(self) -> dict:
        names = ["metric"] + [f.name for f in fields(self) if f.name != "metric"]
        return {n: _json_value(getattr(self, n)) for n in names}


@dataclass
class BaseBlock:
    """The base-parameter block of an estimate (BaseParameterModel.finish): the base
    parameters, the derived values, the physically consistent model and the prior."""

    base_parameters: dict
    parameters: dict  # derived values (value, std and its parts, unit, verdict)
    model: Any  # RobotDescription: the consistent model reproducing the base parameters
    consistency: str  # how the model was made consistent (a sentence)
    consistency_exact: bool  # the model is exactly the posterior mean
    posterior: Any
    prior: dict  # source, uncertainty, description

    def consistency_note(self) -> Note | None:
        """The note a constrained model needs (None when it is exact)."""
        return None if self.consistency_exact else Note(NoteCode.MODEL_CONSTRAINED, self.consistency)
