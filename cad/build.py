"""`deltabench cad`: regenerate the CAD outputs deterministically, or check the committed ones.

Writes to --out: step/<part>.step (fixed header: byte-stable), stl/<part>.stl,
assembly.step (the robot at home, no colours, so no entry reordering), assembly.glb,
assembly.png (headless render), mass_properties.json (the file RobotDescription loads),
cad_vs_table2.md and .html. `--update` also replaces the committed copies in the package
(cad/mass_properties.json, cad/cad_vs_table2.md, cad/step/*.step); `--check` regenerates
into a temporary folder and compares with the committed copies.

Another robot (a Robot: geometry, rods, name) gets the same outputs, its parts sized by
parameters.for_geometry, with cad_parts.md/.html in place of the Table 2 comparison (Table 2
is the D3S-800's) and, given its robot file, ``<name>.json``: that file with the CAD's bodies.
bodies_for gives the mass properties of any robot, cached.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from dataclasses import asdict, dataclass, replace
from importlib import metadata
from importlib.util import find_spec
from pathlib import Path

import numpy as np

from deltabench.engines.model import kinematics
from deltabench.engines.model.description import MASS_PROPERTIES_FORMAT, RobotDescription
from deltabench.engines.model.geometry import D3S800, Geometry
from deltabench.files import atomic_write_bytes, atomic_write_json, atomic_write_text

from . import massprops
from .parameters import MATERIALS, for_geometry

# CadQuery is imported where parts are built (bodies_for's cache is read without it), but a
# caller learns it is missing here, at import, as it did when this module imported it
if find_spec("cadquery") is None:
    raise ImportError("No module named 'cadquery'", name="cadquery")

PACKAGE_DIR = Path(__file__).resolve().parent
STEP_TIMESTAMP = "2026-01-01T00:00:00"  # fixed: STEP files are byte-stable run to run
# STL tessellation for the trimesh cross-check: absolute chord deviation in mm, angle in rad.
# The angle decides the check: OCCT's chords at angular deflection a leave a round face's
# volume a^2/24 relative short and its inertia twice that, a^2/12, and trimesh's deviations from the
# STEP are these (the base, the largest: mass 1.03e-4 / 2.03e-4, inertia 2.06e-4 / 4.03e-4 at
# 0.05 / 0.07 rad; predicted 1.04 / 2.04e-4 and 2.08 / 4.08e-4). 0.07 keeps the worst 2.5x inside
# TRIMESH_AGREEMENT at 0.4 of the meshing CPU of 0.05 (docs/performance.md; the CAD job is the
# main job's second-core load).
STL_TOLERANCE_MM = 0.01
STL_ANGULAR = 0.07
TRIMESH_AGREEMENT = 1e-3  # the 0.1 %
STEP_AGREEMENT = 1e-9  # the re-imported STEP against the shape it was written from
CHECK_RTOL = 1e-9
# bodies_for's cache: $DELTABENCH_CACHE/cad/<key>/, else ~/.cache/deltabench/cad/<key>/
CACHE_ENV = "DELTABENCH_CACHE"

FRAMES = {
    "base": "origin at the base centre, z up (fixed, not simulated)",
    "arm": "origin at the motor joint, x toward the elbow, y = motor axis",
    "forearm": "origin mid-way between the ball centres, y along the forearm, z = rod revolute axis",
    "rod": "origin at its middle, x along it, z = revolute axes",
    "platform": "origin at the platform centre, base axes",
}
# how docs/conventions.md reads Table 2's inertias (docs/conventions.md): about the motor joint for the arm
TABLE2_ABOUT = {"arm": "origin"}


@dataclass(frozen=True)
class Robot:
    """What the parts are built for: a geometry (with or without connecting rods) and a name."""

    geometry: Geometry = D3S800
    name: str = "D3S-800"

    @property
    def rods(self) -> bool:
        return self.geometry.rods

    @property
    def is_d3s800(self) -> bool:
        """The D3S-800 with its rods: the committed files and Table 2 are its."""
        return self.rods and self.geometry.to_dict() == D3S800.to_dict()


def write_step(shape, path, name: str) -> Path:
    """STEP AP214 in mm with a fixed FILE_NAME header, written atomically."""
    from OCP.APIHeaderSection import APIHeaderSection_MakeHeader
    from OCP.Interface import Interface_Static
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer
    from OCP.TCollection import TCollection_HAsciiString

    Interface_Static.SetCVal_s("write.step.unit", "MM")
    Interface_Static.SetCVal_s("write.step.schema", "AP214IS")
    w = STEPControl_Writer()
    w.Transfer(getattr(shape, "wrapped", shape), STEPControl_AsIs)
    hdr = APIHeaderSection_MakeHeader(w.Model())
    hdr.SetName(TCollection_HAsciiString(name))
    hdr.SetTimeStamp(TCollection_HAsciiString(STEP_TIMESTAMP))
    hdr.SetAuthorValue(1, TCollection_HAsciiString("deltabench"))
    hdr.SetOrganizationValue(1, TCollection_HAsciiString("deltabench"))
    hdr.SetOriginatingSystem(TCollection_HAsciiString("deltabench cad (CadQuery/OCP)"))
    hdr.SetAuthorisation(TCollection_HAsciiString(""))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=path.parent) as td:
        tmp = Path(td) / path.name
        if int(w.Write(str(tmp))) != 1:  # IFSelect_RetDone
            raise RuntimeError(f"{path}: STEP writer failed")
        # OCCT names the product after a per-process counter ("... translator 7.9 4"),
        # which would change the file from one run to the next: name it after the part
        text = _PRODUCT_COUNTER.sub(f"'{Path(name).stem}'", tmp.read_text())
        atomic_write_bytes(path, text.encode())
    return path


_PRODUCT_COUNTER = re.compile(r"'Open CASCADE STEP translator [0-9.]+ [0-9]+'")


def write_stl(shape, path) -> Path:
    import cadquery as cq

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    shape = shape.copy()  # OCCT caches triangulations on a shape: mesh a fresh copy
    with tempfile.TemporaryDirectory(dir=path.parent) as td:
        tmp = Path(td) / path.name
        cq.exporters.export(shape, str(tmp), tolerance=STL_TOLERANCE_MM, angularTolerance=STL_ANGULAR,
                            opt={"ascii": False})
        atomic_write_bytes(path, tmp.read_bytes())
    return path


def home_poses(robot: Robot = Robot()):
    """Pose (rotation, position in mm) of every part of the robot at home."""
    g = robot.geometry
    bs = kinematics.body_states(kinematics.home_angles(g), geometry=g)
    poses = [("base", np.eye(3), np.zeros(3))]
    kinds = ["arm"] * 3 + ["forearm"] * 6 + ["rod"] * 6 + ["platform"]
    for b, kind in enumerate(kinds):
        if robot.rods or kind != "rod":
            poses.append((kind, bs.rotation[0, b], bs.position[0, b] * 1000.0))
    return poses


def _located(shape, R, t):
    import cadquery as cq
    from OCP.gp import gp_Trsf

    tr = gp_Trsf()
    tr.SetValues(R[0, 0], R[0, 1], R[0, 2], t[0], R[1, 0], R[1, 1], R[1, 2], t[1],
                 R[2, 0], R[2, 1], R[2, 2], t[2])
    return shape.moved(cq.Location(tr))


def assembly(shapes, robot: Robot = Robot()):
    import cadquery as cq

    poses = home_poses(robot)
    located = [_located(shapes[k], R, t) for k, R, t in poses]
    assy = cq.Assembly(name=robot.name)
    for n, (k, R, t) in enumerate(poses):
        assy.add(cq.Workplane().add(_located(shapes[k], R, t)), name=f"{k}{n}",
                 color=cq.Color(*{"base": (0.5, 0.5, 0.55), "arm": (0.2, 0.4, 0.8), "forearm": (0.3, 0.3, 0.3),
                                  "rod": (0.8, 0.5, 0.1), "platform": (0.2, 0.7, 0.3)}[k], 1.0))
    return cq.Compound.makeCompound(located), assy


def render_png(shapes, path, robot: Robot = Robot()) -> Path:
    """Headless picture of the robot at home (matplotlib on the tessellated parts)."""
    from deltabench.reports.figures import atomic_savefig, pyplot

    plt = pyplot()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # type: ignore[import-untyped]

    colors = {"base": "#8c8c96", "arm": "#3366cc", "forearm": "#555555", "rod": "#cc8022",
              "platform": "#33b24d"}
    fig = plt.figure(figsize=(7, 8))
    ax = fig.add_subplot(projection="3d")
    light = np.array([0.4, -0.5, 0.8])
    light /= np.linalg.norm(light)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for k, R, t in home_poses(robot):
        verts, tris = _located(shapes[k], R, t).tessellate(1.0, 0.3)
        V = np.array([[v.x, v.y, v.z] for v in verts])
        lo, hi = np.minimum(lo, V.min(axis=0)), np.maximum(hi, V.max(axis=0))
        T = np.array(tris)
        tri = V[T]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        shade = 0.45 + 0.55 * np.abs(n @ light)
        base = np.array([int(colors[k][i:i + 2], 16) / 255 for i in (1, 3, 5)])  # matplotlib's to_rgb
        pc = Poly3DCollection(tri, facecolors=np.clip(base[None] * shade[:, None], 0, 1), linewidths=0)
        ax.add_collection3d(pc)
    if robot.is_d3s800:
        half, zlo, zhi = 450.0, -1000.0, 100.0  # the D3S-800's framing, chosen by eye
    else:  # another robot framed by its parts
        half, zlo, zhi = float(np.abs(np.r_[lo[:2], hi[:2]]).max()), float(lo[2]), float(hi[2])
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_zlim(zlo, zhi)
    ax.set_box_aspect((2 * half, 2 * half, zhi - zlo))
    ax.view_init(elev=18, azim=-60)
    ax.set_axis_off()
    ax.set_title(f"{robot.name} at home (deltabench cad)")
    atomic_savefig(fig, path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def table2(kind):
    if kind == "base":
        from .sizing import TABLE2_BASE_DIAG, TABLE2_BASE_MASS

        return TABLE2_BASE_MASS, np.diag(TABLE2_BASE_DIAG)
    b = RobotDescription.paper().bodies[kind]
    return b.mass, (b.inertia_about([0, 0, 0]) if TABLE2_ABOUT.get(kind) == "origin" else b.inertia_matrix)


def compute(out, progress=None, robot: Robot = Robot()) -> dict:
    """Build every part, export it, and derive its mass properties three ways."""
    from . import parts

    out = Path(out)
    step = progress or (lambda msg: None)
    shapes, bodies, checks = {}, {}, {}
    for kind, p in for_geometry(robot.geometry, robot.rods).items():
        step(f"part {kind}: building")
        rho = MATERIALS[p.material]
        shape = parts.make(kind, p, robot.geometry, robot.rods)
        shapes[kind] = shape
        step_path = write_step(shape, out / "step" / f"{kind}.step", f"{kind}.step")
        stl_path = write_stl(shape, out / "stl" / f"{kind}.stl")
        step(f"part {kind}: mass properties")
        direct = massprops.from_shape(shape, rho)
        from_step = massprops.from_step(step_path, rho)
        from_stl = massprops.from_stl(stl_path, rho)
        rec = {
            "mass": from_step["mass"], "com": from_step["com"].tolist(),
            "inertia": from_step["inertia_com"].tolist(), "inertia_about": "com",
            "inertia_origin": massprops.about(from_step, [0, 0, 0]).tolist(),
            "frame": FRAMES[kind], "material": p.material, "density_kg_m3": rho,
            "source": f"CAD: step/{kind}.step re-imported with OCP (BRepGProp), {p.material} "
                      f"{rho:g} kg/m^3; dimensions in deltabench.cad.parameters",
        }
        bodies[kind] = rec
        checks[kind] = {"step_vs_shape": massprops.relative_difference(direct, from_step),
                        "trimesh_vs_step": massprops.relative_difference(from_step, from_stl),
                        "direct": _plain(direct), "trimesh": _plain(from_stl),
                        "stl_open_edges": from_stl["open_edges"],
                        "parameters": asdict(p)}
    # the D3S-800's file is the one committed: another robot's names its geometry, which
    # RobotDescription.from_file compares with the geometry it is loaded for
    named = {} if robot.is_d3s800 else {"geometry": robot.geometry.to_dict()}  # rods: false in it, if so
    data = {"format": MASS_PROPERTIES_FORMAT, "name": "cad-d3s800" if robot.is_d3s800 else f"cad-{robot.name}",
            "source": "deltabench cad: CadQuery parts, mass properties from the exported STEP files", **named,
            "units": {"mass": "kg", "length": "m", "inertia": "kg m^2"},
            "frames": "body frames of deltabench.engines.model.kernels; inertia about the centre of "
                      "mass in body axes ('inertia'), and about the body origin ('inertia_origin')",
            "stl_tessellation": {"tolerance_mm": STL_TOLERANCE_MM, "angular_rad": STL_ANGULAR},
            "bodies": bodies, "checks": checks}
    disagree = [] if robot.is_d3s800 else agreement_problems(data)  # the D3S-800's: tests/test_cad.py
    if disagree:
        raise ValueError(f"CAD of {robot.name}: the three derivations of the mass properties disagree: "
                         + "; ".join(disagree))
    return {"data": data, "shapes": shapes}


def agreement_problems(data) -> list[str]:
    """The parts whose STEP, shape and STL mass properties disagree beyond the tolerances."""
    out = []
    for kind, c in data["checks"].items():
        for pair, tol in (("step_vs_shape", STEP_AGREEMENT), ("trimesh_vs_step", TRIMESH_AGREEMENT)):
            worst = max(c[pair].values())
            if not worst < tol:
                out.append(f"{kind} {pair} {worst:.2e} (tolerance {tol:g})")
    return out


def _plain(p):
    return {"mass": p["mass"], "com": p["com"].tolist(), "inertia_com": p["inertia_com"].tolist()}


def table_rows(data) -> list:
    rows = []
    for kind, rec in data["bodies"].items():
        m2, I2 = table2(kind)
        about = TABLE2_ABOUT.get(kind, "com")
        I = np.array(rec["inertia_origin"] if about == "origin" else rec["inertia"])
        ref = "motor joint" if about == "origin" else "centre of mass"
        rows.append([kind, "mass kg", "-", m2, rec["mass"], rec["mass"] / m2 - 1])
        for a, ax in enumerate("xyz"):
            rows.append([kind, f"I{ax}{ax} kg m^2", f"{ref}, body axes", float(I2[a, a]), float(I[a, a]),
                         float(I[a, a] / I2[a, a] - 1)])
    return rows


def tables(data) -> list:
    """The CAD-vs-Table-2 table (the parts' own for another robot than the D3S-800) and the
    agreement of the three derivations (reports use them)."""
    from deltabench.reports.report import Table

    if "geometry" in data:  # not the D3S-800: Table 2 is not its
        rows = [[k, rec["material"], rec["mass"], *map(float, rec["com"]), *map(float, np.diag(rec["inertia"]))]
                for k, rec in data["bodies"].items()]
        t = Table(["body", "material", "mass kg", "com x m", "com y m", "com z m", "Ixx kg m^2", "Iyy kg m^2",
                   "Izz kg m^2"], rows, "CAD mass properties (from the exported STEP files), body frames, "
                   "inertia about the centre of mass")
    else:
        t = Table(["body", "quantity", "about / axes", "Table 2", "CAD", "relative difference"], table_rows(data),
                  "CAD mass properties (from the exported STEP files) against the paper's Table 2")
    chk = [[k, c["step_vs_shape"]["mass"], c["step_vs_shape"]["inertia"], c["trimesh_vs_step"]["mass"],
            c["trimesh_vs_step"]["inertia"]] for k, c in data["checks"].items()]
    t2 = Table(["body", "STEP vs shape: mass", "inertia", "trimesh (STL) vs STEP: mass", "inertia"], chk,
               f"agreement of the three derivations (STL chord tolerance {STL_TOLERANCE_MM} mm)")
    return [t, t2]


def write_tables(data, out) -> dict:
    from deltabench.reports.report import Section, provenance, to_html, to_markdown

    t, t2 = tables(data)
    if "geometry" in data:
        title, stem = f"{data['name']} CAD", "cad_parts"
        sec = [Section("CAD parts", [
            "Parts sized from the D3S-800's by deltabench.cad.parameters.for_geometry; Table 2 is the "
            "D3S-800's and is not compared."], [t, t2])]
    else:
        title, stem = "D3S-800 CAD", "cad_vs_table2"
        sec = [Section("CAD versus Table 2", [
            "Each part is modelled in its engine body frame; Table 2's inertias are read as docs/conventions.md "
            "does (arm about the motor joint, the others about their centre of mass)."], [t, t2])]
    prov = provenance()
    out = Path(out)
    return {"md": atomic_write_text(out / f"{stem}.md", to_markdown(title, sec, prov, out)),
            "html": atomic_write_text(out / f"{stem}.html", to_html(title, sec, prov))}


def write_mass_properties(path, data: dict) -> Path:
    """mass_properties.json, held to its format (without rods: no rod record, its geometry
    says rods false)."""
    return atomic_write_json(path, data, "mass_properties")


def robot_file_name(name: str) -> str:
    """``<name>.json``, the robot's name made a plain file name."""
    return (re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip("-.") or "robot") + ".json"


def robot_with_bodies(robot_doc: dict, data: dict) -> dict:
    """The robot file's fields with ``bodies`` from the CAD's mass properties, in the schema's order."""
    doc = {**robot_doc, "bodies": data["bodies"]}
    order = ["format", "name", "geometry", "rods", "bodies", "notes"]
    return {k: doc[k] for k in sorted(doc, key=lambda k: order.index(k) if k in order else len(order))}


def regenerate(out, progress=None, pictures: bool = True, robot: Robot = Robot(),
               robot_doc: dict | None = None) -> dict:
    """The outputs for ``robot``; ``robot_doc``: its robot file, written again with the bodies."""
    out = Path(out)
    res = compute(out, progress, robot)
    data = res["data"]
    paths = {"mass_properties": write_mass_properties(out / "mass_properties.json", data)}
    if robot_doc is not None:
        paths["robot"] = atomic_write_json(out / robot_file_name(robot.name), robot_with_bodies(robot_doc, data),
                                           "robot")
    paths.update(write_tables(data, out))
    if pictures:
        (progress or (lambda m: None))("assembly: STEP, GLB, picture")
        compound, assy = assembly(res["shapes"], robot)
        paths["assembly_step"] = write_step(compound, out / "assembly.step", "assembly.step")
        with tempfile.TemporaryDirectory(dir=out) as td:
            tmp = Path(td) / "assembly.glb"
            assy.save(str(tmp), "GLTF", tolerance=0.2, angularTolerance=0.2)
            paths["assembly_glb"] = atomic_write_bytes(out / "assembly.glb", tmp.read_bytes())
        paths["assembly_png"] = render_png(res["shapes"], out / "assembly.png", robot)
    return {"paths": paths, "data": data}


def install(out) -> list[Path]:
    """Copy the regenerated files that are committed into the package folder."""
    out = Path(out)
    done = [atomic_write_bytes(PACKAGE_DIR / "mass_properties.json", (out / "mass_properties.json").read_bytes()),
            atomic_write_bytes(PACKAGE_DIR / "cad_vs_table2.md", (out / "cad_vs_table2.md").read_bytes())]
    for f in sorted((out / "step").glob("*.step")):
        done.append(atomic_write_bytes(PACKAGE_DIR / "step" / f.name, f.read_bytes()))
    return done


def _numbers(obj, prefix=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, f"{prefix}.{k}" if prefix else k)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _numbers(v, f"{prefix}[{i}]")
    else:
        yield prefix, obj


def _differences(name: str, committed, fresh) -> list[str]:
    """Fields of two documents that differ (numbers beyond CHECK_RTOL), as dotted paths."""
    a, b = dict(_numbers(committed)), dict(_numbers(fresh))
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, float) or isinstance(vb, float):
            same = va is not None and vb is not None and abs(va - vb) <= CHECK_RTOL * max(abs(va), abs(vb), 1e-12)
        else:
            same = va == vb
        if not same:
            out.append(f"{name} {key}: committed {va!r}, regenerated {vb!r}")
    return out


