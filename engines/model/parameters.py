"""The parameter registry: one record per parameter name.

Everything that reaches a parameter by name -- the description's view, IDIM, output error,
the diagnosis, uncertainty and the reports -- reads its unit, bounds, neutral value and
linearity here, so no module parses names of its own.

Body parameters, per kind in arm, forearm, rod, platform (docs/formats/measurement.md), in the
body frames of the description (arm: origin on the motor axis; forearm and rod: mid-way;
platform: at P, base axes):

    physical   m_<kind> (kg), c_<kind>_<x|y|z> (m), I_<kind>_<xx|xy|xz|yy|yz|zz> (kg m^2,
               about the centre of mass)
    standard   m_<kind>, mc_<kind>_<x|y|z> (kg m, first moment m c), Io_<kind>_<..> (kg m^2,
               about the body-frame origin): the drive torques are linear in these

and the parameters of the named effects (effects.EFFECTS: b1, fc2, J3, m_payload, ...).
A kind is set either physically (m with c and I_c held, or c and I themselves) or in
standard coordinates (m with m c and I_o held), never both in one view.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .effects import EFFECTS, JOINT_SLOTS
from .geometry import KINDS
from .inertia import TENSOR_ENTRIES
from .layout import PARAMS_PER_BODY

AXES = ("x", "y", "z")
N_STANDARD = len(KINDS) * PARAMS_PER_BODY  # the standard parameters of the four body kinds
# families: m mass; c centre of mass; I inertia about it; mc first moment; Io inertia about
# the body-frame origin; effect
PHYSICAL = ("m", "c", "I")
STANDARD = ("m", "mc", "Io")
UNITS = {"m": "kg", "c": "m", "I": "kg m^2", "mc": "kg m", "Io": "kg m^2"}
WORDS = {"m": "mass", "c": "centre of mass", "I": "inertia about the centre of mass",
         "mc": "first moment", "Io": "inertia about the body origin"}


@dataclass(frozen=True)
class Parameter:
    name: str
    family: str  # m, c, I, mc, Io or effect
    unit: str
    lower: float
    upper: float
    linear: bool  # drive torques are affine in it (the others held)
    kind: str | None = None  # body kind
    slot: int | None = None  # axis (c, mc) or tensor entry (I, Io) index
    effect: str | None = None  # effect id
    neutral: float | None = None  # the value meaning "absent" (effects)
    scale: float | None = None  # typical size; None: take it from the value

    @property
    def words(self) -> str:
        if self.effect is not None:
            return f"{self.effect} {self.name}"
        axis = "" if self.slot is None else " " + (AXES[self.slot] if self.family in ("c", "mc")
                                                   else TENSOR_ENTRIES[self.slot])
        return f"{self.kind} {WORDS[self.family]}{axis}"

    @property
    def standard_index(self) -> int | None:
        """Column in the 40 standard parameters (kernels' order), or None."""
        if self.family == "m":
            return KINDS.index(self.kind) * PARAMS_PER_BODY
        if self.family == "mc" and self.slot is not None:
            return KINDS.index(self.kind) * PARAMS_PER_BODY + 1 + self.slot
        if self.family == "Io" and self.slot is not None:
            return KINDS.index(self.kind) * PARAMS_PER_BODY + 4 + self.slot
        return None

    @property
    def body_column(self) -> int:
        """Column among its body's PARAMS_PER_BODY standard parameters (m, mc, Io only)."""
        i = self.standard_index
        if i is None:
            raise ValueError(f"parameter {self.name} is not a standard parameter")
        return i % PARAMS_PER_BODY

    @property
    def entry(self) -> int:
        """The axis or tensor entry of a parameter that has one (c, mc, I, Io, per-joint effects)."""
        if self.slot is None:
            raise ValueError(f"parameter {self.name} has no axis or entry")
        return self.slot

    @property
    def joint_array_index(self) -> int:
        """Index in the packed joint-effect array (layout.py) of a per-joint effect parameter."""
        if self.effect not in JOINT_SLOTS or self.slot is None:
            raise ValueError(f"parameter {self.name} is not a per-joint effect")
        return JOINT_SLOTS[self.effect][0].start + self.slot

    def clip_note(self, value: float) -> str | None:
        """A one-line note when ``value`` sits on a bound (within 1e-9 of its span)."""
        for b, side in ((self.lower, "lower"), (self.upper, "upper")):
            if np.isfinite(b) and abs(value - b) <= 1e-9 * max(1.0, abs(b)):
                return f"{self.name} = {value:.6g} {self.unit} is on its {side} bound {b:g}"
        return None


def _body_parameters():
    out = []
    for k in KINDS:
        # a mass is never zero: the bound is open, and estimators stop a small step above it
        out.append(Parameter(f"m_{k}", "m", "kg", 0.0, np.inf, True, k))
        for a, ax in enumerate(AXES):
            out.append(Parameter(f"c_{k}_{ax}", "c", "m", -np.inf, np.inf, False, k, a))
            out.append(Parameter(f"mc_{k}_{ax}", "mc", "kg m", -np.inf, np.inf, True, k, a))
        for e, ent in enumerate(TENSOR_ENTRIES):
            diagonal = ent[0] == ent[1]
            lo = 0.0 if diagonal else -np.inf
            out.append(Parameter(f"I_{k}_{ent}", "I", "kg m^2", lo, np.inf, True, k, e))
            out.append(Parameter(f"Io_{k}_{ent}", "Io", "kg m^2", lo, np.inf, True, k, e))
    return out


def _effect_parameters():
    out = []
    for eid, spec in EFFECTS.items():
        for n, unit in spec.units.items():
            slot = int(n[-1]) - 1 if spec.per_joint else None
            out.append(Parameter(n, "effect", unit, spec.bounds[0], spec.bounds[1], spec.linear,
                                 slot=slot, effect=eid, neutral=spec.neutral, scale=spec.scale))
    return out


REGISTRY: dict[str, Parameter] = {p.name: p for p in _body_parameters() + _effect_parameters()}


def parameter(name: str) -> Parameter:
    try:
        return REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown parameter {name!r}: expected m_<kind>, c_<kind>_<x|y|z>, "
                       f"I_<kind>_<xx..zz>, mc_<kind>_<x|y|z>, Io_<kind>_<xx..zz> (kind one of "
                       f"{', '.join(KINDS)}) or an effect parameter ({', '.join(sorted(effect_names()))})") from None


