"""The delta's spanning tree at home, shared by the engines that build it themselves (MuJoCo,
Pinocchio): each arm on a revolute joint about u_i at its motor joint; on each arm the two
forearms on ball joints at the upper ball centres; on forearm a of each chain the two rods on
revolute joints about the parallelogram's normal n_i at forearm a's axis; the platform free.
The loops it leaves open: each forearm's lower ball to the platform, and each rod's far end
to forearm b (a revolute about n_i: two points ROD_AXIS_SPAN apart on its axis).

A robot without connecting rods (geometry.rods False) has no rod bodies and no rod closures:
its rod slots of the body layout are left out of the tree (geometry.present), and the only
loops are the six lower balls.

Body frames are the kernels' (geometry.BODY_NAMES order, origins and axes at home).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from . import kernels, kinematics
from .description import RobotDescription
from .geometry import PLATFORM

ROD_AXIS_SPAN = 0.01  # m between the two points that close a rod's far revolute
NOTHING = np.zeros(0)  # a JointState field its joint's kind does not have


class Layout:
    """The home pose of every body and the points the joints and equalities need, in world
    coordinates (the MJCF is written from it, and the engine maps its states back with it)."""

    def __init__(self, description: RobotDescription):
        geo = self.geometry = description.geometry
        self.home = kinematics.home_angles(geo)
        bs = kinematics.body_states(self.home, geometry=geo)
        self.pos, self.R = bs.position[0], bs.rotation[0]
        self.elbow = kernels.elbows(self.home, geo.kernel_array(), geo.e)
        self.P = self.pos[PLATFORM]
        self.normal, self.along = [], []  # per chain: the parallelogram's normal, forearm direction
        for i in range(3):
            v = (self.P + geo.r * geo.e[i] - self.elbow[i]) / geo.L_forearm
            n = np.cross(v, geo.u[i])
            self.normal.append(n / np.linalg.norm(n))
            self.along.append(v)

    def local(self, body: int, x) -> np.ndarray:
        """World point x in body's frame at home."""
        return self.R[body].T @ (np.asarray(x, float) - self.pos[body])

    def relative(self, parent: int | None, child: int) -> tuple[np.ndarray, np.ndarray]:
        """(pos, rotation) of child's frame in parent's (world when parent is None)."""
        if parent is None:
            return self.pos[child], self.R[child]
        return self.local(parent, self.pos[child]), self.R[parent].T @ self.R[child]

    def upper_ball(self, i: int, j: int) -> np.ndarray:
        geo = self.geometry
        return self.elbow[i] + (j - 0.5) * geo.w * geo.u[i]

    def lower_ball(self, i: int, j: int) -> np.ndarray:
        geo = self.geometry
        return self.P + geo.r * geo.e[i] + (j - 0.5) * geo.w * geo.u[i]

    def rod_end(self, i: int, k: int, j: int) -> np.ndarray:
        """Rod k's end on forearm j (k 0: upper, at s from the upper balls; 1: lower)."""
        geo = self.geometry
        d = geo.L_forearm - geo.s if k else geo.s
        return self.upper_ball(i, j) + d * self.along[i]

    def tree(self) -> list[tuple[int, int | None, str, np.ndarray, np.ndarray | None]]:
        """(body, parent body or None, joint kind "revolute" | "ball" | "free", joint point,
        revolute axis) in depth-first order, world coordinates at home."""
        from .geometry import arm_index, forearm_index, rod_index

        out: list[tuple[int, int | None, str, np.ndarray, np.ndarray | None]] = []
        for i in range(3):
            a = arm_index(i)
            out.append((a, None, "revolute", self.pos[a], self.geometry.u[i]))
            # depth first, every subtree contiguous (Pinocchio's algorithms assume it: with forearm
            # b between forearm a and its rods, its mass matrix was wrong)
            out.append((forearm_index(i, 0), a, "ball", self.upper_ball(i, 0), None))
            for k in range(2 if self.geometry.rods else 0):
                out.append((rod_index(i, k), forearm_index(i, 0), "revolute", self.rod_end(i, k, 0), self.normal[i]))
            out.append((forearm_index(i, 1), a, "ball", self.upper_ball(i, 1), None))
        out.append((PLATFORM, None, "free", self.P, None))
        return out

    def closures(self) -> list[tuple[int, int, np.ndarray]]:
        """(body 1, body 2, world point at home) of every loop-closing point: the lower balls,
        then each rod's far revolute as two points on its axis (none without rods)."""
        from .geometry import forearm_index, rod_index

        out = []
        for i in range(3):
            for j in range(2):
                out.append((forearm_index(i, j), PLATFORM, self.lower_ball(i, j)))
            for k in range(2 if self.geometry.rods else 0):
                for sg in (-0.5, 0.5):
                    out.append((rod_index(i, k), forearm_index(i, 1),
                                self.rod_end(i, k, 1) + sg * ROD_AXIS_SPAN * self.normal[i]))
        return out

    def joint_states(self, bs) -> list[JointState]:
        """Every tree joint's coordinates along body states ``bs`` (T samples, kinematics
        .BodyStates), in tree order: a revolute's angle from home and rate, a ball's rotation
        from its home pose in the parent and the relative angular velocity in the child's
        frame, the free platform's world pose, origin velocity and its angular velocity in its
        own frame. Each engine writes them in its own coordinates."""
        pos, R, omg = bs.position, bs.rotation, bs.angular_velocity
        out = []
        for body, parent, kind, _, axis in self.tree():
            Rb = R[:, body]
            if kind == "free":
                out.append(JointState(body, kind, rotation=Rb, omega=np.einsum("tji,tj->ti", Rb, omg[:, body]),
                                      position=pos[:, body], velocity=bs.velocity[:, body]))
                continue
            Rp = np.broadcast_to(np.eye(3), Rb.shape) if parent is None else R[:, parent]
            home = self.R[body] if parent is None else self.R[parent].T @ self.R[body]
            rel = home.T @ np.einsum("tji,tjk->tik", Rp, Rb)  # rotation from its home
            w_rel = np.einsum("tji,tj->ti", Rb, omg[:, body] - (0.0 if parent is None else omg[:, parent]))
            if kind == "ball":
                out.append(JointState(body, kind, rotation=rel, omega=w_rel))
            else:
                a = self.R[body].T @ np.asarray(axis)  # the axis in the body's frame
                out.append(JointState(body, kind, angle=Rotation.from_matrix(rel).as_rotvec() @ a, rate=w_rel @ a))
        return out


class JointState(NamedTuple):
    """One tree joint's coordinates along T samples (Layout.joint_states): the fields its
    kind has, NOTHING (an empty array) for the others."""
    body: int
    kind: str
    angle: np.ndarray = NOTHING     # (T,) revolute: rad from home
    rate: np.ndarray = NOTHING      # (T,) revolute: rad/s
    rotation: np.ndarray = NOTHING  # (T, 3, 3) ball: from its home pose; free: world
    omega: np.ndarray = NOTHING     # (T, 3) ball: relative, free: the body's, in its frame
    position: np.ndarray = NOTHING  # (T, 3) free: the origin in the world
    velocity: np.ndarray = NOTHING  # (T, 3) free: the origin's, world axes
