"""`deltabench export`: the robot as MJCF, loaded back into MuJoCo and run against the exact
engine; from an estimate's model.json, the exported file reproduces the estimate's torque
residual on the data it was estimated from."""

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from test_estimation import data  # noqa: E402

from deltabench.app.main import main  # noqa: E402


def test_the_registrys_model_formats_are_the_engines_own():
    from deltabench.engines.registry import ENGINES, model_formats, trait

    declared = {trait(n, "model_format"): n for n in ENGINES if trait(n, "model_format")}
    assert declared == model_formats()


def test_export_writes_a_file_that_runs_within_mujocos_known_error(tmp_path, capsys):
    assert main(["export", "--out", str(tmp_path)]) == 0
    rec = json.loads((tmp_path / "export.json").read_text())
    assert rec["format"] == "deltabench.export/1" and rec["check"]["ok"] and (tmp_path / rec["file"]).exists()
    assert all(rec["check"]["errors"][k] <= v for k, v in rec["check"]["bounds"].items())
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(tmp_path / rec["file"]))
    assert m.neq == 18 and m.nu == 3  # the loop closures travel with the file, and the drives


def test_an_estimates_model_exported_reproduces_its_residual(tmp_path):
    """A 4 s virtual experiment from a truth off the CAD, estimated (base parameters, fast
    path); model.json exported; the exported MJCF driven along the measured motion in MuJoCo
    leaves the torque residual the estimate's own model leaves on the fast path, within 10 %."""
    from deltabench.engines.fastpath import FastPath
    from deltabench.engines.model.description import RobotDescription
    from deltabench.engines.mujoco_engine import MujocoEngine
    from deltabench.estimation.prepared import Prepared, engine_torques

    meas = data(4.0, seed=7)
    meas.save(tmp_path / "log.csv")
    assert main(["estimate", str(tmp_path / "log.csv"), "--out", str(tmp_path / "est")]) == 0
    model = tmp_path / "est" / "model.json"
    assert main(["export", "--mass-properties", str(model), "--out", str(tmp_path / "mj")]) == 0
    desc = RobotDescription.from_file(model)
    prep = Prepared(meas, 20.0, "zoh", None)
    mine = np.sqrt(np.mean((prep.tau - engine_torques(FastPath(desc), prep)) ** 2))
    theirs = np.sqrt(np.mean((prep.tau - engine_torques(
        MujocoEngine(desc, model_file=str(tmp_path / "mj" / "delta.xml")), prep)) ** 2))
    prior = np.sqrt(np.mean((prep.tau - engine_torques(FastPath(RobotDescription.default()), prep)) ** 2))
    assert abs(theirs - mine) <= 0.1 * mine, (mine, theirs, prior)
    assert mine < 0.2 * prior  # not vacuous: the estimate moved the model
