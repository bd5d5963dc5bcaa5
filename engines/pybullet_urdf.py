"""The generated pybullet model's text: one URDF per chain and one for the platform, with the
frames and constraint pivots of each chain at home (pybullet_engine builds on them)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .model.geometry import PLATFORM, arm_index, forearm_index, rod_index

ROD_AXIS_SPAN = 0.01  # m between the two point constraints of a rod-forearm revolute
LINKS = ("arm", "f0", "f1", "r0", "r1")


def chain_links(geo) -> tuple[str, ...]:
    """A chain's links: LINKS, less the rods for a robot without connecting rods."""
    return LINKS if geo.rods else LINKS[:3]


def _fmt(v):
    return " ".join(f"{x:.17g}" for x in v)


def principal(Ic):
    """Principal moments and axes (a rotation) of an inertia tensor."""
    ev, V = np.linalg.eigh(Ic)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    return ev, V


def _inertial(mass, com, Ic):
    """URDF inertial in principal axes. pybullet diagonalises a tensor itself and places the
    link's centre-of-mass frame (to which constraint pivots refer) on its principal axes:
    with near-equal moments (forearm Ixx ~ Izz) and 1e-13 off-diagonal terms from CAD those
    axes turn arbitrarily, so the axes are chosen here and the pivots use the same frame."""
    ev, V = principal(Ic)
    rpy = Rotation.from_matrix(V).as_euler("xyz")
    return (f'<inertial><origin xyz="{_fmt(com)}" rpy="{_fmt(rpy)}"/><mass value="{mass:.17g}"/>'
            f'<inertia ixx="{ev[0]:.17g}" ixy="0" ixz="0" iyy="{ev[1]:.17g}" iyz="0" izz="{ev[2]:.17g}"/>'
            '</inertial>')


class Chain:
    """Frames, URDF text and constraint pivots of one chain at home."""

    def __init__(self, i, geo, pos, R, b_, P):
        self.i = i
        v = (P + geo.r * geo.e[i] - b_[i]) / geo.L_forearm
        n = np.cross(v, geo.u[i])
        self.n = n / np.linalg.norm(n)
        self.v = v
        self.links = chain_links(geo)
        self.body = {"arm": arm_index(i), "f0": forearm_index(i, 0), "f1": forearm_index(i, 1)}
        self.frames = {"arm": (pos[i], R[i])}
        for j, sg in enumerate((-0.5, 0.5)):
            self.frames[f"f{j}"] = (b_[i] + sg * geo.w * geo.u[i], R[forearm_index(i, j)])
        for k in (0, 1) if geo.rods else ():
            self.body[f"r{k}"] = rod_index(i, k)
            d = geo.L_forearm - geo.s if k else geo.s
            self.frames[f"r{k}"] = (b_[i] - 0.5 * geo.w * geo.u[i] + d * v, R[rod_index(i, k)])
        # per link: centre of mass in the link frame and principal axes (set once the inertias are known)
        self.com_link: dict[str, np.ndarray] = {}
        self.com_axes: dict[str, np.ndarray] = {}

    def set_inertias(self, pos, R, c, I) -> None:
        """Each link's centre of mass in its frame and principal axes, from the bodies' (c, I)."""
        self.com_link = {name: self.local(name, pos[self.body[name]] + R[self.body[name]] @ c[self.body[name]])
                         for name in self.links}
        self.com_axes = {name: principal(I[self.body[name]])[1] for name in self.links}

    def local(self, name, x):
        o, Rf = self.frames[name]
        return Rf.T @ (np.asarray(x) - o)

    def pivot(self, name, x):
        """A point in the link's centre-of-mass frame (principal axes), as pybullet wants it."""
        return self.com_axes[name].T @ (self.local(name, x) - self.com_link[name])

    def origin_in_link(self, name, pos):
        return self.local(name, pos[self.body[name]])


def chain_urdf(ch: Chain, tag: str, m, c, I, pos, R) -> str:
    """Chain ``ch``'s URDF (robot name tagged ``tag``): a fixed mount, the arm on the motor's
    continuous joint, two forearms on spherical joints, the two rods (if the robot has them) on
    continuous joints of forearm 0; inertias of the bodies (m, c, I: mechanics.body_inertias) in principal axes.
    Sets ch.com_link and ch.com_axes, which the constraint pivots refer to."""
    ch.set_inertias(pos, R, c, I)
    xml = [f'<robot name="chain{ch.i}_{tag}">',
           f'<link name="mount">{_inertial(1.0, np.zeros(3), 1e-3 * np.eye(3))}</link>']  # fixed
    for name in ch.links:
        b = ch.body[name]
        xml.append(f'<link name="{name}">{_inertial(m[b], ch.com_link[name], I[b])}</link>')

    def joint(jn, typ, parent, child, axis=None):
        op, Rp = ch.frames["arm" if parent == "mount" else parent]
        oc, Rc = ch.frames[child]
        rpy = Rotation.from_matrix(Rp.T @ Rc).as_euler("xyz")
        s = (f'<joint name="{jn}" type="{typ}"><parent link="{parent}"/><child link="{child}"/>'
             f'<origin xyz="{_fmt(Rp.T @ (oc - op))}" rpy="{_fmt(rpy)}"/>')
        if axis is not None:
            s += f'<axis xyz="{_fmt(axis)}"/>'
        return s + '<limit effort="1e9" velocity="1e4"/><dynamics damping="0" friction="0"/></joint>'

    xml += [joint("motor", "continuous", "mount", "arm", [0, 1, 0]),
            joint("ball0", "spherical", "arm", "f0", [0, 0, 1]),
            joint("ball1", "spherical", "arm", "f1", [0, 0, 1])]
    xml += [joint(f"rod{k}", "continuous", "f0", f"r{k}", [0, 0, 1]) for k in (0, 1) if f"r{k}" in ch.body]
    xml.append("</robot>")
    return "\n".join(xml)


def platform_urdf(tag: str, m, c, I) -> str:
    """The free platform's URDF, one link."""
    return (f'<robot name="platform_{tag}"><link name="platform">{_inertial(m[PLATFORM], c[PLATFORM], I[PLATFORM])}'
            "</link></robot>")