def body_differences(fresh: dict, used: dict, rtol: float = CHECK_RTOL) -> list[str]:
    """Where the bodies a description uses (records) differ from a fresh regeneration's."""
    out = []
    for kind, rec in used.items():
        new = fresh.get(kind)
        if new is None:
            out.append(f"bodies.{kind}: not in the regeneration")
            continue
        for key in ("mass", "com", "inertia"):
            a, b = np.asarray(rec[key], float), np.asarray(new[key], float)
            # a centre of mass at zero is zero to the round-off of the part's millimetre
            # coordinates (a forearm without rods is used on its axis: description.symmetric_about_axis)
            scale = max(float(np.abs(b).max()), 1e-3 if key == "com" else 1e-12)
            if not np.allclose(a, b, rtol=rtol, atol=rtol * scale):
                out.append(f"bodies.{kind}.{key}: {a.tolist()} used, {b.tolist()} regenerated")
    return out


def check(fresh_dir, committed_dir=None) -> list[str]:
    """Differences between the committed CAD files (the package's, or another robot's in
    ``committed_dir``) and a fresh regeneration in fresh_dir: the mass properties' bodies and
    geometry, the robot file, the STEP files after their header."""
    fresh_dir = Path(fresh_dir)
    base = PACKAGE_DIR if committed_dir is None else Path(committed_dir)
    committed = base / "mass_properties.json"
    if not committed.exists():
        how = "deltabench cad --update" if committed_dir is None else f"deltabench cad --robot FILE --out {base}"
        return [f"{committed}: missing (run `{how}`)"]
    a, b = json.loads(committed.read_text()), json.loads((fresh_dir / "mass_properties.json").read_text())
    found = _differences("mass_properties.json", {k: a[k] for k in ("bodies", "geometry") if k in a},
                         {k: b[k] for k in ("bodies", "geometry") if k in b})
    for f in sorted(set(fresh_dir.glob("*.json")) - {fresh_dir / "mass_properties.json"}):
        c = base / f.name
        found += [f"{c}: missing"] if not c.exists() else \
            _differences(f.name, json.loads(c.read_text()), json.loads(f.read_text()))
    fresh_steps = sorted((fresh_dir / "step").glob("*.step"))
    for f in fresh_steps:
        c = base / "step" / f.name
        if not c.exists():
            found.append(f"{c}: missing")
        elif massprops.step_body(c) != massprops.step_body(f):
            found.append(f"{c}: differs from the regenerated file after the header")
    if committed_dir is not None:  # the package's own folder holds exactly the D3S-800's parts
        found += [f"{c}: a part the regeneration does not make" for c in sorted((base / "step").glob("*.step"))
                  if c.name not in {f.name for f in fresh_steps}]
    return found


