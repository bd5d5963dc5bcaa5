"""The immutable robot description: geometry, inertial parameters with frames, effects.

Parameters are reached by name only through :class:`ParameterView`, so an estimator never
needs to know how a description stores them; the names, units, bounds and families are
those of the registry (:mod:`deltabench.engines.model.parameters`): physical ``m_``, ``c_``, ``I_``
(inertia about the centre of mass), standard ``mc_``, ``Io_`` (first moment, inertia about the body
origin) and effect parameters. Body frames are those of
:mod:`deltabench.engines.model.kernels`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np

from deltabench.formats import format_id, validate

from . import parameters as registry
from .effects import Effect, apply_inertial_effects, gravity_with, joint_array
from .geometry import D3S800, GRAVITY, KINDS, Geometry
from .inertia import TENSOR_INDEX, BodyInertia, steiner
from .layout import PARAMS_PER_BODY

MASS_PROPERTIES_FORMAT = format_id("mass_properties")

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


def checked_geometry(data: dict, where: str) -> Geometry:
    """A stated geometry, refused (naming ``where``) when its home cannot serve."""
    from .scenario import geometry_problem

    g = Geometry.from_dict(data, where)
    why = None if g == D3S800 else geometry_problem(g)
    if why:
        raise ValueError(f"{where}.home: {why}")
    return g


# How far a forearm of a robot without rods may be from symmetric about its axis (relative to
# its inertia normal to the axis, and to its length for the centre of mass): its spin inertia
# is some 2000 times smaller than that, so an asymmetry turns it; a CAD tube is symmetric to
# round-off.
FREE_SPIN_TOLERANCE = 1e-6


# The forearm parameters a robot without rods does not have (free_spin_problem): off its
# axis, and its inertia across the axis named by one axis alone.
ASYMMETRIC_FOREARM = frozenset(f"{fam}_forearm_{a}" for fam in ("c", "mc") for a in "xz") | frozenset(
    f"{fam}_forearm_{e}" for fam in ("I", "Io") for e in ("xx", "xy", "xz", "yz", "zz"))


def free_spin_problem(forearm: BodyInertia, length: float = 1.0) -> str | None:
    """Why a forearm cannot turn freely about its ball-to-ball axis (y) without spinning:
    the engines and the fast path start it without spin, which stays so only when no force
    turns it (centre of mass on the axis, inertia the same about every axis normal to it)."""
    c, I = forearm.com_vector, forearm.inertia_matrix
    scale = max(I[0, 0], I[2, 2])
    off = {"com x": c[0], "com z": c[2]}
    asym = {"Ixx - Izz": I[0, 0] - I[2, 2], "Ixy": I[0, 1], "Ixz": I[0, 2], "Iyz": I[1, 2]}
    bad = [f"{k} {v:.3g} m" for k, v in off.items() if abs(v) > FREE_SPIN_TOLERANCE * length]
    bad += [f"{k} {v:.3g} kg m^2" for k, v in asym.items() if abs(v) > FREE_SPIN_TOLERANCE * scale]
    if not bad:
        return None
    return ("without connecting rods a forearm spins freely about its ball-to-ball axis (y), which deltabench "
            "models only for a forearm whose mass is symmetric about that axis (centre of mass on it, the "
            f"same inertia about every axis normal to it, to {FREE_SPIN_TOLERANCE:g} relative); got "
            + ", ".join(bad))


def symmetric_about_axis(forearm: BodyInertia) -> BodyInertia:
    """The forearm's mass made symmetric about its axis (y): centre of mass on it, one inertia
    normal to it (the mean of Ixx and Izz), no products. A robot without rods holds only this
    part (regressor.parameter_map): an estimate's realisation that moves Ixx alone keeps its
    base parameters, and no engine sees a spin the fast path cannot have."""
    I = forearm.inertia_matrix
    a = 0.5 * (I[0, 0] + I[2, 2])
    if forearm.com[0] == forearm.com[2] == 0.0 and I[0, 0] == I[2, 2] and not (I[0, 1] or I[0, 2] or I[1, 2]):
        return forearm
    return replace(forearm, com=(0.0, float(forearm.com[1]), 0.0),
                   inertia=((a, 0.0, 0.0), (0.0, float(I[1, 1]), 0.0), (0.0, 0.0, a)))


def bodies_from_records(recs: dict, geometry: Geometry, where: str) -> dict:
    """The bodies of a robot of this geometry from a file's records (every kind it has)."""
    missing = [k for k in geometry.kinds if k not in recs]
    if missing:
        raise ValueError(f"{where} lacks {missing}")
    if not geometry.rods and "rod" in recs:
        raise ValueError(f"{where}.rod: a robot without connecting rods (rods: false) has no rod body")
    bodies = {k: body_from_record(recs[k], f"{where}.{k}") for k in geometry.kinds}
    why = None if geometry.rods else free_spin_problem(bodies["forearm"], geometry.L_forearm)
    if why:
        raise ValueError(f"{where}.forearm: {why}")
    return bodies


