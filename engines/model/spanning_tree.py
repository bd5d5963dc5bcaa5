"""The delta's spanning tree at home, shared by the engines that build it themselves (MuJoCo,
Pinocchio): each arm on a revolute joint about u_i at its motor joint; on each arm the two
forearms on ball joints at the upper ball centres; on forearm a of each chain the two rods on
revolute joints about the parallelogram's normal n_i at forearm a's axis; the platform free.
The loops it leaves open: each forearm's lower ball to the platform, and each rod's far end
to forearm b (a revolute about n_i: two points ROD_AXIS_SPAN apart on its axis).

Body frames are the kernels' (geometry.BODY_NAMES order, origins and axes at home).
"""

from __future__ import annotations

import numpy as np

from . import kernels, kinematics
from .description import RobotDescription
from .geometry import PLATFORM

ROD_AXIS_SPAN = 0.01  # m between the two points that close a rod's far revolute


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
            for k in range(2):
                out.append((rod_index(i, k), forearm_index(i, 0), "revolute", self.rod_end(i, k, 0), self.normal[i]))
            out.append((forearm_index(i, 1), a, "ball", self.upper_ball(i, 1), None))
        out.append((PLATFORM, None, "free", self.P, None))
        return out

    def closures(self) -> list[tuple[int, int, np.ndarray]]:
        """(body 1, body 2, world point at home) of every loop-closing point: the lower balls,
        then each rod's far revolute as two points on its axis."""
        from .geometry import forearm_index, rod_index

        out = []
        for i in range(3):
            for j in range(2):
                out.append((forearm_index(i, j), PLATFORM, self.lower_ball(i, j)))
            for k in range(2):
                for sg in (-0.5, 0.5):
                    out.append((rod_index(i, k), forearm_index(i, 1),
                                self.rod_end(i, k, 1) + sg * ROD_AXIS_SPAN * self.normal[i]))
        return out
