"""The closed-loop replay of a measurement on an engine: the sidecar's discrete PD drive
(sampling rate, zero-order hold, backward-difference velocity with its low-pass) tracking
the logged reference, from the first logged angles at rest; the simulated encoder is not
quantised (quantised angles make finite-difference Jacobians jump when a count flips).

Used by output error (estimation/output_error.py) and by validation (estimation/workflow.py).
"""

from __future__ import annotations

import numpy as np

from deltabench.engines.model.engine import DriveSimulator, EngineError
from deltabench.engines.model.scenario import PD, SampledMotion, Scenario

from .estimate import EstimationError
from .measurement import Measurement


def drive_rate(meas: Measurement) -> float:
    """The replay's sample rate: the drive's (the sidecar's controller), else the log's."""
    return float((meas.controller or {}).get("rate_hz") or meas.sample_rate_hz)


def replay_scenario(meas: Measurement, start=None) -> Scenario:
    """The closed-loop replay of a measurement: the sidecar's PD drive tracking the logged
    reference, from the first logged angles at rest (or ``start``: (angles, velocities), a
    measured state mid-log, estimation/replay_segments.py)."""
    ctrl = meas.controller
    if not ctrl or ctrl.get("type") != "pd":
        raise EstimationError(f"{meas.path}: sidecar field 'controller' must describe a 'pd' drive "
                              "for a closed-loop replay (output error)")
    if meas.qref is None:
        raise EstimationError(f"{meas.path}: columns qref1..qref3 are needed to replay the closed loop")
    for key in ("kp", "kd"):
        if len(set(ctrl[key])) != 1:
            raise EstimationError(f"{meas.path}: field 'controller.{key}': per-joint gains that differ "
                                  f"({ctrl[key]}) are not supported by the replay yet")
    vf = ctrl.get("velocity_filter")
    rate = drive_rate(meas)
    t = meas.t - meas.t[0]
    drive = PD(SampledMotion(t, meas.qref, label=f"qref of {meas.path}"), kp=float(ctrl["kp"][0]),
               kd=float(ctrl["kd"][0]), rate_hz=rate, cutoff_hz=None if not vf else float(vf["cutoff_hz"]),
               counts_per_rev=0)
    # A robot that starts at rest on its reference reads it to within one encoder count:
    # start the replay there (exactly where the experiment started), else at the reading.
    counts = meas.meta.get("encoder_counts_per_rev")
    tol = 2 * np.pi / counts if counts else 1e-9
    q0 = meas.qref[0] if np.all(np.abs(meas.q[0] - meas.qref[0]) <= tol) else meas.q[0]
    qd0 = np.zeros(3)
    if start is not None:
        q0, qd0 = start
    return Scenario("replay", float(t[-1]), drive, initial_angles=tuple(map(float, q0)),
                    initial_velocities=tuple(map(float, qd0)))


class Replay:
    """Simulated outputs of one measurement on one engine."""

    def __init__(self, engine, meas: Measurement, half=None, start=None):
        self.engine, self.meas, self.half = engine, meas, half
        self.scenario = replay_scenario(meas, start)
        t_sim = self.scenario.times()
        # logged samples on the drive grid
        self.idx = np.rint((meas.t - meas.t[0]) * self.scenario.sample_rate_hz).astype(int)
        if self.idx[-1] >= len(t_sim):
            self.idx = self.idx[self.idx < len(t_sim)]
        self.n = len(self.idx)
        self.y = np.hstack([meas.q[: self.n], meas.tau[: self.n]])

    def outputs(self, engine=None) -> np.ndarray:
        eng = engine or self.engine
        if self.half is not None and eng is self.engine:
            # first-order engine: 2 y(h/2) - y(h) cancels the leading error term (measured:
            # replay angle error 5e-5 -> 3e-7 rad rms on Exudyn, 1e-6 on pybullet (its iterative
            # solver error at 70 passes is not a power of h), at 0.5 ms)
            self.half.set_description(eng.description)
            return 2.0 * self._simulate(self.half) - self._simulate(eng)
        return self._simulate(eng)

    def batch_outputs(self, engine, parameter_sets) -> np.ndarray:
        """outputs() for several parameter sets in one compiled call of a
        ParameterSetSimulator (no Richardson pair: the fast path is not first order)."""
        _, q, tau = engine.simulate_drive_batch(self.scenario, parameter_sets)
        return np.concatenate([q[:, self.idx], tau[:, self.idx]], axis=2)

    def _simulate(self, eng) -> np.ndarray:
        if isinstance(eng, DriveSimulator):
            _, q, _, tau = eng.simulate_drive(self.scenario)
        else:
            tr = eng.run(self.scenario)
            q, tau = tr.q, tr.tau
        if len(q) < self.idx[-1] + 1:
            raise EngineError(getattr(eng, "name", "engine"), float(len(q)) / self.scenario.sample_rate_hz,
                              "replay ended early")
        return np.hstack([q[self.idx], tau[self.idx]])
