"""Bad input and faults through every verb that reads data or options: no traceback, no
garbage answered with exit 0, every refusal naming the file, the line or field and what was
expected. The files are made here from one short virtual experiment."""

import copy
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from deltabench.app.main import main
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.scenario import FourierMotion
from deltabench.estimation.virtual import VirtualExperiment
from deltabench.files import CHECK_FORMATS

COUNT = {"probes": 0, "refused": 0, "warned": 0}


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    d = tmp_path_factory.mktemp("data")
    m, _ = VirtualExperiment(RobotDescription.default().with_masses({"rod": 0.3}),
                             motion=FourierMotion.random(9, amplitude=0.15, harmonics=4), duration=2.0, seed=9).run()
    m.path = str(d / "good.csv")
    m.save(d / "good.csv")
    return m, d


def _variant(good, name, edit_meas=None, edit_meta=None, raw=None):
    m, d = good
    v = copy.deepcopy(m)
    if edit_meas:
        edit_meas(v)
    if edit_meta:
        edit_meta(v.meta)
    path = d / f"{name}.csv"
    checked = os.environ.pop(CHECK_FORMATS, None)  # a deliberately broken sidecar: not held to its schema
    try:
        v.save(path)
    finally:
        if checked is not None:
            os.environ[CHECK_FORMATS] = checked
    if raw is not None:  # a sidecar written as text (NaN, booleans)
        path.with_suffix(".json").write_text(raw)
    return path


def probe(capsys, argv, expect_ok=False):
    """One verb run in-process: never an escaping exception or an "unexpected error"; a
    refusal is a non-zero exit with a message. Returns (exit code, stderr)."""
    COUNT["probes"] += 1
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 2
        msg = exc.code if isinstance(exc.code, str) else ""
    else:
        msg = ""
    err = capsys.readouterr().err + (msg or "")
    assert "unexpected error" not in err and "Traceback" not in err, (argv, err)
    if expect_ok:
        assert code == 0, (argv, err)
    else:
        assert code != 0, (argv, "exit 0 on bad input", err)
        COUNT["refused"] += 1
    if "WARNING" in err:
        COUNT["warned"] += 1
    return code, err


DATA = {
    # name: (edit of the measurement, edit of the sidecar, raw sidecar, what the refusal must say)
    "degrees": (lambda m: setattr(m, "q", np.rad2deg(m.q)), None, None, "angles look like degrees"),
    "millinewton": (lambda m: setattr(m, "tau", 1e3 * m.tau), None, None, "mN m"),
    "zero_torque": (lambda m: setattr(m, "tau", 0 * m.tau), None, None, "zero"),
    "negated": (lambda m: setattr(m, "tau", -m.tau), None, None, "wrong sign"),
    "constant_torque": (lambda m: setattr(m, "tau", 0 * m.tau + m.tau.mean(axis=0)), None, None, "does not follow"),
    "constant_angles": (lambda m: setattr(m, "q", 0 * m.q + m.q[0]), None, None, "does not move"),
    "short": (lambda m: [setattr(m, k, getattr(m, k)[:300]) for k in ("t", "q", "tau", "qref")], None, None,
              "too short"),
    "pid": (None, lambda meta: meta["controller"].__setitem__("type", "pid"), None, "controller.type"),
    "kp_negative": (None, lambda meta: meta["controller"].__setitem__("kp", [-4000, 4000, 4000]), None,
                    "controller.kp[0]"),
    "kp_huge": (None, lambda meta: meta["controller"].__setitem__("kp", [1e12, 4000, 4000]), None, "controller.kp[0]"),
    "kp_bool": (None, None, json.dumps({"sample_rate_hz": 1000,
                                        "controller": {"type": "pd", "kp": [True, 1, 1], "kd": [60, 60, 60]}}),
                "controller.kp[0]"),
    "kp_nan": (None, None, '{"sample_rate_hz": 1000, "controller": {"type": "pd", "kp": [NaN, 1, 1], '
                           '"kd": [60, 60, 60]}}',
               "controller.kp[0]"),
    "filter_string": (None, lambda meta: meta["controller"].__setitem__("velocity_filter", "lowpass"), None,
                      "controller.velocity_filter"),
}


