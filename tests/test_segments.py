"""Output error on long logs by segments (estimation/replay_segments.py): a segment's replay
started from the measured state forgets its start within the settling window, the fit on
the segments' reduced statistics is the whole replay's fit, segments on worker processes
give the same numbers, and an interrupted fit resumes from the segments it finished."""

import numpy as np
import pytest
from test_estimation import PAPER, data

from deltabench.benchmarks.executors import ProcessExecutor, SerialExecutor
from deltabench.engines.registry import create
from deltabench.estimation import replay_segments as rs
from deltabench.estimation.output_error import OutputError
from deltabench.estimation.replay import Replay

SEGMENT_S = 5.0  # short segments, so a 16 s file has three with two boundaries


@pytest.fixture(scope="module")
def measured():
    return data(16.0, seed=3)


@pytest.fixture(scope="module")
def whole(measured):
    return OutputError(description=PAPER, segment_s=0).fit([measured])


def _claims(name: str) -> bool:
    from deltabench.engines.registry import installed, trait

    return name in installed([name]) and bool(trait(name, "driven_from_any_state"))


@pytest.mark.parametrize("engine", ["fastpath", "reference", "mujoco", "pinocchio"])
def test_a_replay_started_mid_log_forgets_its_start(engine, measured):
    """Every engine that says it starts a torque-driven run from any state: after SETTLE_S
    the segment's replay is the whole replay's (measured on 6 s, a segment from 1 s fitted
    from 3 s: 1e-16 / 1e-15 / 7e-15 / 1e-16 rad and 6e-12 / 5e-11 / 1e-10 / 5e-12 N m on the
    fast path / reference / MuJoCo / Pinocchio; at 0 s the start's own error, 3e-4 rad; on
    the fast path over 16 s, 2e-13 rad after 1.5 s). The bound, 1e-10 rad and 1e-6 N m, is
    1e-5 of the encoder's resolution and of the torque noise: what is left is not seen."""
    if not _claims(engine):
        pytest.skip(f"{engine} is not installed or does not start from any state")
    eng = create(engine, PAPER)
    m = measured if engine == "fastpath" else measured.window(6.0)  # the others are slower: one segment
    full = Replay(eng, m).outputs()
    for seg in rs.plan([m], SEGMENT_S if engine == "fastpath" else 3.0)[1:]:
        rp = Replay(eng, rs.segment_measurement(m, seg), start=(seg.q0, seg.qd0))
        out = rp.outputs()
        k = seg.fit_start - seg.start
        d = np.abs(out[k: seg.stop - seg.start] - full[seg.fit_start: seg.stop])
        assert np.abs(out[0] - full[seg.start]).max() > 1e-6  # the start is not the whole replay's
        assert d[:, :3].max() < 1e-10 and d[:, 3:].max() < 1e-6, (d[:, :3].max(), d[:, 3:].max())


def test_an_engine_that_starts_only_at_rest_is_refused_in_segments(measured):
    """pybullet and Exudyn start a torque-driven run from home at rest only: a segmented fit
    there is refused in one sentence that names the way out."""
    from deltabench.engines.registry import installed, trait
    from deltabench.estimation.estimate import EstimationError

    at_rest = [n for n in installed(["pybullet", "exudyn"]) if not trait(n, "driven_from_any_state")]
    if not at_rest:
        pytest.skip("no engine here starts only at rest")
    with pytest.raises(EstimationError, match="--segment 0") as err:
        OutputError(description=PAPER, engine=at_rest[0], segment_s=SEGMENT_S).fit([measured])
    assert "fastpath" in str(err.value) and at_rest[0] in str(err.value)


def test_plan_fits_every_sample_once(measured):
    segs = rs.plan([measured, measured], SEGMENT_S)
    for f in (0, 1):
        mine = [s for s in segs if s.file == f]
        assert mine[0].fit_start == 0 and mine[-1].stop == measured.n
        assert all(a.stop == b.fit_start for a, b in zip(mine, mine[1:]))
        assert all(b.fit_start - b.start == round(rs.SETTLE_S * measured.sample_rate_hz) for b in mine[1:])


def test_the_segmented_fit_is_the_whole_replays_fit(measured, whole):
    """Same base parameters, stds, residuals and cost as the whole replay's fit (measured on
    this file: 6e-7 sigma apart, the forward-difference Jacobian's own round-off, 1e-7 of
    itself, carried through the Gauss-Newton steps; stds 2e-7 apart). The bounds are 100x that."""
    seg = OutputError(description=PAPER, segment_s=SEGMENT_S).fit([measured])
    assert seg.settings["segments"]["count"] == 3
    std = np.array(whole.std, float)
    dev = np.abs(seg.values - whole.values) / std
    print("segmented vs whole, sigma", dev.max())
    assert dev.max() < 1e-4
    assert np.allclose(np.array(seg.std, float), std, rtol=1e-5, atol=0)
    assert seg.fit.final == pytest.approx(whole.fit.final, rel=1e-9)
    assert seg.fit.angle_rms_final_rad == pytest.approx(whole.fit.angle_rms_final_rad, rel=1e-9)
    assert seg.fit.initial == pytest.approx(whole.fit.initial, rel=1e-9)
    assert seg.fit.weighted_cost_final == pytest.approx(whole.fit.weighted_cost_final, rel=1e-9)
    assert (seg.fit.nfev, seg.fit.jacobians) == (whole.fit.nfev, whole.fit.jacobians)
    assert np.allclose(seg.analysis.singular_values_normalised, whole.analysis.singular_values_normalised,
                       rtol=1e-5)


