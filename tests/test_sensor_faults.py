"""Sensor faults, channel by channel: each named, by a refusal or (a noisy torque, which the
fits weight away) a warning with its figure in the outputs; an encoder that wraps unwrapped
with a note; a clean log says nothing. The faults are made on one clean 4 s virtual log."""

import copy
import json
import re

import numpy as np
import pytest
from test_estimation import PAPER, data

from deltabench.estimation import plausibility, sensor_faults
from deltabench.estimation.idim import IDIM
from deltabench.estimation.measurement import load


@pytest.fixture(scope="module")
def clean():
    return data(4.0, seed=21)


def faults(meas):
    return {c.name: c for c in plausibility.check(meas, PAPER) if not c.ok or c.cause}


def test_a_clean_log_has_no_fault(clean):
    assert faults(clean) == {}
    assert sensor_faults.noisy(clean) == sensor_faults.stuck(clean) == sensor_faults.saturated(clean) == []
    lags = sensor_faults.pd_lags(clean)
    assert lags is not None and len(set(lags.tolist())) == 1  # the three joints on one clock
    nolaw = copy.deepcopy(clean)
    nolaw.meta = {k: v for k, v in nolaw.meta.items() if k != "controller"}
    assert sensor_faults.pd_lags(nolaw) is None and sensor_faults.shifted(nolaw) == []  # the model's turn
    assert faults(without_the_drive(clean)) == {}


def without_the_drive(meas):
    """The log as a drive without its reference and gains writes it."""
    m = copy.deepcopy(meas)
    m.meta = {k: v for k, v in m.meta.items() if k != "controller"}
    return m


def late(x, n):
    """x logged n samples late (its first value held before)."""
    return np.concatenate([np.full(n, x[0]), x[:-n]])


def _broken(clean, edit):
    m = copy.deepcopy(clean)
    edit(m)
    return m


@pytest.mark.parametrize("name, edit, refused", [
    ("sensor:tau2", lambda m: m.tau.__setitem__((slice(None), 1), m.tau[:, 1] + np.random.default_rng(2).normal(
        0.0, 15.0, m.n)), False),  # a broken shield: 15 N m of noise
    ("sensor:q2", lambda m: m.q.__setitem__((slice(None), 1), m.q[:, 1] + np.random.default_rng(3).normal(
        0.0, 1e-3, m.n)), True),
    ("sensor:tau1", lambda m: m.tau.__setitem__((slice(1000, 1200), 0), m.tau[1000, 0]), True),  # frozen 0.2 s
    ("sensor:q3", lambda m: m.q.__setitem__((slice(2500, None), 2), m.q[2500, 2]), True),  # stopped logging
    ("sensor:tau3", lambda m: m.tau.__setitem__((slice(None), 2), np.minimum(m.tau[:, 2], np.percentile(
        m.tau[:, 2], 97))), True),  # clipped at a drive limit
    ("sensor:tau2", lambda m: m.tau.__setitem__((slice(None), 1), late(m.tau[:, 1], 2)), True),  # 2 ms late
    ("sensor:tau3", lambda m: m.q.__setitem__((slice(None), 2), late(m.q[:, 2], 3)), True),  # its angle late
])
def test_each_fault_is_named_on_its_channel(clean, name, edit, refused):
    found = faults(_broken(clean, edit))
    assert set(found) == {name}, {k: c.line() for k, c in found.items()}
    assert found[name].ok is (not refused) and found[name].cause


@pytest.mark.parametrize("name, edit, lag", [
    ("sensor:tau2", lambda m: m.tau.__setitem__((slice(None), 1), late(m.tau[:, 1], 2)), 2.0),
    ("sensor:tau1", lambda m: m.tau.__setitem__((slice(None), 0), late(m.tau[:, 0], 1)), 1.0),
    ("sensor:q3", lambda m: m.q.__setitem__((slice(None), 2), late(m.q[:, 2], 3)), 3.0),
])
def test_a_shifted_channel_is_named_without_the_drives_law(clean, name, edit, lag):
    """No reference, no gains: the lag per channel against the rigid-body model names the
    channel (an angle's lag apart from a torque's) and its lag to a few hundredths of a sample."""
    found = faults(_broken(without_the_drive(clean), edit))
    assert set(found) == {name}, {k: c.line() for k, c in found.items()}
    value, std = map(float, re.search(r"logged ([-+.\d]+) \+- ([.\d]+) samples", found[name].value).groups())
    assert not found[name].ok and abs(value - lag) <= max(3 * std, 0.015) and std <= 0.05, found[name].value


