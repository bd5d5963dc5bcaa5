"""The estimators as problem objects (issue 23): one Protocol, settings from their own
fields, notes with codes, result parts as typed records."""

import dataclasses
import json
import pickle

import numpy as np

from deltabench.engines.model.description import RobotDescription
from deltabench.estimation.diagnosis import Diagnosis
from deltabench.estimation.diagnosis_result import DiagnosisResult
from deltabench.estimation.estimator import Estimator, settings_of
from deltabench.estimation.idim import IDIM
from deltabench.estimation.output_error import OutputError
from deltabench.estimation.results import Analysis, IdimFitSummary, Note, NoteCode, ReplayFitSummary, notes_with
from deltabench.estimation.uncertainty import analyse


def test_every_estimator_satisfies_the_protocol():
    for est in (IDIM(), OutputError(), Diagnosis()):
        assert isinstance(est, Estimator), type(est).__name__
    assert not isinstance(object(), Estimator)


def test_settings_record_every_field_of_the_estimator():
    for est in (IDIM(["m_arm"], cutoff_hz=15.0), OutputError(start="prior"), Diagnosis(max_effects=2)):
        rec = settings_of(est)
        assert list(rec) == [f.name for f in dataclasses.fields(est)]
        json.dumps(rec)  # JSON-ready
    rec = settings_of(IDIM(["m_arm"], cutoff_hz=15.0))
    assert rec["cutoff_hz"] == 15.0 and rec["params"] == ["m_arm"]
    assert rec["description"] == RobotDescription.default().name
    assert rec["prior"]["mass_relative"] == 0.3


def test_a_note_is_its_sentence_and_carries_a_code():
    n = Note(NoteCode.MASS_AT_FLOOR, "m_rod = 0.001 stopped at its floor")
    assert n == "m_rod = 0.001 stopped at its floor" and "floor" in n and json.dumps([n]) == json.dumps([n.text])
    back = pickle.loads(pickle.dumps(n))
    assert back.code is NoteCode.MASS_AT_FLOOR and back == n
    assert notes_with([n, "a plain note", Note(NoteCode.AT_BOUND, "b1 on its bound")], NoteCode.MASS_AT_FLOOR) == [n]


def test_result_parts_write_the_keys_of_the_contract_in_order():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(40, 2))
    ana = analyse(J, rng.normal(size=40), ["a", "b"], [1.0, 2.0], 40)
    assert isinstance(ana, Analysis)
    rec = ana.to_json()
    assert "std" not in rec and "noise_per_channel" not in rec and list(rec)[:2] == ["names", "cov"]
    ana.noise_per_channel = [[1.0]]
    assert list(ana.to_json())[-1] == "noise_per_channel"
    fit = IdimFitSummary("m", 1.0, 0.5, [0.5] * 3, 10, 2.0)
    assert "noise_floor" not in fit.to_json()
    fit.noise_floor = 0.1
    assert list(fit.to_json()) == ["metric", "initial", "final", "per_motor_final", "samples_used", "condition_number",
                                   "noise_floor"]
    rf = ReplayFitSummary(1.0, 0.5, 1e-3, 1e-5, 3.0, 4, 1, 0, "done")
    assert list(rf.to_json())[:3] == ["metric", "initial", "final"]
    res = DiagnosisResult([], {}, [], [], {}, "explained", "", [], {}, {}, {}, [], {})
    keys = list(res.to_json())
    assert keys[:3] == ["format", "data", "engine"] and "verification" not in keys and "warnings" not in keys
