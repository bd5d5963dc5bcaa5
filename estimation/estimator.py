"""The one protocol every estimator satisfies: ``fit(measurements) -> result``.

IDIM (estimation/idim.py) and output error (estimation/output_error.py) return an
:class:`~deltabench.estimation.estimate.Estimate`, the diagnosis
(estimation/diagnosis.py) a :class:`~deltabench.estimation.diagnosis_result.DiagnosisResult`;
each result has ``to_json()``. Parameters are set in the estimator's constructor (its
dataclass fields), as scikit-learn does; :func:`settings_of` records all of them.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Estimator(Protocol):
    """Fits one or more measurements (a Measurement or a list of them)."""

    def fit(self, measurements, progress=None) -> Any: ...


def _json_ready(value):
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, (np.generic, np.ndarray)):  # a NumPy number or array: its value
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    to_dict = getattr(value, "to_dict", None)
    if callable(to_dict) and not hasattr(value, "bodies"):
        return to_dict()
    # a robot description (recorded in full elsewhere in the result) or a built engine: its name
    return getattr(value, "name", None) or type(value).__name__


def settings_of(estimator) -> dict:
    """Every constructor field of a dataclass estimator, JSON-ready (a description or an
    engine by its name, a prior by its record): what the result's ``settings`` record as
    ``estimator``, so a field added to the estimator is recorded without a hand-kept list."""
    return {f.name: _json_ready(getattr(estimator, f.name)) for f in dataclasses.fields(estimator) if f.init}
