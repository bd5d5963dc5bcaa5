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


def test_epoch_stamps_fit_exactly_as_the_same_log_from_zero(tmp_path, capsys):
    """A logger's Unix-epoch stamps (t + 1.7e9 s, the text of each stamp shifted exactly): the
    estimate and the diagnosis equal those of the file stamped from 0. Parsed as float64 the
    epoch stamps carry a 2.4e-7 s jitter; through the spline's second derivative it moved
    IDIM's arm mass by 0.6 % and left diagnose a gap of 4x the noise."""
    from decimal import Decimal

    from deltabench.app.main import main

    assert main(["experiment", "--duration", "3", "--seed", "11", "--name", "zero", "--out", str(tmp_path)]) == 0
    lines = (tmp_path / "zero.csv").read_text().splitlines()
    shifted = [lines[0]] + [str(Decimal("1700000000") + Decimal(l.split(",", 1)[0])) + "," + l.split(",", 1)[1]
                            for l in lines[1:]]
    (tmp_path / "epoch.csv").write_text("\n".join(shifted) + "\n")
    (tmp_path / "epoch.json").write_text((tmp_path / "zero.json").read_text())
    zero, epoch = load(tmp_path / "zero.csv"), load(tmp_path / "epoch.csv")
    assert np.array_equal(zero.t, epoch.t) and Decimal(epoch.t0) == 1700000000
    assert any("relative to the first stamp" in n for n in epoch.notes)
    # what float64 alone would have made of them: steps off by up to 2.4e-7 s
    assert np.ptp(np.diff(np.array([float(l.split(",")[0]) for l in shifted[1:]]))) > 1e-7

    results = {}
    for stem in ("zero", "epoch"):
        assert main(["estimate", str(tmp_path / f"{stem}.csv"), "--out", str(tmp_path / f"est_{stem}")]) == 0
        assert main(["diagnose", str(tmp_path / f"{stem}.csv"), "--out", str(tmp_path / f"diag_{stem}")]) == 0
        est = json.loads((tmp_path / f"est_{stem}" / "estimate.json").read_text())
        diag = json.loads((tmp_path / f"diag_{stem}" / "diagnosis.json").read_text())
        results[stem] = ({n: p["value"] for n, p in est["parameters"].items()}, diag["status"],
                         [e["id"] for e in diag["effects"]])
    assert results["epoch"] == results["zero"]
    assert results["zero"][1] == "explained"
