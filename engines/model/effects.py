"""Named effects (spec/measurement-format.md) and the hooks through which engines carry them.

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

import numpy as np

# id -> (hook, {parameter: unit}, per_joint)
EFFECTS: dict[str, tuple[str, dict[str, str], bool]] = {
    "viscous_friction": ("joint", {f"b{i}": "N m s/rad" for i in (1, 2, 3)}, True),
    "coulomb_friction": ("joint", {f"fc{i}": "N m" for i in (1, 2, 3)}, True),
    "rotor_inertia": ("joint", {f"J{i}": "kg m^2" for i in (1, 2, 3)}, True),
    "payload_mass": ("inertial", {"m_payload": "kg"}, False),
    "gravity_tilt": ("gravity", {"tilt_x": "rad", "tilt_y": "rad"}, False),
    "encoder_offset": ("sensor", {f"dq{i}": "rad" for i in (1, 2, 3)}, True),
    "torque_gain": ("sensor", {f"k{i}": "1" for i in (1, 2, 3)}, True),
    "time_delay": ("sensor", {"delay": "s"}, False),
}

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
        units = EFFECTS[self.id][1]
        unknown = set(self.parameters) - set(units)
        if unknown:
            raise ValueError(f"effect {self.id}: unknown parameters {sorted(unknown)}; "
                             f"expected some of {sorted(units)}")
        full = {k: 0.0 for k in units}
        if self.id == "torque_gain":
            full = {k: 1.0 for k in units}
        for k, v in self.parameters.items():
            if not np.isfinite(float(v)):
                raise ValueError(f"effect {self.id}: parameter {k} is not finite ({v!r})")
            full[k] = float(v)
        object.__setattr__(self, "parameters", full)

    @property
    def hook(self) -> str:
        return EFFECTS[self.id][0]

    @property
    def units(self) -> dict[str, str]:
        return dict(EFFECTS[self.id][1])

    def to_dict(self) -> dict:
        return {"id": self.id, "joints": list(self.joints), "parameters": dict(self.parameters),
                "units": self.units}


def joint_array(effects) -> np.ndarray:
    """[J_rotor(3), b_visc(3), f_coulomb(3), coulomb velocity scale]."""
    out = np.zeros(10)
    out[9] = COULOMB_VELOCITY_SCALE
    slot = {"rotor_inertia": (0, "J"), "viscous_friction": (3, "b"), "coulomb_friction": (6, "fc")}
    for e in effects:
        if e.id in slot:
            base, prefix = slot[e.id]
            for i in range(3):
                out[base + i] += e.parameters[f"{prefix}{i + 1}"]
    return out


def joint_torque(effects, qd, qdd) -> np.ndarray:
    """Torque the joint effects take from the drive (so tau_drive = tau_rigid + this)."""
    ja = joint_array(effects)
    return ja[0:3] * np.asarray(qdd, float) + friction(ja, qd)


def has_friction(ja) -> bool:
    """Whether a joint array (joint_array) carries viscous or Coulomb friction."""
    return bool(np.any(ja[3:9] != 0.0))


def friction(ja, qd):
    """Viscous + Coulomb torque the joints take from the drive at joint velocities qd (..., 3),
    from a joint array (joint_array)."""
    qd = np.asarray(qd, float)
    return ja[3:6] * qd + ja[6:9] * np.tanh(qd / ja[9])


def friction_at(ja, joint: int, qd: float) -> float:
    """friction() of one joint (index 0-2) at a scalar velocity: the per-step engine loops."""
    return float(ja[3 + joint] * qd + ja[6 + joint] * np.tanh(qd / ja[9]))


def apply_inertial_effects(bodies: dict, effects) -> dict:
    from .description import BodyInertia  # local: description imports this module

    for e in effects:
        if e.id == "payload_mass" and e.parameters["m_payload"] != 0.0:
            p = bodies["platform"]
            m = p.mass + e.parameters["m_payload"]
            # a point payload at the platform origin: centre of mass shifts, inertia grows
            c = p.com_vector * p.mass / m
            d = p.com_vector - c
            I = p.inertia_matrix + p.mass * (d @ d * np.eye(3) - np.outer(d, d)) \
                + e.parameters["m_payload"] * (c @ c * np.eye(3) - np.outer(c, c))
            bodies["platform"] = replace(BodyInertia(m, tuple(c), tuple(map(tuple, I)), p.source))
    return bodies


def gravity_with(g: np.ndarray, effects) -> np.ndarray:
    for e in effects:
        if e.id == "gravity_tilt":
            ax, ay = e.parameters["tilt_x"], e.parameters["tilt_y"]
            cx, sx, cy, sy = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay)
            Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
            Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
            g = Ry @ Rx @ g
    return g
