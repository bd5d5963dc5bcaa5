"""Exudyn engine: the D3S-800 in Exudyn's redundant-coordinate formulation.

16 rigid bodies (Euler-parameter nodes at the body origins of the kernels, inertia about
the centre of mass), 12 spherical joints, and for each connecting rod a revolute joint to one
forearm plus a generic joint to the other that constrains only what the loop still needs
(exudyn_joints). This is kinematically identical to the paper's Table 1 but has no redundant
constraints, so Exudyn's default solvers apply (docs/engines.md; checked at build with
exudyn.solver.ComputeSystemDegreeOfFreedom). A robot without connecting rods has 10 bodies
and the spherical joints alone (both joint sets are then that one mechanism).

Motors: a generic joint ground-arm in the frame [e_i, u_i, z]. Kinematic drive: all six axes
constrained, the rotation about u_i offset to the prescribed angle (a cubic Hermite
interpolant of the motion, exact at the output samples, as a symbolic user function whose
per-step coefficients a pre-step function sets); the torque is the joint's reaction moment
about u_i. Torque drives: the rotation about u_i is free and a torque load u_i tau acts on the
arm; the sampled PD law (kernels.pd_update, the same code as the other engines) runs in a
post-step function at each drive sample, and tau is held between samples (a symbolic load;
a Python one only when joint friction must read the arm's velocity).

Integration: generalized-alpha (index 3) at a fixed step (second order for smooth forcing,
first order at the jumps of a held drive torque, see run()), Newton relative tolerance 1e-10
(the default 1e-8 with modified Newton off leaves motor torques ~10 % off, docs/engines.md).
Torque signs were calibrated against virtual work (tests/test_exudyn.py): the motor torque
on the arm is TorqueLocal[1]; the base -> arm force is -R_joint ForceLocal.
"""

from __future__ import annotations

import time

import exudyn as exu
import exudyn.utilities as eu
import numpy as np
from exudyn.advancedUtilities import CreateSymbolicUserFunction

from .exudyn_joints import MOTOR_EQUATIONS, add_chain_joints, model_counts
from .model import kinematics, mechanics
from .model.description import RobotDescription
from .model.effects import friction_at, has_friction, joint_array, joint_torque
from .model.engine import AccuracySweep, EngineError, check_drift, require_same_geometry
from .model.geometry import N_BODIES, PLATFORM
from .model.mechanics import body_inertias
from .model.scenario import DriveSampler, Kinematic, Scenario
from .model.trajectory import Trajectory

OVT = exu.OutputVariableType
TORQUE_LOCAL_SIGNS = np.array([-1.0, 1.0, 1.0])  # joint-frame moment on the arm = signs * TorqueLocal


