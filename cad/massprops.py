"""Mass properties of a part three ways: from the shape, from its re-imported STEP file
(OCP's BRepGProp), and from its STL mesh (trimesh), in SI units and the part's body frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

MM3 = 1e-9  # m^3 per mm^3
MM5 = 1e-15  # m^5 per mm^5
MAX_OPEN_EDGES = 24
INTEGRATION_EPS = 1e-12


def from_shape(shape, density: float) -> dict:
    """OCP volume properties: MatrixOfInertia is about the centre of mass, global axes, per
    unit density, in mm^5."""
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    props = GProp_GProps()
    # adaptive integration to a relative tolerance: the default Gauss rule is exact for the
    # elementary surfaces of a fresh shape but not for the re-imported B-spline faces
    BRepGProp.VolumeProperties_s(getattr(shape, "wrapped", shape), props, INTEGRATION_EPS, True)
    c = props.CentreOfMass()
    M = props.MatrixOfInertia()
    I = np.array([[M.Value(i, j) for j in (1, 2, 3)] for i in (1, 2, 3)])
    return _si(props.Mass(), np.array([c.X(), c.Y(), c.Z()]), I, density)


def _si(volume_mm3, com_mm, I_mm5, density):
    return {"mass": density * volume_mm3 * MM3, "com": com_mm * 1e-3,
            "inertia_com": density * I_mm5 * MM5, "volume_m3": volume_mm3 * MM3}


def read_step(path):
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPControl import STEPControl_Reader

    reader = STEPControl_Reader()
    if reader.ReadFile(str(path)) != IFSelect_RetDone:
        raise ValueError(f"{path}: not a readable STEP file")
    reader.TransferRoots()
    return reader.OneShape()


def from_step(path, density: float) -> dict:
    return from_shape(read_step(path), density)


def from_stl(path, density: float) -> dict:
    import trimesh

    mesh = trimesh.load_mesh(str(path))
    # OCCT leaves a pinhole at each pole of a spherical face (two open edges per sphere);
    # its effect on the volume integrals is ~1e-6 relative. A mesh with more open edges
    # than that explains is refused.
    open_edges = len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))
    if open_edges > MAX_OPEN_EDGES:
        raise ValueError(f"{path}: mesh has {open_edges} open edges; its volume is undefined")
    mesh.density = 1.0
    # trimesh: moment_inertia about the centre of mass, mesh axes
    out = _si(mesh.volume, np.asarray(mesh.center_mass), np.asarray(mesh.moment_inertia), density)
    out["open_edges"] = open_edges
    return out


def relative_difference(a: dict, b: dict) -> dict:
    """Relative differences of mass, centre of mass (against a length scale) and inertia
    (against the largest principal moment)."""
    scale_c = max(np.sqrt(np.max(np.abs(np.linalg.eigvalsh(a["inertia_com"]))) / a["mass"]), 1e-12)
    scale_I = np.max(np.abs(a["inertia_com"]))
    return {"mass": abs(b["mass"] - a["mass"]) / a["mass"],
            "com": float(np.max(np.abs(b["com"] - a["com"])) / scale_c),
            "inertia": float(np.max(np.abs(b["inertia_com"] - a["inertia_com"])) / scale_I)}


def about(props: dict, point) -> np.ndarray:
    """Inertia about a body-frame point (parallel axes)."""
    d = np.asarray(props["com"]) - np.asarray(point, float)
    return props["inertia_com"] + props["mass"] * (d @ d * np.eye(3) - np.outer(d, d))


def step_body(path) -> bytes:
    """A STEP file without its header (the part that must be byte-stable)."""
    data = Path(path).read_bytes()
    k = data.find(b"ENDSEC;")
    return data[k:] if k >= 0 else data