def body_from_record(rec: dict, where: str) -> BodyInertia:
    for key in ("mass", "com", "inertia"):
        if key not in rec:
            raise ValueError(f"{where}: missing field '{key}'")
    about = rec.get("inertia_about", "com")
    com = np.asarray(rec["com"], dtype=float)
    I = np.asarray(rec["inertia"], dtype=float)
    if com.shape != (3,) or I.shape != (3, 3):
        raise ValueError(f"{where}: 'com' must have 3 values and 'inertia' be 3x3")
    try:
        mass = float(rec["mass"])
    except (TypeError, ValueError):
        raise ValueError(f"{where}: field 'mass' must be a number, got {rec['mass']!r}") from None
    if not (np.isfinite(mass) and mass > 0):
        raise ValueError(f"{where}: field 'mass' must be positive and finite, got {rec['mass']!r}")
    if about == "origin":
        I = I - steiner(mass, com)  # I_com = I_origin - m (|c|^2 1 - c c^T)
    elif about != "com":
        raise ValueError(f"{where}: 'inertia_about' must be 'com' or 'origin', got {about!r}")
    try:
        body = BodyInertia(mass, tuple(com), tuple(map(tuple, I)), rec.get("source", ""))
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    why = body.inconsistency()
    if why:
        raise ValueError(f"{where}: field 'inertia': {why}")
    return body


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
        missing = [k for k in self.kinds if k not in self.bodies]
        if missing:
            raise ValueError(f"RobotDescription: no inertial parameters for {missing}")
        extra = sorted(set(self.bodies) - set(self.kinds))
        if extra:
            raise ValueError(f"RobotDescription: bodies {extra}: a robot without connecting rods has none")
        if not self.geometry.rods:  # a forearm symmetric about its axis; round-off made exact
            why = free_spin_problem(self.bodies["forearm"], self.geometry.L_forearm)
            if why:
                raise ValueError(f"RobotDescription: forearm: {why}")
            object.__setattr__(self, "bodies", {**self.bodies, "forearm": symmetric_about_axis(self.bodies["forearm"])})

    @property
    def kinds(self) -> tuple[str, ...]:
        """The body kinds of this robot (no rod without connecting rods)."""
        return self.geometry.kinds

    def own(self, names) -> tuple[str, ...]:
        """The parameter names of ``names`` that this robot has (no rod parameters without rods)."""
        return tuple(n for n in names if registry.parameter(n).kind in (None, *self.kinds))

    def kind_standard(self, kind: str, bodies: dict | None = None) -> np.ndarray:
        """The standard parameters (10,) of one kind; zero for a kind the robot does not have."""
        bodies = self.bodies if bodies is None else bodies
        return bodies[kind].standard() if kind in bodies else np.zeros(PARAMS_PER_BODY)

    # -- construction -------------------------------------------------------------------
    @classmethod
    def from_file(cls, path=None, geometry: Geometry | None = None) -> "RobotDescription":
        """A mass-properties file (or an estimate's model.json). Its geometry, when it states
        one, is the robot's; ``geometry`` given as well must be that one."""
        path = Path(path) if path is not None else default_mass_properties_file()
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: cannot read mass properties: {exc}") from None
        validate(data, "mass_properties", str(path))  # a FormatError is a ValueError
        geo = data.get("geometry")
        stated = checked_geometry(geo, f"{path}: field geometry") if geo is not None else None
        if geometry is not None and stated is not None and stated != geometry:
            raise ValueError(f"{path}: field 'geometry': {stated.differences(geometry)}; the mass "
                             "properties of another robot cannot be used")
        geometry = geometry or stated or D3S800
        recs = data["bodies"]  # the schema holds every kind, each with mass, com and inertia
        bodies = bodies_from_records(recs, geometry, f"{path}: bodies")
        base = body_from_record(recs["base"], f"{path}: bodies.base") if "base" in recs else None
        return cls(geometry=geometry, bodies=bodies, base=base,
                   name=data.get("name", path.stem), source=str(path))

    @classmethod
    def from_dict(cls, data: dict, where: str = "description") -> "RobotDescription":
        """Inverse of :meth:`to_dict` (an estimated model saved in a results JSON)."""
        geo = data.get("geometry")
        geometry = checked_geometry(geo, f"{where}: field geometry") if geo is not None else D3S800
        bodies = bodies_from_records(data.get("bodies", {}), geometry, f"{where}: field bodies")
        effects = []
        for k, e in enumerate(data.get("effects", [])):
            try:
                effects.append(Effect(e["id"], dict(e.get("parameters", {})), tuple(e.get("joints", (1, 2, 3)))))
            except (KeyError, ValueError, TypeError) as exc:
                raise ValueError(f"{where}: effects[{k}]: {exc}") from None
        gx, gy, gz = (float(x) for x in data.get("gravity", GRAVITY))
        grav = (gx, gy, gz)
        return cls(geometry=geometry, bodies=bodies, gravity=grav, effects=tuple(effects),
                   name=data.get("name", "D3S-800"), source=data.get("source", where))

    @classmethod
    def paper(cls) -> "RobotDescription":
        return cls.from_file(PAPER_TABLE2_FILE)

    @classmethod
    def default(cls) -> "RobotDescription":
        return cls.from_file(None)

    @property
    def is_d3s800(self) -> bool:
        """The built-in robot's geometry (its paper's Table 2 and 3, its committed CAD apply)."""
        return self.geometry == D3S800

    @property
    def robot_name(self) -> str:
        """What a log's sidecar and a report call the robot: the D3S-800, or the robot file's name."""
        return "D3S-800" if self.is_d3s800 else self.name

    # -- variants ------------------------------------------------------------------------
    def with_params(self, values: dict | None = None, **kw) -> "RobotDescription":
        values = {**(values or {}), **kw}
        return ParameterView(list(values)).set(self, np.array(list(values.values()), float))

    def with_effects(self, *effects: Effect) -> "RobotDescription":
        return replace(self, effects=tuple(self.effects) + tuple(effects))

    def with_merged_effects(self, *effects: Effect) -> "RobotDescription":
        """with_effects, but an effect whose id the description already has is added into it
        (parameters summed; a torque gain multiplied), so no id appears twice."""
        current = list(self.effects)
        for e in effects:
            k = next((i for i, c in enumerate(current) if c.id == e.id), None)
            if k is None:
                current.append(e)
                continue
            old = current[k]
            if e.id == "torque_gain":
                pars = {n: old.parameters[n] * e.parameters[n] for n in old.parameters}
            else:
                pars = {n: old.parameters[n] + e.parameters[n] for n in old.parameters}
            joints = tuple(sorted(set(old.joints) | set(e.joints)))
            current[k] = Effect(e.id, pars, joints)
        return replace(self, effects=tuple(current))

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
        return np.concatenate([self.kind_standard(k, eff) for k in KINDS])

    def with_standard_parameters(self, pi, source: str = "") -> "RobotDescription":
        """The bodies of standard parameters pi (40,) (effects kept; inertial effects are
        not subtracted, so pass a pi without them). Refuses a body with no positive mass.
        Without rods pi is taken through regressor.parameter_map (what the robot's motion sees):
        a realisation that moves the forearm's Ixx alone moves its Ixx and Izz by half each."""
        from .regressor import parameter_map

        pi = np.asarray(pi, float)
        S = parameter_map(self.geometry)
        if S is not None:
            pi = S @ pi
        bodies = {}
        for i, k in enumerate(KINDS):
            if k not in self.kinds:
                continue
            try:
                bodies[k] = BodyInertia.from_standard(pi[PARAMS_PER_BODY * i:PARAMS_PER_BODY * (i + 1)],
                                                      source or self.bodies[k].source)
            except ValueError as exc:
                raise ValueError(f"standard parameters of the {k}: {exc}") from None
        return replace(self, bodies=bodies)

    def to_mass_properties(self, name: str | None = None, source: str | None = None) -> dict:
        """The file `--mass-properties` reads (MASS_PROPERTIES_FORMAT), inertias about the
        centre of mass; effects are not part of it."""
        bodies = {k: v.to_dict() for k, v in self.bodies.items()}
        if self.base is not None:
            bodies["base"] = self.base.to_dict()
        return {"format": MASS_PROPERTIES_FORMAT, "name": name or self.name, "source": source or self.source,
                "units": {"mass": "kg", "length": "m", "inertia": "kg m^2"},
                "frames": "body frames of deltabench.engines.model.kernels (arm: origin at the motor joint, "
                          "x toward the elbow, y = motor axis; forearm: origin mid-way, y along it; rod: "
                          "origin mid-way, x along it; platform: origin at P, base axes)",
                "geometry": self.geometry.to_dict(), "bodies": bodies}

    def gravity_vector(self) -> np.ndarray:
        return gravity_with(np.asarray(self.gravity, dtype=float), self.effects)

    def joint_effects(self) -> np.ndarray:
        """[J_rotor(3), b_visc(3), f_coulomb(3), coulomb velocity scale] for the kernels."""
        return joint_array(self.effects)

    def effect_value(self, name: str, default: float | None = None) -> float:
        """The value of an effect parameter (b1, m_payload, ...); ``default`` when no effect
        of the description has it (KeyError when default is None)."""
        for e in self.effects:
            if name in e.parameters:
                return float(e.parameters[name])
        if default is None:
            raise KeyError(f"unknown parameter {name!r}: neither an inertial parameter nor one of the "
                           f"description's effects ({[e.id for e in self.effects]})")
        return float(default)

    def moving_mass(self) -> float:
        eff = self.effective_bodies()
        rods = 6 * eff["rod"].mass if "rod" in eff else 0.0
        return 3 * eff["arm"].mass + 6 * eff["forearm"].mass + rods + eff["platform"].mass

    def to_dict(self) -> dict:
        return {"name": self.name, "source": self.source, "geometry": self.geometry.to_dict(),
                "gravity": list(self.gravity),
                "bodies": {k: v.to_dict() for k, v in self.bodies.items()},
                "effects": [e.to_dict() for e in self.effects]}