def test_a_motion_too_slow_to_time_the_channels_says_so():
    """A slow, small motion (0.03 rad at 0.2 Hz) times the channels to a few samples only: a
    note with that figure, not a silent pass."""
    from deltabench.engines.model.scenario import FourierMotion

    slow = without_the_drive(data(4.0, seed=5, motion=FourierMotion.random(9, amplitude=0.03, harmonics=3,
                                                                            base_frequency=0.2)))
    found = faults(slow)
    assert set(found) == {"sensor:timing"} and found["sensor:timing"].ok, {k: c.line() for k, c in found.items()}
    assert "only to +- " in found["sensor:timing"].value


def test_unmodelled_effects_do_not_look_like_a_shifted_channel():
    """Eight hidden effects at once (friction, rotor inertia, payload, tilt, an encoder offset,
    a torque gain, a delay common to all) on pybullet's data: the model's lags are worse
    determined (said in sensor:timing) but no channel is named (worst 3.2 std, limit 6)."""
    from deltabench.estimation.virtual import HIDDEN_EFFECTS, hidden_effect_experiment

    m, _ = hidden_effect_experiment(tuple(HIDDEN_EFFECTS), engine="pybullet", duration=4.0, seed=3).run()
    found = faults(without_the_drive(m))
    assert set(found) <= {"sensor:timing"}, {k: c.line() for k, c in found.items()}


def test_a_noisy_torque_is_estimated_right_and_said(clean, tmp_path, capsys):
    """15 N m of noise on one torque (23x its siblings): the estimate stays within 3 sigma of
    the clean one, and estimate.json and the terminal carry the warning with its figure."""
    from deltabench.app.main import main

    noisy = _broken(clean, lambda m: m.tau.__setitem__((slice(None), 1), m.tau[:, 1] + np.random.default_rng(
        2).normal(0.0, 15.0, m.n)))
    a, b = IDIM(description=PAPER).fit([clean]), IDIM(description=PAPER).fit([noisy])
    dev = [abs(x["value"] - y["value"]) / x["std"] for x, y in zip(b.base.base_parameters["items"],
                                                                    a.base.base_parameters["items"])]
    assert max(dev) < 3.0, dev
    noisy.save(tmp_path / "noisy.csv")
    assert main(["estimate", str(tmp_path / "noisy.csv"), "--mass-properties", str(PAPER.source),
                 "--out", str(tmp_path / "est")]) == 0
    said = capsys.readouterr().err
    assert "WARNING" in said and "sensor:tau2" in said and "x its siblings" in said
    warned = json.loads((tmp_path / "est" / "estimate.json").read_text())["warnings"]
    assert [w["check"] for w in warned if w["check"].startswith("sensor:")] == ["sensor:tau2"]
    assert "WARNING: " in (tmp_path / "est" / "summary.md").read_text()  # and in the report
    assert "sensor:tau2" in (tmp_path / "est" / "summary.md").read_text()


def test_an_encoder_that_wraps_is_unwrapped_with_a_note(clean, tmp_path):
    clean.save(tmp_path / "clean.csv")
    wrapped = copy.deepcopy(clean)
    wrapped.q[2000:, 0] += 2 * np.pi  # a motor-side count that rolled over
    wrapped.save(tmp_path / "wrapped.csv")
    m = load(tmp_path / "wrapped.csv")
    assert np.allclose(m.q, load(tmp_path / "clean.csv").q, atol=1e-12)
    assert any("q1 wraps 1 time(s) (line 2002)" in n for n in m.notes), m.notes


def test_clean_logs_raise_no_false_alarm_over_ten_seeds():
    """Ten clean 4 s logs, each its own random excitation and noise: no check fires, with the
    drive's law or (timing by the rigid-body model) without."""
    from deltabench.estimation.excitation import random_motion

    for seed in range(10):
        m = data(4.0, seed=100 + seed, motion=random_motion(100 + seed))
        for log in (m, without_the_drive(m)):
            assert faults(log) == {}, (seed, {k: c.line() for k, c in faults(log).items()})
