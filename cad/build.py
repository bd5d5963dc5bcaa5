"""`deltabench cad`: regenerate the CAD outputs deterministically, or check the committed ones.

Writes to --out: step/<part>.step (fixed header: byte-stable), stl/<part>.stl,
assembly.step (the robot at home, no colours, so no entry reordering), assembly.glb,
assembly.png (headless render), mass_properties.json (the file RobotDescription loads),
cad_vs_table2.md and .html. `--update` also replaces the committed copies in the package
(cad/mass_properties.json, cad/cad_vs_table2.md, cad/step/*.step); `--check` regenerates
into a temporary folder and compares with the committed copies.
"""

from __future__ import annotations

import json
import re
import tempfile
from dataclasses import asdict
from pathlib import Path

import numpy as np

from deltabench.engines.model import kinematics
from deltabench.engines.model.description import MASS_PROPERTIES_FORMAT, RobotDescription
from deltabench.files import atomic_write_bytes, atomic_write_json, atomic_write_text

from . import massprops, parts
from .parameters import DEFAULTS, MATERIALS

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
CHECK_RTOL = 1e-9

FRAMES = {
    "base": "origin at the base centre, z up (fixed, not simulated)",
    "arm": "origin at the motor joint, x toward the elbow, y = motor axis",
    "forearm": "origin mid-way between the ball centres, y along the forearm, z = rod revolute axis",
    "rod": "origin at its middle, x along it, z = revolute axes",
    "platform": "origin at the platform centre, base axes",
}
# how docs/conventions.md reads Table 2's inertias (docs/conventions.md): about the motor joint for the arm
TABLE2_ABOUT = {"arm": "origin"}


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


def home_poses():
    """Pose (rotation, position in mm) of every part of the robot at home."""
    bs = kinematics.body_states(kinematics.home_angles())
    poses = [("base", np.eye(3), np.zeros(3))]
    kinds = ["arm"] * 3 + ["forearm"] * 6 + ["rod"] * 6 + ["platform"]
    for b, kind in enumerate(kinds):
        poses.append((kind, bs.rotation[0, b], bs.position[0, b] * 1000.0))
    return poses


def _located(shape, R, t):
    import cadquery as cq
    from OCP.gp import gp_Trsf

    tr = gp_Trsf()
    tr.SetValues(R[0, 0], R[0, 1], R[0, 2], t[0], R[1, 0], R[1, 1], R[1, 2], t[1],
                 R[2, 0], R[2, 1], R[2, 2], t[2])
    return shape.moved(cq.Location(tr))


def assembly(shapes):
    import cadquery as cq

    located = [_located(shapes[k], R, t) for k, R, t in home_poses()]
    assy = cq.Assembly(name="D3S-800")
    for n, (k, R, t) in enumerate(home_poses()):
        assy.add(cq.Workplane().add(_located(shapes[k], R, t)), name=f"{k}{n}",
                 color=cq.Color(*{"base": (0.5, 0.5, 0.55), "arm": (0.2, 0.4, 0.8), "forearm": (0.3, 0.3, 0.3),
                                  "rod": (0.8, 0.5, 0.1), "platform": (0.2, 0.7, 0.3)}[k], 1.0))
    return cq.Compound.makeCompound(located), assy


