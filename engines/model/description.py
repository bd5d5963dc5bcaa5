"""The immutable robot description: geometry, inertial parameters with frames, effects.

Parameters are reached by name only through :class:`ParameterView`, so an estimator never
needs to know how a description stores them:

    m_<kind>                      mass of one body of that kind, kg
    c_<kind>_<x|y|z>              centre of mass in the body frame, m
    I_<kind>_<xx|xy|xz|yy|yz|zz>  inertia about the centre of mass, body axes, kg m^2
    <effect parameter>            e.g. b1 of viscous_friction (see effects.EFFECTS)

with kind in arm, forearm, rod, platform (spec/measurement-format.md). Body frames are
those of :mod:`deltabench.engines.model.kernels`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np

from .effects import Effect, apply_inertial_effects, gravity_with, joint_array
from .geometry import D3S800, GRAVITY, KINDS, Geometry

MASS_PROPERTIES_FORMAT = "deltabench.mass_properties/1"
TENSOR_INDEX = {"xx": (0, 0), "xy": (0, 1), "xz": (0, 2), "yy": (1, 1), "yz": (1, 2), "zz": (2, 2)}

# Paper Table 3: mass estimation, initial -> estimated (kg).
PAPER_TABLE3 = {
    "m_arm": (3.0, 3.19), "m_forearm": (1.65, 1.36), "m_rod": (0.2, 0.3), "m_platform": (0.9, 1.09),
}


def _data_path(name: str) -> Path:
    return Path(str(resources.files("deltabench.engines.model") / "data" / name))


PAPER_TABLE2_FILE = _data_path("paper_table2.json")


def default_mass_properties_file() -> Path:
    """The CAD-derived file once `deltabench cad` has produced it, else Table 2."""
    cad_file = Path(str(resources.files("deltabench.cad") / "mass_properties.json"))
    return cad_file if cad_file.exists() else PAPER_TABLE2_FILE


@dataclass(frozen=True)
class BodyInertia:
    """Inertial parameters of one body kind: mass (kg), centre of mass (m) and inertia about
    the centre of mass (kg m^2), both in the body frame of the kernels."""

    mass: float
    com: tuple[float, float, float]
    inertia: tuple[tuple[float, float, float], ...]
    source: str = ""

    def __post_init__(self) -> None:
        I = self.inertia_matrix
        if not np.isfinite(self.mass) or self.mass <= 0:
            raise ValueError(f"mass must be positive and finite, got {self.mass!r} ({self.source})")
        if not np.all(np.isfinite(self.com_vector)) or not np.all(np.isfinite(I)):
            raise ValueError(f"non-finite centre of mass or inertia ({self.source})")
        if not np.allclose(I, I.T, atol=1e-15, rtol=1e-12):
            raise ValueError(f"inertia tensor is not symmetric ({self.source})")

    @property
    def com_vector(self) -> np.ndarray:
        return np.asarray(self.com, dtype=float)

    @property
    def inertia_matrix(self) -> np.ndarray:
        return np.asarray(self.inertia, dtype=float)

    def physically_consistent(self) -> bool:
        """Positive mass and a positive-definite inertia that obeys the triangle inequality."""
        ev = np.linalg.eigvalsh(self.inertia_matrix)
        return bool(self.mass > 0 and ev.min() > 0 and 2 * ev.max() <= ev.sum() * (1 + 1e-12))

    def inertia_about(self, point) -> np.ndarray:
        """Inertia about a body-frame point (parallel-axis theorem)."""
        d = self.com_vector - np.asarray(point, dtype=float)
        return self.inertia_matrix + self.mass * (d @ d * np.eye(3) - np.outer(d, d))

    def standard(self) -> np.ndarray:
        """[m, m c (3), I_origin (xx xy xz yy yz zz)]: the parameters torques are linear in."""
        Io = self.inertia_about(np.zeros(3))
        return np.array([self.mass, *(self.mass * self.com_vector),
                         Io[0, 0], Io[0, 1], Io[0, 2], Io[1, 1], Io[1, 2], Io[2, 2]])

    @classmethod
    def from_standard(cls, p, source: str = "") -> "BodyInertia":
        m = float(p[0])
        c = np.asarray(p[1:4], dtype=float) / m
        Io = np.array([[p[4], p[5], p[6]], [p[5], p[7], p[8]], [p[6], p[8], p[9]]], dtype=float)
        Ic = Io - m * (c @ c * np.eye(3) - np.outer(c, c))
        return cls(m, tuple(c), tuple(map(tuple, Ic)), source)

    def to_dict(self) -> dict:
        return {"mass": self.mass, "com": list(self.com),
                "inertia": [list(r) for r in self.inertia], "inertia_about": "com",
                "source": self.source}


def _body_from_record(rec: dict, where: str) -> BodyInertia:
    for key in ("mass", "com", "inertia"):
        if key not in rec:
            raise ValueError(f"{where}: missing field '{key}'")
    about = rec.get("inertia_about", "com")
    com = np.asarray(rec["com"], dtype=float)
    I = np.asarray(rec["inertia"], dtype=float)
    if com.shape != (3,) or I.shape != (3, 3):
        raise ValueError(f"{where}: 'com' must have 3 values and 'inertia' be 3x3")
    mass = float(rec["mass"])
    if about == "origin":
        # I_com = I_origin - m (|c|^2 1 - c c^T)
        I = I - mass * (com @ com * np.eye(3) - np.outer(com, com))
    elif about != "com":
        raise ValueError(f"{where}: 'inertia_about' must be 'com' or 'origin', got {about!r}")
    try:
        return BodyInertia(mass, tuple(com), tuple(map(tuple, I)), rec.get("source", ""))
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class RobotDescription:
    """Everything an engine needs to build the D3S-800: immutable; derive variants with
    :meth:`with_params`, :meth:`with_effects` or :func:`dataclasses.replace`."""

    geometry: Geometry = D3S800
    bodies: dict = field(default_factory=dict)  # kind -> BodyInertia
    base: BodyInertia | None = None
    gravity: tuple[float, float, float] = tuple(GRAVITY)
    effects: tuple[Effect, ...] = ()
    name: str = "D3S-800"
    source: str = ""

    def __post_init__(self) -> None:
        missing = [k for k in KINDS if k not in self.bodies]
        if missing:
            raise ValueError(f"RobotDescription: no inertial parameters for {missing}")

    # -- construction -------------------------------------------------------------------
    @classmethod
    def from_file(cls, path=None, geometry: Geometry = D3S800) -> "RobotDescription":
        path = Path(path) if path is not None else default_mass_properties_file()
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: cannot read mass properties: {exc}") from None
        if data.get("format") != MASS_PROPERTIES_FORMAT:
            raise ValueError(f"{path}: field 'format' must be {MASS_PROPERTIES_FORMAT!r}")
        recs = data.get("bodies", {})
        bodies = {k: _body_from_record(recs[k], f"{path}: bodies.{k}") if k in recs else None
                  for k in KINDS}
        missing = [k for k, v in bodies.items() if v is None]
        if missing:
            raise ValueError(f"{path}: field 'bodies' lacks {missing}")
        base = _body_from_record(recs["base"], f"{path}: bodies.base") if "base" in recs else None
        return cls(geometry=geometry, bodies=bodies, base=base,
                   name=data.get("name", path.stem), source=str(path))

    @classmethod
    def from_dict(cls, data: dict, where: str = "description") -> "RobotDescription":
        """Inverse of :meth:`to_dict` (an estimated model saved in a results JSON)."""
        geo = data.get("geometry")
        if geo is not None and geo != D3S800.to_dict():
            raise ValueError(f"{where}: field 'geometry' differs from the D3S-800's; only the "
                             "D3S-800 geometry is supported")
        recs = data.get("bodies", {})
        missing = [k for k in KINDS if k not in recs]
        if missing:
            raise ValueError(f"{where}: field 'bodies' lacks {missing}")
        bodies = {k: _body_from_record(recs[k], f"{where}: bodies.{k}") for k in KINDS}
        effects = []
        for k, e in enumerate(data.get("effects", [])):
            try:
                effects.append(Effect(e["id"], dict(e.get("parameters", {})), tuple(e.get("joints", (1, 2, 3)))))
            except (KeyError, ValueError, TypeError) as exc:
                raise ValueError(f"{where}: effects[{k}]: {exc}") from None
        grav = tuple(float(x) for x in data.get("gravity", GRAVITY))
        return cls(bodies=bodies, gravity=grav, effects=tuple(effects), name=data.get("name", "D3S-800"),
                   source=data.get("source", where))

    @classmethod
    def paper(cls) -> "RobotDescription":
        return cls.from_file(PAPER_TABLE2_FILE)

    @classmethod
    def default(cls) -> "RobotDescription":
        return cls.from_file(None)

    # -- variants ------------------------------------------------------------------------
    def with_params(self, values: dict | None = None, **kw) -> "RobotDescription":
        values = {**(values or {}), **kw}
        return ParameterView(list(values)).set(self, np.array(list(values.values()), float))

    def with_effects(self, *effects: Effect) -> "RobotDescription":
        return replace(self, effects=tuple(self.effects) + tuple(effects))

    def with_masses(self, masses: dict) -> "RobotDescription":
        """Change masses keeping each body's centre of mass and inertia about it."""
        return self.with_params({f"m_{k}": v for k, v in masses.items()})

    # -- what engines read ---------------------------------------------------------------
    def effective_bodies(self) -> dict:
        """Body inertias with inertial effects (payload) applied."""
        return apply_inertial_effects(dict(self.bodies), self.effects)

    def standard_parameters(self) -> np.ndarray:
        """pi (40,): [m, m c, I_origin] per kind in the kernel order, effects applied."""
        eff = self.effective_bodies()
        return np.concatenate([eff[k].standard() for k in KINDS])

    def gravity_vector(self) -> np.ndarray:
        return gravity_with(np.asarray(self.gravity, dtype=float), self.effects)

    def joint_effects(self) -> np.ndarray:
        """[J_rotor(3), b_visc(3), f_coulomb(3), coulomb velocity scale] for the kernels."""
        return joint_array(self.effects)

    def moving_mass(self) -> float:
        eff = self.effective_bodies()
        return 3 * eff["arm"].mass + 6 * eff["forearm"].mass + 6 * eff["rod"].mass + eff["platform"].mass

    def to_dict(self) -> dict:
        return {"name": self.name, "source": self.source, "geometry": self.geometry.to_dict(),
                "gravity": list(self.gravity),
                "bodies": {k: v.to_dict() for k, v in self.bodies.items()},
                "effects": [e.to_dict() for e in self.effects]}


