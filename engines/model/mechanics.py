"""Engine-independent mechanics from body states: energy and the wrench on the base.

Used to post-process any engine's body motion and as independent checks (momentum
balance, energy balance) of the reactions and torques an engine reports.
"""

from __future__ import annotations

import numpy as np

from .description import RobotDescription
from .effects import rotor_inertia
from .geometry import BODY_KIND, KINDS, PLATFORM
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
    m, c, I = np.zeros(len(BODY_KIND)), np.zeros((len(BODY_KIND), 3)), np.zeros((len(BODY_KIND), 3, 3))
    for b, k in enumerate(BODY_KIND):
        if KINDS[k] in eff:  # a robot without rods: no mass in their slots
            m[b], c[b], I[b] = eff[KINDS[k]].mass, eff[KINDS[k]].com_vector, eff[KINDS[k]].inertia_matrix
    J = rotor_inertia(desc.joint_effects())
    for i in range(3):
        I[i] += J[i] * np.diag([0.5, 1.0, 0.5])
    return m, c, I


def _mechanics(bs: BodyStates, desc: RobotDescription):
    from . import kernels

    arrays = [bs.position, bs.rotation, bs.velocity, bs.angular_velocity, bs.acceleration, bs.angular_acceleration]
    absent = ~desc.geometry.present
    if absent.any():  # the NaN of a body the robot does not have (Trajectory.for_robot): no mass there
        arrays = [np.where(absent.reshape((1, -1) + (1,) * (a.ndim - 2)), 0.0, a) for a in arrays]
    states = kernels.BodyStates(*(kernels.c_array(x) for x in arrays))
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


def recorded_trajectory(engine: str, scenario, t, rec: dict, desc: RobotDescription, kinematic: bool,
                        diagnostics: dict):
    """The Trajectory of an engine that records body states and motor reactions per sample:
    ``rec`` holds q, qd, tau (T, 3), pos, R, vel, omg (body origins, rotations, velocities,
    angular velocities) and F, M (T, 3, 3: the base's force on each arm at its motor joint and
    the moment about it, motor torque included, world axes). Adds the energy, the base wrench
    (the motor reactions summed, moments about the base origin), the moments normal to the
    motor axes (indeterminate), and, for a kinematic drive, joint friction to the torque (the
    engines' models have none)."""
    from .effects import joint_torque
    from .trajectory import Trajectory

    z = np.zeros_like(rec["vel"])
    kin, pot = energy(BodyStates(rec["pos"], rec["R"], rec["vel"], rec["omg"], z, z), desc)
    tau = rec["tau"]
    if kinematic:
        tau = tau + joint_torque(desc.effects, rec["qd"], np.zeros_like(rec["qd"]))
    geo = desc.geometry
    F, Mj = rec["F"], rec["M"]
    a = geo.R * geo.e
    base = -np.concatenate([F.sum(axis=1), (np.cross(a[None], F) + Mj).sum(axis=1)], axis=1)
    normal = np.stack([np.einsum("tij,ij->ti", Mj, geo.e), Mj[..., 2]], -1)
    return Trajectory(engine=engine, scenario=scenario.describe(), t=t, q=rec["q"], qd=rec["qd"], tau=tau,
                      platform=rec["pos"][:, PLATFORM], platform_velocity=rec["vel"][:, PLATFORM],
                      body_position=rec["pos"], body_rotation=rec["R"], body_velocity=rec["vel"],
                      body_angular_velocity=rec["omg"], motor_force=F, base_wrench=base,
                      motor_moment_normal=normal, energy=kin + pot, diagnostics=diagnostics).for_robot(geo)
