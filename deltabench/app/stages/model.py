"""Stage `model`: the robot description and the kinematics' IK -> FK round trip."""

from __future__ import annotations

import numpy as np

from deltabench.engines.model import kinematics
from deltabench.reports.report import Section, Table


def run(ctx):
    desc = ctx.description
    th0 = kinematics.home_angles(desc.geometry)
    rng = np.random.default_rng(ctx.seed)
    box = np.array([0.3, 0.3, 0.25]) * desc.geometry.reach_ratio  # the D3S-800's, scaled to the robot
    P = np.array(desc.geometry.home) + rng.uniform(-box, box, (2000, 3))
    th, ok = kinematics.inverse_reachable(P, desc.geometry)  # another robot's box may reach past its arms
    P, th = P[ok], th[ok]
    err = float(np.abs(kinematics.forward(th, desc.geometry) - P).max())
    rows = []
    for k in desc.kinds:
        b = desc.bodies[k]
        I = b.inertia_matrix
        rows.append([k, b.mass, *b.com, I[0, 0], I[1, 1], I[2, 2], b.source[:60]])
    res = {"home_angle_deg": float(np.rad2deg(th0[0])), "ik_fk_roundtrip_max_m": err,
           "roundtrip_samples": len(P), "seed": ctx.seed, "description": desc.to_dict()}
    sec = Section("Robot description and kinematics", [
        f"Inertial parameters: {desc.name} ({desc.source}).",
        f"Home motor angle {res['home_angle_deg']:.6f} deg"
        + (" (check value -1.528476 deg, docs/conventions.md). " if desc.is_d3s800 else ". ") +
        f"IK -> FK round trip over {len(P)} random workspace points (seed {ctx.seed}): "
        f"max error {err:.2e} m."],
        [Table(["body", "mass kg", "cx m", "cy m", "cz m", "Ixx", "Iyy", "Izz (kg m^2, about COM)",
                "source"], rows, "per body kind, body frames of engines/model/kernels/")])
    return sec, res


def headline(res) -> str:
    return f"home angle {res['home_angle_deg']:.6f} deg; IK -> FK round trip {res['ik_fk_roundtrip_max_m']:.1e} m"
