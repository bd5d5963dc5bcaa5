"""The fast exact path: the same physics as the reference DAE in the three motor angles.

Every body pose is a closed-form function of the motor angles (kernels.jets), so the
closed-chain dynamics reduce exactly to M(q) qdd + h(q, qd) = tau with no constraint
drift. Inverse dynamics and the regression matrix run vectorised over whole
trajectories; forward dynamics integrates the sampled PD drive in compiled code.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp

from .model import kernels, kinematics, mechanics, regressor
from .model.description import DynamicParameters, RobotDescription
from .model.effects import joint_array_torque, rotor_inertia
from .model.engine import AccuracySweep, EngineError, require_same_geometry
from .model.kinematics import KinematicsError
from .model.layout import PLATFORM, Status
from .model.parameters import N_STANDARD
from .model.scenario import PD, DriveSampler, Kinematic, Scenario, TorqueTable, ZeroTorque
from .model.trajectory import Trajectory

# Largest RK4 step. Within a zero-order-hold interval the torque is constant, so the ODE
# between samples carries no controller stiffness: one 1 ms step per 1 kHz sample puts the
# platform within 3e-15 m of DOP853 at rtol 1e-13 over 1 s of the PD scenario, and a free
# swing within 2e-11 m (error falls 16x per halving: tests/test_fastpath.py measures it).
DEFAULT_MAX_STEP = 1e-3


class FastPath:
    name = "fastpath"
    driven_from_any_state = True  # a replay started mid-log: the whole one to round-off (tests/test_segments.py)
    compiles = True  # numba kernels (model.kernels): engines.compile.precompile warms them ahead
    kernel_cache = kernels.CACHE
    exact = True  # closed-form kinematics; only the 3-DOF reduction is integrated
    table3_runs = {"full": (("idim", 8.0), ("output_error", 8.0)), "quick": (("idim", 2.0), ("output_error", 2.0))}
    virtual_data_rank = 1  # exact, but the estimators' own model: data from it test nothing else
    accuracy_sweeps = {"fastpath": AccuracySweep("max step s", (1e-3, 5e-4, 2.5e-4, 1.25e-4), lambda v: {"max_step": v},
                                                 ("free_swing", "paper_pd"))}  # kinematic: closed form

    def __init__(self, description: RobotDescription | None = None, max_step: float = DEFAULT_MAX_STEP,
                 integrator: str = "rk4", rtol: float = 1e-12, atol: float = 1e-12):
        if integrator not in ("rk4", "DOP853", "RK45", "Radau", "LSODA"):
            raise ValueError(f"fastpath: unknown integrator {integrator!r}")
        if not max_step > 0:
            raise ValueError("fastpath: max_step must be positive")
        self.max_step, self.integrator, self.rtol, self.atol = float(max_step), integrator, rtol, atol
        self.description = description or RobotDescription.default()
        self._linkage = kernels.linkage(self.description.geometry)
        self.set_description(self.description)

    def set_description(self, description: RobotDescription) -> None:
        require_same_geometry(self.name, self.description, description)
        self.description = description
        self._set(DynamicParameters.of(description))
        self._bare = False

    def set_parameters(self, parameters: DynamicParameters) -> None:
        """Standard parameters that need not be physical (a base-parameter realisation): the
        reduced dynamics depend on the base parameters only. Runs and inverse dynamics use
        them until the next set_description; effects of the description other than the
        joint array and gravity (none of the reduced dynamics) are unchanged."""
        self._set(parameters)
        self._bare = True  # energy and base wrench need bodies: runs leave them out

    def _set(self, dp: DynamicParameters) -> None:
        pi = np.ascontiguousarray(dp.pi, dtype=float)
        if pi.shape != (N_STANDARD,) or not np.isfinite(pi).all():
            raise ValueError(f"fastpath: standard parameters must be {N_STANDARD} finite values, got shape {pi.shape}")
        S = regressor.parameter_map(self.description.geometry)
        if S is not None:  # no rods: what of pi the robot's motion sees (the regressor's map)
            pi = np.ascontiguousarray(S @ pi)
        self._joint = np.asarray(dp.joint, float)
        self._dyn = kernels.parameter_set(np.asarray(dp.gravity, float), pi, self._joint)

    # -- inverse dynamics ------------------------------------------------------------------
    def _check(self, status, q, t, what):
        kinematics.raise_status(status, f"fastpath {what}", q, t)

    def _motion(self, q, qd, qdd, t):
        q = kinematics.as_samples(q, "motor angles", t)[0]
        qd = kinematics.as_samples(qd, "motor velocities", t)[0]
        qdd = kinematics.as_samples(qdd, "motor accelerations", t)[0]
        if not (q.shape == qd.shape == qdd.shape):
            raise ValueError(f"fastpath: q, qd, qdd shapes differ: {q.shape} {qd.shape} {qdd.shape}")
        return q, qd, qdd

    def generalized_forces(self, q, qd, qdd, t=None, reactions: bool = True) -> np.ndarray:
        """(T, 12): motor torques (3), then base -> arm forces at the motor joints (3 x 3),
        rigid bodies only (no joint effects)."""
        q, qd, qdd = self._motion(q, qd, qdd, t)
        nv = kernels.N_VIRTUAL if reactions else 3
        out, st = kernels.inverse_dynamics_traj(q, qd, qdd, self._linkage, self._dyn.g, self._dyn.pi, nv)
        self._check(st, q, t, "inverse dynamics")
        return out

    def inverse_dynamics(self, q, qd, qdd, t=None) -> np.ndarray:
        """Drive torques (T, 3) that produce the motion, joint effects included."""
        tau = self.generalized_forces(q, qd, qdd, t, reactions=False)
        qd, qdd = np.atleast_2d(qd), np.atleast_2d(qdd)
        return tau + joint_array_torque(self._joint, qd, qdd)

    def regressor(self, q, qd, qdd, t=None, reactions: bool = False) -> np.ndarray:
        """Y (T, 3 [+9], 40) with generalised forces = Y @ standard_parameters()."""
        q, qd, qdd = self._motion(q, qd, qdd, t)
        nv = kernels.N_VIRTUAL if reactions else 3
        Y, st = kernels.regressor_traj(q, qd, qdd, self._linkage, self._dyn.g, nv)
        self._check(st, q, t, "regressor")
        return regressor.mapped(Y, self.description.geometry)

    def mass_matrix(self, q) -> np.ndarray:
        M, _, st = kernels.mass_bias(kernels.c_array(q), np.zeros(3), self._linkage, self._dyn.g, self._dyn.pi)
        if st:
            raise KinematicsError(f"fastpath mass matrix: {kinematics.STATUS_TEXT[st]} at {q}")
        return M + np.diag(rotor_inertia(self._joint))

    def forward_acceleration(self, q, qd, tau) -> np.ndarray:
        a, st = kernels.forward_rhs(kernels.c_array(q), kernels.c_array(qd), kernels.c_array(tau), self._linkage,
                                    self._dyn)
        if st:
            raise KinematicsError(f"fastpath forward dynamics: {kinematics.STATUS_TEXT[st]} at {q}")
        return a

    def warm_up(self, uses=None) -> None:
        """The compiled paths of ``uses`` (names of WARM_USES; None: all of them) on two
        samples: in a fresh clone the estimation stages otherwise compiled their kernels inside
        their timed calls."""
        uses = WARM_USES if uses is None else tuple(uses)
        unknown = [u for u in uses if u not in WARM_USES]
        if unknown:
            raise ValueError(f"fastpath: unknown warm-up uses {unknown}; known: {', '.join(WARM_USES)}")
        q = np.tile(kinematics.home_angles(self.description.geometry), (2, 1))
        z = np.zeros_like(q)
        for use in uses:
            _WARM[use](self, q, z)

    # -- runs --------------------------------------------------------------------------------
    def run(self, scenario: Scenario, progress=None) -> Trajectory:
        scenario = scenario.for_geometry(self.description.geometry, self.name)
        t0 = time.perf_counter()
        t = scenario.times()
        drive = scenario.drive
        diag: dict[str, object] = {"integrator": None}
        ref = scenario.reference(t) if isinstance(drive, (Kinematic, PD)) else None
        scenario.validate(ref)
        if isinstance(drive, Kinematic):
            assert ref is not None
            q, qd, qdd = ref
            diag["integrator"] = "none (closed-form kinematics)"
            status, n_done = 0, len(t)
        else:
            if not isinstance(drive, (PD, ZeroTorque, TorqueTable)):
                raise TypeError(f"fastpath: unsupported drive {type(drive).__name__}")
            if self.integrator == "rk4":
                _, drive_in = self._drive_args(scenario, ref)
                q, qd, qdd, _, status, n_done = kernels.pd_forward(*drive_in, self._linkage, self._dyn)
                law = drive_in[3]
                diag["integrator"] = f"rk4, {law.nsub} steps of {law.Ts / law.nsub:.3g} s per sample"
            else:
                q0, qd0 = scenario.initial_state()
                q, qd, qdd, _, status, n_done = self._scipy_forward(q0, qd0, DriveSampler(scenario))
                diag["integrator"] = f"{self.integrator} rtol {self.rtol} atol {self.atol} per sample"
        diag["wall_time_s"] = time.perf_counter() - t0
        if progress is not None:
            progress(1.0)
        if not isinstance(drive, Kinematic):
            # the closed-form reduction takes the lower forward-kinematics solution, which
            # jumps at a platform singularity: stop before it instead of returning a jump
            m = int(n_done) if status else len(t)
            _, pl = kinematics.singularity_measures(q[:m], self.description.geometry, t[:m])
            bad = np.flatnonzero(pl < kinematics.MIN_PLATFORM_MEASURE)
            if bad.size:
                status, n_done = Status.PLATFORM_SINGULAR, int(bad[0])
        keep = slice(0, max(int(n_done), 1)) if status else slice(None)
        traj = self._trajectory(scenario, t[keep], q[keep], qd[keep], qdd[keep], diag)
        if status:
            raise EngineError(self.name, float(t[min(int(n_done), len(t) - 1)]),
                              kinematics.STATUS_TEXT.get(int(status), "failed"), partial=traj)
        return traj

    def simulate_drive(self, scenario: Scenario) -> tuple:
        """(t, q, qd, tau) of a sampled-drive run at the samples, without body poses or
        reactions: the inner loop of output-error estimation (RK4 path only)."""
        scenario = scenario.for_geometry(self.description.geometry, self.name)
        if isinstance(scenario.drive, Kinematic) or self.integrator != "rk4":
            tr = self.run(scenario)
            return tr.t, tr.q, tr.qd, tr.tau
        t, drive_in = self._drive_args(scenario)
        q, qd, _, tau, status, n_done = kernels.pd_forward(*drive_in, self._linkage, self._dyn)
        if status:
            raise EngineError(self.name, float(t[min(int(n_done), len(t) - 1)]),
                              kinematics.STATUS_TEXT.get(int(status), "failed"))
        return t, q, qd, tau

    def simulate_drive_batch(self, scenario: Scenario, parameter_sets) -> tuple:
        """(t, q (K, N, 3), tau (K, N, 3)) for K parameter sets (DynamicParameters, or
        descriptions of this geometry): the columns of a finite-difference Jacobian in one
        compiled call."""
        scenario = scenario.for_geometry(self.description.geometry, self.name)
        if isinstance(scenario.drive, Kinematic) or self.integrator != "rk4":
            raise ValueError("fastpath: batched runs need a sampled drive and the rk4 integrator")
        sets = []
        for d in parameter_sets:
            if isinstance(d, RobotDescription):
                require_same_geometry(self.name, self.description, d)
                d = DynamicParameters.of(d)
            sets.append(d)
        G = np.array([d.gravity for d in sets], float)
        PI = np.array([d.pi for d in sets], float)
        JO = np.array([d.joint for d in sets], float)
        t, drive_in = self._drive_args(scenario)
        q, tau, st, nd = kernels.pd_forward_batch(*drive_in, self._linkage, G, PI, JO)
        bad = np.flatnonzero(st)
        if bad.size:
            k = int(bad[0])
            raise EngineError(self.name, float(t[min(int(nd[k]), len(t) - 1)]),
                              f"{kinematics.STATUS_TEXT.get(int(st[k]), 'failed')} (parameter set {k})")
        return t, q, tau

    def _drive_args(self, scenario, reference=None):
        """(t, (q0, qd0, DriveSignals, DriveLaw)): pd_forward's arguments before the model's."""
        drive = scenario.drive
        t = scenario.times()
        N, Ts = len(t), 1.0 / scenario.sample_rate_hz
        q0, qd0 = scenario.initial_state()
        zeros = np.zeros((N, 3))
        if isinstance(drive, PD):
            qref, qdref, _ = scenario.reference(t) if reference is None else reference
            ff = zeros if drive.feedforward is None else np.asarray(drive.feedforward(t), float)
            gains, ext = (*drive.gains, drive.filter_alpha, int(drive.counts_per_rev)), zeros
        else:
            qref = qdref = ff = zeros
            gains = (np.zeros(3), np.zeros(3), 1.0, 0)
            ext = zeros if isinstance(drive, ZeroTorque) else np.ascontiguousarray(drive.tau[:N], float)
        nsub = max(1, int(np.ceil(Ts / self.max_step - 1e-9)))
        signals = kernels.drive_signals(qref, qdref, ff, ext)
        return t, (kernels.c_array(q0), kernels.c_array(qd0), signals, kernels.drive_law(Ts, nsub, *gains))

    def _scipy_forward(self, q0, qd0, sampler):
        N, Ts = len(sampler.t), sampler.Ts
        Q, QD, QDD, TAU = (np.zeros((N, 3)) for _ in range(4))
        y = np.concatenate([q0, qd0])
        sampler.reset(q0)
        for n in range(N):
            tau = sampler(n, y[:3].copy())
            Q[n], QD[n], TAU[n] = y[:3], y[3:], tau
            try:
                QDD[n] = self.forward_acceleration(y[:3], y[3:], tau)
            except KinematicsError:
                return Q, QD, QDD, TAU, 2, n
            if n == N - 1:
                break

            def rhs(_, x, tau=tau):
                return np.concatenate([x[3:], self.forward_acceleration(x[:3], x[3:], tau)])

            try:
                sol = solve_ivp(rhs, (0.0, Ts), y, method=self.integrator, rtol=self.rtol, atol=self.atol)
            except KinematicsError:
                return Q, QD, QDD, TAU, 2, n
            if not sol.success:
                return Q, QD, QDD, TAU, 2, n
            y = sol.y[:, -1]
        return Q, QD, QDD, TAU, 0, N

    def _trajectory(self, scenario, t, q, qd, qdd, diag) -> Trajectory:
        """Poses, reactions, energy and base wrench in one compiled pass over the samples (the
        same physics as mechanics.energy / base_wrench, which check it in the tests)."""
        q, qd, qdd = (kernels.c_array(a) for a in (q, qd, qdd))
        bodies = kernels.body_inertias(*mechanics.body_inertias(self.description))
        states = pos, R, vel, omg, acc, alp = kernels.body_buffers(len(q))
        gf, kin, pot, wrench, st = kernels.trajectory_outputs(
            q, qd, qdd, self._linkage, self._dyn.g, self._dyn.pi, bodies, kernels.N_VIRTUAL, states)
        self._check(st, q, t, "trajectory")
        tau = gf[:, :3] + joint_array_torque(self._joint, qd, qdd)
        diag["constraint_residual_max"] = 0.0  # closed-form kinematics: closure holds exactly
        return Trajectory(
            engine=self.name, scenario=scenario.describe(), t=t, q=q, qd=qd, qdd=qdd, tau=tau,
            platform=pos[:, PLATFORM], platform_velocity=vel[:, PLATFORM],
            body_position=pos, body_rotation=R, body_velocity=vel, body_angular_velocity=omg,
            motor_force=gf[:, 3:].reshape(-1, 3, 3),
            base_wrench=None if self._bare else wrench,
            energy=None if self._bare else kin + pot, diagnostics=diag).for_robot(self.description.geometry)


def _warm_runs(fp: FastPath, q, z) -> None:
    from .model.scenario import free_swing, paper_pd_scenario, paper_scenario

    g = fp.description.geometry
    for sc in (paper_scenario(0.002, geometry=g), paper_pd_scenario(0.002, geometry=g), free_swing(0.002, geometry=g)):
        fp.run(sc)


def _warm_inverse_dynamics(fp: FastPath, q, z) -> None:
    fp.generalized_forces(q, z, z)
    fp.inverse_dynamics(q, z, z)


def _warm_regressor(fp: FastPath, q, z) -> None:
    fp.regressor(q, z, z)
    fp.regressor(q, z, z, reactions=True)


def _warm_model(fp: FastPath, q, z) -> None:
    fp.mass_matrix(q[0])
    fp.forward_acceleration(q[0], z[0], z[0])


def _warm_drive(fp: FastPath, q, z) -> None:
    from .model.scenario import paper_pd_scenario

    pd = paper_pd_scenario(0.002, geometry=fp.description.geometry)
    fp.simulate_drive(pd)
    fp.simulate_drive_batch(pd, [DynamicParameters.of(fp.description)] * 2)


def _warm_kinematics(fp: FastPath, q, z) -> None:
    kinematics.body_states(q, geometry=fp.description.geometry)


# What FastPath.warm_up(uses=...) compiles, by use: runs (kinematic, PD and torque-driven),
# inverse dynamics, the regressor, the reduced model (mass matrix, forward acceleration), the
# drive replays of output error (one parameter set and a batch), body kinematics.
_WARM = {"runs": _warm_runs, "inverse_dynamics": _warm_inverse_dynamics, "regressor": _warm_regressor,
         "model": _warm_model, "drive": _warm_drive, "kinematics": _warm_kinematics}
WARM_USES = tuple(_WARM)
