"""The joint set of the reference DAE: Table 1 of the paper as point (3-row) and
perpendicularity (1-row) constraints, the layout of their rows in Phi, and the choice of a
maximal independent subset of rows.

Redundancy. Table 1 holds 18 redundant constraint equations (111 joint equations remove only
93 freedoms). Their multipliers are not unique: we keep a maximal independent subset of rows,
chosen once at assembly by a greedy rank test in a fixed priority order (normalisation, motor
revolutes, spherical joints, then rod revolutes), and give the dropped rows zero multipliers:
one of the equally valid multiplier sets. Accelerations, and every determinate reaction
(motor torques, motor-revolute forces, total base wrench), do not depend on that choice; the
motor-revolute moments about axes normal to the motor axis do (docs/conventions.md).
"""

from __future__ import annotations

import numpy as np

from ..model import kernels, kinematics
from ..model.geometry import FIRST_ROD, N_BODIES, PLATFORM, arm_index, forearm_index, rod_index
from .workspaces import GROUND, NQ, JointTables

ZHAT = np.array([0.0, 0.0, 1.0])
RANK_TOL = 1e-9  # a row is independent of the kept ones when its residual exceeds this x |row|


class JointSet:
    """Table 1 of the paper as lists of point constraints (joint, body i, s_i, body j, s_j or
    a world point) and perpendicularity constraints (joint, body i, h_i, body j, f_j or a world
    vector), vectors in body-origin frames, each tagged with the joint (name, kind) it belongs
    to, in the priority order used to pick independent rows."""

    def __init__(self, geometry):
        th0 = kinematics.home_angles(geometry)
        bs = kinematics.body_states(th0, geometry=geometry)
        self.home_pos, self.home_R, self.home_angles = bs.position[0], bs.rotation[0], th0
        self.points: list[tuple] = []
        self.dots: list[tuple] = []
        self.joints: list[tuple[str, str]] = []
        elbows = kernels.elbows(th0, geometry.kernel_array(), geometry.e)
        self._motors(geometry)
        self._balls(geometry, elbows)
        if geometry.rods:
            self._rods(geometry, elbows)
        else:
            self._placeholders()

    def _local(self, b, x):
        return self.home_R[b].T @ (x - self.home_pos[b])

    def _ldir(self, b, d):
        return self.home_R[b].T @ d

    def _joint(self, name, kind):
        self.joints.append((name, kind))
        return len(self.joints) - 1

    def _motors(self, g):
        for i in range(3):
            a = g.R * g.e[i]
            j = self._joint(f"motor{i + 1}", "revolute")
            self.points.append((j, arm_index(i), self._local(arm_index(i), a), GROUND, a))
            h = self._ldir(arm_index(i), g.u[i])
            self.dots.append((j, arm_index(i), h, GROUND, g.e[i].copy()))
            self.dots.append((j, arm_index(i), h, GROUND, ZHAT.copy()))

    def _balls(self, g, elbows):
        P = self.home_pos[PLATFORM]
        for i in range(3):
            for side, sg in enumerate((-0.5, 0.5)):
                f = forearm_index(i, side)
                up = elbows[i] + sg * g.w * g.u[i]
                lo = P + g.r * g.e[i] + sg * g.w * g.u[i]
                j = self._joint(f"ball_upper{i + 1}{'ab'[side]}", "spherical")
                self.points.append((j, arm_index(i), self._local(arm_index(i), up), f, self._local(f, up)))
                j = self._joint(f"ball_lower{i + 1}{'ab'[side]}", "spherical")
                self.points.append((j, f, self._local(f, lo), PLATFORM, self._local(PLATFORM, lo)))

    def _rods(self, g, elbows):
        P = self.home_pos[PLATFORM]
        for i in range(3):
            v = (P + g.r * g.e[i] - elbows[i]) / g.L_forearm
            n = np.cross(v, g.u[i])
            n /= np.linalg.norm(n)
            perp1 = g.u[i] - (g.u[i] @ n) * n
            perp1 /= np.linalg.norm(perp1)
            perp2 = np.cross(n, perp1)
            for lower in (0, 1):
                rod = rod_index(i, lower)
                for side, sg in enumerate((-0.5, 0.5)):
                    f = forearm_index(i, side)
                    ball = elbows[i] + sg * g.w * g.u[i]
                    x = ball + (g.L_forearm - g.s if lower else g.s) * v
                    j = self._joint(f"rod{i + 1}{'ul'[lower]}{'ab'[side]}", "revolute")
                    self.points.append((j, rod, self._local(rod, x), f, self._local(f, x)))
                    hr = self._ldir(rod, n)
                    self.dots.append((j, rod, hr, f, self._ldir(f, perp1)))
                    self.dots.append((j, rod, hr, f, self._ldir(f, perp2)))


    def _placeholders(self):
        """A robot without rods keeps the layout's rod slots (the compiled DAE is sized for
        16 bodies) as massless placeholders welded to the ground: a point and three
        perpendicularity rows each, touching no other body, so they take no part in the
        motion (reference.engine gives them unit inertia and no weight; trajectories show NaN)."""
        for b in range(FIRST_ROD, PLATFORM):
            j = self._joint(f"placeholder{b - FIRST_ROD + 1} (no rod)", "fixed")
            x = self.home_pos[b]
            self.points.append((j, b, np.zeros(3), GROUND, x.copy()))
            axes = self.home_R[b].T  # the world axes in body axes
            for k in range(3):
                self.dots.append((j, b, axes[:, k].copy(), GROUND, np.eye(3)[(k + 1) % 3].copy()))