class ExudynEngine:
    name = "exudyn"
    # Order of the error in ``step`` under a sampled (held-torque) drive, measured against
    # the fast path (generalized-alpha carries the previous step's acceleration across each
    # held-torque jump): output error extrapolates replays at step and step / 2 (Richardson)
    # when this is 1.
    sampled_drive_order = 1
    # output error replays at 1 ms (and 0.5 ms, extrapolated); IDIM at the default step
    estimation_settings = {"output_error": {"step": 1e-3}}
    # quick: output error on one first-order engine only (its Richardson pair here is the dearer)
    table3_runs = {"full": (("idim", 8.0), ("output_error", 2.0)), "quick": (("idim", 0.6),)}
    accuracy_sweeps = {"exudyn": AccuracySweep("step s", (1e-3, 5e-4, 2.5e-4, 1.25e-4), lambda v: {"step": v})}
    speed_ratio_target = 150.0
    paper_path_target_s = 1.5

    # Spectral radius of generalized-alpha. At 1 (no numerical damping) the index-3
    # multipliers are neutrally stable and the motor torques drift: 172 N m off after 0.6 s
    # of the exciting trajectory while positions stay within 2e-12 m. At 0.8 the torques are
    # within 4e-4 N m there and 7.8e-4 N m RMS on the paper scenario (measured).
    DEFAULT_SPECTRAL_RADIUS = 0.8

    JOINT_SETS = ("non_redundant", "paper")
    # closure gap past which a run fails: Newton at 1e-10 holds the joints to ~1e-12 m
    DRIFT_LIMIT = 1e-6

    def __init__(self, description: RobotDescription | None = None, step: float = 1e-3,
                 newton_tolerance: float = 1e-10, spectral_radius: float = DEFAULT_SPECTRAL_RADIUS,
                 joint_set: str = "non_redundant"):
        """joint_set "paper": the paper's Table 1 (two full revolutes per rod, 18 redundant
        constraints), which Exudyn only solves with the dense full-pivot LU and
        ignoreSingularJacobian (docs/engines.md); "non_redundant": the identical mechanism
        without redundancy, solved by the default sparse solver. Without connecting rods both
        are the same joints."""
        if joint_set not in self.JOINT_SETS:
            raise ValueError(f"exudyn: joint_set must be one of {self.JOINT_SETS}, got {joint_set!r}")
        self.description = description or RobotDescription.default()
        self.step, self.newton_tolerance, self.spectral_radius = step, newton_tolerance, spectral_radius
        self.joint_set = joint_set
        self._build()

    # -- model ---------------------------------------------------------------------------
    def _build(self):
        """The multibody system in named steps: bodies at the home pose, the drive's symbolic
        user functions, motors, the chains' joints, sensors, then the model check."""
        g = self.description.geometry
        th0 = kinematics.home_angles(g)
        bs = kinematics.body_states(th0, geometry=g)
        pos, R = bs.position[0], bs.rotation[0]
        self._th0, self._home_pos, self._home_R = th0, pos, R
        self.SC = exu.SystemContainer()
        mbs = self.mbs = self.SC.AddSystem()
        ground = mbs.CreateGround(show=False)
        self._add_bodies(pos, R)
        self._add_drive_functions()
        # Gruebler's count, kept as the joints are added: the redundancy Exudyn's SVD must find
        equations = self._add_motors(ground)
        equations += add_chain_joints(mbs, self.bodies, g, th0, pos[PLATFORM], self.joint_set)
        self._add_sensors()
        mbs.Assemble()
        counts = model_counts(mbs, equations, len(self._present), g)
        self.redundant_constraints, self.gruebler_redundant = counts.redundant, counts.gruebler_redundant
        self.dof_driven = counts.dof  # with the motors locked, as the model was built
        self.dof = counts.dof + 3  # each motor, freed, adds its angle
        why = counts.problem()
        if why:
            raise EngineError(self.name, 0.0, f"model check ({self.joint_set} joint set): {why}")

    def _add_bodies(self, pos, R):
        """The robot's rigid bodies at the home pose ``pos``, ``R``; self.bodies by layout slot,
        None in the slots of bodies the robot lacks (the rods of a robot without them)."""
        desc, mbs = self.description, self.mbs
        m, c, I = body_inertias(desc)
        self._present = [int(b) for b in np.flatnonzero(desc.geometry.present)]
        self.bodies: list = [None] * N_BODIES
        for b in self._present:
            inertia = eu.RigidBodyInertia(mass=m[b], inertiaTensor=I[b], com=c[b], inertiaTensorAtCOM=True)
            self.bodies[b] = mbs.CreateRigidBody(referencePosition=pos[b], referenceRotationMatrix=R[b],
                                                 inertia=inertia, gravity=desc.gravity_vector(), show=False)
        self._nodes = {b: mbs.GetObject(self.bodies[b])["nodeNumber"] for b in self._present}

    def _add_drive_functions(self):
        """Motor frames, joint effects and the drive's symbolic user functions."""
        g, mbs = self.description.geometry, self.mbs
        self._motor_frames = [np.column_stack([g.e[i], g.u[i], [0.0, 0.0, 1.0]]) for i in range(3)]
        self._tau_hold = np.zeros(3)
        self._joint = joint_array(self.description.effects)
        # Symbolic user functions (evaluated in C++, no Python call per Newton iteration: the
        # Python callbacks were ~80 % of a kinematic run). The prescribed angle is one cubic
        # Hermite segment per step whose coefficients a pre-step function sets; the motor
        # torque is a held value the drive sets at each sample.
        esym = exu.symbolic  # type: ignore[attr-defined]  # a C++ submodule its __init__.pyi omits
        tag = f"{id(self):x}"
        self._seg_t0 = esym.Real(f"t0_{tag}", 0.0)
        self._seg_c = [[esym.Real(f"c{k}_{i}_{tag}", 0.0) for k in range(4)] for i in range(3)]
        self._tau_sym = [esym.Real(f"tau{i}_{tag}", 0.0) for i in range(3)]
        self._sym_offset = [CreateSymbolicUserFunction(mbs, self._offset_uf(i), "offsetUserFunction",
                                                       itemTypeName="ObjectJointGeneric") for i in range(3)]
        self._sym_torque = [CreateSymbolicUserFunction(mbs, self._torque_sym(i), "loadVectorUserFunction",
                                                       itemTypeName="LoadTorqueVector") for i in range(3)]
        self._py_torque = [self._torque_uf(i) for i in range(3)]

    def _add_motors(self, ground) -> int:
        """The three motor joints and their torques; returns their constraint equations."""
        g, mbs = self.description.geometry, self.mbs
        self.motors, self._loads = [], []
        equations = 0
        for i in range(3):
            equations += MOTOR_EQUATIONS
            self.motors.append(mbs.CreateGenericJoint(
                itemNumbers=[ground, self.bodies[i]], position=g.R * g.e[i],
                rotationMatrixAxes=self._motor_frames[i], constrainedAxes=[1] * 6,
                offsetUserFunction=self._sym_offset[i], useGlobalFrame=True, show=False))
            self._loads.append(mbs.CreateTorque(itemNumber=self.bodies[i], loadVector=[0.0, 0.0, 0.0],
                                                loadVectorUserFunction=self._sym_torque[i], show=False))
        return equations

    def _add_sensors(self):
        """Motor torque and force sensors, and every body's pose and rates."""
        mbs = self.mbs
        S = eu.SensorObject
        self._s_torque = [mbs.AddSensor(S(objectNumber=j, storeInternal=True, outputVariableType=OVT.TorqueLocal))
                          for j in self.motors]
        self._s_force = [mbs.AddSensor(S(objectNumber=j, storeInternal=True, outputVariableType=OVT.ForceLocal))
                         for j in self.motors]
        present = [self.bodies[b] for b in self._present]

        def per_body(ovt):
            return [mbs.AddSensor(eu.SensorBody(bodyNumber=b, storeInternal=True, outputVariableType=ovt))
                    for b in present]

        self._s_pos, self._s_rot = per_body(OVT.Position), per_body(OVT.RotationMatrix)
        self._s_vel, self._s_omg = per_body(OVT.Velocity), per_body(OVT.AngularVelocity)
        self._s_acc, self._s_alp = per_body(OVT.Acceleration), per_body(OVT.AngularAcceleration)

    def _offset_uf(self, i):
        c, t0 = self._seg_c[i], self._seg_t0

        def uf(mbs, t, itemNumber, params):  # traced once into a symbolic expression
            s = t - t0
            return [0.0, 0.0, 0.0, 0.0, c[0] + s * (c[1] + s * (c[2] + s * c[3])), 0.0]
        return uf

    def _torque_sym(self, i):
        u, tau = self.description.geometry.u[i], self._tau_sym[i]

        def uf(mbs, t, load):  # traced once into a symbolic expression
            return [tau * float(u[0]), tau * float(u[1]), tau * float(u[2])]
        return uf

    def _torque_uf(self, i):
        u = self.description.geometry.u[i]
        node = self._nodes[i]

        def uf(mbs, t, load):
            # joint friction at the current Newton iterate (implicit, like the rest); Python
            # because the symbolic load cannot read the arm's angular velocity
            w = np.asarray(mbs.GetNodeOutput(node, OVT.AngularVelocity, exu.ConfigurationType.Current))
            return list((self._tau_hold[i] - friction_at(self._joint, i, w @ u)) * u)
        return uf

    def _set_segment(self, k):
        """The prescribed angles' Hermite segment over step k, relative to home."""
        self._seg_t0.SetValue(k * self._ref_h)
        for i in range(3):
            for j in range(4):
                self._seg_c[i][j].SetValue(float(self._coef[k, i, j]))

    def _hold(self, tau):
        self._tau_hold[:] = tau
        for i in range(3):
            self._tau_sym[i].SetValue(float(tau[i]))

    def refined(self, factor: int = 2) -> "ExudynEngine":
        """The same engine and description at step / factor (Richardson extrapolation)."""
        return ExudynEngine(self.description, step=self.step / factor, newton_tolerance=self.newton_tolerance,
                            spectral_radius=self.spectral_radius, joint_set=self.joint_set)

    def set_description(self, description: RobotDescription) -> None:
        require_same_geometry(self.name, self.description, description)
        if not np.allclose(description.gravity_vector(), self.description.gravity_vector()):
            raise ValueError("exudyn: a new gravity vector needs a new engine")
        m, c, I = body_inertias(description)
        for b in self._present:
            obj = self.bodies[b]
            inertia = eu.RigidBodyInertia(mass=m[b], inertiaTensor=I[b], com=c[b], inertiaTensorAtCOM=True)
            self.mbs.SetObjectParameter(obj, "mass", float(m[b]))
            self.mbs.SetObjectParameter(obj, "inertia", inertia.GetInertia6D())
            self.mbs.SetObjectParameter(obj, "centerOfMass", c[b])
        self.description = description
        self._joint = joint_array(description.effects)
        self.mbs.Assemble()

    # -- runs ------------------------------------------------------------------------------
    def _arm_angles(self, R_arms):
        """Motor angles from the arms' rotation matrices (..., 3 arms, 3, 3)."""
        xa = R_arms[..., :, 0]
        return np.arctan2(-xa[..., 2], np.sum(xa * self.description.geometry.e, axis=-1))

    def _set_locked(self, locked: bool):
        for j in self.motors:
            self.mbs.SetObjectParameter(j, "constrainedAxes", [1, 1, 1, 1, 1 if locked else 0, 1])

    def run(self, scenario: Scenario, progress=None) -> Trajectory:
        scenario = scenario.for_geometry(self.description.geometry, self.name)
        scenario.validate()
        wall0 = time.perf_counter()
        t = scenario.times()
        nsub, h = scenario.substeps(self.step)
        Ts = nsub * h
        kinematic = isinstance(scenario.drive, Kinematic)
        self._hold(np.zeros(3))
        self._ref_h = h
        self._prepare_segments(scenario, kinematic, h)
        self._set_locked(kinematic)
        self._set_segment(0)
        self._select_torque_functions(kinematic)
        self.mbs.Assemble()
        # The drive samples at t_n = n Ts. A post-step function sees the converged state at
        # the end of each step: at t_n it sets tau_n, which the torque loads (evaluated at the
        # end of each step) hold over (t_n, t_n+1]. Known error: generalized-alpha updates the
        # velocity with the previous step's acceleration weighted (1 - gamma), so every torque
        # jump costs ~0.5 h dtau / I of velocity: first order in h under a sampled drive
        # (measured: platform 4.4e-5, 2.2e-5, 1.1e-5 m for h = 1, 0.5, 0.25 ms over 0.5 s of
        # the PD scenario), second order for smooth loads.
        self._tau_log = np.zeros((len(t), 3))  # the held torque of each sample, as applied
        if kinematic:
            self._install_segment_stepper(h, progress)
        else:
            self._install_drive_sampler(scenario, t, Ts, h, progress)
        ok, msg = self._solve(self._settings(scenario, h, Ts))
        wall = time.perf_counter() - wall0
        if progress is not None:
            progress(1.0)
        traj = self._trajectory(scenario, t, kinematic, {"integrator": "generalized-alpha (index 3)",
                                                         "step_s": h, "newton_rtol": self.newton_tolerance,
                                                         "redundant_constraints": self.redundant_constraints,
                                                         "dof": self.dof,
                                                         "wall_time_s": wall})
        if not ok:
            raise EngineError(self.name, float(traj.t[-1]) if traj is not None and traj.n else 0.0,
                              "solver did not converge" + msg, partial=traj)
        check_drift(self.name, traj, self.description.geometry, self.DRIFT_LIMIT)
        return traj

    def _prepare_segments(self, scenario, kinematic: bool, h: float):
        """The prescribed motion's Hermite segments (kinematic), or a check that a driven run
        starts where the model was built."""
        if kinematic:
            fine = np.arange(int(round(scenario.duration / h)) + 1) * h
            q, qd, _ = scenario.reference(fine)
            # cubic Hermite coefficients of every step (k, motor, power of t - t_k): exact at the
            # step ends, where generalized-alpha evaluates the constraint
            dq, v0, v1 = (q[1:] - q[:-1]) / h, qd[:-1], qd[1:]
            self._coef = np.stack([q[:-1] - self._th0, v0, (3 * dq - 2 * v0 - v1) / h,
                                   (v0 + v1 - 2 * dq) / h ** 2], axis=-1)
            self._coef = np.concatenate([self._coef, self._coef[-1:]])  # a last evaluation past the end
        else:
            self._coef = np.zeros((1, 3, 4))
            if scenario.initial_angles is not None and not np.allclose(scenario.initial_angles, self._th0,
                                                                       rtol=0, atol=1e-12):
                raise NotImplementedError("exudyn: torque-driven runs start from home at rest")

    def _select_torque_functions(self, kinematic: bool):
        """The Python torque function where friction needs the velocity, else the symbolic one."""
        friction = not kinematic and has_friction(self._joint)
        for i, load in enumerate(self._loads):
            self.mbs.SetLoadParameter(load, "loadVectorUserFunction",
                                      self._py_torque[i] if friction else self._sym_torque[i])

    def _install_segment_stepper(self, h: float, progress):
        """A pre-step function that selects the coming step's Hermite segment."""
        nseg = len(self._coef) - 1

        def prestep(mbs_, tnow):  # called with the end time of the coming step
            k = int(round(tnow / h)) - 1
            self._set_segment(min(max(k, 0), nseg))
            if progress is not None and k % 500 == 0:
                progress(k / nseg)
            return True

        self.mbs.SetPreStepUserFunction(prestep)

    def _install_drive_sampler(self, scenario, t, Ts: float, h: float, progress):
        """The sampled drive: tau_0 now, then a post-step function that reads the arm angles
        and sets the held torque at every sample."""
        sampler = DriveSampler(scenario)
        sampler.reset(self._th0)

        def sample(n, th):
            self._tau_log[n] = sampler(n, th)
            self._hold(self._tau_log[n])

        sample(0, self._th0)

        last = [0]

        def poststep(mbs_, tnow):
            n = int(round(tnow / Ts))
            # Exudyn's time is a running sum of steps: after 16000 steps of 0.5 ms it is off
            # by ~3e-11 s, so a sample is recognised within a quarter step (a tolerance of
            # 1e-9 Ts missed the samples of an 8 s run and held a stale torque until the
            # robot fell)
            if abs(tnow - n * Ts) > 0.25 * h or n >= len(t) or n <= last[0]:
                return True
            last[0] = n
            rows = np.array([mbs_.GetNodeOutput(self._nodes[i], OVT.RotationMatrix) for i in range(3)])
            sample(n, self._arm_angles(rows.reshape(3, 3, 3)))
            if progress is not None and n % 100 == 0:
                progress(n / len(t))
            return True

        self.mbs.SetPostStepUserFunction(poststep)

    def _settings(self, scenario, h: float, Ts: float):
        ss = exu.SimulationSettings()
        ss.timeIntegration.numberOfSteps = int(round(scenario.duration / h))
        ss.timeIntegration.endTime = scenario.duration
        ss.timeIntegration.newton.relativeTolerance = self.newton_tolerance
        ss.timeIntegration.generalizedAlpha.spectralRadius = self.spectral_radius
        ss.timeIntegration.verboseMode = 0
        # dense LU: ~210 unknowns is small enough that it beats the sparse solver (measured on
        # the kinematic 3 s paper scenario); the paper joint set needs it anyway
        ss.linearSolver.solverType = exu.LinearSolverType.EigenDense
        if self.joint_set == "paper":
            ss.linearSolver.ignoreSingularJacobian = True
        ss.solution.file.write = False
        ss.solution.sensors.writePeriod = Ts
        return ss

    def _solve(self, ss) -> tuple[bool, str]:
        """(converged, message) of Exudyn's dynamic solve; the step functions removed after."""
        ok, msg = True, ""
        try:
            ok = bool(self.mbs.SolveDynamic(ss))
        except Exception as exc:  # the solver raises on divergence
            ok, msg = False, f": {exc}"
        finally:
            # 0 (an integer) erases a user function, as Exudyn documents; its stubs list callables only
            self.mbs.SetPostStepUserFunction(0)  # type: ignore[arg-type]
            self.mbs.SetPreStepUserFunction(0)  # type: ignore[arg-type]
        return ok, msg

    def _stored(self, sensors, n):
        return np.stack([np.asarray(self.mbs.GetSensorStoredData(s))[:n, 1:] for s in sensors], axis=1)

    def _stored_bodies(self, sensors, n):
        """A per-body sensor's samples by layout slot; zero in the slots of absent bodies (which
        carry no mass, for energy and momentum, and which for_robot NaNs)."""
        data = self._stored(sensors, n)
        out = np.zeros((n, N_BODIES, data.shape[-1]))
        out[:, self._present] = data
        return out

    def _trajectory(self, scenario, t, kinematic, diag):
        g = self.description.geometry
        n = min(len(t), len(np.asarray(self.mbs.GetSensorStoredData(self._s_pos[0]))))
        if n == 0:
            return None
        t = t[:n]
        pos = self._stored_bodies(self._s_pos, n)
        R = self._stored_bodies(self._s_rot, n).reshape(n, N_BODIES, 3, 3)
        vel, omg = self._stored_bodies(self._s_vel, n), self._stored_bodies(self._s_omg, n)
        acc, alp = self._stored_bodies(self._s_acc, n), self._stored_bodies(self._s_alp, n)
        TL, FL = self._stored(self._s_torque, n), self._stored(self._s_force, n)
        A = np.array(self._motor_frames)
        F = -np.einsum("ijk,tik->tij", A, FL)  # base -> arm, world
        # reaction moment on the arm in the joint frame: (-T0, +T1, +T2) of TorqueLocal (the raw
        # multipliers carry per-axis signs, docs/engines.md); calibrated by the base moment,
        # which is determinate, against the fast path with both joint sets (tests/test_exudyn.py).
        # The rotation constraints act along the axes of the arm's frame, which turns with the
        # arm about u (the prescribed offset frame, or marker 1's frame when the axis is free):
        # the forces are in the fixed frame, the moments in that turned one. Read in the fixed
        # frame the base moment drifted with the arm angle: 1.41 N m off after 3 s of the paper
        # path (0.76 rad), 0.42 N m after 0.3 s of free swing.
        turned = np.einsum("tikl,ijl,ijm->tikm", R[:, :3], self._home_R[:3], A)  # R(t) R(0)^T A
        Mj = np.einsum("tijk,tik->tij", turned, TL * TORQUE_LOCAL_SIGNS)
        q = self._arm_angles(R[:, :3])
        qd = np.einsum("tij,ij->ti", omg[:, :3], g.u)
        qdd = np.einsum("tij,ij->ti", alp[:, :3], g.u)
        bs = kinematics.BodyStates(pos, R, vel, omg, acc, alp)
        if kinematic:
            # the rotor is part of the arm body (mechanics.body_inertias): friction only here
            tau = TL[:, :, 1] + joint_torque(self.description.effects, qd, np.zeros_like(qdd))
            a = g.R * g.e
            base = -np.concatenate([F.sum(axis=1), (np.cross(a[None], F) + Mj).sum(axis=1)], axis=1)
            normal = np.stack([np.einsum("tij,ij->ti", Mj, g.e), Mj[..., 2]], -1)
        else:
            tau = self._tau_log[:n].copy()
            # With the rotation about u free, TorqueLocal does not resolve the moments normal to
            # the axis in either frame (free swing, where they must cancel in the base moment:
            # 0.42 N m off read in the fixed frame, 1.32 N m in the turned one). The base wrench
            # is then the momentum balance of Exudyn's own body motions, and the (indeterminate)
            # normal moments are not reported.
            base = mechanics.base_wrench(bs, self.description)
            normal = None
            diag["not_reported"] = ["motor_moment_normal"]
            diag["base_wrench"] = "momentum balance of the bodies' motion"
        kin, pot = mechanics.energy(bs, self.description)
        return Trajectory(engine=self.name, scenario=scenario.describe(), t=t, q=q, qd=qd, qdd=qdd, tau=tau,
                          platform=pos[:, PLATFORM], platform_velocity=vel[:, PLATFORM], body_position=pos,
                          body_rotation=R, body_velocity=vel, body_angular_velocity=omg, motor_force=F,
                          base_wrench=base, motor_moment_normal=normal, energy=kin + pot,
                          diagnostics=diag).for_robot(g)
