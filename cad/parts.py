"""CadQuery models of a delta robot's parts (the D3S-800's by default), each built in its
engine body frame (millimetres):

    base      origin at the base centre, z up; motor axes through R e_i
    arm       origin at the motor joint, x toward the elbow, y = motor axis
    forearm   origin mid-way between the ball centres, y along the forearm, z = rod axis
    rod       origin at its middle, x along it, z = revolute axes
    platform  origin at the platform centre P, z normal to it

so that mass properties computed from the parts are directly in the frames the engines use.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import cadquery as cq

from deltabench.engines.model.geometry import D3S800, Geometry

from .parameters import ArmParams, BaseParams, ForearmParams, PlatformParams, RodParams, validate


class CadError(ValueError):
    """A parameter set that yields an invalid part."""


def single_solid(part: str, wp: cq.Workplane, hint: str) -> cq.Solid:
    shape = wp.val() if isinstance(wp, cq.Workplane) else wp
    assert isinstance(shape, cq.Shape), type(shape)
    solids = shape.Solids()
    if len(solids) != 1:
        raise CadError(f"CAD part {part}: the union gives {len(solids)} separate solids, not one "
                       f"({hint})")
    s = solids[0]
    if not s.isValid():
        raise CadError(f"CAD part {part}: invalid solid (self-intersection?) ({hint})")
    if s.Volume() <= 0:
        raise CadError(f"CAD part {part}: non-positive volume ({hint})")
    return s


def _ycyl(r, length, x=0.0, y=0.0, z=0.0):
    """Cylinder along y centred at (x, y, z)."""
    return cq.Workplane("XZ", origin=(x, y, z)).circle(r).extrude(length / 2, both=True)


def _zcyl(r, length, x=0.0, y=0.0, z=0.0):
    return cq.Workplane("XY", origin=(x, y, z)).circle(r).extrude(length / 2, both=True)


def _sphere(r, at):
    return cq.Workplane("XY").sphere(r).translate(at)


def arm(p: ArmParams = ArmParams()) -> cq.Solid:
    validate(p)
    if p.beam_wall * 2 >= min(p.beam_width, p.beam_height):
        raise CadError(f"CAD part arm: parameter beam_wall = {p.beam_wall} mm closes the beam section")
    beam = (cq.Workplane("YZ").rect(p.beam_width, p.beam_height)
            .rect(p.beam_width - 2 * p.beam_wall, p.beam_height - 2 * p.beam_wall).extrude(p.length))
    body = (_ycyl(p.hub_radius, p.hub_length).union(beam)
            .union(_ycyl(p.elbow_radius, p.ball_spacing, x=p.length))
            .union(_sphere(p.ball_radius, (p.length, -p.ball_spacing / 2, 0)))
            .union(_sphere(p.ball_radius, (p.length, p.ball_spacing / 2, 0))))
    return single_solid("arm", body, "hub, beam, elbow bar and balls must touch")


def forearm(p: ForearmParams = ForearmParams(), bosses: bool = True) -> cq.Solid:
    """bosses=False for a robot without connecting rods: no rod revolutes to carry."""
    validate(p)
    if p.tube_inner >= p.tube_outer:
        raise CadError(f"CAD part forearm: parameter tube_inner = {p.tube_inner} mm >= tube_outer")
    if p.socket_bore >= p.socket_radius:
        raise CadError(f"CAD part forearm: parameter socket_bore = {p.socket_bore} mm >= socket_radius")
    if 2 * p.boss_offset >= p.length:
        raise CadError(f"CAD part forearm: parameter boss_offset = {p.boss_offset} mm: bosses cross")
    half = p.length / 2
    body = (cq.Workplane("XZ").circle(p.tube_outer / 2).circle(p.tube_inner / 2).extrude(half, both=True))
    for y in (-half, half):
        body = body.union(_sphere(p.socket_radius, (0, y, 0)))
    for y in (-half + p.boss_offset, half - p.boss_offset) if bosses else ():
        body = body.union(_zcyl(p.boss_radius, p.boss_length, y=y))
    for y in (-half, half):
        body = body.cut(_sphere(p.socket_bore, (0, y, 0)))
    return single_solid("forearm", body, "tube, sockets and bosses must touch")


def rod(p: RodParams = RodParams()) -> cq.Solid:
    validate(p)
    if p.eye_bore >= p.eye_radius:
        raise CadError(f"CAD part rod: parameter eye_bore = {p.eye_bore} mm >= eye_radius")
    body = cq.Workplane("XY").box(p.length, p.bar_width, p.bar_height)
    for x in (-p.length / 2, p.length / 2):
        body = body.union(_zcyl(p.eye_radius, p.eye_length, x=x))
    for x in (-p.length / 2, p.length / 2):
        body = body.cut(_zcyl(p.eye_bore, p.eye_length * 1.01, x=x))
    return single_solid("rod", body, "bar and eyes must touch")


def platform(p: PlatformParams = PlatformParams(), azimuth_deg=D3S800.azimuth_deg) -> cq.Solid:
    validate(p)
    body = _zcyl(p.disc_radius, p.thickness)
    for phi in azimuth_deg:
        c, s = math.cos(math.radians(phi)), math.sin(math.radians(phi))
        r = p.ball_radius_from_centre
        # a lug from the centre to the ball circle, as wide as the ball pair
        lug = (cq.Workplane("XY").box(r, p.ball_spacing, p.lug_thickness)
               .rotate((0, 0, 0), (0, 0, 1), phi).translate((c * r / 2, s * r / 2, 0)))
        body = body.union(lug)
        for sg in (-1, 1):
            u = (-s, c)
            at = (r * c + sg * p.ball_spacing / 2 * u[0], r * s + sg * p.ball_spacing / 2 * u[1], 0)
            body = body.union(_sphere(p.ball_radius, at))
    return single_solid("platform", body, "disc, lugs and ball studs must touch")


def base(p: BaseParams = BaseParams(), azimuth_deg=D3S800.azimuth_deg) -> cq.Solid:
    validate(p)
    if p.plate_radius <= p.motor_radius_from_centre:
        raise CadError(f"CAD part base: parameter plate_radius = {p.plate_radius} mm leaves the motors off the plate")
    # plate above the motor axes, overlapping the flanges by 1 mm so that they fuse
    zc = p.flange_radius - 1 + p.plate_thickness / 2
    body = _zcyl(p.plate_radius, p.plate_thickness, z=zc)
    for phi in azimuth_deg:
        c, s = math.cos(math.radians(phi)), math.sin(math.radians(phi))
        R = p.motor_radius_from_centre
        # flange on the motor axis u_i = (-s, c, 0) through a_i = R e_i
        fl = (_ycyl(p.flange_radius, p.flange_length).rotate((0, 0, 0), (0, 0, 1), phi)
              .translate((R * c, R * s, 0)))
        body = body.union(fl)
    return single_solid("base", body, "plate and motor flanges must touch")


BUILDERS: dict[str, Callable[..., cq.Solid]] = {"base": base, "arm": arm, "forearm": forearm, "rod": rod,
                                                "platform": platform}


def make(kind: str, p: Any, geometry: Geometry = D3S800, rods: bool = True) -> cq.Solid:
    """One part of a robot: the base and the platform at its azimuths, the forearm with rod
    bosses only when it has rods (the lengths come in ``p``, parameters.for_geometry)."""
    if kind in ("base", "platform"):
        return BUILDERS[kind](p, tuple(geometry.azimuth_deg))
    if kind == "forearm":
        return forearm(p, bosses=rods)
    return BUILDERS[kind](p)