class RowLayout:
    """The rows of Phi for a joint set: 16 normalisations, 3 rows per point constraint, one per
    perpendicularity constraint (assembly.py), then 3 driving rows when a motion is
    prescribed; the tables in body-origin frames; the joint of each constraint; the bodies each
    row touches; and the priority order of the rank test."""

    def __init__(self, joint_set: JointSet):
        pts, dts = joint_set.points, joint_set.dots
        self.names = [name for name, _ in joint_set.joints]
        self.point_joint = np.array([p[0] for p in pts], dtype=np.int64)
        self.dot_joint = np.array([d[0] for d in dts], dtype=np.int64)
        self.origin_tables = JointTables(
            np.array([p[1] for p in pts], dtype=np.int64), np.array([p[2] for p in pts], dtype=float),
            np.array([p[3] for p in pts], dtype=np.int64), np.array([p[4] for p in pts], dtype=float),
            np.array([d[1] for d in dts], dtype=np.int64), np.ascontiguousarray([d[2] for d in dts], dtype=float),
            np.array([d[3] for d in dts], dtype=np.int64), np.ascontiguousarray([d[4] for d in dts], dtype=float))
        self.n_point, self.n_dot = len(pts), len(dts)
        self.n_rows_full = N_BODIES + 3 * self.n_point + self.n_dot
        self.priority = np.concatenate([np.arange(N_BODIES), self._joint_rows_in_order()])
        self.row_bodies = self._row_bodies()

    def _joint_rows_in_order(self):
        """The joint rows (after the normalisations) joint by joint, each joint's point rows and
        then its perpendicularity rows."""
        idx = []
        for jid in range(len(self.names)):
            for k in np.flatnonzero(self.point_joint == jid):
                idx += [N_BODIES + 3 * k + c for c in range(3)]
            for k in np.flatnonzero(self.dot_joint == jid):
                idx.append(N_BODIES + 3 * self.n_point + k)
        return np.array(idx, dtype=np.int64)

    def _row_bodies(self):
        """(n_rows_full + 3, 2): the bodies each row touches (-1: none, or ground)."""
        tab = self.origin_tables
        nb = N_BODIES
        rb = np.full((self.n_rows_full + 3, 2), -1, dtype=np.int64)
        rb[:nb, 0] = np.arange(nb)
        for k in range(self.n_point):
            rb[nb + 3 * k:nb + 3 * k + 3] = (tab.point_i[k], tab.point_j[k])
        for k in range(self.n_dot):
            rb[nb + 3 * self.n_point + k] = (tab.dot_i[k], tab.dot_j[k])
        rb[self.n_rows_full:, 0] = [arm_index(i) for i in range(3)]
        return rb

    def com_tables(self, com) -> JointTables:
        """The tables with vectors from the centres of mass ``com`` (N_BODIES, 3, body axes)."""
        t = self.origin_tables
        sj = t.point_sj.copy()
        mask = t.point_j != GROUND
        sj[mask] -= com[t.point_j[mask]]
        return t._replace(point_si=np.ascontiguousarray(t.point_si - com[t.point_i]), point_sj=np.ascontiguousarray(sj))

    def motor_rows(self) -> list[list[int]]:
        """Each motor joint's rows of the full Phi."""
        rows = []
        for i in range(3):
            rr = [N_BODIES + 3 * int(k) + c for k in np.flatnonzero(self.point_joint == i) for c in range(3)]
            rr += [N_BODIES + 3 * self.n_point + int(k) for k in np.flatnonzero(self.dot_joint == i)]
            rows.append(rr)
        return rows

    def describe(self, r) -> str:
        """A row of the full Phi in words."""
        if r < N_BODIES:
            return f"normalisation of body {r}"
        r -= N_BODIES
        if r < 3 * self.n_point:
            k, c = divmod(r, 3)
            return f"{self.names[self.point_joint[k]]} point {'xyz'[c]}"
        k = r - 3 * self.n_point
        return f"{self.names[self.dot_joint[k]]} axis"

    def independent_rows(self, Jfull) -> np.ndarray:
        """A maximal independent subset of the rows of ``Jfull`` (the full Phi_q at some
        configuration), greedily in priority order, sorted."""
        basis = np.zeros((0, NQ))
        keep = []
        for r in self.priority:
            row = Jfull[r]
            res = row - basis.T @ (basis @ row)
            res = res - basis.T @ (basis @ res)
            nr = np.linalg.norm(res)
            if nr > RANK_TOL * max(float(np.linalg.norm(row)), 1.0):
                basis = np.vstack([basis, res / nr])
                keep.append(r)
        return np.array(sorted(keep), dtype=np.int64)
