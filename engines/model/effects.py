"""Named effects (docs/formats/measurement.md) and the hooks through which engines carry them.

Each effect acts through exactly one hook:
    joint     an extra torque at the motor joints, tau_extra(q, qd, qdd): viscous and
              Coulomb friction, rotor inertia (reflected, about the motor axis)
    inertial  an extra mass on a body: payload on the platform
    gravity   the gravity vector: tilt of the base
    sensor    a transform between the true state and what is logged: encoder offset,
              torque gain, time delay (applied by measurement code, not by engines)
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from .inertia import BodyInertia, steiner
from .layout import COULOMB, COULOMB_SCALE, JOINT_ARRAY_SIZE, ROTOR, VISCOUS


class EffectSpec(NamedTuple):
    hook: str
    units: dict[str, str]  # parameter -> unit
    per_joint: bool
    bounds: tuple[float, float]  # of every parameter of the effect
    neutral: float  # the parameter value that means "absent"
    linear: bool  # drive torques are linear in the parameters
    scale: float  # typical size: finite-difference steps and starting points


# Bounds keep a fit physical: friction dissipates, inertia and payload are not negative, a
# gain stays near one (a negative rotor inertia once stood in for a payload on 1.5 s of
# data); tilt, offset and delay are bounded well beyond any plausible robot.
EFFECTS: dict[str, EffectSpec] = {
    "viscous_friction": EffectSpec("joint", {f"b{i}": "N m s/rad" for i in (1, 2, 3)}, True, (0.0, 50.0), 0.0, True,
                                   1.0),
    "coulomb_friction": EffectSpec("joint", {f"fc{i}": "N m" for i in (1, 2, 3)}, True, (0.0, 50.0), 0.0, True, 1.0),
    "rotor_inertia": EffectSpec("joint", {f"J{i}": "kg m^2" for i in (1, 2, 3)}, True, (0.0, 1.0), 0.0, True, 0.01),
    "payload_mass": EffectSpec("inertial", {"m_payload": "kg"}, False, (0.0, 10.0), 0.0, True, 0.1),
    "gravity_tilt": EffectSpec("gravity", {"tilt_x": "rad", "tilt_y": "rad"}, False, (-0.2, 0.2), 0.0, False, 0.01),
    "encoder_offset": EffectSpec("sensor", {f"dq{i}": "rad" for i in (1, 2, 3)}, True, (-0.2, 0.2), 0.0, False, 0.01),
    "torque_gain": EffectSpec("sensor", {f"k{i}": "1" for i in (1, 2, 3)}, True, (0.5, 2.0), 1.0, False, 0.05),
    "time_delay": EffectSpec("sensor", {"delay": "s"}, False, (-0.02, 0.02), 0.0, False, 1e-3),
}
# Slots of the packed joint-effect array the kernels read (joint_array; layout.py).
JOINT_SLOTS = {"rotor_inertia": (slice(ROTOR, ROTOR + 3), "J"), "viscous_friction": (slice(VISCOUS, VISCOUS + 3), "b"),
               "coulomb_friction": (slice(COULOMB, COULOMB + 3), "fc")}

# Coulomb friction sign(qd) is regularised as tanh(qd / scale): a smooth law integrators
# can follow; below the scale the joint behaves viscously (no true stick-slip).
COULOMB_VELOCITY_SCALE = 1e-3  # rad/s


@dataclass(frozen=True)
class Effect:
    id: str
    parameters: dict = field(default_factory=dict)
    joints: tuple[int, ...] = (1, 2, 3)

    def __post_init__(self) -> None:
        if self.id not in EFFECTS:
            raise ValueError(f"unknown effect id {self.id!r}; known: {sorted(EFFECTS)}")
        spec = EFFECTS[self.id]
        unknown = set(self.parameters) - set(spec.units)
        if unknown:
            raise ValueError(f"effect {self.id}: unknown parameters {sorted(unknown)}; "
                             f"expected some of {sorted(spec.units)}")
        full = {k: spec.neutral for k in spec.units}
        for k, v in self.parameters.items():
            if not np.isfinite(float(v)):
                raise ValueError(f"effect {self.id}: parameter {k} is not finite ({v!r})")
            full[k] = float(v)
        object.__setattr__(self, "parameters", full)

    @property
    def hook(self) -> str:
        return EFFECTS[self.id].hook

    @property
    def units(self) -> dict[str, str]:
        return dict(EFFECTS[self.id].units)

    def to_dict(self) -> dict:
        return {"id": self.id, "joints": list(self.joints), "parameters": dict(self.parameters),
                "units": self.units}


def joint_array(effects) -> np.ndarray:
    """[J_rotor(3), b_visc(3), f_coulomb(3), coulomb velocity scale] (layout.py)."""
    out = np.zeros(JOINT_ARRAY_SIZE)
    out[COULOMB_SCALE] = COULOMB_VELOCITY_SCALE
    for e in effects:
        if e.id in JOINT_SLOTS:
            sl, prefix = JOINT_SLOTS[e.id]
            out[sl] += [e.parameters[f"{prefix}{i + 1}"] for i in range(3)]
    return out


def joint_torque(effects, qd, qdd) -> np.ndarray:
    """Torque the joint effects take from the drive (so tau_drive = tau_rigid + this)."""
    return joint_array_torque(joint_array(effects), qd, qdd)


def joint_array_torque(ja, qd, qdd, sign=None) -> np.ndarray:
    """joint_torque() of a joint array; ``sign``: the Coulomb sign to use instead of
    tanh(qd / scale) (an inverse-dynamics design takes it filtered like the torque)."""
    return rotor_inertia(ja) * np.asarray(qdd, float) + friction(ja, qd, sign)


def rotor_inertia(ja) -> np.ndarray:
    """The rotor inertias (3,) of a joint array (joint_array)."""
    return ja[ROTOR:ROTOR + 3]


def coulomb_friction(ja) -> np.ndarray:
    """The Coulomb friction torques (3,) of a joint array (joint_array)."""
    return ja[COULOMB:COULOMB + 3]


def has_friction(ja) -> bool:
    """Whether a joint array (joint_array) carries viscous or Coulomb friction."""
    return bool(np.any(ja[VISCOUS:VISCOUS + 3] != 0.0) or np.any(ja[COULOMB:COULOMB + 3] != 0.0))


def friction(ja, qd, sign=None):
    """Viscous + Coulomb torque the joints take from the drive at joint velocities qd (..., 3),
    from a joint array (joint_array); ``sign`` as in joint_array_torque."""
    qd = np.asarray(qd, float)
    if sign is None:
        sign = np.tanh(qd / ja[COULOMB_SCALE])
    return ja[VISCOUS:VISCOUS + 3] * qd + coulomb_friction(ja) * sign


def friction_at(ja, joint: int, qd: float) -> float:
    """friction() of one joint (index 0-2) at a scalar velocity: the per-step engine loops."""
    return float(ja[VISCOUS + joint] * qd + ja[COULOMB + joint] * np.tanh(qd / ja[COULOMB_SCALE]))


def apply_inertial_effects(bodies: dict, effects) -> dict:
    for e in effects:
        if e.id == "payload_mass" and e.parameters["m_payload"] != 0.0:
            p = bodies["platform"]
            m = p.mass + e.parameters["m_payload"]
            # a point payload at the platform origin: centre of mass shifts, inertia grows
            c = p.com_vector * p.mass / m
            d = p.com_vector - c
            I = p.inertia_matrix + steiner(p.mass, d) + steiner(e.parameters["m_payload"], c)
            bodies["platform"] = replace(BodyInertia(m, tuple(c), tuple(map(tuple, I)), p.source))
    return bodies


@dataclass(frozen=True)
class SensorTransform:
    """What the sensor-hook effects do between the true state and the log: the encoder reads
    the true angle + ``offset``, the logged torque is the applied one / ``gain`` (the
    amplifier applies gain x the command, which is what is logged), stamped ``delay`` s late."""

    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gain: np.ndarray = field(default_factory=lambda: np.ones(3))
    delay: float = 0.0

    @classmethod
    def of(cls, effects) -> "SensorTransform":
        dq, k, d = np.zeros(3), np.ones(3), 0.0
        for e in effects:
            if e.id == "encoder_offset":
                dq += [e.parameters[f"dq{i}"] for i in (1, 2, 3)]
            elif e.id == "torque_gain":
                k *= [e.parameters[f"k{i}"] for i in (1, 2, 3)]
            elif e.id == "time_delay":
                d += e.parameters["delay"]
        return cls(dq, k, float(d))

    @property
    def moves_angles(self) -> bool:
        """Whether the true motion differs from the encoder's (an offset or a delay)."""
        return bool(self.delay) or bool(np.any(self.offset))

    def read(self, q_true) -> np.ndarray:
        return np.asarray(q_true, float) + self.offset

    def true_angles(self, q_read) -> np.ndarray:
        return np.asarray(q_read, float) - self.offset

    def logged(self, tau_applied) -> np.ndarray:
        return np.asarray(tau_applied, float) / self.gain


def gravity_with(g: np.ndarray, effects) -> np.ndarray:
    for e in effects:
        if e.id == "gravity_tilt":
            ax, ay = e.parameters["tilt_x"], e.parameters["tilt_y"]
            cx, sx, cy, sy = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay)
            Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
            Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
            g = Ry @ Rx @ g
    return g
