"""Engine-independent mechanics from body states: energy and the wrench on the base.

Used to post-process any engine's body motion and as independent checks (momentum
balance, energy balance) of the reactions and torques an engine reports.
"""

from __future__ import annotations

import numpy as np

from .description import RobotDescription
from .effects import rotor_inertia
from .geometry import BODY_KIND, KINDS
from .kinematics import BodyStates


def body_inertias(desc: RobotDescription):
    """Per body: mass (16,), centre of mass in the body frame (16, 3), inertia about it
    (16, 3, 3); effects applied (payload on the platform, rotor inertia on each arm).

    The rotor is a thin disk on the motor axis (the arm's y) turning with the arm: polar
    inertia J about y, J / 2 about x and z, no mass. Adding J about y alone breaks the
    triangle inequality of a slender arm, which pybullet answers by zeroing the inertia and
    Exudyn with a warning; the disk's x, z parts only change the indeterminate moments normal
    to the axis (the arm turns about y alone)."""
    eff = desc.effective_bodies()
    m = np.array([eff[KINDS[k]].mass for k in BODY_KIND])
    c = np.array([eff[KINDS[k]].com_vector for k in BODY_KIND])
    I = np.array([eff[KINDS[k]].inertia_matrix for k in BODY_KIND])
    J = rotor_inertia(desc.joint_effects())
    for i in range(3):
        I[i] += J[i] * np.diag([0.5, 1.0, 0.5])
    return m, c, I


def _mechanics(bs: BodyStates, desc: RobotDescription):
    from . import kernels

    states = kernels.BodyStates(*(kernels.c_array(x) for x in (bs.position, bs.rotation, bs.velocity,
                                                                bs.angular_velocity, bs.acceleration,
                                                                bs.angular_acceleration)))
    return kernels.body_mechanics_traj(states, kernels.c_array(desc.gravity_vector()),
                                       kernels.body_inertias(*body_inertias(desc)))


def energy(bs: BodyStates, desc: RobotDescription) -> tuple[np.ndarray, np.ndarray]:
    """Kinetic and potential energy (J) of the moving bodies; potential zero at z = 0
    (compiled: kernels.dynamics.body_mechanics_traj)."""
    kin, pot, _ = _mechanics(bs, desc)
    return kin, pot


def base_wrench(bs: BodyStates, desc: RobotDescription) -> np.ndarray:
    """Total wrench (T, 6) the moving bodies exert on the base, moment about the base origin:
    gravity minus the rate of change of momentum (all joint and motor reactions summed)."""
    return _mechanics(bs, desc)[2]
