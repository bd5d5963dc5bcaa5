"""The named records the compiled reference DAE reads and writes (numba takes NamedTuples as
arguments and reads their fields by name): what is fixed for a description (the joint tables,
the bodies, the motors), what is fixed for a run (the kept rows, the prescribed motion), what a
sample sets (the drive torque) and the solver's workspace, which the solves update in place."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..model.layout import N_BODIES as NB

NQ = 7 * NB  # centre of mass and Euler parameters per body
GROUND = -1  # the body index of the base in the joint tables

# Solver.counters: whether K_old's inverse is valid, the inverses built and refinement
# iterations taken in the run, and whether x_prev holds the previous solve's solution
VALID, REBUILDS, ITERATIONS, HAS_PREVIOUS = 0, 1, 2, 3


class JointTables(NamedTuple):
    """Table 1 of the paper as the assembly reads it: point constraints r_i + A_i s_i = r_j +
    A_j s_j and perpendicularity constraints (A_i h_i) . (A_j f_j) = 0, vectors from the centres
    of mass in body axes; a GROUND body j makes s_j a world point and f_j a world vector."""
    point_i: np.ndarray  # (n_point,) int64
    point_si: np.ndarray  # (n_point, 3)
    point_j: np.ndarray  # (n_point,) int64
    point_sj: np.ndarray  # (n_point, 3)
    dot_i: np.ndarray  # (n_dot,) int64
    dot_h: np.ndarray  # (n_dot, 3)
    dot_j: np.ndarray  # (n_dot,) int64
    dot_f: np.ndarray  # (n_dot, 3)


class Bodies(NamedTuple):
    """The bodies' inertia and gravity: masses (NB,), inertia tensors about the centres of mass
    in body axes (NB, 3, 3), centres of mass from the body origins in body axes (NB, 3), and
    the gravity vector (3,)."""
    mass: np.ndarray
    inertia: np.ndarray
    com: np.ndarray
    gravity: np.ndarray


class Motors(NamedTuple):
    """The three motor joints: radial directions e_i (3, 3), axes u_i (3, 3) and the joint
    array of their effects (effects.joint_array: friction)."""
    e: np.ndarray
    u: np.ndarray
    joint: np.ndarray


class Rows(NamedTuple):
    """The rows of Phi_q a run keeps (the bodies' normalisations first, in body order; then
    the driving rows last when a motion is prescribed), the bodies each touches (rows, 2; -1:
    none: the only columns it fills), and each motor joint's positions among them (3, k; -1
    padding), which its reaction sums."""
    kept: np.ndarray
    bodies: np.ndarray
    motor: np.ndarray


class Model(NamedTuple):
    """Everything of the mechanism a run's compiled functions read."""
    joints: JointTables
    bodies: Bodies
    motors: Motors
    rows: Rows


class Prescribed(NamedTuple):
    """A prescribed motion tabulated for the compiled loop (prescribed.table): the motor
    angles, rates and accelerations at Hermite nodes t0 + k dt (G, 3) each, and exactly at the
    DOP853 stage times of every sample interval of length Ts (stage: N, N_STAGES + 1, 3, 3)."""
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    t0: float
    dt: float
    stage: np.ndarray
    Ts: float


class Drive(NamedTuple):
    """How the motors move the robot over one sample interval: a prescribed motion (kinematic,
    with its driving rows) or the motor torques tau (3,), held."""
    kinematic: bool
    tau: np.ndarray
    motion: Prescribed


class Tolerances(NamedTuple):
    """DOP853's relative and absolute tolerances, and the evaluations a sample interval may
    take before the run counts as stalled."""
    rtol: float
    atol: float
    max_nfev: int


class Solver(NamedTuple):
    """The augmented solves' workspace for one run (solve.new_solver): the current K, the
    earlier K_old whose inverse is kept by blocks (block_inv (NB, 8, 8), schur_inv), the zeroed
    Phi_q buffer of assembly.assemble_into, the joint blocks (solve.joint_blocks), the previous
    solution and the counters (indices VALID, REBUILDS, ITERATIONS, HAS_PREVIOUS)."""
    K: np.ndarray
    K_old: np.ndarray
    block_inv: np.ndarray
    schur_inv: np.ndarray
    jacobian: np.ndarray
    blocks: np.ndarray
    x_prev: np.ndarray
    counters: np.ndarray
