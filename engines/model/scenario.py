"""What to run: reference motions, drives and scenarios (engine independent).

A *motion* gives motor angles and their first two derivatives at any time, exactly.
A *drive* says how the motors move the robot: prescribed motion (kinematic), the sampled
PD law of docs/formats/measurement.md, a torque table held between samples, or zero torque.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from . import kinematics
from .geometry import D3S800, Geometry

# Paper scenario (docs/conventions.md): 100 mm/s along (1, 1, -1)/sqrt(3) for 3 s, quintic ramp 0.1 s.
PAPER_SPEED = 0.100
PAPER_DURATION = 3.0
PAPER_RAMP = 0.1
PAPER_DIRECTION = (1.0, 1.0, -1.0)

# Drive of the example sidecar of docs/formats/measurement.md.
DEFAULT_KP = 4000.0  # N m/rad
DEFAULT_KD = 60.0  # N m s/rad
DEFAULT_DRIVE_RATE = 1000.0  # Hz
DEFAULT_VELOCITY_CUTOFF = 150.0  # Hz


class Motion(Protocol):
    """Motor angles and their first two derivatives at any time, exactly."""

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def describe(self) -> dict: ...


def quintic_ramp(tau):
    """w, dw/dtau, d2w/dtau2 of the C2 ramp 10 tau^3 - 15 tau^4 + 6 tau^5 (clipped to [0, 1])."""
    x = np.clip(tau, 0.0, 1.0)
    inside = (tau > 0) & (tau < 1)
    w = 10 * x**3 - 15 * x**4 + 6 * x**5
    dw = np.where(inside, 30 * x**2 - 60 * x**3 + 30 * x**4, 0.0)
    ddw = np.where(inside, 60 * x - 180 * x**2 + 120 * x**3, 0.0)
    return w, dw, ddw


def septic_ramp(tau):
    """w, dw/dtau, d2w/dtau2 of the C3 ramp 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7: the
    jerk too is continuous, so no integrator meets a jump in the third derivative."""
    x = np.clip(tau, 0.0, 1.0)
    inside = (tau > 0) & (tau < 1)
    w = 35 * x**4 - 84 * x**5 + 70 * x**6 - 20 * x**7
    dw = np.where(inside, 140 * x**3 - 420 * x**4 + 420 * x**5 - 140 * x**6, 0.0)
    ddw = np.where(inside, 420 * x**2 - 1680 * x**3 + 2100 * x**4 - 840 * x**5, 0.0)
    return w, dw, ddw


@dataclass(frozen=True)
class PlatformLine:
    """Straight platform path from ``start`` along ``direction`` at ``speed``; the speed rises
    from 0 with a quintic (C2) ramp over ``ramp`` seconds (the paper's scenario)."""

    start: tuple[float, float, float] = D3S800.home
    direction: tuple[float, float, float] = PAPER_DIRECTION
    speed: float = PAPER_SPEED
    ramp: float = PAPER_RAMP
    geometry: Geometry = D3S800

    def platform(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        d = np.asarray(self.direction, float)
        d = d / np.linalg.norm(d)
        V, Tr = self.speed, self.ramp
        tau = t / Tr
        x = np.clip(tau, 0, 1)
        ramp_s = V * Tr * (2.5 * x**4 - 3 * x**5 + x**6)
        s = np.where(t < Tr, ramp_s, 0.5 * V * Tr + V * (t - Tr))
        w, dw, _ = quintic_ramp(tau)
        sd = V * w
        sdd = V * dw / Tr
        P0 = np.asarray(self.start, float)
        return P0 + s[:, None] * d, sd[:, None] * d, sdd[:, None] * d

    def evaluate(self, t):
        P, Pd, Pdd = self.platform(t)
        return kinematics.motor_rates(P, Pd, Pdd, self.geometry, t=t)

    def describe(self) -> dict:
        return {"type": "platform_line", "start": list(self.start), "direction": list(self.direction),
                "speed": self.speed, "ramp": self.ramp}


@dataclass(frozen=True)
class FourierMotion:
    """Motor angles home + w(t) sum_k [a_ik sin(k w0 t) + b_ik (1 - cos(k w0 t))], with w(t) a
    septic (C3) fade-in over ``fade`` seconds so the robot starts at rest with continuous
    jerk (a C2 fade's jerk step costs generalized-alpha ~1 N m of torque transient)."""

    a: tuple = ((0.10, 0.04, 0.02), (-0.06, 0.08, 0.03), (0.05, -0.05, 0.04))
    b: tuple = ((0.04, -0.02, 0.01), (0.03, 0.02, -0.02), (-0.05, 0.03, 0.02))
    base_frequency: float = 0.8  # Hz
    fade: float = 0.2
    center: tuple | None = None  # default: home angles
    geometry: Geometry = D3S800

    @classmethod
    def random(cls, seed: int, amplitude: float = 0.08, harmonics: int = 3,
               base_frequency: float = 0.8, **kw) -> "FourierMotion":
        rng = np.random.default_rng(seed)
        scale = amplitude / np.arange(1, harmonics + 1)
        a = rng.uniform(-1, 1, (3, harmonics)) * scale
        b = rng.uniform(-1, 1, (3, harmonics)) * scale
        return cls(tuple(map(tuple, a)), tuple(map(tuple, b)), base_frequency, **kw)

    def evaluate(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        a = np.asarray(self.a, float)
        b = np.asarray(self.b, float)
        k = np.arange(1, a.shape[1] + 1) * 2 * np.pi * self.base_frequency
        ph = t[:, None] * k[None, :]
        s, c = np.sin(ph), np.cos(ph)
        f = s @ a.T + (1 - c) @ b.T
        fd = (c * k) @ a.T + (s * k) @ b.T
        fdd = (-s * k**2) @ a.T + (c * k**2) @ b.T
        w, dw, ddw = septic_ramp(t / self.fade)
        w, dw, ddw = w[:, None], dw[:, None] / self.fade, ddw[:, None] / self.fade**2
        center = np.asarray(self.center if self.center is not None
                            else kinematics.home_angles(self.geometry), float)
        return center + w * f, dw * f + w * fd, ddw * f + 2 * dw * fd + w * fdd

    def describe(self) -> dict:
        return {"type": "fourier", "a": [list(r) for r in self.a], "b": [list(r) for r in self.b],
                "base_frequency": self.base_frequency, "fade": self.fade}


@dataclass(frozen=True, eq=False)
class SampledMotion:
    """Motor angles known only at samples (a logged reference, a filtered encoder record):
    a quintic interpolating spline, so angles, velocities and accelerations are continuous
    (C4) and match the samples exactly. ``shift`` evaluates the motion at t + shift (used to
    centre a zero-order-hold interval on the sample time)."""

    t: np.ndarray = field(repr=False)
    q: np.ndarray = field(repr=False)
    shift: float = 0.0
    label: str = "samples"
    _spline: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from scipy.interpolate import make_interp_spline

        t = np.asarray(self.t, float)
        q = np.asarray(self.q, float)
        if t.ndim != 1 or q.shape != (t.size, 3) or t.size < 6:
            raise ValueError(f"SampledMotion: need t (N,) and q (N, 3) with N >= 6, got {t.shape}, {q.shape}")
        if not (np.all(np.diff(t) > 0) and np.isfinite(q).all()):
            raise ValueError("SampledMotion: times must increase strictly and angles be finite")
        object.__setattr__(self, "_spline", make_interp_spline(t, q, k=5))

    def evaluate(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float)) + self.shift
        s = self._spline
        return s(t), s(t, 1), s(t, 2)

    def describe(self) -> dict:
        return {"type": "sampled", "label": self.label, "samples": int(len(self.t)),
                "start": float(self.t[0]), "end": float(self.t[-1]), "shift": self.shift}


@dataclass(frozen=True)
class Hold:
    """Constant motor angles (default: home)."""

    angles: tuple | None = None
    geometry: Geometry = D3S800

    def evaluate(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        q = np.asarray(self.angles if self.angles is not None
                       else kinematics.home_angles(self.geometry), float)
        z = np.zeros((t.size, 3))
        return q + z, z, z.copy()

    def describe(self) -> dict:
        return {"type": "hold", "angles": None if self.angles is None else list(self.angles)}


@dataclass(frozen=True)
class Kinematic:
    """Prescribed motor angles; engines return the torques that produce them."""

    motion: Motion

    def describe(self) -> dict:
        return {"type": "kinematic", "motion": self.motion.describe()}


@dataclass(frozen=True)
class PD:
    """Sampled PD drive (docs/formats/measurement.md): tau = kp (qref - q) + kd (qdref - qd) + ff,
    computed at each sample from the encoder reading, zero-order hold between samples;
    qd is the backward difference of q through a first-order low-pass (``cutoff_hz``)."""

    motion: Motion
    kp: float | tuple[float, ...] = DEFAULT_KP  # a scalar applies to all three joints
    kd: float | tuple[float, ...] = DEFAULT_KD
    rate_hz: float = DEFAULT_DRIVE_RATE
    cutoff_hz: float | None = DEFAULT_VELOCITY_CUTOFF
    counts_per_rev: int = 0  # 0: the drive reads the exact angle
    # None, or t -> (T, 3) torque added to the PD law
    feedforward: Callable[[np.ndarray], Any] | None = None

    @property
    def gains(self) -> tuple[np.ndarray, np.ndarray]:
        """(kp, kd) per joint (a scalar gain applies to all three)."""
        return (np.broadcast_to(np.asarray(self.kp, float), (3,)).copy(),
                np.broadcast_to(np.asarray(self.kd, float), (3,)).copy())

    @property
    def filter_alpha(self) -> float:
        if self.cutoff_hz is None:
            return 1.0
        return float(1.0 - np.exp(-2 * np.pi * self.cutoff_hz / self.rate_hz))

    def describe(self) -> dict:
        kp, kd = self.gains
        return {"type": "pd", "kp": kp.tolist() if np.ndim(self.kp) else self.kp,
                "kd": kd.tolist() if np.ndim(self.kd) else self.kd, "rate_hz": self.rate_hz,
                "velocity_filter": None if self.cutoff_hz is None else
                {"type": "lowpass1", "cutoff_hz": self.cutoff_hz},
                "counts_per_rev": self.counts_per_rev, "motion": self.motion.describe(),
                "feedforward": None if self.feedforward is None else repr(self.feedforward)}


@dataclass(frozen=True)
class TorqueTable:
    """Motor torques given at a fixed rate, held between samples (open-loop replay)."""

    tau: np.ndarray = field(repr=False)
    rate_hz: float = DEFAULT_DRIVE_RATE

    def describe(self) -> dict:
        return {"type": "torque_table", "rate_hz": self.rate_hz, "samples": int(len(self.tau))}


@dataclass(frozen=True)
class ZeroTorque:
    def describe(self) -> dict:
        return {"type": "zero_torque"}


Drive = Kinematic | PD | TorqueTable | ZeroTorque


def _motion_geometry(drive) -> Geometry | None:
    """The robot a drive's motion was made for (a platform path, a motion about home), or
    None when the motion holds only angles (sampled, a torque table)."""
    motion = getattr(drive, "motion", None)
    while motion is not None and not hasattr(motion, "geometry"):
        motion = getattr(motion, "motion", None)  # a wrapper such as an offset
    return getattr(motion, "geometry", None)


@dataclass(frozen=True)
class Scenario:
    """A run: drive, duration, output rate and initial state (default: home at rest, or the
    start of the motion for a kinematic drive)."""

    name: str
    duration: float
    drive: Drive
    output_rate_hz: float = 1000.0
    initial_angles: tuple | None = None
    initial_velocities: tuple | None = None
    geometry: Geometry | None = None  # None: the engine's (for_geometry)

    def __post_init__(self) -> None:
        made_for = _motion_geometry(self.drive)
        if self.geometry is None:
            object.__setattr__(self, "geometry", made_for)
        elif made_for is not None and made_for != self.geometry:
            raise ValueError(f"scenario {self.name}: its motion was made for another robot ({made_for.to_dict()}) "
                             f"than the scenario's ({self.geometry.to_dict()})")
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"scenario {self.name}: duration must be positive, got {self.duration!r}")
        if not (np.isfinite(self.output_rate_hz) and self.output_rate_hz > 0):
            raise ValueError(f"scenario {self.name}: output_rate_hz must be positive")

    def for_geometry(self, geometry: Geometry, engine: str = "engine") -> "Scenario":
        """This scenario on a robot of ``geometry``: refused when it was made for another
        (its motion's inverse kinematics and home are that robot's)."""
        if self.geometry == geometry:
            return self
        if self.geometry is not None:
            raise ValueError(f"{engine}: scenario {self.name} was made for another robot ({self.geometry.to_dict()}) "
                             f"than the engine's ({geometry.to_dict()})")
        return replace(self, geometry=geometry)

    @property
    def robot(self) -> Geometry:
        if self.geometry is None:
            raise ValueError(f"scenario {self.name}: no robot geometry yet (an engine's run gives it its own)")
        return self.geometry

    @property
    def sample_rate_hz(self) -> float:
        """Rate of the returned samples: the drive rate for sampled drives."""
        if isinstance(self.drive, (PD, TorqueTable)):
            return float(self.drive.rate_hz)
        return float(self.output_rate_hz)

    def substeps(self, step: float) -> tuple[int, float]:
        """(steps per sample, their length) of an engine of fixed ``step``: a whole number of
        steps in each sample interval, the nearest to ``step``."""
        Ts = 1.0 / self.sample_rate_hz
        n = max(1, int(round(Ts / step)))
        return n, Ts / n

    def times(self) -> np.ndarray:
        n = int(round(self.duration * self.sample_rate_hz))
        return np.arange(n + 1) / self.sample_rate_hz

    def initial_state(self):
        if self.initial_angles is not None:
            q0 = np.asarray(self.initial_angles, float)
            qd0 = np.zeros(3) if self.initial_velocities is None else np.asarray(self.initial_velocities, float)
        elif isinstance(self.drive, (Kinematic, PD)):
            q, qd, _ = self.drive.motion.evaluate(np.array([0.0]))
            q0, qd0 = q[0], qd[0]
        else:
            q0, qd0 = kinematics.home_angles(self.robot), np.zeros(3)
        kinematics.check_workspace(q0, self.robot, t=np.array([0.0]))
        return q0, qd0

    def reference(self, t=None):
        """(q, qd, qdd) of the drive's motion at the sample times (kinematic and PD drives)."""
        if not isinstance(self.drive, (Kinematic, PD)):
            raise TypeError(f"scenario {self.name}: a {type(self.drive).__name__} drive has no reference motion")
        t = self.times() if t is None else t
        return self.drive.motion.evaluate(t)

    def validate(self, reference=None) -> None:
        """Refuse a scenario whose reference leaves the workspace or nears a singularity.
        ``reference``: the (q, qd, qdd) of reference() at times(), when the caller has it."""
        self.initial_state()
        if isinstance(self.drive, (Kinematic, PD)):
            t = self.times()
            q = (self.reference(t) if reference is None else reference)[0]
            kinematics.check_workspace(q, self.robot, t=t)
        if isinstance(self.drive, TorqueTable):
            tau = np.asarray(self.drive.tau, float)
            need = len(self.times())
            if tau.ndim != 2 or tau.shape[1] != 3 or len(tau) < need:
                raise ValueError(f"scenario {self.name}: torque table needs shape (>= {need}, 3), "
                                 f"got {tau.shape}")
            if not np.isfinite(tau).all():
                raise ValueError(f"scenario {self.name}: torque table has non-finite values")

    def describe(self) -> dict:
        return {"name": self.name, "duration": self.duration, "sample_rate_hz": self.sample_rate_hz,
                "drive": self.drive.describe(),
                "initial_angles": None if self.initial_angles is None else list(self.initial_angles)}


def drive_gains(geometry: Geometry = D3S800) -> tuple[float, float]:
    """(kp, kd) of the example drive for a robot: the D3S-800's scaled by its reach ratio to
    the fifth power, as inertias scale in a geometrically similar robot, so the sampled loop
    keeps its bandwidth and damping per sample (the D3S-800's kd at a tenth of its inertia
    makes the 1 kHz loop ring; the D3S-800's own gains exactly)."""
    k = geometry.reach_ratio ** 5
    return DEFAULT_KP * k, DEFAULT_KD * k


def paper_line(geometry: Geometry = D3S800) -> PlatformLine:
    """The paper's path scaled to a robot: from its home, at the paper's speed times the
    robot's reach against the D3S-800's (the D3S-800's path exactly)."""
    return PlatformLine(start=geometry.home, speed=PAPER_SPEED * geometry.reach_ratio, geometry=geometry)


def paper_scenario(duration: float = PAPER_DURATION, rate_hz: float = 1000.0,
                   geometry: Geometry = D3S800) -> Scenario:
    return Scenario("paper", duration, Kinematic(paper_line(geometry)), output_rate_hz=rate_hz, geometry=geometry)


def paper_pd_scenario(duration: float = PAPER_DURATION, geometry: Geometry = D3S800, **pd) -> Scenario:
    kp, kd = drive_gains(geometry)
    pd = {"kp": kp, "kd": kd, **pd}
    return Scenario("paper_pd", duration, PD(paper_line(geometry), **pd), geometry=geometry)


FREE_SWING_S = 0.3  # the D3S-800's free swing from home, before it nears a singularity


def free_swing(duration: float | None = None, rate_hz: float = 1000.0, geometry: Geometry = D3S800) -> Scenario:
    """The robot falling from home with no torque; by default for 0.3 s times the square root of
    its reach ratio (a pendulum's time scale: the compact delta's fall reaches a platform
    singularity at 0.263 s, where the D3S-800's 0.3 s stop it)."""
    if duration is None:
        duration = FREE_SWING_S * float(np.sqrt(geometry.reach_ratio))
    return Scenario("free_swing", duration, ZeroTorque(), output_rate_hz=rate_hz, geometry=geometry)


def exciting_scenario(duration: float = 3.0, rate_hz: float = 1000.0, motion=None,
                      geometry: Geometry = D3S800) -> Scenario:
    return Scenario("exciting", duration, Kinematic(motion or FourierMotion(geometry=geometry)),
                    output_rate_hz=rate_hz, geometry=geometry)


def geometry_problem(geometry: Geometry) -> str | None:
    """Why a robot's geometry cannot serve (None when it can): its home (kinematics.home_problem),
    or the paper's path scaled to it leaving the workspace (the main job and compare run it)."""
    why = kinematics.home_problem(geometry)
    if why:
        return why
    try:
        paper_scenario(PAPER_DURATION, geometry=geometry).validate()
    except kinematics.KinematicsError as exc:
        return (f"home {list(geometry.home)}: the paper's path scaled to the robot "
                f"({1000 * PAPER_SPEED * geometry.reach_ratio:.4g} mm/s along (1, 1, -1) for {PAPER_DURATION:g} s "
                f"from home) leaves the workspace: {exc}")
    return None


SCENARIOS: dict[str, Callable[..., Scenario]] = {
    "paper": paper_scenario, "paper_pd": paper_pd_scenario, "free_swing": free_swing, "exciting": exciting_scenario}


class DriveSampler:
    """The torque a sampled drive (PD, torque table, zero torque) holds over [t_n, t_n+1),
    from the angle the drive reads at t_n: the one implementation every Python-stepped engine
    uses (the compiled fast path runs the same kernels.pd_update inside its loop).

    Call ``reset(q0)`` once with the angles at t_0, then ``sampler(n, q_n)`` at each sample."""

    def __init__(self, scenario: Scenario):
        self.drive = d = scenario.drive
        self.t = scenario.times()
        self.Ts = 1.0 / scenario.sample_rate_hz
        if isinstance(d, PD):
            self.qref, self.qdref, _ = scenario.reference(self.t)
            self.ff = (np.zeros((len(self.t), 3)) if d.feedforward is None
                       else np.asarray(d.feedforward(self.t), float))
        elif isinstance(d, TorqueTable):
            self.table = np.asarray(d.tau, float)
        elif not isinstance(d, ZeroTorque):
            raise TypeError(f"DriveSampler: {type(d).__name__} is not a sampled torque drive")
        self.qprev, self.vf = None, np.zeros(3)

    def reset(self, q0) -> None:
        from .kernels import quantise

        if isinstance(self.drive, PD):
            self.qprev = quantise(np.asarray(q0, float), int(self.drive.counts_per_rev))
        self.vf = np.zeros(3)

    def __call__(self, n: int, q) -> np.ndarray:
        d = self.drive
        if isinstance(d, TorqueTable):
            return self.table[n].copy()
        if not isinstance(d, PD):
            return np.zeros(3)
        from .kernels import pd_update

        tau, self.qprev, self.vf = pd_update(np.asarray(q, float), self.qprev, self.vf, self.qref[n],
                                             self.qdref[n], self.ff[n], *d.gains, d.filter_alpha,
                                             int(d.counts_per_rev), self.Ts)
        return tau
