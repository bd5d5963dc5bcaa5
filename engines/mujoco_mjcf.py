"""The delta as MJCF text (MuJoCo's model format), built from a description at home.

The tree is model.spanning_tree's (hinges, ball joints, a free platform). The loops close by
`connect` equalities: each forearm's lower ball to the platform, and each rod's far end to
forearm b at two points of its hinge axis (ROD_AXIS_SPAN apart), so that the rods hold
forearm b's spin about its own axis as the other engines do (one point would leave that spin
free; the second point's moment about the rod is the redundant part, which MuJoCo's
regularised solver spreads like any other indeterminate component).

Body frames are the kernels', so positions, rotations and velocities read straight into a
Trajectory. The MJCF has one tree per arm and a free platform: a tool that wants one root
(Pinocchio's MJCF reader) does not read it. Inertias
are given about the centre of mass in the body frame (fullinertia); MuJoCo diagonalises them
itself without moving the body frame, to which every anchor refers.
"""

from __future__ import annotations

import numpy as np

from .model.description import RobotDescription
from .model.geometry import BODY_NAMES, PLATFORM, arm_index, forearm_index, rod_index
from .model.mechanics import body_inertias
from .model.spanning_tree import ROD_AXIS_SPAN, Layout


def _v(x) -> str:
    return " ".join(f"{float(a):.17g}" for a in np.ravel(x))


def _quat(R) -> str:
    """MuJoCo's (w, x, y, z) of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return _v([w, x, y, z])


def mjcf(description: RobotDescription, step: float, integrator: str, solref: tuple, solimp: tuple,
         tolerance: float, iterations: int) -> tuple[str, Layout]:
    """The model's MJCF text and the layout it was written from."""
    lay = Layout(description)
    geo = description.geometry
    m, c, I = body_inertias(description)

    def inertial(b):
        J = I[b]
        return (f'<inertial pos="{_v(c[b])}" mass="{m[b]:.17g}" '
                f'fullinertia="{_v([J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]])}"/>')

    def open_body(parent, b):
        p, R = lay.relative(parent, b)
        return f'<body name="{BODY_NAMES[b]}" pos="{_v(p)}" quat="{_quat(R)}">{inertial(b)}'

    xml = [f'<mujoco model="{description.name or "delta"}">',
           '<compiler angle="radian" autolimits="true"/>',
           f'<option timestep="{step:.17g}" integrator="{integrator}" solver="Newton" '
           f'tolerance="{tolerance:.17g}" iterations="{iterations}" gravity="{_v(description.gravity_vector())}">'
           '<flag contact="disable"/></option>',
           f'<default><equality solref="{_v(solref)}" solimp="{_v(solimp)}"/>'
           '<joint damping="0" armature="0" frictionloss="0"/></default>',
           '<worldbody>']
    for i in range(3):
        a = arm_index(i)
        xml.append(open_body(None, a))
        xml.append(f'<joint name="motor{i + 1}" type="hinge" pos="0 0 0" axis="{_v(lay.R[a].T @ geo.u[i])}"/>')
        for j in range(2):
            f = forearm_index(i, j)
            xml.append(open_body(a, f))
            top = lay.local(f, lay.upper_ball(i, j))
            xml.append(f'<joint name="{BODY_NAMES[f]}_ball" type="ball" pos="{_v(top)}"/>')
            if j == 0:
                for k in range(2):
                    r = rod_index(i, k)
                    xml.append(open_body(f, r))
                    xml.append(f'<joint name="{BODY_NAMES[r]}_hinge" type="hinge" '
                               f'pos="{_v(lay.local(r, lay.rod_end(i, k, 0)))}" '
                               f'axis="{_v(lay.R[r].T @ lay.normal[i])}"/></body>')
            xml.append("</body>")
        xml.append("</body>")
    xml.append(open_body(None, PLATFORM) + '<freejoint name="platform_free"/></body>')
    xml.append("</worldbody><equality>")
    for i in range(3):
        for j in range(2):
            f = forearm_index(i, j)
            xml.append(f'<connect body1="{BODY_NAMES[f]}" body2="platform" '
                       f'anchor="{_v(lay.local(f, lay.lower_ball(i, j)))}"/>')
        for k in range(2):
            r = rod_index(i, k)
            for sg in (-0.5, 0.5):
                x = lay.rod_end(i, k, 1) + sg * ROD_AXIS_SPAN * lay.normal[i]
                xml.append(f'<connect body1="{BODY_NAMES[r]}" body2="{BODY_NAMES[forearm_index(i, 1)]}" '
                           f'anchor="{_v(lay.local(r, x))}"/>')
    xml.append("</equality><actuator>")
    for i in range(3):
        xml.append(f'<motor name="drive{i + 1}" joint="motor{i + 1}" gear="1"/>')
    xml.append("</actuator></mujoco>")
    return "\n".join(xml), lay
