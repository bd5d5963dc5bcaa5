"""The pybullet model as data and as files: the URDF of each chain (a tree from its motor) and
of the free platform, where each is placed at home, and the loop closures (pybullet's
point-to-point constraints); what `deltabench export --format urdf` writes and
PybulletEngine(model_file=...) reads back."""

from __future__ import annotations

import json
import os

import numpy as np
from scipy.spatial.transform import Rotation

from .model import kernels, kinematics
from .model.description import RobotDescription
from .model.geometry import PLATFORM
from .model.mechanics import body_inertias
from .pybullet_urdf import LINKS, ROD_AXIS_SPAN, Chain, chain_urdf, platform_urdf, principal

CLOSURE_MAX_FORCE = 1e9  # N: the loop closures never give way
BODIES = ("chain1", "chain2", "chain3", "platform")


def _home(desc: RobotDescription):
    """(motor angles, body positions, rotations, elbows) at home."""
    geo = desc.geometry
    th0 = kinematics.home_angles(geo)
    bs = kinematics.body_states(th0, geometry=geo)
    return th0, bs.position[0], bs.rotation[0], kernels.elbows(th0, geo.kernel_array(), geo.e)


def model_plan(desc: RobotDescription, tag: str) -> dict:
    """The model built for ``desc``, as data: the URDF text of each chain (arm, two forearms on
    spherical joints, the two rods on forearm 0) and of the free platform, where each is placed
    at home, and the loop closures: point-to-point constraints of the lower balls to the
    platform and of each rod to forearm 1 at two points of its axis (pivots in the links'
    centre-of-mass frames, as pybullet wants them). Without connecting rods the chains end at
    the forearms and the lower balls are the only closures."""
    geo = desc.geometry
    th0, pos, R, b_ = _home(desc)
    P = pos[PLATFORM]
    m, c, I = body_inertias(desc)
    chains = [Chain(i, geo, pos, R, b_, P) for i in range(3)]
    texts, bodies = {}, []
    for ch in chains:
        key = f"chain{ch.i + 1}"
        texts[key] = chain_urdf(ch, tag, m, c, I, pos, R)  # sets the pivots' frames
        o, Rf = ch.frames["arm"]
        bodies.append({"name": key, "position": o.tolist(),
                       "orientation_xyzw": Rotation.from_matrix(Rf).as_quat().tolist(), "fixed_base": True})
    texts["platform"] = platform_urdf(tag, m, c, I)
    bodies.append({"name": "platform", "position": P.tolist(), "orientation_xyzw": [0.0, 0.0, 0.0, 1.0],
                   "fixed_base": False})
    plat_axes = principal(I[PLATFORM])[1]
    closures = []
    for ch in chains:
        i, key = ch.i, f"chain{ch.i + 1}"
        for j, sg in enumerate((-0.5, 0.5)):
            x = P + geo.r * geo.e[i] + sg * geo.w * geo.u[i]
            closures.append({"joint": f"{key} lower ball {j + 1}", "parent": [key, f"f{j}"],
                             "child": ["platform", None], "parent_pivot": ch.pivot(f"f{j}", x).tolist(),
                             "child_pivot": (plat_axes.T @ ((x - P) - c[PLATFORM])).tolist()})
        for k in (0, 1) if geo.rods else ():
            d = geo.L_forearm - geo.s if k else geo.s
            xb = b_[i] + 0.5 * geo.w * geo.u[i] + d * ch.v
            for n, sgn in enumerate((-0.5, 0.5)):
                x = xb + sgn * ROD_AXIS_SPAN * ch.n
                closures.append({"joint": f"{key} {'lower' if k else 'upper'} rod on forearm 2, axis point {n + 1}",
                                 "parent": [key, f"r{k}"], "child": [key, "f1"],
                                 "parent_pivot": ch.pivot(f"r{k}", x).tolist(),
                                 "child_pivot": ch.pivot("f1", x).tolist()})
    return {"chains": chains, "urdf": texts, "bodies": bodies, "closures": closures, "tag": tag,
            "home": (th0, pos), "inertias": (m, c, I)}