@pytest.mark.parametrize("name", sorted(DATA))
def test_bad_data_refused_by_every_verb(name, good, capsys, tmp_path):
    edit_meas, edit_meta, raw, says = DATA[name]
    path = _variant(good, name, edit_meas, edit_meta, raw)
    for argv in (["estimate", str(path)], ["estimate", str(path), "--method", "output_error"],
                 ["diagnose", str(path)], ["validate", str(tmp_path / "none.json"), str(path)]):
        code, err = probe(capsys, argv + ["--out", str(tmp_path / argv[0])])
        assert str(path.with_suffix("")) in err and says in err, (argv, err)  # the CSV or its sidecar


def test_forced_implausible_data_is_failed_not_answered(good, capsys, tmp_path):
    """--force goes on, with the warnings recorded; the fit of degrees is still no answer:
    status failed and a non-zero exit, never "converged"."""
    path = _variant(good, "degrees_forced", DATA["degrees"][0])
    code, err = probe(capsys, ["estimate", str(path), "--force", "--out", str(tmp_path / "e")])
    assert code == 2 and "WARNING" in err and "noise floor" in err
    rec = json.loads((tmp_path / "e" / "estimate.json").read_text())
    assert rec["status"] == "failed" and rec["warnings"] and rec["failure"]
    code, err = probe(capsys, ["diagnose", str(path), "--force", "--out", str(tmp_path / "d")])
    assert code == 1 and "does not explain" in err
    assert json.loads((tmp_path / "d" / "diagnosis.json").read_text())["status"] == "not explained"


def test_units_and_columns_said_by_the_user_are_converted_and_recorded(good, capsys, tmp_path):
    m, d = good
    path = _variant(good, "deg_mnm", lambda v: (setattr(v, "q", np.rad2deg(v.q)), setattr(v, "tau", 1e3 * v.tau)))
    text = path.read_text().replace("tau1", "cmd1", 1)
    path.write_text("\ufeff" + text)  # a byte-order mark, and a column under another name
    probe(capsys, ["estimate", str(path), "--angle-unit", "deg", "--torque-unit", "mNm", "--columns", "tau1=cmd1",
                   "--out", str(tmp_path / "e")], expect_ok=True)
    rec = json.loads((tmp_path / "e" / "estimate.json").read_text())
    notes = " ".join(w["value"] for w in rec["warnings"])
    assert "deg to rad" in notes and "mNm" in notes and "cmd1 -> tau1" in notes and rec["status"] == "ok"


@pytest.mark.parametrize("argv, says", [
    (["simulate", "--duration", "0"], "--duration"),
    (["experiment", "--duration", "0"], "--duration"),
    (["experiment", "--torque-noise", "-1"], "--torque-noise"),
    (["experiment", "--name", "../.."], "--name"),
    (["experiment", "--set", "m_bogus=1"], "m_bogus"),
    (["campaign", "--duration", "-1"], "--duration"),
    (["campaign", "--seeds", "5-2"], "--seeds"),
    (["campaign", "--workers", "0"], "--workers"),
    (["estimate", "x.csv", "--params", "m_bogus"], "m_bogus"),
    (["estimate", "x.csv", "--prior-mass", "-0.1"], "--prior-mass"),
    (["diagnose", "x.csv", "--candidates", "wind"], "wind"),
])
def test_bad_options_refused_at_parse_time(argv, says, capsys, tmp_path):
    code, err = probe(capsys, argv + ["--out", str(tmp_path)])
    assert says in err, err


def test_estimate_file_naming_an_unknown_parameter(good, capsys, tmp_path):
    m, d = good
    est = tmp_path / "estimate.json"
    est.write_text(json.dumps({"parameters": {"m_wheel": {"value": 1.0, "initial": 1.0}}, "mode": "direct",
                               "model": RobotDescription.default().to_dict()}))
    code, err = probe(capsys, ["validate", str(est), str(d / "good.csv"), "--out", str(tmp_path / "v")])
    assert str(est) in err and "m_wheel" in err


def test_unreachable_scheduler_said_within_its_timeout(capsys, tmp_path):
    pytest.importorskip("dask.distributed")
    t0 = time.perf_counter()
    code, err = probe(capsys, ["campaign", "--seeds", "0", "--scheduler", "tcp://127.0.0.1:9",
                               "--scheduler-timeout", "2", "--out", str(tmp_path)])
    assert "not reachable" in err and time.perf_counter() - t0 < 10


