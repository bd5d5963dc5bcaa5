"""The command line: every verb has --help, writes to --out, and fails with a clear message."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from deltabench.app.main import main
from deltabench.engines.fastpath import FastPath
from deltabench.engines.model.trajectory import Trajectory
from deltabench.estimation.measurement import load
from deltabench.formats import FormatError


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "deltabench", *args], capture_output=True, text=True,
                          timeout=300)


def test_every_verb_has_help(capsys):
    """The entry point once (a subprocess), then each verb's help in this process (a
    subprocess per verb would import the same parser once per verb)."""
    r = run_cli("--help")
    assert r.returncode == 0
    listed = r.stdout.split("positional arguments:", 1)[1]
    verbs = re.findall(r"^    ([a-z_]+)\s", listed, flags=re.M)
    assert {"run", "simulate", "info"} <= set(verbs)
    for v in verbs:
        with pytest.raises(SystemExit) as done:
            main([v, "--help"])
        out = capsys.readouterr().out
        assert done.value.code == 0 and "usage: deltabench" in out, v
        if v != "info":
            assert "--out" in out, v


def test_simulate_writes_trajectory_and_figures(tmp_path):
    out = tmp_path / "sim"
    assert main(["simulate", "--scenario", "paper", "--engine", "fastpath", "--duration", "0.2",
                 "--out", str(out)]) == 0
    meta = json.loads((out / "paper_fastpath.json").read_text())
    assert meta["samples"] == 201 and meta["engine"] == FastPath.name
    assert "motor_moment_normal" in meta["indeterminate"]
    header = [l for l in (out / "paper_fastpath.csv").read_text().splitlines() if not l.startswith("#")][0]
    for col in ("t", "q1", "q2", "q3", "tau1", "tau2", "tau3", "x", "y", "z", "F1x", "base_Mz"):
        assert col in header.split(",")
    with np.load(out / "paper_fastpath.npz") as z:
        assert z["tau"].shape == (201, 3)
    assert Trajectory.load(out / "paper_fastpath.npz").t.shape == (201,)
    # the CSV reads as a measurement; the trajectory's JSON beside it is not taken for a sidecar
    sim = load(out / "paper_fastpath.csv")
    assert sim.meta == {} and any("deltabench.trajectory file, not a measurement sidecar" in n for n in sim.notes)
    meta["format"] = "deltabench.trajectory/2"  # a later major version: refused, naming it
    (out / "paper_fastpath.json").write_text(json.dumps(meta))
    with pytest.raises(FormatError, match="version 2 of deltabench.trajectory"):
        Trajectory.load(out / "paper_fastpath.npz")
    for fig in ("fig09_platform_path.png", "fig12_13_motors.png", "fig10_11_base_reactions.png"):
        assert (out / fig).stat().st_size > 10_000


def test_simulate_failure_exits_nonzero_with_message(tmp_path):
    r = run_cli("simulate", "--scenario", "paper", "--engine", "fastpath", "--duration", "8",
                "--out", str(tmp_path / "x"))
    assert r.returncode == 1
    assert "out of reach" in r.stderr and "t = 6.1" in r.stderr


def test_unwritable_output_refused_before_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = run_cli("simulate", "--out", str(blocker / "sub"))
    assert r.returncode != 0 and "not writable" in r.stderr


def test_unknown_engine_refused():
    r = run_cli("simulate", "--engine", "nosuch")
    assert r.returncode == 2 and "invalid choice" in r.stderr


def test_bad_mass_properties_file_named(tmp_path):
    f = tmp_path / "bad.json"
    f.write_text('{"format": "deltabench.mass_properties/1", "bodies": {}}')
    r = run_cli("info", "--mass-properties", str(f))
    assert r.returncode != 0 and str(f) in r.stderr and "bodies" in r.stderr


@pytest.mark.slow
def test_run_quick_end_to_end(tmp_path):
    """The README's main job in its short form: every implemented stage succeeds and the
    report holds the numbers of this run."""
    out = tmp_path / "report"
    r = run_cli("run", "--quick", "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads((out / "results.json").read_text())
    assert res["failed_stages"] == []
    assert abs(res["model"]["home_angle_deg"] + 1.528476) < 1e-6
    paper = res["paper"]["engines"]
    assert abs(paper["reference"]["energy_balance"]["error_J"]) < 1e-6
    assert paper["fastpath"]["vs_reference"]["motor_torque_Nm"]["max"] < 1e-8
    html = (out / "index.html").read_text()
    assert "data:image/png;base64," in html
    assert res["interrupted_in_stage"] is None and "Summary" in html
    camp = res["campaign"]  # interrupted, resumed, and two tasks rerun from scratch match
    assert camp["from_cache"] > 0 and camp["run_now"] > 0 and camp["rerun_identical"] is True
    assert (out / "summary.md").exists()


def test_interrupted_run_keeps_the_finished_stages(tmp_path, monkeypatch):
    """Ctrl-C inside a stage: exit 130, the stages finished before it are in the report."""
    from deltabench.app import pipeline
    from deltabench.app.stages import cad, identifiability
    from deltabench.reports.report import Section

    monkeypatch.setattr(cad, "start", lambda ctx: None)
    monkeypatch.setattr(cad, "run", lambda ctx: (Section("CAD (stand-in)", ["ok"]), {"check_problems": []}))

    def interrupt(ctx):
        raise KeyboardInterrupt

    monkeypatch.setattr(identifiability, "run", interrupt)
    out = tmp_path / "run"
    assert pipeline.run_pipeline(out, quick=True, engines=("fastpath",)) == 130
    res = json.loads((out / "results.json").read_text())
    assert res["interrupted_in_stage"] == "identifiability" and "identifiability" not in res
    assert {"cad", "model", "free_swing", "estimation"} <= set(res) and res["figure_failures"] == []
    html = (out / "index.html").read_text()
    assert html.count("data:image/png;base64,") >= 3  # the finished stages' figures, drawn and embedded
    assert "Interrupted" in html


def test_building_the_command_line_imports_no_engine():
    """Every verb's parser is built at each call: an engine library imported there costs every
    verb its start-up and prints its banner first (pybullet's did, through the export verb)."""
    import subprocess
    import sys

    code = ("import sys; from deltabench.app.parser import build_parser; build_parser(); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in {'exudyn', 'pybullet', 'mujoco', 'pinocchio'}))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "[]", (r.stdout, r.stderr)
