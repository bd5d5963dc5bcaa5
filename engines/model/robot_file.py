"""A robot file (format deltabench.robot/1, docs/formats/robot.md) read into a description.

Any Clavel delta, with connecting rods or without, is built from its file: the geometry is checked here
(home reachable on the elbow-out branch, in the lower assembly mode, with room to move around
it) before any engine sees it. A file without ``bodies`` gets the parts `deltabench cad`
builds for its geometry: the caller passes that CAD (``bodies_for``, deltabench.cad.build's,
cached per geometry; the command line's inputs do), this layer does not import it.
"""

from __future__ import annotations

import json
from pathlib import Path

from deltabench.formats import validate

from .description import RobotDescription, bodies_from_records, body_from_record
from .geometry import D3S800, Geometry
from .scenario import geometry_problem

NON_FINITE = "non-finite"  # what NaN and Infinity read as, so the schema names their field

def _load(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding="utf-8"), parse_constant=lambda _: NON_FINITE)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: line {exc.lineno}: not valid JSON ({exc.msg})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the robot file: {exc}") from None


def read_geometry(data: dict, path) -> Geometry:
    """The checked geometry of a robot file's (schema-valid) data."""
    g = Geometry.from_dict({**data["geometry"], "rods": data.get("rods", True)}, f"{path}: field geometry")
    why = geometry_problem(g)
    if why:
        raise ValueError(f"{path}: field 'geometry.home': {why}")
    return g


def cad_bodies(g: Geometry, where: str, bodies_for=None, progress=None) -> tuple[dict, str]:
    """(bodies, source) of the CAD built for a geometry: the committed D3S-800 parts, or
    ``bodies_for(geometry, rods, progress)``'s mass properties for another geometry."""
    if g == D3S800:
        default = RobotDescription.default()
        return dict(default.bodies) | ({"base": default.base} if default.base else {}), \
            default.source or default.name
    if bodies_for is None:
        raise ValueError(f"{where}: field 'bodies' is absent: give the bodies, or build the parts of this "
                         "geometry with `deltabench cad --robot FILE` and use the robot file it writes")
    try:
        data = bodies_for(g, g.rods, progress=progress)
    except ImportError as exc:
        raise ValueError(f"{where}: field 'bodies' is absent, and building the parts of this geometry needs "
                         f"CadQuery ({exc}): pip install -e '.[cad]', or give the bodies") from None
    except Exception as exc:  # noqa: BLE001 - a part that cannot be built, a cache that cannot be written
        raise ValueError(f"{where}: field 'bodies' is absent, and the CAD of its geometry cannot be built: "
                         f"{type(exc).__name__}: {exc}") from None
    recs = data["bodies"]
    where_cad = f"{where}: CAD of the geometry: bodies"
    bodies = bodies_from_records({k: v for k, v in recs.items() if k != "base"}, g, where_cad)
    if "base" in recs:
        bodies["base"] = body_from_record(recs["base"], f"{where}: CAD of the geometry: bodies.base")
    return bodies, f"{data.get('source', 'deltabench cad')} (for {where})"


def read_robot_file(path, bodies_for=None, progress=None) -> RobotDescription:
    """The description of a robot file (docs/formats/robot.md): its bodies, or, when it has
    none, its CAD's (``bodies_for``: see cad_bodies). Refused, with the file and the field named: a file that breaks the
    schema (a missing or unknown field, a wrong type, a non-finite or non-positive length), a
    home that cannot serve, bodies that are not physical (or, without rods, a rod body or a
    forearm not symmetric about its axis)."""
    path = Path(path)
    data = validate(_load(path), "robot", str(path))
    g = read_geometry(data, path)
    name = data.get("name", path.stem)
    recs = data.get("bodies")
    if recs is None:
        bodies, source = cad_bodies(g, str(path), bodies_for, progress)
        base = bodies.pop("base", None)
        return RobotDescription(geometry=g, bodies=bodies, base=base, name=name, source=source)
    bodies = bodies_from_records({k: v for k, v in recs.items() if k != "base"}, g, f"{path}: field bodies")
    base = body_from_record(recs["base"], f"{path}: bodies.base") if "base" in recs else None
    return RobotDescription(geometry=g, bodies=bodies, base=base, name=name, source=str(path))