def check_names(names, where: str = "parameters") -> list[str]:
    """The names, each known to the registry, no repeats, at most one family per kind."""
    names = list(names)
    for n in names:
        parameter(n)
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"{where}: parameter(s) named twice: {dup}")
    for k in KINDS:
        fams = {REGISTRY[n].family for n in names if REGISTRY[n].kind == k}
        if fams & {"c", "I"} and fams & {"mc", "Io"}:
            raise ValueError(f"{where}: the {k} is set both physically (c_, I_) and in standard "
                             "coordinates (mc_, Io_); use one")
    return names


@lru_cache(maxsize=None)
def effect_names() -> tuple[str, ...]:
    return tuple(n for n, p in REGISTRY.items() if p.family == "effect")


def standard_names() -> list[str]:
    """The 40 standard parameters in the kernels' order: per kind [m, mc (3), Io (6)]."""
    out = []
    for k in KINDS:
        out += [f"m_{k}"] + [f"mc_{k}_{a}" for a in AXES] + [f"Io_{k}_{e}" for e in TENSOR_ENTRIES]
    return out


def unit(name: str) -> str:
    return parameter(name).unit


def bounds(names) -> tuple[np.ndarray, np.ndarray]:
    ps = [parameter(n) for n in names]
    return np.array([p.lower for p in ps]), np.array([p.upper for p in ps])


def neutral(name: str) -> float:
    """The value that means "no effect" (0, or 1 for a gain)."""
    p = parameter(name)
    if p.neutral is None:
        raise ValueError(f"{name} is a body parameter: it has no neutral value")
    return p.neutral


def scale(name: str, value: float | None = None) -> float:
    """A typical size: the registry's for effect parameters, else |value| (or 0.1)."""
    p = parameter(name)
    if p.scale is not None:
        return p.scale
    return abs(value) if value else 0.1


def affine(names) -> bool:
    """True when the drive torques are affine in these parameters together, so one linear
    solve is exact: every parameter linear on its own and no centre of mass among them (I_o
    holds m |c|^2), which also makes a mass with its centre of mass held (m c, I_o linear in m)
    and with its own inertia about the centre of mass (I_o = I_c + m D(c)) affine."""
    return all(parameter(n).linear for n in names)


def kinds_of(names) -> list[str]:
    return [k for k in KINDS if any(REGISTRY[n].kind == k for n in names)]
