"""A robot file (format deltabench.robot/1, docs/formats/robot.md) read into a description.

This release builds one geometry, the D3S-800's, in every engine and kernel: a robot file is
accepted when its geometry is that one (its own name and bodies, with or without `bodies`),
and refused otherwise with the fields that differ, before any engine sees it.
"""

from __future__ import annotations

import json
from pathlib import Path

from deltabench.formats import validate

from .description import RobotDescription, body_from_record
from .geometry import D3S800, KINDS

NON_FINITE = "non-finite"  # what NaN and Infinity read as, so the schema names their field


def _load(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding="utf-8"), parse_constant=lambda _: NON_FINITE)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: line {exc.lineno}: not valid JSON ({exc.msg})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the robot file: {exc}") from None


def geometry_differences(geo: dict) -> list[str]:
    """The fields of a robot file's geometry that are not the D3S-800's, with both values."""
    ours = D3S800.to_dict()
    out = []
    for key, value in geo.items():
        mine = ours[key]
        same = (len(value) == len(mine) and all(abs(float(a) - b) <= 1e-12 for a, b in zip(value, mine))) \
            if isinstance(mine, list) else abs(float(value) - mine) <= 1e-12
        if not same:
            out.append(f"geometry.{key} = {value} (the D3S-800's: {mine})")
    return out


def read_robot_file(path) -> RobotDescription:
    """The description of a robot file (docs/formats/robot.md): its bodies, or the built-in
    CAD's when it has none. Refused, with the file and the field named: a file that breaks the
    schema (a missing or unknown field, a wrong type, a non-finite or non-positive length), a
    geometry other than the D3S-800's, ``rods: false``, bodies that are not physical."""
    path = Path(path)
    data = validate(_load(path), "robot", str(path))
    diff = geometry_differences(data["geometry"])
    if diff:
        raise ValueError(f"{path}: field '{diff[0].split(' ')[0]}': this release builds the D3S-800 geometry "
                         f"only, and the file differs in {'; '.join(diff)}")
    if not data.get("rods", True):  # the schema's default
        raise ValueError(f"{path}: field 'rods': false: this release builds the D3S-800 with its connecting "
                         "rods only")
    recs = data.get("bodies")  # the schema holds every kind of a robot with rods
    if recs is None:  # the parts `deltabench cad` builds for this geometry: the built-in CAD's
        default = RobotDescription.default()
        return RobotDescription(bodies=dict(default.bodies), base=default.base, name=data.get("name", path.stem),
                                source=f"{path} (bodies: {default.source or default.name})")
    bodies = {k: body_from_record(recs[k], f"{path}: bodies.{k}") for k in KINDS}
    base = body_from_record(recs["base"], f"{path}: bodies.base") if "base" in recs else None
    return RobotDescription(bodies=bodies, base=base, name=data.get("name", path.stem), source=str(path))
