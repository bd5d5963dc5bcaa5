"""pybullet engine: one generated URDF per chain (arm on a continuous joint, two forearms on
spherical joints, the two rods on continuous joints of forearm a), a free platform body, and
point-to-point constraints closing the loops: the two lower balls of each chain, and each
rod's revolute joint to forearm b as two point constraints on its axis (10 mm apart), so that
forearm b's spin is held by the rods as in the other engines.

URDF link frames sit at the joint points with the body axes of the kernels; inertias are read
from the file (URDF_USE_INERTIA_FROM_FILE). Every hidden default that departs from an ideal
multibody model (engine-notes.md) is switched off: gravity set, link damping 0, the default
velocity motors of every revolute and spherical joint disabled, joint speed cap raised,
constraint force cap raised to 1e9 N; URDF files get per-engine names (pybullet caches URDFs
by file name for the life of a connection); each engine has its own DIRECT connection.

Drives: kinematic through POSITION_CONTROL with unit gains and the target one step ahead (the
controller lands one step early), the torque being the motor's reported applied torque;
torque drives through TORQUE_CONTROL with the held drive torque (the log is the commanded
torque: pybullet reports none in that mode). Accuracy is that of its semi-implicit Euler
step with an iterative constraint solver: settings `step` (default 1e-4 s), `iterations`
(200) and `residual` (1e-12) are exposed. Motor-revolute reaction forces are reported
for kinematic drives only (joint sensors in world axes, moments about the joint; under
TORQUE_CONTROL their readings disagree with the other engines and are not reported).
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from .model import kernels, kinematics, mechanics
from .model.description import RobotDescription
from .model.engine import EngineError, require_same_geometry
from .model.effects import friction_at, has_friction, joint_array, joint_torque
from .model.geometry import N_BODIES, PLATFORM
from .model.mechanics import body_inertias
from .model.scenario import DriveSampler, Kinematic, Scenario
from .model.trajectory import Trajectory

ROD_AXIS_SPAN = 0.01  # m between the two point constraints of a rod-forearm revolute
LINKS = ("arm", "f0", "f1", "r0", "r1")


def _fmt(v):
    return " ".join(f"{x:.17g}" for x in v)


def principal(Ic):
    """Principal moments and axes (a rotation) of an inertia tensor."""
    ev, V = np.linalg.eigh(Ic)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    return ev, V


def _inertial(mass, com, Ic):
    """URDF inertial in principal axes. pybullet diagonalises a tensor itself and places the
    link's centre-of-mass frame (to which constraint pivots refer) on its principal axes:
    with near-equal moments (forearm Ixx ~ Izz) and 1e-13 off-diagonal terms from CAD those
    axes turn arbitrarily, so the axes are chosen here and the pivots use the same frame."""
    ev, V = principal(Ic)
    rpy = Rotation.from_matrix(V).as_euler("xyz")
    return (f'<inertial><origin xyz="{_fmt(com)}" rpy="{_fmt(rpy)}"/><mass value="{mass:.17g}"/>'
            f'<inertia ixx="{ev[0]:.17g}" ixy="0" ixz="0" iyy="{ev[1]:.17g}" iyz="0" izz="{ev[2]:.17g}"/>'
            '</inertial>')


class _Chain:
    """Frames, URDF text and constraint pivots of one chain at home."""

    def __init__(self, i, geo, pos, R, b_, P):
        self.i = i
        v = (P + geo.r * geo.e[i] - b_[i]) / geo.L_forearm
        n = np.cross(v, geo.u[i])
        self.n = n / np.linalg.norm(n)
        self.v = v
        self.body = {"arm": i, "f0": 3 + 2 * i, "f1": 4 + 2 * i, "r0": 9 + 2 * i, "r1": 10 + 2 * i}
        self.frames = {"arm": (pos[i], R[i])}
        for j, sg in enumerate((-0.5, 0.5)):
            self.frames[f"f{j}"] = (b_[i] + sg * geo.w * geo.u[i], R[3 + 2 * i + j])
        for k in (0, 1):
            d = geo.L_forearm - geo.s if k else geo.s
            self.frames[f"r{k}"] = (b_[i] - 0.5 * geo.w * geo.u[i] + d * v, R[9 + 2 * i + k])

    def local(self, name, x):
        o, Rf = self.frames[name]
        return Rf.T @ (np.asarray(x) - o)

    def pivot(self, name, x):
        """A point in the link's centre-of-mass frame (principal axes), as pybullet wants it."""
        return self.com_axes[name].T @ (self.local(name, x) - self.com_link[name])

    def origin_in_link(self, name, pos):
        return self.local(name, pos[self.body[name]])


