"""Dimensions and materials of the CAD parts: the one place they are written.

The joint positions come from the geometry (deltabench.engines.model.geometry); what is
chosen here is what the geometry leaves open: cross-sections, hubs, sockets and materials.
Lengths in millimetres (the unit the STEP files declare), densities in kg/m^3. The classes'
defaults are the D3S-800's parts; ``for_geometry`` sizes the parts of any Clavel delta from
them (SECTION_SCALE).

The section sizes were chosen so that, with the named real material, each part's mass is
within 2 % of Table 2 and its inertia as close to Table 2 as a plausible part allows (the
achieved values and their differences are in cad_vs_table2.md, written by `deltabench cad`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

from deltabench.engines.model.geometry import D3S800, Geometry

MM = 1000.0  # mm per m

MATERIALS = {
    "aluminium 6082-T6": 2700.0,
    "steel S355": 7850.0,
    "steel 42CrMo4": 7850.0,
}


@dataclass(frozen=True)
class ArmParams:
    """Motor hub (cylinder on the motor axis), a rectangular beam to the elbow, the elbow
    cross-bar on the axis of the two upper balls and the two ball studs."""

    length: float = D3S800.L_arm * MM  # motor axis to elbow centre
    ball_spacing: float = D3S800.w * MM
    hub_radius: float = 22.25
    hub_length: float = 189.38
    beam_width: float = 40.0  # along the motor axis (y)
    beam_height: float = 94.98  # z
    beam_wall: float = 8.59  # hollow rectangular section
    elbow_radius: float = 16.0
    ball_radius: float = 14.0
    material: str = "aluminium 6082-T6"


@dataclass(frozen=True)
class ForearmParams:
    """Carbon-steel tube between two ball sockets, with the two rod-revolute bosses."""

    length: float = D3S800.L_forearm * MM  # ball centre to ball centre
    tube_outer: float = 16.42  # diameter
    tube_inner: float = 2.0  # a centre-drilled bar
    socket_radius: float = 12.49  # ball sockets, centred on the ball centres
    socket_bore: float = 10.0  # spherical seat of the ball
    boss_radius: float = 8.0
    boss_length: float = 30.0  # along the rod revolute axis (z)
    boss_offset: float = D3S800.s * MM  # from the ball centres along the forearm
    material: str = "steel S355"


@dataclass(frozen=True)
class RodParams:
    """A bar between the two forearms of a chain with a bearing eye at each end."""

    length: float = D3S800.w * MM  # between the two revolute axes
    bar_width: float = 17.64  # y
    bar_height: float = 14.0  # along the revolute axes (z)
    eye_radius: float = 8.0
    eye_length: float = 16.0
    eye_bore: float = 4.0  # radius of the bearing bore
    material: str = "steel 42CrMo4"


@dataclass(frozen=True)
class PlatformParams:
    """A disc with three lugs carrying the six lower ball studs."""

    ball_radius_from_centre: float = D3S800.r * MM
    ball_spacing: float = D3S800.w * MM
    disc_radius: float = 49.96
    thickness: float = 27.09
    lug_thickness: float = 18.11
    ball_radius: float = 9.0
    material: str = "aluminium 6082-T6"


@dataclass(frozen=True)
class BaseParams:
    """A circular steel plate with the three motor flanges hanging below it."""

    plate_radius: float = 256.45
    plate_thickness: float = 18.0
    motor_radius_from_centre: float = D3S800.R * MM
    flange_radius: float = 26.25
    flange_length: float = 16.0
    material: str = "steel S355"


def validate(params) -> None:
    """Refuse non-positive or non-finite dimensions, naming the part and the parameter."""
    part = type(params).__name__.replace("Params", "").lower()
    for f in fields(params):
        v = getattr(params, f.name)
        if f.name == "material":
            if v not in MATERIALS:
                raise ValueError(f"CAD part {part}: material {v!r} unknown; known: {sorted(MATERIALS)}")
            continue
        if not (isinstance(v, (int, float)) and v == v and abs(v) != float("inf") and v > 0):
            raise ValueError(f"CAD part {part}: parameter {f.name} must be a positive length in mm, got {v!r}")


PartParams = BaseParams | ArmParams | ForearmParams | RodParams | PlatformParams
DEFAULTS: dict[str, PartParams] = {"base": BaseParams(), "arm": ArmParams(), "forearm": ForearmParams(),
                                   "rod": RodParams(), "platform": PlatformParams()}


# The rule that sizes another robot's parts: every dimension the geometry leaves open is the
# D3S-800's times k = (the geometry length that places the part's joints) / (the D3S-800's).
# So the D3S-800 scaled by c in every length gets its parts scaled by c (geometric
# similarity), and each part keeps the proportions of the D3S-800's. The rod shares the
# forearm's length so that its eyes stay the size of the forearm's bosses; the base plate
# follows R so that it keeps its overhang beyond the motors, the platform disc follows r so
# that it stays inside the ball circle.
SECTION_SCALE = {"base": "R", "arm": "L_arm", "forearm": "L_forearm", "rod": "L_forearm", "platform": "r"}


def joints(geometry: Geometry) -> dict[str, dict[str, float]]:
    """The dimensions taken from the geometry as they are (mm), per part."""
    g = geometry
    return {"base": {"motor_radius_from_centre": g.R * MM},
            "arm": {"length": g.L_arm * MM, "ball_spacing": g.w * MM},
            "forearm": {"length": g.L_forearm * MM, "boss_offset": g.s * MM},
            "rod": {"length": g.w * MM},
            "platform": {"ball_radius_from_centre": g.r * MM, "ball_spacing": g.w * MM}}


def for_geometry(geometry: Geometry = D3S800, rods: bool = True) -> dict[str, PartParams]:
    """The parts of a robot of this geometry (DEFAULTS for the D3S-800); without rods, no rod."""
    out: dict[str, PartParams] = {}
    for kind, at in joints(geometry).items():
        if kind == "rod" and not rods:
            continue
        p = DEFAULTS[kind]
        k = getattr(geometry, SECTION_SCALE[kind]) / getattr(D3S800, SECTION_SCALE[kind])
        new: dict[str, Any] = {f.name: getattr(p, f.name) * k for f in fields(p) if f.name != "material"}
        out[kind] = replace(p, **{**new, **at})
    return out
