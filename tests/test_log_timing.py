"""A real logger's time column: jittered stamps put on their grid (within a stated tolerance,
said), stamps further off refused, gaps splitting a file into segments fitted together."""

import json

import numpy as np
import pytest

from deltabench.app.main import main
from deltabench.estimation import log_timing
from deltabench.estimation.measurement import load, load_many


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    d = tmp_path_factory.mktemp("timing")
    assert main(["experiment", "--duration", "3", "--seed", "12", "--name", "clean", "--out", str(d)]) == 0
    return d


def _rewrite(clean, name, stamps=None, drop=None):
    lines = (clean / "clean.csv").read_text().splitlines()
    head, rows = lines[0], lines[1:]
    if stamps is not None:
        rows = [f"{s:.9f}," + r.split(",", 1)[1] for s, r in zip(stamps, rows)]
    if drop is not None:
        rows = [r for k, r in enumerate(rows) if k not in drop]
    (clean / f"{name}.csv").write_text("\n".join([head, *rows]) + "\n")
    side = json.loads((clean / "clean.json").read_text())
    (clean / f"{name}.json").write_text(json.dumps(side))
    return clean / f"{name}.csv"


def _base(path, out, capsys):
    try:
        code = main(["estimate", str(path), "--out", str(out)])
        err = capsys.readouterr().err
    except SystemExit as exc:  # refused before the verb starts: the interpreter prints it, exit 1
        code, err = 1, capsys.readouterr().err + str(exc.code)
    rec = json.loads((out / "estimate.json").read_text()) if code == 0 else None
    return code, err, rec


def test_jittered_stamps_are_put_on_their_grid_and_fit_as_the_clean_log(clean, tmp_path, capsys):
    t = load(clean / "clean.csv").t
    jitter = np.random.default_rng(5).uniform(0.0, 0.2e-3, t.size)  # a logger late by 0 to 0.2 ms
    path = _rewrite(clean, "jittered", stamps=t + jitter)
    m = load(path)
    # uniform again, at the grid's fitted step: 3000 stamps of 0.06 ms rms jitter give it to
    # about 1.5e-9 s (measured), a millionth of the step
    assert np.ptp(np.diff(m.t)) < 1e-12 and abs(np.diff(m.t)[0] - 1e-3) < 1e-8 and m.t[0] == 0.0
    assert any("jitter by up to" in n for n in m.notes)
    code, err, jit = _base(path, tmp_path / "jit", capsys)
    assert code == 0 and "jitter by up to" in err
    _, _, ref = _base(clean / "clean.csv", tmp_path / "ref", capsys)
    for a, b in zip(jit["base_parameters"]["items"], ref["base_parameters"]["items"]):
        assert abs(a["value"] - b["value"]) < 0.05 * b["std"]  # a grid offset of 0.1 ms moves nothing


def test_stamps_beyond_the_tolerance_are_refused(clean, tmp_path, capsys):
    t = load(clean / "clean.csv").t
    off = np.random.default_rng(6).uniform(-0.45e-3, 0.45e-3, t.size)  # beyond JITTER_STEPS of a step
    assert np.max(np.abs(off)) > log_timing.JITTER_STEPS * 1e-3
    code, err, _ = _base(_rewrite(clean, "irregular", stamps=t + off), tmp_path / "irr", capsys)
    # the sidecar's rate is checked first; without one, the sampling check refuses
    assert code == 1 and "field 'sample_rate_hz'" in err and "Traceback" not in err
    (clean / "irregular.json").write_text("{}")
    code, err, _ = _base(clean / "irregular.csv", tmp_path / "irr2", capsys)
    assert code == 1 and "sampling" in err and "irregular sampling" in err


def test_a_gap_splits_the_file_into_segments_fitted_together(clean, tmp_path, capsys):
    path = _rewrite(clean, "gap", drop=set(range(1500, 1600)))  # 0.1 s lost
    segs = load_many([path])
    assert len(segs) == 2 and segs[0].n == 1500 and segs[1].n == 3001 - 1600
    assert any("a gap of 0.101 s between lines 1501 and 1502" in n for n in segs[0].notes), segs[0].notes
    code, err, rec = _base(path, tmp_path / "gap", capsys)
    assert code == 0 and "split there into segments" in err
    assert [d["file"] if isinstance(d, dict) else d for d in rec["data"]] and len(rec["data"]) == 2
