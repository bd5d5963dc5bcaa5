"""Output error on Exudyn and pybullet against the fast path on the same data.

Known error (measured: the sampled-PD sweep of benchmarks/convergence.py, and the replay
figures of docs/estimation.md "Output error"): under the sampled PD drive both
engines are first order in their step -- generalized-alpha carries the previous step's
acceleration across each torque jump, pybullet's semi-implicit Euler is first order -- with
replay angle errors of 5.1e-5 rad rms at 0.5 ms against the fast path's exact
zero-order-hold integration; output error therefore extrapolates replays at h and h/2
(Richardson), which leaves 3e-7 rad on Exudyn, 1e-6 rad on pybullet at its 70 solver
passes. An engine's estimate must then differ from the fast path's by what that known error
predicts: the engine's replay error at the fast-path solution, propagated through the fit's
Jacobian and weights (output_error.propagated_deviation).
"""

import numpy as np
import pytest
from test_estimation import MASSES, PAPER, data

from deltabench.engines.registry import create
from deltabench.estimation.output_error import OutputError, propagated_deviation
from deltabench.estimation.replay import Replay

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")
STEP = 1e-3


@pytest.fixture(scope="module")
def measured():
    return data(1.0, seed=4)


@pytest.fixture(scope="module")
def fastpath_fit(measured):
    return OutputError(MASSES, description=PAPER).fit([measured])


@pytest.mark.parametrize("engine", ["exudyn", "pybullet"])
def test_output_error_on_engine_agrees_within_its_known_error(engine, measured, fastpath_fit):
    est = OutputError(MASSES, engine=engine, description=PAPER, engine_settings={"step": STEP}).fit([measured])
    assert est.converged and est.settings["jacobian"] == "exact"
    # the engine's known error: its replay minus the exact one, at the fast-path solution
    assert est.settings["richardson"]
    model = fastpath_fit.model()
    exact = Replay(create("fastpath", model), measured).outputs()
    delta = Replay(create(engine, model, step=STEP), measured,
                    half=create(engine, model, step=STEP / 2)).outputs() - exact
    # propagated with the engine fit's own weights (its residual noise includes the error)
    predicted = propagated_deviation(est, [delta])
    actual = est.values - fastpath_fit.values
    std = np.array(fastpath_fit.std)
    print(engine, "actual", actual.round(4), "predicted", predicted.round(4), "std", std.round(4))
    # the propagation is linear, so exact to first order in the deviation: measured within
    # 1 % of it on both engines; 10 % of it plus one sigma of the fit is the bound
    assert np.all(np.abs(actual - predicted) <= 0.1 * np.abs(predicted) + std)
    assert np.all(np.abs(actual) < 0.01 * fastpath_fit.values)  # and the error is a small one


@pytest.mark.parametrize("engine", ["exudyn", "pybullet"])
def test_richardson_is_what_makes_engine_replays_exact(engine, measured):
    """Single replays at h and h/2 are first order (error halves); their extrapolation is
    two orders of magnitude closer to the exact zero-order-hold replay."""
    model = PAPER
    exact = Replay(create("fastpath", model), measured).outputs()
    e1 = Replay(create(engine, model, step=STEP), measured).outputs() - exact
    e2 = Replay(create(engine, model, step=STEP / 2), measured).outputs() - exact
    rms = [float(np.sqrt(np.mean(e[:, :3] ** 2))) for e in (e1, e2, 2 * e2 - e1)]
    assert 1.8 < rms[0] / rms[1] < 2.2  # first order
    assert rms[2] < 0.02 * rms[0]


@pytest.mark.parametrize("engine, tol", [("pybullet", 0.0), ("exudyn", 0.0), ("reference", 1e-10)])
def test_idim_engine_torques_equal_a_full_rate_run(engine, tol, measured):
    """IDIM's kinematically driven runs stop after the last fit sample and return only the fit
    grid; the torques there must be those of a full-rate run to the end of the file. pybullet
    and Exudyn step the same fixed steps either way (bitwise equal); the reference DAE's
    adaptive steps between samples differ, within its integration tolerance (3e-12 N m
    measured, against ~100 N m)."""
    from deltabench.engines.model.scenario import Kinematic, Scenario
    from deltabench.estimation.prepared import DEFAULT_CUTOFF_HZ, Prepared, engine_torques

    m = measured.window(0.6)
    prep = Prepared(m, DEFAULT_CUTOFF_HZ, "zoh", None)
    assert prep.idx[-1] < len(prep.t) - 1 and prep.step > 1  # the shortened run is shorter and coarser
    eng = create(engine, PAPER)
    full = eng.run(Scenario("full", float(prep.t[-1]), Kinematic(prep.motion), output_rate_hz=prep.rate)).tau[prep.idx]
    np.testing.assert_allclose(engine_torques(eng, prep), full, rtol=0, atol=tol * np.abs(full).max())


