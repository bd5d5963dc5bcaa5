"""The named argument groups and workspaces of the kernels: typed named tuples (numba compiles
them as structs, so a field costs nothing at run time), read as ``ws.rates.vel`` instead of
a position in a 19-argument list.

Every array a kernel receives is float64, C-contiguous and writable: one compiled
specialisation each (numba compiles again for another layout or a read-only array). The
constructors below (linkage, drive_law, ...) make them so from Python."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


def c_array(a) -> np.ndarray:
    """A C-contiguous, writable float64 array of ``a`` (a copy only when it is not one)."""
    a = np.ascontiguousarray(a, dtype=float)
    return a if a.flags.writeable else a.copy()


class Linkage(NamedTuple):
    """The robot's geometry as the kernels read it: ``geo`` the packed scalars
    (Geometry.kernel_array: R, L_arm, L_forearm, w, r, s, rods), ``E`` the radial unit vectors
    e_i and ``U`` the motor axes u_i (3, 3), one row per chain."""
    geo: np.ndarray
    E: np.ndarray
    U: np.ndarray


def linkage(geometry) -> Linkage:
    """The Linkage of a model.geometry.Geometry."""
    return Linkage(c_array(geometry.kernel_array()), c_array(geometry.e), c_array(geometry.u))


class ParameterSet(NamedTuple):
    """One parameter set: gravity ``g`` (3,), the 40 standard parameters ``pi`` and the
    joint-effect array ``joint`` (effects.joint_array: J_rotor(3), b_visc(3), f_coulomb(3),
    coulomb velocity scale)."""
    g: np.ndarray
    pi: np.ndarray
    joint: np.ndarray


class BodyInertias(NamedTuple):
    """Per body (16): mass ``m``, centre of mass ``c`` (16, 3) in its frame, inertia ``I``
    (16, 3, 3) about it (mechanics.body_inertias)."""
    m: np.ndarray
    c: np.ndarray
    I: np.ndarray


class BodyStates(NamedTuple):
    """Pose and twist of every body: positions ``pos`` (..., 16, 3), rotations ``rot``
    (..., 16, 3, 3), velocities ``vel``, angular velocities ``omg``, accelerations ``acc``,
    angular accelerations ``alp`` (..., 16, 3); over T samples for a trajectory
    (jets.body_buffers)."""
    pos: np.ndarray
    rot: np.ndarray
    vel: np.ndarray
    omg: np.ndarray
    acc: np.ndarray
    alp: np.ndarray


class Pose(NamedTuple):
    """Body positions ``pos`` (16, 3) and rotations ``rot`` (16, 3, 3) at one sample."""
    pos: np.ndarray
    rot: np.ndarray


class RateInputs(NamedTuple):
    """K sets of input rates for jet_multi_into: motor angle rates ``thd``, ``thdd`` (K, 3);
    velocity ``apd`` and acceleration ``apdd`` (K, 3, 3) of the three motor pivots, zero for
    the real robot and unit vectors when a partial velocity for a pivot reaction is wanted."""
    thd: np.ndarray
    thdd: np.ndarray
    apd: np.ndarray
    apdd: np.ndarray


class Rates(NamedTuple):
    """Body rates of K rate sets: ``vel``, ``omg``, ``acc``, ``alp`` (K, 16, 3) and the
    platform's ``pd``, ``pdd`` (K, 3)."""
    vel: np.ndarray
    omg: np.ndarray
    acc: np.ndarray
    alp: np.ndarray
    pd: np.ndarray
    pdd: np.ndarray


class MotionWorkspace(NamedTuple):
    """What jet_multi_into reads and writes at one pose: its rate ``inputs``, the ``rates``
    it writes, and ``work``, the pose-dependent per-chain quantities (jets.jet_work, its
    layout the W_* indices)."""
    inputs: RateInputs
    rates: Rates
    work: np.ndarray


class ReducedWorkspace(NamedTuple):
    """mass_bias_into's workspace: the ``motion`` (rate row 0 the motion, rows 1-3 the
    motor-angle partials), the ``pose``, body wrenches ``force``, ``moment`` (16, 3), a row
    of ``zero`` accelerations (16, 3), the mass matrix ``M``, the bias ``h`` and a slot for
    ``Minv``."""
    motion: MotionWorkspace
    pose: Pose
    force: np.ndarray
    moment: np.ndarray
    zero: np.ndarray
    M: np.ndarray
    h: np.ndarray
    Minv: np.ndarray


class SampleWorkspace(NamedTuple):
    """_sample_forces's workspace: the ``motion``'s, body wrenches ``force``, ``moment``
    (16, 3) and the N_VIRTUAL generalised forces ``gf``."""
    motion: MotionWorkspace
    force: np.ndarray
    moment: np.ndarray
    gf: np.ndarray


class DriveSignals(NamedTuple):
    """The sampled drive's inputs (N, 3): reference angles ``qref`` and velocities ``qdref``,
    feedforward torque ``tau_ff`` and an external torque ``tau_ext`` added to the drive's."""
    qref: np.ndarray
    qdref: np.ndarray
    tau_ff: np.ndarray
    tau_ext: np.ndarray


class DriveLaw(NamedTuple):
    """The sampled PD drive of docs/formats/measurement.md: sample period ``Ts``, RK4 steps per
    sample ``nsub``, gains ``kp``, ``kd`` (3,), velocity low-pass ``alpha_f`` (1:
    unfiltered), encoder ``counts`` per revolution (0: exact reading)."""
    Ts: float
    nsub: int
    kp: np.ndarray
    kd: np.ndarray
    alpha_f: float
    counts: int


def drive_law(Ts, nsub, kp, kd, alpha_f, counts) -> DriveLaw:
    """A DriveLaw with the kernels' scalar and array types."""
    return DriveLaw(float(Ts), int(nsub), c_array(kp), c_array(kd), float(alpha_f), int(counts))


def drive_signals(qref, qdref, tau_ff, tau_ext) -> DriveSignals:
    return DriveSignals(c_array(qref), c_array(qdref), c_array(tau_ff), c_array(tau_ext))


def parameter_set(g, pi, joint) -> ParameterSet:
    return ParameterSet(c_array(g), c_array(pi), c_array(joint))


def body_inertias(m, c, I) -> BodyInertias:
    return BodyInertias(c_array(m), c_array(c), c_array(I))