class ParameterView:
    """Maps a list of parameter names to a vector and back (see module docstring)."""

    def __init__(self, names):
        self.names = list(names)
        for n in self.names:
            self._locate(n)

    @staticmethod
    def _locate(name: str):
        parts = name.split("_")
        if parts[0] in ("m", "c", "I") and len(parts) >= 2 and parts[1] in KINDS:
            kind = parts[1]
            if parts[0] == "m" and len(parts) == 2:
                return ("m", kind, None)
            if parts[0] == "c" and len(parts) == 3 and parts[2] in "xyz" and len(parts[2]) == 1:
                return ("c", kind, "xyz".index(parts[2]))
            if parts[0] == "I" and len(parts) == 3 and parts[2] in TENSOR_INDEX:
                return ("I", kind, TENSOR_INDEX[parts[2]])
        return ("effect", name, None)

    def get(self, desc: RobotDescription) -> np.ndarray:
        out = []
        for n in self.names:
            what, key, idx = self._locate(n)
            if what == "effect":
                out.append(_effect_value(desc, key))
                continue
            b = desc.bodies[key]
            out.append(b.mass if what == "m" else b.com[idx] if what == "c" else b.inertia[idx[0]][idx[1]])
        return np.array(out, dtype=float)

    def set(self, desc: RobotDescription, values) -> RobotDescription:
        values = np.asarray(values, dtype=float).ravel()
        if values.shape != (len(self.names),):
            raise ValueError(f"ParameterView: expected {len(self.names)} values, got {values.shape}")
        bodies = dict(desc.bodies)
        effects = list(desc.effects)
        for n, v in zip(self.names, values):
            if not np.isfinite(v):
                raise ValueError(f"parameter {n}: non-finite value {v!r}")
            what, key, idx = self._locate(n)
            if what == "effect":
                effects = _set_effect_value(effects, key, float(v))
                continue
            b = bodies[key]
            if what == "m":
                bodies[key] = replace(b, mass=float(v))
            elif what == "c":
                c = list(b.com)
                c[idx] = float(v)
                bodies[key] = replace(b, com=tuple(c))
            else:
                I = np.array(b.inertia)
                I[idx] = I[idx[::-1]] = v
                bodies[key] = replace(b, inertia=tuple(map(tuple, I)))
        return replace(desc, bodies=bodies, effects=tuple(effects))


def _effect_value(desc, pname):
    for e in desc.effects:
        if pname in e.parameters:
            return float(e.parameters[pname])
    raise KeyError(f"unknown parameter {pname!r}: neither an inertial parameter nor one of the "
                   f"description's effects ({[e.id for e in desc.effects]})")


def _set_effect_value(effects, pname, value):
    for k, e in enumerate(effects):
        if pname in e.parameters:
            effects[k] = replace(e, parameters={**e.parameters, pname: value})
            return effects
    raise KeyError(f"unknown parameter {pname!r}")
