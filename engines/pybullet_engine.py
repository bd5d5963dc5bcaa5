"""pybullet engine: one generated URDF per chain (arm on a continuous joint, two forearms on
spherical joints, the two rods on continuous joints of forearm a), a free platform body, and
point-to-point constraints closing the loops: the two lower balls of each chain, and each
rod's revolute joint to forearm b as two point constraints on its axis (10 mm apart), so that
forearm b's spin is held by the rods as in the other engines. A robot without connecting rods
has chains of the arm and the two forearms, and the lower balls as its only closures.

URDF link frames sit at the joint points with the body axes of the kernels; inertias are read
from the file (URDF_USE_INERTIA_FROM_FILE). Every hidden default that departs from an ideal
multibody model (docs/engines.md) is switched off: gravity set, link damping 0, the default
velocity motors of every revolute and spherical joint disabled, joint speed cap raised,
constraint force cap raised to 1e9 N; URDF files get per-engine names (pybullet caches URDFs
by file name for the life of a connection); each engine has its own DIRECT connection.

Drives: kinematic through POSITION_CONTROL with unit gains, zero target velocity and the
next step's angle as target (lands on it exactly), the torque being the motor's reported
applied torque; torque drives through TORQUE_CONTROL with the held drive torque (the log is
the commanded torque: pybullet reports none in that mode). Torques and reactions of sample
t_n are those of the step that starts there. Accuracy is that of its semi-implicit Euler step
with an iterative constraint solver: `step` (default 1 ms), `iterations` x `inner_iterations`
(1 x 70), `erp` (0.3) and `residual` (1e-12) are exposed. Motor-revolute reactions: joint
force sensors (world axes, moments about the joint) for kinematic drives; Newton-Euler on the
bodies with the loop-closure constraint forces for torque drives, where the sensors are wrong
(see _newton_euler).
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from . import pybullet_model
from .model import kinematics, mechanics
from .model.description import RobotDescription
from .model.effects import friction_at, has_friction, joint_array
from .model.engine import AccuracySweep, EngineError, check_drift, require_same_geometry
from .model.geometry import N_BODIES, PLATFORM
from .model.mechanics import body_inertias
from .model.scenario import DriveSampler, Kinematic, Scenario
from .model.trajectory import Trajectory
from .pybullet_model import CLOSURE_MAX_FORCE
from .pybullet_urdf import LINKS, principal

__all__ = ["LINKS", "PybulletEngine", "principal"]


class PybulletEngine:
    name = "pybullet"
    model_format = "urdf"
    # the errors this engine is held to on 0.5 s of the paper path (tests/test_pybullet.py: its
    # drift, solver residual and first-order step; an exported model is checked against them).
    # Measured 2.4e-6 m, 2.6e-3 N m, 0.043 N; a file with a wrong body or pivot is off by far more
    known_error = {"platform_position_m": 1e-5, "motor_torque_Nm": 0.05, "motor_force_N": 0.5}
    # Order of the error in ``step`` under a sampled (held-torque) drive, measured against
    # the fast path (semi-implicit Euler): output error extrapolates
    # replays at step and step / 2 (Richardson) when this is 1.
    sampled_drive_order = 1
    # IDIM's kinematically driven torques at 0.5 ms (the solver error of 1 ms shows in the
    # design); output error at 1 ms (and 0.5 ms, extrapolated)
    estimation_settings = {"idim": {"step": 5e-4}, "output_error": {"step": 1e-3}}
    table3_runs = {"full": (("idim", 3.0), ("output_error", 2.0)), "quick": (("idim", 0.6), ("output_error", 0.6))}
    accuracy_sweeps = {
        "pybullet": AccuracySweep("step s", (1e-3, 5e-4, 2.5e-4, 1.25e-4), lambda v: {"step": v}),
        # the solver's passes per step at the default 1 ms step: the iterative error, which
        # decides platform drift and forces on kinematic runs (torque runs: the step's
        # first-order error hides it)
        "pybullet-passes": AccuracySweep("passes per step", (20, 40, 70, 140, 280),
                                         lambda v: {"inner_iterations": int(v)}, ("paper_kinematic",),
                                         fit_order=False),
    }
    speed_ratio_target = 50.0
    paper_path_target_s = 1.0
    yardstick_paper_s = 2.85

    # Solver passes per step: ``iterations`` outer sweeps of ``inner_iterations`` passes over the
    # joint constraints each (numNonContactInnerIterations). A step's cost grows with the passes
    # however they are split (docs/performance.md), but inner passes converge the loop closures better: on 1 s
    # of the paper path at 1 ms, 25 x 4 passes leave 2.4e-6 m, 100 x 1 6.4e-6 m. Constraint
    # drift grows linearly with time at these budgets; ``erp`` (Baumgarte factor, pybullet's
    # default 0.2) trades it against force noise: on the 3 s paper path at 1 x 70 passes, erp
    # 0.3 gives a platform error of 6.7e-6 m and motor forces within 0.043 N, where the default
    # needs 1 x 100 passes (more time: docs/performance.md) for 5.8e-6 m and erp 0.6 spoils the
    # forces (0.97 N). Measured on this machine; the convergence study shows the curves.
    SETTLE_STEPS = 50  # holding home before the state is saved: warm-starts the impulses

    # Motor reactions of kinematic runs: "sensors" (joint force sensors) or "newton_euler"
    # (from body accelerations and the loop-closure constraint forces, as torque runs always are)
    kinematic_reactions = "sensors"

    # closure gap (checks.closure_residual) past which a run fails: 500x the drift of the
    # default settings over the 3 s paper path (2e-6 m)
    DRIFT_LIMIT = 1e-3

    def __init__(self, description: RobotDescription | None = None, step: float = 1e-3,
                 iterations: int = 1, inner_iterations: int = 70, residual: float = 1e-12,
                 erp: float | None = 0.3, model_file: str | None = None):
        """``model_file``: the sidecar (STEM.closures.json) of files written by `deltabench export
        --format urdf`, loaded instead of the generated model (its masses must be the
        description's)."""
        self.description = description or RobotDescription.default()
        self.model_file = model_file
        self.step, self.iterations, self.residual = step, int(iterations), residual
        self.inner_iterations = int(inner_iterations)
        self.erp = erp
        self._dir = tempfile.TemporaryDirectory(prefix="deltabench-pybullet-")
        self.client = pb.connect(pb.DIRECT)
        self._build()

    def __del__(self):
        try:
            pb.disconnect(self.client)
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def _build(self):
        """The pybullet world in named steps: settings, the chains' and the platform's URDFs
        (generated, or the exported files of ``model_file``), joints freed of pybullet's
        defaults, the loop-closure constraints, sensors, then a settled home state."""
        self._reset_world()
        # pybullet caches URDFs by file name for the connection's life: a new name per build
        self._builds = getattr(self, "_builds", 0) + 1
        tag = f"{os.getpid()}_{id(self)}_{self._builds}"
        plan = self.model_plan(tag) if self.model_file is None else \
            pybullet_model.read_model_file(self.model_file, self.description, self.model_settings())
        self._th0, pos = plan["home"]
        m, _, I = plan["inertias"]
        self.chains = plan["chains"]
        self._load(plan)
        self._c_plat = plan["inertias"][1][PLATFORM]
        self._plat_axes = principal(I[PLATFORM])[1]
        if self.model_file is not None:
            self._check_inertias(m, I)
        self._free_joints()
        self._close_loops(plan["closures"])
        for uid in self.uids:
            pb.enableJointForceTorqueSensor(uid, 0, True, physicsClientId=self.client)
        self._origin_in_link = np.zeros((N_BODIES, 3))  # body origin in its link's URDF frame
        for ch in self.chains:
            for name in ch.links:
                self._origin_in_link[ch.body[name]] = ch.origin_in_link(name, pos)
        self._link_ids = [[idx[name] for name in ch.links] for ch, idx in zip(self.chains, self.link_index)]
        self._links_width = 16 * sum(len(ch.links) for ch in self.chains)  # of a _read_bodies row
        self._settle()

    def _reset_world(self):
        cl = self.client
        pb.resetSimulation(physicsClientId=cl)
        pb.setGravity(*self.description.gravity_vector(), physicsClientId=cl)
        pb.setTimeStep(self.step, physicsClientId=cl)
        # joint reaction sensors in world axes with moments about the joint (the default is the
        # link frame with moments about the link's centre of mass)
        pb.setPhysicsEngineParameter(numSolverIterations=self.iterations, solverResidualThreshold=self.residual,
                                     numNonContactInnerIterations=self.inner_iterations,
                                     **({} if self.erp is None else {"erp": self.erp}),
                                     jointFeedbackMode=(pb.JOINT_FEEDBACK_IN_WORLD_SPACE
                                                        | pb.JOINT_FEEDBACK_IN_JOINT_FRAME),
                                     physicsClientId=cl)

    # -- the model: URDFs of the spanning tree, loop closures (pybullet_model) ------------------
    def model_plan(self, tag: str) -> dict:
        return pybullet_model.model_plan(self.description, tag)

    def model_files(self, stem: str) -> dict[str, str]:
        """The files `deltabench export --format urdf` writes (pybullet_model.model_files)."""
        return pybullet_model.model_files(self.description, self.model_settings(), stem)

    def model_settings(self) -> dict:
        """The settings its model files hold (deltabench export records them)."""
        return {"step_s": self.step, "solver_iterations": self.iterations, "inner_iterations": self.inner_iterations,
                "residual": self.residual, "erp": self.erp}

    def _load(self, plan):
        """Each URDF of the plan loaded at its place (a generated text is written first)."""
        cl = self.client
        self.uids, self.link_index = [], []
        by_name = {}
        for b in plan["bodies"]:
            if "folder" in plan:
                fn = os.path.join(plan["folder"], b["file"])
            else:
                fn = os.path.join(self._dir.name, f"{b['name']}_{plan['tag']}.urdf")
                with open(fn, "w") as f:
                    f.write(plan["urdf"][b["name"]])
            uid = pb.loadURDF(fn, basePosition=b["position"], baseOrientation=b["orientation_xyzw"],
                              useFixedBase=bool(b["fixed_base"]), flags=pb.URDF_USE_INERTIA_FROM_FILE,
                              physicsClientId=cl)
            by_name[b["name"]] = uid
        for i in range(3):
            uid = by_name[f"chain{i + 1}"]
            # pybullet numbers links depth-first, not in URDF joint order: look them up by name
            idx = {pb.getJointInfo(uid, j, physicsClientId=cl)[12].decode(): j
                   for j in range(pb.getNumJoints(uid, physicsClientId=cl))}
            missing = [n for n in self.chains[i].links if n not in idx]
            if missing:
                raise ValueError(f"pybullet: chain{i + 1}'s URDF lacks the links {missing}")
            self.uids.append(uid)
            self.link_index.append(idx)
        self.platform = by_name["platform"]
        self._by_name = by_name

    def _check_inertias(self, m, I):
        """A model read from files: its links' masses and inertias must be the description's,
        which the reactions and energies are computed with."""
        for i, (uid, idx) in enumerate(zip(self.uids, self.link_index)):
            for name in self.chains[i].links:
                info = pb.getDynamicsInfo(uid, idx[name], physicsClientId=self.client)
                why = pybullet_model.inertia_problem(self.chains[i], name, info, m, I)
                if why:
                    raise ValueError(f"{self.model_file}: {why}: export the files again from the description")

    def _free_joints(self):
        """No link damping, no speed cap, and the default velocity motors of every revolute
        and spherical joint switched off."""
        cl = self.client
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

    def _close_loops(self, closures):
        """The plan's point constraints (the lower balls to the platform, each rod to forearm 1
        at two points of its axis, if the robot has rods), in its order."""
        cl = self.client
        self.constraints = []

        def body_link(ref):
            uid = self._by_name[ref[0]]
            if ref[1] is None:
                return uid, -1
            return uid, self.link_index[self.uids.index(uid)][ref[1]]

        for c in closures:
            (pu, pl), (cu, cl_) = body_link(c["parent"]), body_link(c["child"])
            self.constraints.append(pb.createConstraint(pu, pl, cu, cl_, pb.JOINT_POINT2POINT, [0, 0, 0],
                                                        c["parent_pivot"], c["child_pivot"], physicsClientId=cl))
        for cid in self.constraints:
            pb.changeConstraint(cid, maxForce=CLOSURE_MAX_FORCE, physicsClientId=cl)

    def _settle(self):
        # The iterative solver warm-starts each step from the last one's impulses; from a cold
        # start the first step's motor force was 0.33 N off (25 x 4 passes). Holding home for a
        # few steps before saving the state (saveState keeps the impulses) primes them: 0.002 N.
        # The held state stays within 5e-9 rad of home (measured).
        for _ in range(self.SETTLE_STEPS):
            for uid in self.uids:
                self._position_target(uid, 0.0)
            pb.stepSimulation(physicsClientId=self.client)
        self.home_state = pb.saveState(physicsClientId=self.client)

    def refined(self, factor: int = 2) -> "PybulletEngine":
        """The same engine and description at step / factor (Richardson extrapolation)."""
        return PybulletEngine(self.description, step=self.step / factor, iterations=self.iterations,
                              inner_iterations=self.inner_iterations, residual=self.residual, erp=self.erp)

    def set_description(self, description: RobotDescription) -> None:
        """pybullet's restoreState does not restore masses and changeDynamics(mass=) keeps the
        old inertia (docs/engines.md): the model is rebuilt on this engine's own connection
        (URDF writing and loading are cheap beside a run: docs/performance.md)."""
        require_same_geometry(self.name, self.description, description)
        if self.model_file is not None:
            raise ValueError(f"pybullet: an engine built from {self.model_file} has that file's masses; "
                             "build one from the description to change them")
        self.description = description
        self._build()

    # -- runs ----------------------------------------------------------------------------------
    def _position_target(self, uid, angle):
        """The motor joint of chain ``uid`` to reach ``angle`` (from home) at the end of the next
        step. POSITION_CONTROL with unit gains asks v_n+1 = (target - q_n) / h + target
        velocity, so a zero target velocity lands on the target exactly (semi-implicit Euler then
        makes the velocity the backward difference); a nonzero one overshoots by h qd: 2.7e-4
        rad at h = 1 ms (measured)."""
        pb.setJointMotorControl2(uid, 0, pb.POSITION_CONTROL, targetPosition=angle, targetVelocity=0.0,
                                 positionGain=1, velocityGain=1, force=1e9, physicsClientId=self.client)

    def _read_joints(self):
        return [pb.getJointState(uid, 0, physicsClientId=self.client) for uid in self.uids]

    def _read_bodies(self, row):
        """This sample's link and base states as pybullet reports them, flat into row (converted
        in _bodies, vectorised; Python objects kept per sample cost more than the reads)."""
        cl = self.client
        k = 0
        for uid, ids in zip(self.uids, self._link_ids):
            for st in pb.getLinkStates(uid, ids, computeLinkVelocity=1, computeForwardKinematics=1,
                                       physicsClientId=cl):
                row[k:k + 16] = st[0] + st[4] + st[5] + st[6] + st[7]
                k += 16
        p, o = pb.getBasePositionAndOrientation(self.platform, physicsClientId=cl)
        v, w = pb.getBaseVelocity(self.platform, physicsClientId=cl)
        row[k:k + 13] = p + o + v + w

    def _fields(self, raw):
        """Per body (N, 16, .): centre of mass, link frame origin (the joint point of each
        chain link), frame quaternion, centre-of-mass velocity, angular velocity."""
        N, width = len(raw), self._links_width
        links = raw[:, :width].reshape(N, 3, -1, 16)
        # absent bodies (no rods): zeros and a unit quaternion (Rotation refuses a zero one); for_robot NaNs them
        com, frame, v_com, omg = (np.zeros((N, N_BODIES, 3)) for _ in range(4))
        quat = np.tile([0.0, 0.0, 0.0, 1.0], (N, N_BODIES, 1))
        for i, ch in enumerate(self.chains):
            for j, name in enumerate(ch.links):
                b = ch.body[name]
                com[:, b], frame[:, b], quat[:, b] = links[:, i, j, 0:3], links[:, i, j, 3:6], links[:, i, j, 6:10]
                v_com[:, b], omg[:, b] = links[:, i, j, 10:13], links[:, i, j, 13:16]
        base = raw[:, width:]
        com[:, PLATFORM], quat[:, PLATFORM] = base[:, 0:3], base[:, 3:7]
        v_com[:, PLATFORM], omg[:, PLATFORM] = base[:, 7:10], base[:, 10:13]
        return com, frame, quat, v_com, omg

    def _bodies(self, fields):
        """Body origins, rotations, velocities of N samples from their _fields."""
        com, frame, quat, v_com, omg = fields
        R = Rotation.from_quat(quat.reshape(-1, 4)).as_matrix().reshape(len(com), N_BODIES, 3, 3)
        # the base pose pybullet reports is that of its centre-of-mass frame (principal axes)
        R[:, PLATFORM] = R[:, PLATFORM] @ self._plat_axes.T
        pos = frame + np.einsum("tbij,bj->tbi", R, self._origin_in_link)
        pos[:, PLATFORM] = com[:, PLATFORM] - R[:, PLATFORM] @ self._c_plat
        vel = v_com + np.cross(omg, pos - com)
        return pos, R, vel, omg

    def run(self, scenario: Scenario, progress=None) -> Trajectory:
        scenario = scenario.for_geometry(self.description.geometry, self.name)
        scenario.validate()
        wall0 = time.perf_counter()
        cl = self.client
        pb.restoreState(self.home_state, physicsClientId=cl)
        drive = scenario.drive
        t = scenario.times()
        nsub, h = scenario.substeps(self.step)
        pb.setTimeStep(h, physicsClientId=cl)
        kinematic = isinstance(drive, Kinematic)
        if not kinematic and scenario.initial_angles is not None and not np.allclose(
                scenario.initial_angles, kinematics.home_angles(self.description.geometry), rtol=0, atol=1e-12):
            raise NotImplementedError("pybullet: torque-driven runs start from home at rest")
        N = len(t)
        out = {k: np.zeros((N, 3)) for k in ("q", "qd", "tau")}
        out["reaction"] = np.zeros((N, 3, 6))
        out["raw"] = np.zeros((N, self._links_width + 13))
        newton_euler = not kinematic or self.kinematic_reactions == "newton_euler"
        if newton_euler:  # the states after the first substep and its constraint forces
            out["raw1"] = np.zeros_like(out["raw"])
            out["cforce"] = np.zeros((N, len(self.constraints), 3))
        if kinematic:
            # the motor lands each step on the next step's angle (_position_target)
            fine = np.arange(N * nsub + 1) * h
            qr = scenario.reference(fine + h)[0] - self._th0
        else:
            for uid in self.uids:
                pb.setJointMotorControl2(uid, 0, pb.VELOCITY_CONTROL, force=0, physicsClientId=cl)
        sampler = None if kinematic else DriveSampler(scenario)
        if sampler is not None:
            sampler.reset(self._th0)
        tau_hold = np.zeros(3)
        ja = joint_array(self.description.effects)
        friction = has_friction(ja)
        js = self._read_joints()
        for n in range(N):
            q = np.array([s[0] for s in js]) + self._th0
            out["q"][n], out["qd"][n] = q, [s[1] for s in js]
            if sampler is not None:
                tau_hold = sampler(n, q)
            out["tau"][n] = tau_hold
            self._read_bodies(out["raw"][n])
            if not np.isfinite(q).all() or np.abs(out["raw"][n, self._links_width:self._links_width + 3]).max() > 10:
                return self._fail(scenario, t, n, out, wall0, h, "state diverged")
            for k in range(nsub if n < N - 1 else 1):
                for i, uid in enumerate(self.uids):
                    if kinematic:
                        self._position_target(uid, qr[n * nsub + k, i])
                    else:
                        tau_i = tau_hold[i]
                        if friction:  # explicit, at the velocity of this substep
                            tau_i -= friction_at(ja, i, js[i][1])
                        pb.setJointMotorControl2(uid, 0, pb.TORQUE_CONTROL, force=tau_i, physicsClientId=cl)
                pb.stepSimulation(physicsClientId=cl)
                js = self._read_joints()
                if k == 0:
                    # the motor torque and joint reactions of the step that starts at t_n: with
                    # the positions of t_n - h, t_n, t_n + h their accelerations are the central
                    # difference at t_n (read at t_n they would be one step, h, late)
                    if kinematic:
                        out["tau"][n] = [s[3] for s in js]
                    out["reaction"][n] = [s[2] for s in js]
                    if newton_euler:
                        self._read_bodies(out["raw1"][n])
                        out["cforce"][n] = [pb.getConstraintState(c, physicsClientId=cl) for c in self.constraints]
            if progress is not None and n % 100 == 0:
                progress(n / N)
        traj = self._trajectory(scenario, t, out, {"wall_time_s": time.perf_counter() - wall0, "step_s": h})
        check_drift(self.name, traj, self.description.geometry, self.DRIFT_LIMIT)
        return traj

    def _fail(self, scenario, t, n, out, wall0, h, what):
        traj = self._trajectory(scenario, t[:n], {k: v[:n] for k, v in out.items()},
                                {"wall_time_s": time.perf_counter() - wall0, "step_s": h})
        raise EngineError(self.name, float(t[n]), what, partial=traj)

    def _newton_euler(self, out, h, fields, R0):
        """Motor revolute force F (base -> arm, world) and moment Mj (about the joint, with the
        motor torque) per sample, from the bodies' motion over the step after t_n (``fields`` and
        rotations ``R0`` at t_n, as _trajectory converted them; out["raw1"] after it) and the
        point-to-point constraint forces of that step. pybullet's joint force sensors are wrong
        without a motor constraint (bulletphysics/bullet3#4451: a passive pendulum reads ~1.6x
        the reaction; here up to 177 N off in the free swing), so torque runs do not use them.

        getConstraintState is the force on the constraint's child (calibrated against the joint
        sensors of a kinematic run, tests/test_pybullet.py). Per chain, with cp the platform
        constraints' forces and cr the rods' (rod -> forearm b; none without rods):
            forearm b:          m (a - g) = F_elbow,b - cp_b + cr
            forearm a and rods: sum m (a - g) = F_elbow,a - cp_a - cr
            arm:                F = m (a - g) + F_elbow,a + F_elbow,b
            Mj = I alpha + w x I w + (c - A) x m (a_c - g) + sum (x_elbow - A) x F_elbow
        """
        m, c, I = body_inertias(self.description)
        g = self.description.gravity_vector()
        com, joint, _, vc0, w0 = fields
        _, _, _, vc1, w1 = self._fields(out["raw1"])
        # the difference of the centre-of-mass velocities over the step is its acceleration
        acc, alpha = (vc1 - vc0) / h, (w1 - w0) / h
        fm = m[None, :, None] * (acc - g)  # m (a - g) per body
        Iw = np.einsum("tbij,bjk,tblk->tbil", R0, I, R0)
        # chain, [plat a, plat b, rod0 x2, rod1 x2] (the plan's order; no rod columns without rods)
        cf = out["cforce"].reshape(len(acc), 3, -1, 3)
        geo = self.description.geometry
        F, Mj = np.zeros((len(acc), 3, 3)), np.zeros((len(acc), 3, 3))
        for i, ch in enumerate(self.chains):
            b = ch.body
            cr = cf[:, i, 2:].sum(axis=1)
            fe_b = fm[:, b["f1"]] + cf[:, i, 1] - cr
            fe_a = sum(fm[:, b[name]] for name in ch.links if name not in ("arm", "f1")) + cf[:, i, 0] + cr
            F[:, i] = fm[:, b["arm"]] + fe_a + fe_b
            A = geo.R * geo.e[i]
            k = b["arm"]
            H = np.einsum("tij,tj->ti", Iw[:, k], alpha[:, k]) + np.cross(w0[:, k], np.einsum(
                "tij,tj->ti", Iw[:, k], w0[:, k]))
            Mj[:, i] = H + np.cross(com[:, k] - A, fm[:, k]) \
                + np.cross(joint[:, b["f0"]] - A, fe_a) + np.cross(joint[:, b["f1"]] - A, fe_b)
        return F, Mj

    def _trajectory(self, scenario, t, out, diag):
        fields = self._fields(out["raw"])
        pos, R, vel, omg = self._bodies(fields)
        diag.update({"integrator": "semi-implicit Euler (pybullet)", "inner_iterations": self.inner_iterations,
                     "solver_iterations": self.iterations, "solver_residual": self.residual,
                     "point_constraints": len(self.constraints)})
        if "cforce" in out:
            F, Mj = self._newton_euler(out, diag["step_s"], fields, R)
            diag["reactions"] = "Newton-Euler on the bodies with the constraint forces"
        else:
            F = out["reaction"][:, :, :3]  # base -> arm, world (calibrated against the fast path)
            Mj = out["reaction"][:, :, 3:] + out["tau"][:, :, None] * self.description.geometry.u[None]  # + motor
            diag["reactions"] = "joint force sensors"
        rec = {"q": out["q"], "qd": out["qd"], "tau": out["tau"], "pos": pos, "R": R, "vel": vel, "omg": omg,
               "F": F, "M": Mj}
        return mechanics.recorded_trajectory(self.name, scenario, t, rec, self.description,
                                             isinstance(scenario.drive, Kinematic), diag)
