"""Virtual experiments: any engine as a "virtual D3S-800" with chosen true parameters.

The engine runs the sampled PD drive in closed loop (the drive reads the quantised encoder,
differences it through its low-pass, holds the torque over each sample). What is logged is
what a real drive logs: the encoder reading (quantised), the commanded torque plus white
measurement noise, the reference. The truth is written beside the data, never into it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from deltabench.engines.model import kernels
from deltabench.engines.model.description import PAPER_TABLE3, ParameterView, RobotDescription
from deltabench.engines.model.effects import SensorTransform
from deltabench.engines.model.engine import DriveSimulator
from deltabench.engines.model.scenario import (
    DEFAULT_VELOCITY_CUTOFF,
    PD,
    FourierMotion,
    Motion,
    Scenario,
    drive_gains,
)
from deltabench.engines.registry import create, estimation_engine, virtual_data_engine
from deltabench.files import atomic_write_json
from deltabench.resources import peak_memory

from .base_model import DEFAULT_DERIVED
from .excitation import random_motion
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
    motion: Motion = None  # type: ignore[assignment]  # None: the default Fourier motion about the truth's home
    duration: float = 8.0
    engine: str = field(default_factory=estimation_engine)
    engine_settings: dict = field(default_factory=dict)
    sensor: SensorModel = field(default_factory=SensorModel)
    seed: int = 0
    kp: float = None  # type: ignore[assignment]  # None: scenario.drive_gains of the truth's geometry
    kd: float = None  # type: ignore[assignment]
    rate_hz: float = DEFAULT_RATE
    cutoff_hz: float | None = DEFAULT_VELOCITY_CUTOFF
    name: str = "virtual"

    def __post_init__(self) -> None:
        if self.motion is None:
            object.__setattr__(self, "motion", FourierMotion(geometry=self.truth.geometry))
        kp, kd = drive_gains(self.truth.geometry)
        object.__setattr__(self, "kp", kp if self.kp is None else self.kp)
        object.__setattr__(self, "kd", kd if self.kd is None else self.kd)

    def sensor_transform(self) -> SensorTransform:
        """The truth's sensor-hook effects (ids encoder_offset, torque_gain, time_delay)."""
        return SensorTransform.of(self.truth.effects)

    def scenario(self) -> Scenario:
        st = self.sensor_transform()
        dq, k = st.offset, st.gain
        # the drive reads q + dq, so tracking qref it holds the true angle at qref - dq; its
        # amplifier applies k x the commanded torque (gains and all)
        motion = self.motion if not dq.any() else OffsetMotion(self.motion, tuple(-dq))
        drive = PD(motion, kp=tuple(self.kp * k) if (k != 1).any() else self.kp,
                   kd=tuple(self.kd * k) if (k != 1).any() else self.kd, rate_hz=self.rate_hz,
                   cutoff_hz=self.cutoff_hz, counts_per_rev=self.sensor.counts_per_rev)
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
        if isinstance(engine, DriveSimulator):  # the logged channels only: no body poses held
            t, q, _, tau = engine.simulate_drive(sc)
            traj = _Drive(t, q, tau)
            del t, q, tau, _  # the velocities: 86 MB an hour, not logged
            if progress is not None:
                progress(1.0)
        else:
            traj = engine.run(sc, progress=progress)
        rng = np.random.default_rng(self.seed)
        k = self.sensor.log_every
        sel = slice(None, None, k)
        counts = self.sensor.counts_per_rev
        st = self.sensor_transform()
        q_read = quantised(st.read(traj.q), counts)
        tau_cmd = st.logged(traj.tau)  # what the drive commanded (and logs)
        lag = int(round(st.delay * self.rate_hz))
        if lag:  # the logger stamps the torque late by whole samples
            tau_cmd = np.vstack([np.repeat(tau_cmd[:1], lag, axis=0), tau_cmd[:-lag]])
        tau_log = tau_cmd + rng.normal(0.0, self.sensor.torque_noise, traj.tau.shape)
        qref = self.motion.evaluate(traj.t)[0]
        notes = (f"virtual experiment '{self.name}' on engine {engine.name}, seed {self.seed}; "
                 "tau is the commanded (held) torque plus white noise; truth kept separately"
                 + (f"; logged every {k}th drive sample" if k > 1 else ""))
        meta = {
            "robot": self.truth.robot_name, "geometry": self.truth.geometry.to_dict(),
            "sample_rate_hz": self.rate_hz / k,
            "encoder_counts_per_rev": counts or None,
            "controller": {"type": "pd", "kp": [self.kp] * 3, "kd": [self.kd] * 3,
                           "rate_hz": self.rate_hz,
                           **({"velocity_filter": {"type": "lowpass1", "cutoff_hz": self.cutoff_hz}}
                              if self.cutoff_hz else {})},
            "payload_kg": None,
            "notes": notes,
        }
        meas = Measurement(path="", t=traj.t[sel].copy(), q=q_read[sel], tau=tau_log[sel], qref=qref[sel],
                           meta=meta)
        masses = self.truth.own(MASSES)
        truth = {
            "engine": engine.name, "seed": self.seed,
            "sensor": self.sensor.to_dict(), "duration_s": self.duration,
            "motion": self.motion.describe(), "description": self.truth.to_dict(),
            "masses": dict(zip(masses, ParameterView(masses).get(self.truth).tolist())),
            "effects": [e.to_dict() for e in self.truth.effects],
            "true_q_rms_quantisation_rad": float(np.sqrt(np.mean((q_read - traj.q) ** 2))),
            "wall_time_s": time.perf_counter() - t0,
        }
        return meas, truth

    def write(self, out_dir, stem: str | None = None, progress=None) -> dict:
        """Write ``stem.csv`` + ``stem.json`` (the contract) and ``stem.truth.json``."""
        meas, truth = self.run(progress=progress)
        truth["peak_memory"] = peak_memory()  # the simulation's, before the files are written
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        stem = stem or self.name
        files = meas.save(out_dir / f"{stem}.csv")
        files["truth"] = atomic_write_json(out_dir / f"{stem}.truth.json", truth, "virtual_truth")
        meas.path = str(out_dir / f"{stem}.csv")
        return {"measurement": meas, "truth": truth, "files": {k: str(v) for k, v in files.items()}}