def test_a_failing_campaign_task_is_recorded_and_the_rest_run(tmp_path):
    from deltabench.benchmarks import campaign

    tasks = campaign.tasks_of([0, 1], duration=2.0) + campaign.tasks_of([2], duration=0.3)  # 0.3 s: too short
    rec = campaign.run_campaign(tasks, tmp_path, campaign.SerialExecutor())
    assert len(rec["failed"]) == 1 and "too few" in rec["failed"][0]["error"]
    assert sum("error" not in r for r in rec["results"]) == 2


def test_full_disk_is_one_line_naming_the_path(good, capsys, tmp_path, monkeypatch):
    import errno

    from deltabench import files

    def full(path, data):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(files, "atomic_write_bytes", full)
    code, err = probe(capsys, ["experiment", "--duration", "1", "--out", str(tmp_path / "x")])
    assert code == 1 and "No space left on device" in err and str(tmp_path / "x") in err


@pytest.mark.parametrize("delay", [0.0, 0.1, 0.2])
def test_ctrl_c_ends_a_verb_with_130_and_one_line(tmp_path, delay):
    """SIGINT while the run is in progress (after the first progress line, and a little later,
    where it lands inside a compiled kernel's glue and Python turns it into a SystemError or
    loses it: 3 of 20 did before interrupt.py): exit 130, one line."""
    p = subprocess.Popen([sys.executable, "-m", "deltabench", "simulate", "--scenario", "paper", "--engine",
                          "reference", "--duration", "3", "--rate", "4000", "--out", str(tmp_path)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         # started as from a terminal, even where the test runner ignores SIGINT
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    seen = ""
    t0 = time.perf_counter()
    while "%" not in seen and time.perf_counter() - t0 < 120:
        seen += p.stderr.readline()
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    COUNT["probes"] += 1
    assert "%" in seen, "the run never reported progress"
    assert p.returncode == 130, (seen + err)[-2000:]
    assert "Traceback" not in err and "interrupted" in err and "unexpected" not in err


def test_a_swallowed_ctrl_c_still_ends_the_operation_at_its_next_progress_tick():
    from deltabench import interrupt
    from deltabench.progress import Progress

    outer = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal (CI may ignore it)
    try:
        with interrupt.handling():
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
            except KeyboardInterrupt:
                pass  # what the C glue around a compiled kernel can do to it
            with pytest.raises(KeyboardInterrupt):
                with Progress().task("x") as tick:
                    tick(0.5)
        assert not interrupt.requested() and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, outer)


def test_ctrl_c_while_the_command_line_is_built_is_an_interruption(monkeypatch, capsys):
    """build_parser imports the kernels its defaults come from: a Ctrl-C there was a
    KeyboardInterrupt traceback (seen with SIGINT shortly after start)."""
    from deltabench.app import main as cli

    def pressed():
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "build_parser", pressed)
    assert cli.main(["info"]) == 130
    assert capsys.readouterr().err.strip() == "deltabench: interrupted"


def test_zz_counts(capsys):
    """The tally of this module's probes (printed; -s shows it)."""
    with capsys.disabled():
        print(f"\nbad-input probes: {COUNT['probes']}, refused: {COUNT['refused']}, forced with warnings: "
              f"{COUNT['warned']}")
    assert COUNT["probes"] >= 60



def test_ctrl_c_in_a_finalizer_prints_no_traceback():
    """A KeyboardInterrupt raised in a finalizer (where Ctrl-C landed in llvmlite's while numba
    compiled on a cold cache, seen once in CI-like runs of the test above) is the recorded
    request: not handed to the hook that prints it with a traceback. Any other exception
    there still is."""
    from deltabench import interrupt

    class Dies:
        def __init__(self, exc):
            self.exc = exc

        def __del__(self):
            raise self.exc

    printed: list = []

    def recorder(unraisable):
        printed.append(unraisable.exc_value)

    hook, sys.unraisablehook = sys.unraisablehook, recorder
    before = signal.signal(signal.SIGINT, signal.default_int_handler)  # as from a terminal
    try:
        with interrupt.handling():
            interrupt.request()  # what the handler does before raising
            Dies(KeyboardInterrupt())
            Dies(ValueError("the field 'x' is negative"))
        assert sys.unraisablehook is recorder  # handling() restored the one it found
    finally:
        signal.signal(signal.SIGINT, before)
        sys.unraisablehook = hook
    assert [type(e) for e in printed] == [ValueError]