class PybulletEngine:
    name = "pybullet"
    # Order of the error in ``step`` under a sampled (held-torque) drive, measured against
    # the fast path (semi-implicit Euler): output error extrapolates
    # replays at step and step / 2 (Richardson) when this is 1.
    sampled_drive_order = 1

    def __init__(self, description: RobotDescription | None = None, step: float = 1e-4,
                 iterations: int = 200, residual: float = 1e-12):
        self.description = description or RobotDescription.default()
        self.step, self.iterations, self.residual = step, int(iterations), residual
        self._dir = tempfile.TemporaryDirectory(prefix="deltabench-pybullet-")
        self.client = pb.connect(pb.DIRECT)
        self._build()

    def __del__(self):
        try:
            pb.disconnect(self.client)
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def _build(self):
        desc, geo, cl = self.description, self.description.geometry, self.client
        th0 = kinematics.home_angles(geo)
        bs = kinematics.body_states(th0, geometry=geo)
        pos, R = bs.position[0], bs.rotation[0]
        self._th0, self._pos0 = th0, pos
        b_ = kernels.elbows(th0, geo.kernel_array(), geo.e)
        P = pos[PLATFORM]
        pb.resetSimulation(physicsClientId=cl)
        pb.setGravity(*desc.gravity_vector(), physicsClientId=cl)
        pb.setTimeStep(self.step, physicsClientId=cl)
        # joint reaction sensors in world axes with moments about the joint (the default is the
        # link frame with moments about the link's centre of mass)
        pb.setPhysicsEngineParameter(numSolverIterations=self.iterations, solverResidualThreshold=self.residual,
                                     jointFeedbackMode=pb.JOINT_FEEDBACK_IN_WORLD_SPACE | pb.JOINT_FEEDBACK_IN_JOINT_FRAME,
                                     physicsClientId=cl)
        m, c, I = body_inertias(desc)
        self.chains, self.uids, self.link_index = [], [], []
        # pybullet caches URDFs by file name for the connection's life: a new name per build
        self._builds = getattr(self, "_builds", 0) + 1
        tag = f"{os.getpid()}_{id(self)}_{self._builds}"
        for i in range(3):
            ch = _Chain(i, geo, pos, R, b_, P)

            def com_link(name, ch=ch):
                b = ch.body[name]
                return ch.local(name, pos[b] + R[b] @ c[b])

            xml = [f'<robot name="chain{i}_{tag}">',
                   f'<link name="mount">{_inertial(1.0, np.zeros(3), 1e-3 * np.eye(3))}</link>']  # fixed
            for name in LINKS:
                b = ch.body[name]
                xml.append(f'<link name="{name}">{_inertial(m[b], com_link(name), I[b])}</link>')

            def joint(jn, typ, parent, child, axis=None, ch=ch):
                op, Rp = ch.frames["arm" if parent == "mount" else parent]
                oc, Rc = ch.frames[child]
                rpy = Rotation.from_matrix(Rp.T @ Rc).as_euler("xyz")
                s = (f'<joint name="{jn}" type="{typ}"><parent link="{parent}"/><child link="{child}"/>'
                     f'<origin xyz="{_fmt(Rp.T @ (oc - op))}" rpy="{_fmt(rpy)}"/>')
                if axis is not None:
                    s += f'<axis xyz="{_fmt(axis)}"/>'
                return s + '<limit effort="1e9" velocity="1e4"/><dynamics damping="0" friction="0"/></joint>'

            xml += [joint("motor", "continuous", "mount", "arm", [0, 1, 0]),
                    joint("ball0", "spherical", "arm", "f0", [0, 0, 1]),
                    joint("ball1", "spherical", "arm", "f1", [0, 0, 1]),
                    joint("rod0", "continuous", "f0", "r0", [0, 0, 1]),
                    joint("rod1", "continuous", "f0", "r1", [0, 0, 1]), "</robot>"]
            fn = os.path.join(self._dir.name, f"chain{i}_{tag}.urdf")
            with open(fn, "w") as f:
                f.write("\n".join(xml))
            o, Rf = ch.frames["arm"]
            uid = pb.loadURDF(fn, basePosition=o, baseOrientation=Rotation.from_matrix(Rf).as_quat(),
                              useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cl)
            # pybullet numbers links depth-first, not in URDF joint order: look them up by name
            idx = {pb.getJointInfo(uid, j, physicsClientId=cl)[12].decode(): j
                   for j in range(pb.getNumJoints(uid, physicsClientId=cl))}
            ch.com_link = {name: com_link(name) for name in LINKS}
            ch.com_axes = {name: principal(I[ch.body[name]])[1] for name in LINKS}
            self.chains.append(ch)
            self.uids.append(uid)
            self.link_index.append(idx)
        fn = os.path.join(self._dir.name, f"platform_{tag}.urdf")
        with open(fn, "w") as f:
            f.write(f'<robot name="platform_{tag}"><link name="platform">{_inertial(m[15], c[15], I[15])}'
                    "</link></robot>")
        self._c_plat = c[15]
        self._plat_axes = principal(I[15])[1]
        self.platform = pb.loadURDF(fn, basePosition=P, baseOrientation=[0, 0, 0, 1],
                                    flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cl)
        for uid in self.uids + [self.platform]:
            for link in range(-1, pb.getNumJoints(uid, physicsClientId=cl)):
                pb.changeDynamics(uid, link, linearDamping=0, angularDamping=0, maxJointVelocity=1e4,
                                  jointDamping=0, physicsClientId=cl)
            for j in range(pb.getNumJoints(uid, physicsClientId=cl)):
                kind = pb.getJointInfo(uid, j, physicsClientId=cl)[2]
                if kind == pb.JOINT_SPHERICAL:
                    pb.setJointMotorControlMultiDof(uid, j, pb.POSITION_CONTROL, targetPosition=[0, 0, 0, 1],
                                                    positionGain=0, velocityGain=0, force=[0, 0, 0],
                                                    physicsClientId=cl)
                elif kind == pb.JOINT_REVOLUTE:
                    pb.setJointMotorControl2(uid, j, pb.VELOCITY_CONTROL, force=0, physicsClientId=cl)
        self.constraints = []
        for ch, uid, idx in zip(self.chains, self.uids, self.link_index):
            i = ch.i
            for j, sg in enumerate((-0.5, 0.5)):
                x = P + geo.r * geo.e[i] + sg * geo.w * geo.u[i]
                name = f"f{j}"
                # pivots are relative to the link's centre-of-mass frame
                self.constraints.append(pb.createConstraint(
                    uid, idx[name], self.platform, -1, pb.JOINT_POINT2POINT, [0, 0, 0],
                    ch.pivot(name, x), self._plat_axes.T @ ((x - P) - c[15]), physicsClientId=cl))
            for k in (0, 1):
                d = geo.L_forearm - geo.s if k else geo.s
                xb = b_[i] + 0.5 * geo.w * geo.u[i] + d * ch.v
                for sgn in (-0.5, 0.5):
                    x = xb + sgn * ROD_AXIS_SPAN * ch.n
                    self.constraints.append(pb.createConstraint(
                        uid, idx[f"r{k}"], uid, idx["f1"], pb.JOINT_POINT2POINT, [0, 0, 0],
                        ch.pivot(f"r{k}", x), ch.pivot("f1", x), physicsClientId=cl))
        for cid in self.constraints:
            pb.changeConstraint(cid, maxForce=1e9, physicsClientId=cl)
        for uid in self.uids:
            pb.enableJointForceTorqueSensor(uid, 0, True, physicsClientId=cl)
        self._origin_in_link = [{name: ch.origin_in_link(name, pos) for name in LINKS} for ch in self.chains]
        self._state0 = pb.saveState(physicsClientId=cl)

    def set_description(self, description: RobotDescription) -> None:
        """pybullet's restoreState does not restore masses and changeDynamics(mass=) keeps the
        old inertia (engine-notes.md): the model is rebuilt on this engine's own connection
        (URDF writing and loading take ~10 ms)."""
        require_same_geometry(self.name, self.description, description)
        self.description = description
        self._build()

    # -- runs ----------------------------------------------------------------------------------
    def _joint_states(self):
        st = [pb.getJointState(uid, 0, physicsClientId=self.client) for uid in self.uids]
        return (np.array([s[0] for s in st]) + self._th0, np.array([s[1] for s in st]),
                np.array([s[3] for s in st]), np.array([s[2] for s in st]))

    def _bodies(self):
        cl = self.client
        pos = np.zeros((N_BODIES, 3))
        R = np.zeros((N_BODIES, 3, 3))
        vel = np.zeros((N_BODIES, 3))
        omg = np.zeros((N_BODIES, 3))
        for ch, uid, idx, oil in zip(self.chains, self.uids, self.link_index, self._origin_in_link):
            states = pb.getLinkStates(uid, [idx[n] for n in LINKS], computeLinkVelocity=1,
                                      computeForwardKinematics=1, physicsClientId=cl)
            for name, s in zip(LINKS, states):
                b = ch.body[name]
                Rl = np.array(pb.getMatrixFromQuaternion(s[5])).reshape(3, 3)
                pos[b] = np.array(s[4]) + Rl @ oil[name]
                R[b] = Rl
                omg[b] = s[7]
                vel[b] = np.array(s[6]) + np.cross(omg[b], pos[b] - np.array(s[0]))
        p, o = pb.getBasePositionAndOrientation(self.platform, physicsClientId=cl)
        v, w = pb.getBaseVelocity(self.platform, physicsClientId=cl)
        # the base pose pybullet reports is that of its centre-of-mass frame (principal axes)
        Rp = np.array(pb.getMatrixFromQuaternion(o)).reshape(3, 3) @ self._plat_axes.T
        pos[PLATFORM] = np.array(p) - Rp @ self._c_plat
        R[PLATFORM], omg[PLATFORM] = Rp, w
        vel[PLATFORM] = np.array(v) + np.cross(w, pos[PLATFORM] - np.array(p))
        return pos, R, vel, omg

    def run(self, scenario: Scenario, progress=None) -> Trajectory:
        scenario.validate()
        wall0 = time.perf_counter()
        cl = self.client
        pb.restoreState(self._state0, physicsClientId=cl)
        drive = scenario.drive
        t = scenario.times()
        Ts = 1.0 / scenario.sample_rate_hz
        nsub = max(1, int(round(Ts / self.step)))
        h = Ts / nsub
        pb.setTimeStep(h, physicsClientId=cl)
        kinematic = isinstance(drive, Kinematic)
        if not kinematic and scenario.initial_angles is not None and not np.allclose(
                scenario.initial_angles, kinematics.home_angles(self.description.geometry), rtol=0, atol=1e-12):
            raise NotImplementedError("pybullet: torque-driven runs start from home at rest")
        N = len(t)
        out = {k: np.zeros((N, 3)) for k in ("q", "qd", "tau")}
        out["reaction"] = np.zeros((N, 3, 6))
        bodies = [np.zeros((N, N_BODIES, 3)), np.zeros((N, N_BODIES, 3, 3)), np.zeros((N, N_BODIES, 3)),
                  np.zeros((N, N_BODIES, 3))]
        if kinematic:
            fine = np.arange(N * nsub + 1) * h
            qr, qdr, _ = drive.motion.evaluate(fine + h)  # the position motor lands one step early
        else:
            for uid in self.uids:
                pb.setJointMotorControl2(uid, 0, pb.VELOCITY_CONTROL, force=0, physicsClientId=cl)
        sampler = None if kinematic else DriveSampler(scenario)
        if sampler is not None:
            sampler.reset(self._th0)
        tau_hold = np.zeros(3)
        ja = joint_array(self.description.effects)
        friction = has_friction(ja)
        for n in range(N):
            q, qd, applied, reaction = self._joint_states()
            if sampler is not None:
                tau_hold = sampler(n, q)
            out["q"][n], out["qd"][n] = q, qd
            out["tau"][n] = applied if kinematic else tau_hold
            out["reaction"][n] = reaction
            for arr, val in zip(bodies, self._bodies()):
                arr[n] = val
            if not np.isfinite(q).all() or np.abs(bodies[0][n]).max() > 10:
                return self._fail(scenario, t, n, out, bodies, wall0, "state diverged")
            if n == N - 1:
                break
            for k in range(nsub):
                for i, uid in enumerate(self.uids):
                    if kinematic:
                        s = n * nsub + k
                        pb.setJointMotorControl2(uid, 0, pb.POSITION_CONTROL, targetPosition=qr[s, i] - self._th0[i],
                                                 targetVelocity=qdr[s, i], positionGain=1, velocityGain=1, force=1e9,
                                                 physicsClientId=cl)
                    else:
                        tau_i = tau_hold[i]
                        if friction:  # explicit, at the velocity of this substep
                            tau_i -= friction_at(ja, i, pb.getJointState(uid, 0, physicsClientId=cl)[1])
                        pb.setJointMotorControl2(uid, 0, pb.TORQUE_CONTROL, force=tau_i, physicsClientId=cl)
                pb.stepSimulation(physicsClientId=cl)
            if progress is not None and n % 100 == 0:
                progress(n / N)
        if N > 1:
            # torques and reactions read at t_n are those of the last step before t_n (one
            # step, 0.1 ms, stale); at t_0 nothing has been solved yet: take the next sample's
            if kinematic:
                out["tau"][0] = out["tau"][1]
            out["reaction"][0] = out["reaction"][1]
        return self._trajectory(scenario, t, out, bodies, {"wall_time_s": time.perf_counter() - wall0})

    def _fail(self, scenario, t, n, out, bodies, wall0, what):
        traj = self._trajectory(scenario, t[:n], {k: v[:n] for k, v in out.items()},
                                [b[:n] for b in bodies], {"wall_time_s": time.perf_counter() - wall0})
        raise EngineError(self.name, float(t[n]), what, partial=traj)

    def _trajectory(self, scenario, t, out, bodies, diag):
        pos, R, vel, omg = bodies
        z = np.zeros_like(vel)
        bs = kinematics.BodyStates(pos, R, vel, omg, z, z)
        kin, pot = mechanics.energy(bs, self.description)
        tau = out["tau"]
        if isinstance(scenario.drive, Kinematic):
            tau = tau + joint_torque(self.description.effects, out["qd"], np.zeros_like(out["qd"]))
        diag.update({"integrator": "semi-implicit Euler (pybullet)", "step_s": self.step,
                     "solver_iterations": self.iterations, "solver_residual": self.residual})
        geo = self.description.geometry
        if not isinstance(scenario.drive, Kinematic):
            # under TORQUE_CONTROL the joint sensors disagree with every other engine by up to
            # 177 N (free swing): not understood yet, so not reported rather than wrong
            diag["not_reported"] = ["motor_force", "base_wrench"]
            return Trajectory(engine=self.name, scenario=scenario.describe(), t=t, q=out["q"], qd=out["qd"],
                              tau=tau, platform=pos[:, PLATFORM], platform_velocity=vel[:, PLATFORM],
                              body_position=pos, body_rotation=R, body_velocity=vel, body_angular_velocity=omg,
                              energy=kin + pot, diagnostics=diag)
        F = out["reaction"][:, :, :3]  # base -> arm, world (calibrated against the fast path)
        Mj = out["reaction"][:, :, 3:] + out["tau"][:, :, None] * geo.u[None]  # + the motor torque
        a = geo.R * geo.e
        base = -np.concatenate([F.sum(axis=1), (np.cross(a[None], F) + Mj).sum(axis=1)], axis=1)
        normal = np.stack([np.einsum("tij,ij->ti", Mj, geo.e), Mj[..., 2]], -1)
        return Trajectory(engine=self.name, scenario=scenario.describe(), t=t, q=out["q"], qd=out["qd"], tau=tau,
                          platform=pos[:, PLATFORM], platform_velocity=vel[:, PLATFORM], body_position=pos,
                          body_rotation=R, body_velocity=vel, body_angular_velocity=omg, motor_force=F,
                          base_wrench=base, motor_moment_normal=normal, energy=kin + pot, diagnostics=diag)
