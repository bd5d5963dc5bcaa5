"""The delta as MJCF text (MuJoCo's model format), built from a description at home.

The tree is model.spanning_tree's (hinges, ball joints, a free platform). The loops close by
`connect` equalities: each forearm's lower ball to the platform, and each rod's far end to
forearm b at two points of its hinge axis (ROD_AXIS_SPAN apart), so that the rods hold
forearm b's spin about its own axis as the other engines do (one point would leave that spin
free; the second point's moment about the rod is the redundant part, which MuJoCo's
regularised solver spreads like any other indeterminate component). A robot without connecting
rods has neither rod bodies nor their equalities: the six lower balls are its only closures.

Body frames are the kernels', so positions, rotations and velocities read straight into a
Trajectory. The MJCF has one tree per arm and a free platform: a tool that wants one root
(Pinocchio's MJCF reader) does not read it. Inertias
are given about the centre of mass in the body frame (fullinertia); MuJoCo diagonalises them
itself without moving the body frame, to which every anchor refers.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .model.description import RobotDescription
from .model.geometry import BODY_NAMES, arm_index
from .model.mechanics import body_inertias
from .model.spanning_tree import Layout


def _v(x) -> str:
    return " ".join(f"{float(a):.17g}" for a in np.ravel(x))


def wxyz(R) -> np.ndarray:
    """MuJoCo's quaternion (w, x, y, z) of a rotation matrix."""
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def mjcf(description: RobotDescription, step: float, integrator: str, solref: tuple, solimp: tuple,
         tolerance: float, iterations: int) -> tuple[str, Layout]:
    """The model's MJCF text and the layout it was written from."""
    lay = Layout(description)
    m, c, I = body_inertias(description)

    def inertial(b):
        J = I[b]
        return (f'<inertial pos="{_v(c[b])}" mass="{m[b]:.17g}" '
                f'fullinertia="{_v([J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]])}"/>')

    def open_body(parent, b):
        p, R = lay.relative(parent, b)
        return f'<body name="{BODY_NAMES[b]}" pos="{_v(p)}" quat="{_v(wxyz(R))}">{inertial(b)}'

    xml = [f'<mujoco model="{description.name or "delta"}">',
           '<compiler angle="radian" autolimits="true"/>',
           f'<option timestep="{step:.17g}" integrator="{integrator}" solver="Newton" '
           f'tolerance="{tolerance:.17g}" iterations="{iterations}" gravity="{_v(description.gravity_vector())}">'
           '<flag contact="disable"/></option>',
           f'<default><equality solref="{_v(solref)}" solimp="{_v(solimp)}"/>'
           '<joint damping="0" armature="0" frictionloss="0"/></default>',
           '<worldbody>']
    tree = lay.tree()
    children: dict[int | None, list] = {}
    for rec in tree:
        children.setdefault(rec[1], []).append(rec)
    motors = [arm_index(i) for i in range(3)]

    def joint(body, kind, point, axis) -> str:
        if kind == "free":
            return '<freejoint name="platform_free"/>'
        name = f"motor{motors.index(body) + 1}" if body in motors else f"{BODY_NAMES[body]}_{kind}"
        pos = _v(lay.local(body, point))
        if kind == "ball":
            return f'<joint name="{name}" type="ball" pos="{pos}"/>'
        return f'<joint name="{name}" type="hinge" pos="{pos}" axis="{_v(lay.R[body].T @ axis)}"/>'

    def emit(rec):  # a body, its joint, then its subtree
        body, parent, kind, point, axis = rec
        xml.append(open_body(parent, body) + joint(body, kind, point, axis))
        for child in children.get(body, []):
            emit(child)
        xml.append("</body>")

    for rec in children[None]:
        emit(rec)
    xml.append("</worldbody><equality>")
    for b1, b2, x in lay.closures():
        xml.append(f'<connect body1="{BODY_NAMES[b1]}" body2="{BODY_NAMES[b2]}" anchor="{_v(lay.local(b1, x))}"/>')
    xml.append("</equality><actuator>")
    for i in range(len(motors)):
        xml.append(f'<motor name="drive{i + 1}" joint="motor{i + 1}" gear="1"/>')
    xml.append("</actuator></mujoco>")
    return "\n".join(xml), lay
