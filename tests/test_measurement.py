"""The measured-data contract (docs/formats/measurement.md): round trip and refusals."""

import json

import numpy as np
import pytest

from deltabench.engines.model import scenario as S
from deltabench.estimation.measurement import MeasurementError, from_trajectory, load, load_many


@pytest.fixture(scope="module")
def pd_measurement(fastpath):
    return from_trajectory(fastpath.run(S.paper_pd_scenario(0.05)))


def test_round_trip_with_sidecar(pd_measurement, tmp_path):
    paths = pd_measurement.save(tmp_path / "run7.csv")
    m = load(paths["csv"])
    assert np.array_equal(m.q, pd_measurement.q) and np.array_equal(m.tau, pd_measurement.tau)
    assert m.qd is not None and m.xyz is not None and m.qref is None
    assert m.controller["type"] == "pd" and m.controller["kp"] == [4000.0] * 3
    assert m.sample_rate_hz == 1000
    assert load_many([paths["csv"], paths["json"]])[1].n == m.n


def write(tmp_path, text, sidecar=None, name="bad.csv"):
    p = tmp_path / name
    p.write_text(text)
    if sidecar is not None:
        p.with_suffix(".json").write_text(sidecar if isinstance(sidecar, str) else json.dumps(sidecar))
    return p


def good_rows(n=12, t0=0.0):
    return "".join(f"{t0 + 0.001 * k},0.1,0.2,0.3,-19,-19,-19,7\n" for k in range(n))


HEADER = "t,q1,q2,q3,tau1,tau2,tau3,other\n"


def test_comments_and_extra_columns_kept(tmp_path):
    m = load(write(tmp_path, "# logged by the drive\n" + HEADER + good_rows()))
    assert m.n == 12 and "other" in m.extra


@pytest.mark.parametrize("text, where, what", [
    ("t,q1,q2,q3,tau1,tau2\n" + good_rows(), r"line 1 \(header\)", r"missing required column\(s\) \['tau3'\]"),
    (HEADER + good_rows(5) + "0.005,0.1,nan,0.3,-19,-19,-19,7\n" + good_rows(6, 0.006), r"line 7, column 'q2'",
     "non-finite value 'nan'"),
    (HEADER + good_rows(5) + "0.005,0.1,abc,0.3,-19,-19,-19,7\n" + good_rows(6, 0.006), r"line 7, column 'q2'",
     "'abc' is not a number"),
    (HEADER + good_rows(6) + good_rows(6), r"line 8, column 't'", "time not strictly increasing"),
    (HEADER + good_rows(3), "after line 1", "3 samples; at least 10"),
    (HEADER + good_rows(5) + "0.005,0.1,0.2\n", "line 7", "3 values for 8 columns"),
    ("t,q1,q2,q3,tau1,tau2,tau3,qd1\n" + good_rows(12).replace(",7\n", ",0\n"), r"line 1 \(header\)",
     "must come together"),
])
def test_bad_files_refused_with_file_line_and_problem(tmp_path, text, where, what):
    p = write(tmp_path, text)
    with pytest.raises(MeasurementError, match=rf"{p}: {where}: .*{what}|{p}: {where}: {what}"):
        load(p)


def test_bad_sidecars_refused(tmp_path):
    p = write(tmp_path, HEADER + good_rows(), "{nope")
    with pytest.raises(MeasurementError, match=r"bad.json: line 1: not valid JSON"):
        load(p)
    p = write(tmp_path, HEADER + good_rows(), {"sample_rate_hz": 500})
    with pytest.raises(MeasurementError, match=r"field 'sample_rate_hz': 500 Hz does not match the time column"):
        load(p)
    p = write(tmp_path, HEADER + good_rows(), {"sample_rate_hz": 1000, "controller": {"type": "pd", "kp": [1, 2],
                                                                                     "kd": [1, 1, 1]}})
    with pytest.raises(MeasurementError, match=r"field 'controller.kp': must be a list of 3 numbers"):
        load(p)
    p = write(tmp_path, HEADER + good_rows(), {"sample_rate_hz": 1000, "controller": {
        "type": "pd", "kp": [1, 1, 1], "kd": [1, 1, 1], "velocity_filter": {"type": "kalman", "cutoff_hz": 5}}})
    with pytest.raises(MeasurementError, match=r"unknown filter 'kalman'"):
        load(p)
    with pytest.raises(MeasurementError, match=r"cannot read"):
        load(tmp_path / "absent.csv")
