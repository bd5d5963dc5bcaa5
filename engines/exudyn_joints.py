"""The joints of the Exudyn model's chains (exudyn_engine builds the bodies and motors), and
the check of their Gruebler count against the rank Exudyn finds.

Per chain: two spherical joints arm-forearm and two forearm-platform; with connecting rods,
each rod on a revolute joint to forearm a and, to forearm b, either a second revolute (the
paper's Table 1, redundant) or a generic joint that constrains only what the loop still needs
(rod frame x = u_i, z = n_i: upper rod translations y, z and rotation y, lower rod
translation y). A robot without rods has the spherical joints alone, in either joint set."""

from __future__ import annotations

from typing import NamedTuple

import exudyn as exu
import numpy as np

from .model import kernels
from .model.geometry import PLATFORM, forearm_index, rod_index

SPHERICAL_EQUATIONS, REVOLUTE_EQUATIONS = 3, 5
MOTOR_EQUATIONS = 6  # a motor joint, all axes constrained while its angle is prescribed


def locked_mobility(geometry) -> int:
    """Degrees of freedom left with the three motors locked: none with connecting rods (the
    robot is a structure); without them each of the six forearms, on a ball at either end,
    still spins about its ball-to-ball axis."""
    return 0 if geometry.rods else 6


def add_chain_joints(mbs, bodies, geometry, th0, P, joint_set: str) -> int:
    """Each chain's joints (the joint set's) between ``bodies`` (object numbers by layout
    slot) at the home angles ``th0``, platform at ``P``; returns their constraint equations."""
    g = geometry
    equations = 0
    b_ = kernels.elbows(th0, g.kernel_array(), g.e)
    for i in range(3):
        for j, sg in enumerate((-0.5, 0.5)):
            f = forearm_index(i, j)
            equations += 2 * SPHERICAL_EQUATIONS
            mbs.CreateSphericalJoint(itemNumbers=[bodies[i], bodies[f]], position=b_[i] + sg * g.w * g.u[i],
                                     show=False)
            mbs.CreateSphericalJoint(itemNumbers=[bodies[f], bodies[PLATFORM]],
                                     position=P + g.r * g.e[i] + sg * g.w * g.u[i], show=False)
        if g.rods:
            equations += _add_rod_joints(mbs, bodies, g, i, b_, P, joint_set)
    return equations


def _add_rod_joints(mbs, bodies, g, i, b_, P, joint_set: str) -> int:
    v = (P + g.r * g.e[i] - b_[i]) / g.L_forearm
    n = np.cross(v, g.u[i])
    n /= np.linalg.norm(n)
    rod_axes = np.column_stack([g.u[i], np.cross(n, g.u[i]), n])
    fa, fb = bodies[forearm_index(i, 0)], bodies[forearm_index(i, 1)]
    equations = 0
    for lower in (0, 1):
        rod = bodies[rod_index(i, lower)]
        d = g.L_forearm - g.s if lower else g.s
        equations += REVOLUTE_EQUATIONS
        mbs.CreateRevoluteJoint(itemNumbers=[rod, fa], position=b_[i] - 0.5 * g.w * g.u[i] + d * v, axis=n,
                                useGlobalFrame=True, show=False)
        xb = b_[i] + 0.5 * g.w * g.u[i] + d * v
        if joint_set == "paper":
            equations += REVOLUTE_EQUATIONS
            mbs.CreateRevoluteJoint(itemNumbers=[rod, fb], position=xb, axis=n, useGlobalFrame=True, show=False)
        else:
            axes = [0, 1, 0, 0, 0, 0] if lower else [0, 1, 1, 0, 1, 0]
            equations += sum(axes)
            mbs.CreateGenericJoint(itemNumbers=[rod, fb], position=xb, rotationMatrixAxes=rod_axes,
                                   constrainedAxes=axes, useGlobalFrame=True, show=False)
    return equations


class ModelCounts(NamedTuple):
    """Exudyn's DOF analysis of the system with the motors locked, and what Gruebler's count
    says it must find (a misplaced or misaligned joint changes the rank, not the count)."""
    redundant: int  # Exudyn's redundant constraints
    dof: int  # Exudyn's degrees of freedom
    gruebler_redundant: int
    mobility: int  # locked_mobility

    def problem(self) -> str | None:
        if (self.redundant, self.dof) == (self.gruebler_redundant, self.mobility):
            return None
        return (f"{self.redundant} redundant constraints and {self.dof} DOF with the motors locked "
                f"(expected {self.gruebler_redundant}, {self.mobility})")


def model_counts(mbs, equations: int, n_bodies: int, geometry) -> ModelCounts:
    """The counts of the assembled system ``mbs`` of ``n_bodies`` rigid bodies and ``equations``
    joint equations (the motors locked)."""
    dof = exu.solver.ComputeSystemDegreeOfFreedom(mbs, useSVD=True)
    mobility = locked_mobility(geometry)
    return ModelCounts(int(dof["redundantConstraints"]), int(dof["degreeOfFreedom"]),
                       equations - (6 * n_bodies - mobility), mobility)