def quantised(q, counts: int) -> np.ndarray:
    """The drive's encoder reading (kernels.quantise) of every sample in one compiled call:
    row by row an hour's 3.6 million small arrays were 0.5 GB of Python objects."""
    q = np.ascontiguousarray(q, dtype=float)
    return kernels.quantise(q.ravel(), counts).reshape(q.shape)


@dataclass(frozen=True)
class _Drive:
    """What a virtual experiment logs of a run: its times, angles and drive torques."""

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray


MASSES = list(DEFAULT_DERIVED)  # the four body masses, Table 3's parameters
# Table 3's estimated arm, forearm and rod masses: the robot of the hidden-effect experiments
# (its platform mass is left to the payload they hide)
LINK_MASSES_TABLE3 = {k: PAPER_TABLE3[k][1] for k in ("m_arm", "m_forearm", "m_rod")}


def table3_masses(desc: RobotDescription, names=tuple(PAPER_TABLE3)) -> dict:
    """Table 3's estimated masses on the D3S-800; on another robot, its own masses moved by
    Table 3's ratios to Table 2 (+6 %, -18 %, +50 %, +21 %): the same experiment, its size."""
    if desc.is_d3s800:
        return {k: PAPER_TABLE3[k][1] for k in names}
    names = desc.own(names)
    have = dict(zip(names, ParameterView(list(names)).get(desc)))
    return {k: float(have[k] * PAPER_TABLE3[k][1] / PAPER_TABLE3[k][0]) for k in names}


@dataclass(frozen=True)
class OffsetMotion:
    """A motion shifted by constant motor angles."""

    motion: Motion
    offset: tuple

    def evaluate(self, t):
        q, qd, qdd = self.motion.evaluate(t)
        return q + np.asarray(self.offset, float), qd, qdd

    def describe(self) -> dict:
        return {"type": "offset", "offset": list(self.offset), "motion": self.motion.describe()}


def table3_truth(base: RobotDescription | None = None) -> RobotDescription:
    """The paper's estimated masses (Table 3) on the Table 2 description: the truth of the
    Table 3 reproduction (estimation then starts from Table 2)."""
    base = base or RobotDescription.paper()
    return base.with_params(table3_masses(base))


# A robot whose mass distribution differs from its prior (the identifiability issue's
# acceptance case): centres of mass moved by this fraction of each body's length, along the
# body's own length, and inertias about them scaled (arm and rod up, forearm and platform
# down), on the masses of Table 3.
MISMATCH_COM = 0.16
MISMATCH_INERTIA = {"arm": 1.3, "forearm": 0.7, "rod": 1.3, "platform": 0.7}
MISMATCH_AXIS = {"arm": 0, "forearm": 1, "rod": 0, "platform": 0}  # each body's length axis