def test_output_stride_holds_every_fit_sample_and_the_engines_steps():
    """The shortened runs' grid: every fit sample on it, and a fixed-step engine (Refinable)
    coarsened only where a sample interval is a whole number of its steps (it splits each
    output interval into round(Ts / step) steps: 2 kHz data at Exudyn's 1 ms would go from
    0.5 ms steps to 1 ms)."""
    from types import SimpleNamespace

    from deltabench.estimation.prepared import output_stride

    class FixedStep:
        sampled_drive_order = 1

        def __init__(self, step):
            self.step = step

        def refined(self, factor=2):
            return FixedStep(self.step / factor)

    def prep(rate, lo, step):
        return SimpleNamespace(rate=rate, idx=np.arange(lo, lo + 10 * step, step), step=step)

    adaptive = object()  # steps of its own between samples (the reference DAE)
    assert output_stride(adaptive, prep(1000.0, 150, 25)) == 25
    assert output_stride(adaptive, prep(1000.0, 0, 25)) == 25
    assert output_stride(adaptive, prep(1000.0, 200, 33)) == 1  # gcd(200, 33): full rate
    assert output_stride(adaptive, prep(1000.0, 200, 25)) == 25
    assert output_stride(adaptive, prep(1000.0, 140, 12)) == 4
    assert output_stride(FixedStep(5e-4), prep(1000.0, 150, 25)) == 25  # two steps a sample
    assert output_stride(FixedStep(1e-3), prep(1000.0, 150, 25)) == 25
    assert output_stride(FixedStep(1e-3), prep(2000.0, 150, 50)) == 1  # half a step a sample
    assert output_stride(FixedStep(1e-3), prep(1200.0, 150, 30)) == 1  # 0.83 ms samples
    assert output_stride(FixedStep(5e-4), prep(2000.0, 150, 50)) == 50


@pytest.fixture(scope="module")
def fastpath_base(measured):
    from deltabench.estimation.idim import IDIM

    return IDIM(description=PAPER).fit([measured])


@pytest.mark.parametrize("engine", ["reference", "exudyn", "pybullet", "mujoco", "pinocchio"])
def test_base_parameter_idim_without_a_regressor(engine, measured, fastpath_base):
    """The default estimation (IDIM in the 13 base parameters) on an engine without a
    regressor: its design columns come from runs, one standard parameter stepped at a time
    off the prior widened to an ample physical margin (base_model.design_from_runs; before,
    each step had to be realised as bodies, and the forearm's slender inertia left none, so
    every such engine exited 1). Known errors: the reference DAE is exact (design columns
    within 2e-8 of the regressor's, measured), so its estimate is the fast path's; Exudyn's
    torque error along the motion is 0.003 N m rms, a tenth of the fit's residual (measured on
    4 s: within 2.9 sigma); pybullet's constraint softness leaves 0.026 N m, the size of the
    residual itself (measured on 4 s: up to 8.3 sigma), so it is held to a small error only.
    Pinocchio's inverse dynamics are exact (rigid constraints: 1.2e-11 N m), so its estimate is
    the fast path's (5e-8 sigma on 8 s); MuJoCo's soft loops leave 2.7e-5 N m on the paper path
    (0.03 sigma on 8 s)."""
    from deltabench.engines.registry import installed
    from deltabench.estimation.idim import IDIM

    if engine not in installed([engine]):
        pytest.skip(f"{engine} is not installed")

    est = IDIM(description=PAPER, engine=engine).fit([measured])
    assert est.status == "ok", est.failure
    fp = fastpath_base.base.base_parameters["items"]
    mine = est.base.base_parameters["items"]
    dev = np.array([abs(a["value"] - b["value"]) / b["std"] for a, b in zip(mine, fp)])
    print(engine, "deviation in sigma", dev.round(3))
    if engine in ("reference", "pinocchio"):
        assert dev.max() < 1e-3
    elif engine in ("exudyn", "mujoco"):
        assert dev.max() < 3.0
    else:
        assert all(abs(a["value"] - b["value"]) <= 0.01 * abs(b["value"]) + 3 * b["std"] for a, b in zip(mine, fp))


def test_the_design_runs_on_local_workers_give_the_serial_numbers(measured):
    """The regressor-free design's runs on 2 spawned processes (estimation/parallel_runs.py):
    each worker builds the engine once with the same settings, so every number is the serial
    path's, bit for bit."""
    from deltabench.estimation.idim import IDIM

    serial = IDIM(description=PAPER, engine="pybullet", workers=1).fit([measured]).to_json()
    parallel = IDIM(description=PAPER, engine="pybullet", workers=2).fit([measured]).to_json()
    for a, b in zip(serial["base_parameters"]["items"], parallel["base_parameters"]["items"]):
        assert a["value"] == b["value"] and a["std"] == b["std"]