def model_files(desc: RobotDescription, settings: dict, stem: str) -> dict[str, str]:
    """The files, by name: STEM_chain1..3.urdf and STEM_platform.urdf (the spanning tree), and
    STEM.closures.json: where each URDF is placed, the loop closures, the settings."""
    from deltabench.files import json_text
    from deltabench.formats import format_id

    plan = model_plan(desc, stem)
    files = {f"{stem}_{key}.urdf": text for key, text in plan["urdf"].items()}
    sidecar = {"format": format_id("urdf_closures"), "geometry": desc.geometry.to_dict(),
               "gravity": list(map(float, desc.gravity_vector())), "settings": settings,
               "bodies": [{**b, "file": f"{stem}_{b['name']}.urdf"} for b in plan["bodies"]],
               "closures": [{**c, "type": "point2point", "max_force": CLOSURE_MAX_FORCE} for c in plan["closures"]],
               "notes": "pybullet: loadURDF each file at its position and orientation "
                        "(URDF_USE_INERTIA_FROM_FILE), then createConstraint(JOINT_POINT2POINT) per closure, "
                        "pivots in the links' centre-of-mass frames (a null link is the base), "
                        "changeConstraint(maxForce)"}
    files[f"{stem}.closures.json"] = json_text(sidecar)
    return files


def read_model_file(path, desc: RobotDescription, settings: dict) -> dict:
    """The plan of an exported sidecar and its URDFs, checked against the description's
    geometry and the engine's settings (its chains' frames are the geometry's)."""
    from deltabench.formats import FormatError, validate

    path = str(path)
    try:
        with open(path, encoding="utf-8") as f:
            data = validate(json.loads(f.read()), "urdf_closures", path)
    except (OSError, ValueError, FormatError) as exc:
        raise ValueError(f"{path}: cannot read the URDF sidecar: {exc}") from None
    if data["geometry"] != desc.geometry.to_dict():
        raise ValueError(f"{path}: field 'geometry': the files are of another robot than the description's")
    if data["settings"] != settings:
        raise ValueError(f"{path}: field 'settings': {data['settings']}, the engine's are {settings}")
    names = sorted(b["name"] for b in data["bodies"])
    if names != sorted(BODIES):
        raise ValueError(f"{path}: field 'bodies': needs {', '.join(BODIES)}, has {names}")
    folder = os.path.dirname(os.path.abspath(path))
    for b in data["bodies"]:
        if not os.path.isfile(os.path.join(folder, b["file"])):
            raise ValueError(f"{path}: field 'bodies': {b['file']}: no such file beside it")
    th0, pos, R, b_ = _home(desc)
    chains = [Chain(i, desc.geometry, pos, R, b_, pos[PLATFORM]) for i in range(3)]
    m, c, I = body_inertias(desc)
    for ch in chains:
        ch.set_inertias(pos, R, c, I)  # what the files must hold (inertia_problem)
    return {"chains": chains, "bodies": data["bodies"], "closures": data["closures"], "folder": folder,
            "home": (th0, pos), "inertias": (m, c, I)}


def inertia_problem(chain: Chain, name: str, info, m, I) -> str | None:
    """Where a loaded link (pybullet's getDynamicsInfo) differs from the description's body."""
    b = chain.body[name]
    want = np.sort(np.linalg.eigvalsh(I[b]))
    com = np.asarray(info[3]) - chain.com_link[name]
    if abs(info[0] - m[b]) > 1e-9 * m[b] or np.abs(np.sort(info[2]) - want).max() > 1e-9 * want.max() \
            or np.abs(com).max() > 1e-9:
        return (f"chain{chain.i + 1} link {name}: mass {info[0]:.9g} kg, principal inertia "
                f"{np.sort(info[2]).tolist()}, the description's {m[b]:.9g} kg, {want.tolist()}")
    return None


__all__ = ["CLOSURE_MAX_FORCE", "LINKS", "model_files", "model_plan", "read_model_file", "inertia_problem"]