def mismatched_truth(prior: RobotDescription | None = None) -> RobotDescription:
    """The prior's geometry and frames with Table 3's masses, every centre of mass moved by
    MISMATCH_COM of the body's length and every inertia about it scaled by MISMATCH_INERTIA
    (a robot whose CAD is off the way real ones are)."""
    from dataclasses import replace

    prior = prior or RobotDescription.default()
    bodies = {}
    masses = table3_masses(prior)
    for k, b in prior.bodies.items():
        c = b.com_vector.copy()
        c[MISMATCH_AXIS[k]] += MISMATCH_COM * prior.geometry.body_length(k)
        I = b.inertia_matrix * MISMATCH_INERTIA[k]
        mass = masses[f"m_{k}"]
        bodies[k] = replace(b, mass=mass, com=tuple(c), inertia=tuple(map(tuple, I)),
                            source=f"mismatched truth: Table 3's mass, centre of mass moved {MISMATCH_COM:.0%} of the "
                                   f"length, inertia x {MISMATCH_INERTIA[k]}")
    # the D3S-800's named as before; another robot keeps its name (its logs' sidecars say it)
    name = "mismatched truth" if prior.is_d3s800 else prior.name
    return replace(prior, bodies=bodies, name=name, source="estimation.virtual.mismatched_truth")


# Hidden-effect cases for the discrepancy workflow (sizes a user would care about: each
# moves the torques by several times the noise floor of an 8 s log).
HIDDEN_EFFECTS = {
    "viscous_friction": ({"b1": 2.0, "b2": 2.2, "b3": 1.8}, (1, 2, 3)),
    "coulomb_friction": ({"fc1": 1.5, "fc2": 1.2, "fc3": 1.8}, (1, 2, 3)),
    "rotor_inertia": ({"J1": 0.02, "J2": 0.025, "J3": 0.018}, (1, 2, 3)),
    "payload_mass": ({"m_payload": 0.3}, ()),
    "gravity_tilt": ({"tilt_x": 0.01, "tilt_y": -0.006}, ()),
    "encoder_offset": ({"dq2": 0.01}, (2,)),
    "torque_gain": ({"k3": 1.05}, (3,)),
    "time_delay": ({"delay": 0.002}, ()),
}


# what a hidden effect's size follows on another robot than the D3S-800: its torques (the
# holding torque at home); a payload, the torque a kilogram on its platform takes to hold (so
# the payload moves the torques as much as on the D3S-800, against the same sensors: scaled by
# the platform's mass instead, the compact delta's 0.08 kg was within the noise of its 1 s of
# data once Table 3's lighter forearms had offset it); the others (angles, a gain, a delay) are
# its own
SCALED_BY = {"viscous_friction": "torque", "coulomb_friction": "torque", "rotor_inertia": "torque",
             "payload_mass": "platform_torque"}


def scaled_effect(nominal: RobotDescription, effect_id: str, parameters: dict):
    """The effect of the D3S-800's ``parameters`` at the size of ``nominal``'s robot (the
    D3S-800's exactly its own): the same effect relative to that robot."""
    from deltabench.engines.model.effects import Effect

    by = SCALED_BY.get(effect_id)
    if nominal.is_d3s800 or by is None:
        return Effect(effect_id, dict(parameters))
    table2 = RobotDescription.paper()
    from deltabench.engines.model.checks import virtual_work_torque

    def hold(d):
        return np.abs(virtual_work_torque(d)).mean()

    def per_kg(d):  # holding torque of a kilogram more on the platform
        return abs(hold(d.with_masses({"platform": d.bodies["platform"].mass + 1.0})) - hold(d))

    k = hold(nominal) / hold(table2) if by == "torque" else per_kg(table2) / per_kg(nominal)
    return Effect(effect_id, {n: round(v * k, 4) for n, v in parameters.items()})


def hidden_effect_experiment(effect_ids, engine=None, duration=1.5, seed=1, nominal=None,
                             masses_differ: bool = True, **kw):
    """Virtual data with effects switched on that the workflow is not told about, produced by
    ``engine``: the truth is the nominal description with the named effects (HIDDEN_EFFECTS
    sizes) and, when ``masses_differ``, the paper's estimated arm, forearm and rod masses."""
    nominal = nominal or RobotDescription.paper()
    effects = [scaled_effect(nominal, i, HIDDEN_EFFECTS[i][0]) for i in effect_ids]
    truth = nominal.with_params(table3_masses(nominal, tuple(LINK_MASSES_TABLE3))) if masses_differ else nominal
    truth = truth.with_effects(*effects)
    motion = kw.pop("motion", None) or random_motion(seed + 100, geometry=nominal.geometry)
    return VirtualExperiment(truth, motion=motion, duration=duration, engine=engine or virtual_data_engine(), seed=seed,
                             name="hidden_" + ("_".join(effect_ids) or "none"), **kw)
