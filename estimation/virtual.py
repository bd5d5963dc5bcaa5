"""Virtual experiments: any engine as a "virtual D3S-800" with chosen true parameters.

The engine runs the sampled PD drive in closed loop (the drive reads the quantised encoder,
differences it through its low-pass, holds the torque over each sample). What is logged is
what a real drive logs: the encoder reading (quantised), the commanded torque plus white
measurement noise, the reference. The truth is written beside the data, never into it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from deltabench.engines.model import kernels
from deltabench.engines.model.description import ParameterView, RobotDescription
from deltabench.engines.model.files import atomic_write_json
from deltabench.engines.model.scenario import (DEFAULT_KD, DEFAULT_KP, DEFAULT_VELOCITY_CUTOFF, PD,
                                               FourierMotion, Scenario)
from deltabench.engines.registry import create

from .measurement import Measurement

# The sensors of the estimation issue's acceptance data.
DEFAULT_COUNTS = 2**17  # counts per revolution
DEFAULT_TORQUE_NOISE = 0.05  # N m, one sigma, white
DEFAULT_RATE = 1000.0  # Hz


@dataclass(frozen=True)
class SensorModel:
    """What the logger adds to the truth. ``log_every`` keeps every k-th drive sample."""

    counts_per_rev: int = DEFAULT_COUNTS
    torque_noise: float = DEFAULT_TORQUE_NOISE
    log_every: int = 1

    def __post_init__(self) -> None:
        if self.counts_per_rev < 0 or self.torque_noise < 0 or self.log_every < 1:
            raise ValueError(f"SensorModel: invalid settings {self}")

    def to_dict(self) -> dict:
        return {"encoder_counts_per_rev": self.counts_per_rev, "torque_noise_std_Nm": self.torque_noise,
                "log_every": self.log_every}


@dataclass(frozen=True)
class VirtualExperiment:
    """One virtual D3S-800 run. ``truth`` is the robot the data come from (effects included);
    the motion is the PD reference; ``seed`` draws the torque noise."""

    truth: RobotDescription
    motion: object = field(default_factory=FourierMotion)
    duration: float = 8.0
    engine: str = "fastpath"
    engine_settings: dict = field(default_factory=dict)
    sensor: SensorModel = field(default_factory=SensorModel)
    seed: int = 0
    kp: float = DEFAULT_KP
    kd: float = DEFAULT_KD
    rate_hz: float = DEFAULT_RATE
    cutoff_hz: float | None = DEFAULT_VELOCITY_CUTOFF
    name: str = "virtual"

    def scenario(self) -> Scenario:
        drive = PD(self.motion, kp=self.kp, kd=self.kd, rate_hz=self.rate_hz, cutoff_hz=self.cutoff_hz,
                   counts_per_rev=self.sensor.counts_per_rev)
        return Scenario(self.name, self.duration, drive)

    def run(self, progress=None, engine=None) -> tuple[Measurement, dict]:
        """Returns the logged measurement and the truth record. ``engine`` reuses a built
        engine (its description is set to the truth)."""
        t0 = time.perf_counter()
        if engine is None:
            engine = create(self.engine, self.truth, **self.engine_settings)
        else:
            engine.set_description(self.truth)
        sc = self.scenario()
        traj = engine.run(sc, progress=progress)
        rng = np.random.default_rng(self.seed)
        k = self.sensor.log_every
        sel = slice(None, None, k)
        counts = self.sensor.counts_per_rev
        q_read = np.array([kernels.quantise(np.ascontiguousarray(row), counts) for row in traj.q])
        tau_log = traj.tau + rng.normal(0.0, self.sensor.torque_noise, traj.tau.shape)
        qref, _, _ = sc.reference(traj.t)
        meta = {
            "robot": "D3S-800", "sample_rate_hz": self.rate_hz / k,
            "encoder_counts_per_rev": counts or None,
            "controller": {"type": "pd", "kp": [self.kp] * 3, "kd": [self.kd] * 3,
                           "rate_hz": self.rate_hz,
                           **({"velocity_filter": {"type": "lowpass1", "cutoff_hz": self.cutoff_hz}}
                              if self.cutoff_hz else {})},
            "payload_kg": None,
            "notes": f"virtual experiment '{self.name}' on engine {engine.name}, seed {self.seed}; "
                     "tau is the commanded (held) torque plus white noise; truth kept separately",
        }
        if k > 1:
            meta["notes"] += f"; logged every {k}th drive sample"
        meas = Measurement(path="", t=traj.t[sel].copy(), q=q_read[sel], tau=tau_log[sel], qref=qref[sel],
                           meta=meta)
        truth = {
            "format": "deltabench.virtual_truth/1", "engine": engine.name, "seed": self.seed,
            "sensor": self.sensor.to_dict(), "duration_s": self.duration,
            "motion": self.motion.describe(), "description": self.truth.to_dict(),
            "masses": {n: float(v) for n, v in zip(MASSES, ParameterView(MASSES).get(self.truth))},
            "effects": [e.to_dict() for e in self.truth.effects],
            "true_q_rms_quantisation_rad": float(np.sqrt(np.mean((q_read - traj.q) ** 2))),
            "wall_time_s": time.perf_counter() - t0,
        }
        return meas, truth

    def write(self, out_dir, stem: str | None = None, progress=None) -> dict:
        """Write ``stem.csv`` + ``stem.json`` (the contract) and ``stem.truth.json``."""
        meas, truth = self.run(progress=progress)
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        stem = stem or self.name
        files = meas.save(out_dir / f"{stem}.csv")
        files["truth"] = atomic_write_json(out_dir / f"{stem}.truth.json", truth)
        meas.path = str(out_dir / f"{stem}.csv")
        return {"measurement": meas, "truth": truth, "files": {k: str(v) for k, v in files.items()}}


MASSES = ["m_arm", "m_forearm", "m_rod", "m_platform"]


def table3_truth(base: RobotDescription | None = None) -> RobotDescription:
    """The paper's estimated masses (Table 3) on the Table 2 description: the truth of the
    Table 3 reproduction (estimation then starts from Table 2)."""
    base = base or RobotDescription.paper()
    from deltabench.engines.model.description import PAPER_TABLE3

    return base.with_params({k: v[1] for k, v in PAPER_TABLE3.items()})


def with_seed(exp: VirtualExperiment, seed: int) -> VirtualExperiment:
    return replace(exp, seed=seed)