class ParameterView:
    """Maps a list of parameter names (the registry's) to a vector and back.

    A kind named through standard parameters (``mc_``, ``Io_``) is set in standard coordinates: its
    other standard parameters are held, so ``m_<kind>`` then moves the mass at fixed first
    moment and inertia about the origin. Otherwise ``m_<kind>`` moves the mass at fixed centre
    of mass and inertia about it."""

    def __init__(self, names):
        self.names = registry.check_names(names, "ParameterView")
        self.params = [registry.parameter(n) for n in self.names]
        self.standard_kinds = {p.kind for p in self.params if p.family in ("mc", "Io")}

    def _require_kinds(self, desc: RobotDescription) -> None:
        absent = [p.name for p in self.params if p.kind is not None and p.kind not in desc.kinds]
        if absent:
            raise ValueError(f"parameters {absent}: the robot {desc.robot_name} has no {absent[0].split('_')[1]} "
                             "body (a robot without connecting rods)")
        asym = [] if desc.geometry.rods else [p.name for p in self.params if p.name in ASYMMETRIC_FOREARM]
        if asym:
            raise ValueError(f"parameters {asym}: without connecting rods the forearm's mass is symmetric about its "
                             "axis (it spins freely about it): no centre of mass off the axis, no products of "
                             "inertia, and one inertia across the axis (xx = zz) that no named parameter holds "
                             "alone; the base parameters (the default estimate) hold it")

    def get(self, desc: RobotDescription) -> np.ndarray:
        self._require_kinds(desc)
        out = []
        for p in self.params:
            if p.family == "effect":
                out.append(desc.effect_value(p.name))
                continue
            b = desc.bodies[p.kind]
            if p.family == "m":
                out.append(b.mass)
            elif p.family == "c":
                out.append(b.com[p.slot])
            elif p.family == "I":
                i, j = TENSOR_INDEX[p.name.rsplit("_", 1)[1]]
                out.append(b.inertia[i][j])
            else:
                out.append(b.standard()[p.body_column])
        return np.array(out, dtype=float)

    def dynamic(self, desc: RobotDescription, values):
        """The DynamicParameters of ``desc`` with these values, for any values (a negative
        mass included): what the reduced dynamics see, without building bodies. Inertial
        effects (a payload at the platform origin) are applied, as standard_parameters does."""
        from .inertia import entries

        values = np.asarray(values, dtype=float).ravel()
        if values.shape != (len(self.names),):
            raise ValueError(f"ParameterView: expected {len(self.names)} values, got {values.shape}")
        phys = {k: [b.mass, b.com_vector.copy(), b.inertia_matrix.copy()] for k, b in desc.bodies.items()}
        self._require_kinds(desc)
        std = {k: desc.bodies[k].standard() for k in self.standard_kinds}
        eff = {}
        for p, v in zip(self.params, values):
            if p.family == "effect":
                eff[p.name] = v
            elif p.kind in self.standard_kinds:
                std[p.kind][p.body_column] = v
            elif p.family == "m":
                phys[p.kind][0] = v
            elif p.family == "c":
                phys[p.kind][1][p.slot] = v
            else:
                idx = TENSOR_INDEX[p.name.rsplit("_", 1)[1]]
                phys[p.kind][2][idx] = phys[p.kind][2][idx[::-1]] = v
        per_body = []
        for k in KINDS:
            if k in std:
                per_body.append(std[k])
            elif k not in phys:
                per_body.append(np.zeros(PARAMS_PER_BODY))
            else:
                m, c, Ic = phys[k]
                per_body.append(np.concatenate([[m], m * c, entries(Ic + steiner(m, c))]))
        pi = np.concatenate(per_body)
        effects = list(desc.effects)
        for n, v in eff.items():
            effects = _set_effect_value(effects, n, float(v))
        pi[KINDS.index("platform") * PARAMS_PER_BODY] += sum(e.parameters["m_payload"] for e in effects
                                                             if e.id == "payload_mass")
        return DynamicParameters(pi, gravity_with(np.asarray(desc.gravity, float), effects), joint_array(effects))

    def set(self, desc: RobotDescription, values) -> RobotDescription:
        values = np.asarray(values, dtype=float).ravel()
        if values.shape != (len(self.names),):
            raise ValueError(f"ParameterView: expected {len(self.names)} values, got {values.shape}")
        self._require_kinds(desc)
        bodies = dict(desc.bodies)
        effects = list(desc.effects)
        std = {k: bodies[k].standard() for k in self.standard_kinds}
        for p, v in zip(self.params, values):
            if not np.isfinite(v):
                raise ValueError(f"parameter {p.name}: non-finite value {v!r}")
            if p.family == "effect":
                effects = _set_effect_value(effects, p.name, float(v))
            elif p.kind in self.standard_kinds:
                std[p.kind][p.body_column] = v
            else:
                b = bodies[p.kind]
                if p.family == "m":
                    if not v > 0:
                        raise ValueError(f"parameter {p.name}: a mass must be positive, got {v!r}")
                    bodies[p.kind] = replace(b, mass=float(v))
                elif p.family == "c":
                    c = list(b.com)
                    c[p.entry] = float(v)
                    bodies[p.kind] = replace(b, com=tuple(c))
                else:
                    I = np.array(b.inertia)
                    idx = TENSOR_INDEX[p.name.rsplit("_", 1)[1]]
                    I[idx] = I[idx[::-1]] = v
                    bodies[p.kind] = replace(b, inertia=tuple(map(tuple, I)))
        for k, sp in std.items():
            try:
                bodies[k] = BodyInertia.from_standard(sp, bodies[k].source)
            except ValueError as exc:
                raise ValueError(f"standard parameters of the {k}: {exc}") from None
        return replace(desc, bodies=bodies, effects=tuple(effects))


def _set_effect_value(effects, pname, value):
    for k, e in enumerate(effects):
        if pname in e.parameters:
            effects[k] = replace(e, parameters={**e.parameters, pname: value})
            return effects
    raise KeyError(f"unknown parameter {pname!r}")


@dataclass(frozen=True)
class DynamicParameters:
    """What the dynamics read from a description: standard parameters pi (40,), gravity (3,)
    and the packed joint-effect array (effects.joint_array). A pi need not belong to a
    physical robot (a base-parameter realisation): engines that integrate the reduced
    equations accept it, body-based engines need a description."""

    pi: np.ndarray
    gravity: np.ndarray
    joint: np.ndarray

    @classmethod
    def of(cls, description: RobotDescription) -> "DynamicParameters":
        return cls(description.standard_parameters(), description.gravity_vector(), description.joint_effects())