def render_png(shapes, path) -> Path:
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
    for k, R, t in home_poses():
        verts, tris = _located(shapes[k], R, t).tessellate(1.0, 0.3)
        V = np.array([[v.x, v.y, v.z] for v in verts])
        T = np.array(tris)
        tri = V[T]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        shade = 0.45 + 0.55 * np.abs(n @ light)
        base = np.array([int(colors[k][i:i + 2], 16) / 255 for i in (1, 3, 5)])  # matplotlib's to_rgb
        pc = Poly3DCollection(tri, facecolors=np.clip(base[None] * shade[:, None], 0, 1), linewidths=0)
        ax.add_collection3d(pc)
    ax.set_xlim(-450, 450)
    ax.set_ylim(-450, 450)
    ax.set_zlim(-1000, 100)
    ax.set_box_aspect((900, 900, 1100))
    ax.view_init(elev=18, azim=-60)
    ax.set_axis_off()
    ax.set_title("D3S-800 at home (deltabench cad)")
    atomic_savefig(fig, path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def table2(kind):
    if kind == "base":
        from .sizing import TABLE2_BASE_DIAG, TABLE2_BASE_MASS

        return TABLE2_BASE_MASS, np.diag(TABLE2_BASE_DIAG)
    b = RobotDescription.paper().bodies[kind]
    return b.mass, (b.inertia_about([0, 0, 0]) if TABLE2_ABOUT.get(kind) == "origin" else b.inertia_matrix)


def compute(out, progress=None) -> dict:
    """Build every part, export it, and derive its mass properties three ways."""
    out = Path(out)
    step = progress or (lambda msg: None)
    shapes, bodies, checks = {}, {}, {}
    for kind, builder in parts.BUILDERS.items():
        step(f"part {kind}: building")
        p = DEFAULTS[kind]
        rho = MATERIALS[p.material]
        shape = builder(p)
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
    data = {"format": MASS_PROPERTIES_FORMAT, "name": "cad-d3s800",
            "source": "deltabench cad: CadQuery parts, mass properties from the exported STEP files",
            "units": {"mass": "kg", "length": "m", "inertia": "kg m^2"},
            "frames": "body frames of deltabench.engines.model.kernels; inertia about the centre of "
                      "mass in body axes ('inertia'), and about the body origin ('inertia_origin')",
            "stl_tessellation": {"tolerance_mm": STL_TOLERANCE_MM, "angular_rad": STL_ANGULAR},
            "bodies": bodies, "checks": checks}
    return {"data": data, "shapes": shapes}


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
    """The CAD-vs-Table-2 table and the agreement of the three derivations (reports use them)."""
    from deltabench.reports.report import Table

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
    sec = [Section("CAD versus Table 2", [
        "Each part is modelled in its engine body frame; Table 2's inertias are read as docs/conventions.md "
        "does (arm about the motor joint, the others about their centre of mass)."], [t, t2])]
    prov = provenance()
    out = Path(out)
    return {"md": atomic_write_text(out / "cad_vs_table2.md", to_markdown("D3S-800 CAD", sec, prov, out)),
            "html": atomic_write_text(out / "cad_vs_table2.html", to_html("D3S-800 CAD", sec, prov))}


def regenerate(out, progress=None, pictures: bool = True) -> dict:
    out = Path(out)
    res = compute(out, progress)
    data = res["data"]
    paths = {"mass_properties": atomic_write_json(out / "mass_properties.json", data, "mass_properties")}
    paths.update(write_tables(data, out))
    if pictures:
        (progress or (lambda m: None))("assembly: STEP, GLB, picture")
        compound, assy = assembly(res["shapes"])
        paths["assembly_step"] = write_step(compound, out / "assembly.step", "assembly.step")
        with tempfile.TemporaryDirectory(dir=out) as td:
            tmp = Path(td) / "assembly.glb"
            assy.save(str(tmp), "GLTF", tolerance=0.2, angularTolerance=0.2)
            paths["assembly_glb"] = atomic_write_bytes(out / "assembly.glb", tmp.read_bytes())
        paths["assembly_png"] = render_png(res["shapes"], out / "assembly.png")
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


def check(fresh_dir) -> list[str]:
    """Differences between the committed CAD files and a fresh regeneration in fresh_dir."""
    problems = []
    committed = PACKAGE_DIR / "mass_properties.json"
    if not committed.exists():
        return [f"{committed}: missing (run `deltabench cad --update`)"]
    a = dict(_numbers(json.loads(committed.read_text())["bodies"]))
    b = dict(_numbers(json.loads((Path(fresh_dir) / "mass_properties.json").read_text())["bodies"]))
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, float) or isinstance(vb, float):
            if va is None or vb is None or abs(va - vb) > CHECK_RTOL * max(abs(va), abs(vb), 1e-12):
                problems.append(f"mass_properties.json bodies.{key}: committed {va!r}, regenerated {vb!r}")
        elif va != vb:
            problems.append(f"mass_properties.json bodies.{key}: committed {va!r}, regenerated {vb!r}")
    for f in sorted((Path(fresh_dir) / "step").glob("*.step")):
        c = PACKAGE_DIR / "step" / f.name
        if not c.exists():
            problems.append(f"{c}: missing")
        elif massprops.step_body(c) != massprops.step_body(f):
            problems.append(f"{c}: differs from the regenerated file after the header")
    return problems