def test_the_start_s_jacobian_held_gives_the_fresh_jacobians_fit(measured, whole):
    """From the IDIM start the optimum is one Gauss-Newton step away and the model's torque
    moves by ~1e-5 of itself, under JAC_REUSE_TORQUE: the start's Jacobian is held there (one
    Jacobian, not two). The estimate is the one fresh Jacobians give (measured on this file:
    the same point, the fresh second Jacobian's step being below the 0.1 sigma stop, stds
    1.6e-5 apart; on 300 s the held Jacobian moved the step left by 1.5e-3 sigma). Bounds:
    0.02 sigma (the 300 s figure x 10), stds 1e-4 (6x)."""
    fresh = OutputError(description=PAPER, segment_s=0, jacobian_reuse=0).fit([measured])
    assert whole.fit.jacobians_reused >= 1 and whole.fit.jacobians == fresh.fit.jacobians - 1
    std = np.array(fresh.std, float)
    dev = np.abs(whole.values - fresh.values) / std
    print("held vs fresh Jacobian, sigma", dev.max(), "std", np.abs(np.array(whole.std, float) / std - 1).max())
    assert dev.max() < 0.02
    assert np.allclose(np.array(whole.std, float), std, rtol=1e-4, atol=0)


def test_a_held_jacobian_is_read_back_not_replayed(measured, monkeypatch):
    """A segmented fit that holds its Jacobian replays each segment's difference columns once
    (written beside the fit, read back at the next point), so a reused Jacobian costs one
    replay a segment, as it does in the whole replay."""
    calls, singles = [], []
    batch, single = Replay.batch_outputs, Replay.outputs

    def counted(self, engine, sets):
        calls.append(len(sets))
        return batch(self, engine, sets)

    def one(self, engine=None):
        singles.append(1)
        return single(self, engine)

    monkeypatch.setattr(Replay, "batch_outputs", counted)
    monkeypatch.setattr(Replay, "outputs", one)
    seg = OutputError(description=PAPER, segment_s=SEGMENT_S).fit([measured])
    n = seg.settings["segments"]["count"]
    assert seg.fit.jacobians_reused >= 1
    # a fresh Jacobian: one batch of 14 a segment, its point among them (no replay of its own)
    assert len(calls) == seg.fit.jacobians * n and set(calls) == {len(seg.values) + 1}, (calls, seg.fit)
    # every other evaluation (the held Jacobian's points, the prior's) one replay a segment
    assert len(singles) == (seg.fit.nfev - seg.fit.jacobians + 1) * n, (len(singles), seg.fit)


def test_a_fit_of_the_angles_alone_reports_the_torques_as_the_whole_replay_does(measured):
    """outputs=("q",): the torques are not fitted, but their rms residual is reported, as
    the whole replay's fit reports it (and checked against the noise)."""
    from test_estimation import MASSES

    fits = [OutputError(MASSES, description=PAPER, outputs=("q",), segment_s=s).fit([measured]) for s in (0, SEGMENT_S)]
    assert fits[1].fit.final == pytest.approx(fits[0].fit.final, rel=1e-9) and fits[0].fit.final > 0.1
    assert fits[1].fit.angle_rms_final_rad == pytest.approx(fits[0].fit.angle_rms_final_rad, rel=1e-9)


class Interrupting(SerialExecutor):
    """A serial executor that stops the fit after ``after`` segments (a Ctrl-C, a lost job)."""

    def __init__(self, after: int | None = None):
        self.after, self.ran = after, 0

    def map(self, fn, tasks, key=None, on_error=None):
        for t in tasks:
            if self.after is not None and self.ran >= self.after:
                raise KeyboardInterrupt
            self.ran += 1
            yield t, fn(t)