def cad_version() -> str:
    """What the CAD's numbers depend on besides the robot: this code and the CadQuery/OCP release."""
    h = hashlib.sha256(metadata.version("cadquery").encode())
    for name in ("parameters.py", "parts.py", "massprops.py", "build.py"):
        h.update((PACKAGE_DIR / name).read_bytes())
    return h.hexdigest()[:16]


def cache_folder(geometry: Geometry, rods: bool) -> Path:
    root = Path(os.environ[CACHE_ENV]) if os.environ.get(CACHE_ENV) else Path.home() / ".cache" / "deltabench"
    key = json.dumps({"geometry": replace(geometry, rods=rods).to_dict(), "rods": rods, "cad": cad_version()},
                     sort_keys=True)
    return root / "cad" / hashlib.sha256(key.encode()).hexdigest()[:20]


def bodies_for(geometry: Geometry, rods: bool = True, progress=None) -> dict:
    """The mass properties (a mass_properties.json document, ``bodies`` per kind) of the CAD
    parts of a robot: the committed file for the D3S-800 with rods, else built once and kept
    in cache_folder. Raises ValueError for a geometry whose parts cannot be built."""
    robot = Robot(replace(geometry, rods=rods), name="robot")
    if robot.is_d3s800:
        return json.loads((PACKAGE_DIR / "mass_properties.json").read_text())
    path = cache_folder(geometry, rods) / "mass_properties.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        pass  # not built yet, or a file cut short by a crash: build it again
    with tempfile.TemporaryDirectory() as td:
        data = compute(td, progress, robot)["data"]
    write_mass_properties(path, data)
    return json.loads(path.read_text())