def test_segments_on_worker_processes_and_a_resumed_fit_give_the_same_numbers(measured, tmp_path):
    """Two spawned workers: the serial numbers to round-off. A fit stopped after 4 segment
    evaluations and run again with the same cache does only what was left, and ends where
    an uninterrupted fit ends (bitwise: the same tasks, read back from the cache)."""
    serial = OutputError(description=PAPER, segment_s=SEGMENT_S, executor=SerialExecutor()).fit([measured])
    pool = ProcessExecutor(2)
    try:
        par = OutputError(description=PAPER, segment_s=SEGMENT_S, executor=pool).fit([measured])
    finally:
        pool.close()
    assert np.allclose(par.values, serial.values, rtol=1e-12, atol=0)
    assert np.allclose(np.array(par.std, float), np.array(serial.std, float), rtol=1e-12, atol=0)

    cache = tmp_path / "segments"
    first = Interrupting(after=4)
    with pytest.raises(KeyboardInterrupt):
        OutputError(description=PAPER, segment_s=SEGMENT_S, executor=first, cache_dir=str(cache)).fit([measured])
    assert len(list(cache.glob("*.npz"))) == 4
    again = Interrupting()
    resumed = OutputError(description=PAPER, segment_s=SEGMENT_S, executor=again, cache_dir=str(cache)).fit([measured])
    counted = Interrupting()
    OutputError(description=PAPER, segment_s=SEGMENT_S, executor=counted).fit([measured])
    assert again.ran == counted.ran - 4
    assert np.array_equal(resumed.values, serial.values)
    assert resumed.std == serial.std


def test_a_diagnosis_prediction_reads_the_regressor_of_the_same_motion(measured, monkeypatch):
    """The diagnosis' model keeps the regressor of the last motions (effect_model.MOTION_CACHE):
    a step of a parameter that enters linearly (here the viscous friction) reuses the base
    point's, one that moves the motion (an encoder offset) computes its own; the predictions
    are bitwise those of a model without the cache."""
    from deltabench.engines.model import regressor
    from deltabench.estimation.base_model import BaseParameterModel
    from deltabench.estimation.effect_model import EffectModel, Term
    from deltabench.estimation.prepared import Prepared, torque_timing
    from deltabench.estimation.prior import PriorUncertainty

    prep = Prepared(measured.window(4.0), 20.0, torque_timing(measured, "auto"), None)
    bm = BaseParameterModel(PAPER, PriorUncertainty())
    terms = [Term("viscous_friction"), Term("encoder_offset")]
    model = EffectModel([prep], bm, True, terms)
    x = model.initial()
    x[model.names.index("dq1")] = 1e-4
    calls = []
    real = regressor.standard_regressor
    monkeypatch.setattr(regressor, "standard_regressor", lambda *a, **k: calls.append(1) or real(*a, **k))
    base = model.predict(x)
    linear, moved = x.copy(), x.copy()
    linear[model.names.index("b1")] += 1e-3
    moved[model.names.index("dq2")] += 1e-6
    after_base = len(calls)
    a = model.predict(linear)
    assert len(calls) == after_base  # the base point's regressor
    b = model.predict(moved)
    assert len(calls) == after_base + 1
    for point, got in ((x, base), (linear, a), (moved, b)):
        assert np.array_equal(EffectModel([prep], bm, True, terms).predict(point), got)


def test_an_engine_failure_in_a_worker_comes_back_as_itself():
    """A segment a trial point cannot replay raises EngineError in its worker; it must cross
    back as EngineError (the fit then rejects the step), not as a failed unpickling."""
    import pickle

    from deltabench.engines.model.engine import EngineError

    e = pickle.loads(pickle.dumps(EngineError("fastpath", 1.5, "platform singular", 0.25)))
    assert isinstance(e, EngineError) and (e.engine, e.t, e.residual) == ("fastpath", 1.5, 0.25)
    assert str(e) == "engine fastpath failed at t = 1.5 s: platform singular (residual 0.25)"


def test_estimate_replays_a_log_in_segments_and_says_its_peak_memory(measured, tmp_path):
    """`deltabench estimate --method output_error --segment S`: the fit in segments on a
    local worker process pool, the settings and the peak memory recorded, the cache of
    finished segments removed once the fit ends; --segment refused where it means nothing."""
    import json
    import subprocess
    import sys

    measured.window(12.0).save(tmp_path / "log.csv")
    out = tmp_path / "est"
    p = subprocess.run([sys.executable, "-m", "deltabench", "estimate", str(tmp_path / "log.csv"), "--method",
                        "output_error", "--segment", "4", "--workers", "2", "--out", str(out)],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    rec = json.loads((out / "estimate.json").read_text())
    seg = rec["settings"]["segments"]
    assert {k: seg[k] for k in ("count", "segment_s", "settle_s", "executor")} == \
        {"count": 3, "segment_s": 4.0, "settle_s": rs.SETTLE_S, "executor": "process"}
    # each worker's own high-water mark (VmHWM: not the parent's that ru_maxrss would carry over)
    assert 50 < seg["largest_worker_mib"] == rec["peak_memory"]["largest_worker_mib"] < 2048
    assert rec["peak_memory"]["process_mib"] > 50
    assert not (out / "segment-cache").exists()
    for argv, words in ((["--method", "output_error", "--segment", "1.5"], "longer than the 2 s settling"),
                        (["--method", "idim", "--segment", "4"], "output error's")):
        p = subprocess.run([sys.executable, "-m", "deltabench", "estimate", str(tmp_path / "log.csv"), *argv,
                            "--out", str(tmp_path / "bad")], capture_output=True, text=True)
        assert p.returncode == 1 and words in p.stderr and "Traceback" not in p.stderr, p.stderr
