"""MuJoCo engine: the delta as MJCF (engines/mujoco_mjcf.py: a tree of hinges and ball joints,
the loops closed by `connect` equalities), stepped by MuJoCo's own integrator.

Settings (each measured against the fast path, docs/engines.md): RK4 at ``step`` (default
2.5e-4 s), Newton solver to ``tolerance`` 1e-12, contacts off, equality solref (4 steps, 1)
(MuJoCo refuses a time constant below two steps) and solimp (0.9999, 0.9999, 0.001), the
stiffest impedance MuJoCo allows. MuJoCo's constraints are soft by design: the loops give
by the constraint's impedance, and that softness is this engine's error, reported as the
closure gap, the platform error and the torque error against the reference, not hidden.

Drives. Torque drives (PD, torque table, zero torque): the motor actuators hold the drive's
torque over each sample (DriveSampler, the code of the other engines), joint friction applied
explicitly at each step's velocity. Kinematic drives: MuJoCo has no prescribed joint, so the
motor torque is solved for at each step, by computed torque: the motors' accelerations are
affine in the actuator torques (equality constraints only: the solver's answer is linear), so
one forward pass at zero torque and the sensitivity B (3 passes, once per sample) give the
torque that produces the reference's acceleration at mid-step plus a stiff PD correction
(bandwidth 0.2 / step) of what the step left. The torque reported at t_n is the one that
produces the reference's acceleration at t_n in the state reached, without the correction
(which would add its 2.9e-7 rad/s velocity error times the bandwidth: 1.2e-3 N m, measured).

Loop closures: 54 rows of rank 30 with rods (the paper's 18 redundant equations, and one per
rod of its two points), 3 freedoms; a robot without connecting rods has no rod bodies and no
rod equalities, and the six lower balls close its loops in 18 rows of full rank, 9 freedoms
(the platform's translations, each forearm's spin), the settings the same. The engine's
constraint_rows, redundant_constraints and dof count them at home; the rod slots of the
recorded states stay zero (the trajectory holds NaN there).

Reactions: the interaction wrench of each arm with the world (mj_rnePostConstraint's
cfrc_int, about the root subtree's centre of mass, moved to the motor joint), which holds the
motor torque and the arm subtree's share of the loop-closure forces.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from .model import kinematics, mechanics
from .model.description import RobotDescription
from .model.effects import friction_at, has_friction, joint_array
from .model.engine import AccuracySweep, EngineError, check_drift, require_same_geometry
from .model.geometry import BODY_NAMES, N_BODIES, PLATFORM, arm_index
from .model.scenario import DriveSampler, Kinematic, Scenario
from .model.trajectory import Trajectory
from .mujoco_mjcf import mjcf, wxyz

SOLIMP = (0.9999, 0.9999, 0.001)  # MuJoCo's stiffest impedance (it clamps d to 0.9999)
TRACKING_BANDWIDTH = 0.2  # x 1 / step: the computed-torque law's PD correction (rad/s)


class MujocoEngine:
    name = "mujoco"
    driven_from_any_state = True  # a replay started mid-log: the whole one to round-off (tests/test_segments.py)
    accuracy_sweeps = {"mujoco": AccuracySweep("step s", (1e-3, 5e-4, 2.5e-4, 1e-4), lambda v: {"step": v})}
    table3_runs = {"full": (("idim", 3.0),), "quick": (("idim", 0.6),)}

    SETTLE_STEPS = 200  # steps held at rest before a run from rest (100 loop time constants)

    # closure gap (checks.closure_residual) past which a run fails: a broken model or a diverging
    # run, not the loops' give (3.3e-9 m over the 3 s paper path at the defaults, docs/engines.md),
    # the bound pybullet's runs are held to
    DRIFT_LIMIT = 1e-3

    # the errors this engine is held to on 0.5 s of the paper path (tests/test_mujoco.py; an
    # exported model file is checked against them, deltabench export). Above the defaults'
    # 3.2e-9 m, 2.7e-5 N m, 7.5e-5 N so that the coarsest step a user may pick still passes (1 ms:
    # 6.6e-8 m, 2.7e-4 N m, 7.3e-4 N, the work-precision study); a file with a wrong loop or body
    # is off by far more (a 1 % heavier arm moves the holding torque by 0.045 N m)
    known_error = {"platform_position_m": 1e-7, "motor_torque_Nm": 1e-3, "motor_force_N": 3e-3}
    model_format = "mjcf"

    def __init__(self, description: RobotDescription | None = None, step: float = 2.5e-4,
                 integrator: str = "RK4", tolerance: float = 1e-12, iterations: int = 100,
                 solref_steps: float = 4.0, model_file: str | None = None):
        """``model_file``: an MJCF written by `deltabench export` (or edited from one) instead of
        the one built from the description, which still gives the home pose and the checks."""
        self.description = description or RobotDescription.default()
        self.step, self.integrator, self.tolerance = float(step), integrator, float(tolerance)
        self.iterations, self.solref_steps = int(iterations), float(solref_steps)
        self.model_file = model_file
        self._build()

    def _build(self):
        xml, self.layout = mjcf(self.description, self.step, self.integrator, (self.solref_steps * self.step, 1.0),
                                SOLIMP, self.tolerance, self.iterations)
        if self.model_file is not None:
            with open(self.model_file, encoding="utf-8") as f:
                xml = f.read()
            step = mujoco.MjModel.from_xml_string(xml).opt.timestep
            if abs(step - self.step) > 1e-12 * self.step:
                raise ValueError(f"{self.model_file}: option timestep {step} s, the engine's step is {self.step} s")
        self.model_text = xml
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        # the layout's slots of the bodies this robot has (no rods: their slots are absent)
        present = self.description.geometry.present
        self._slots = np.flatnonzero(present)
        named = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) >= 0 for n in BODY_NAMES])
        if (named != present).any():  # a file exported for a robot with rods used without, or back
            odd = np.flatnonzero(named != present)
            raise ValueError(f"{self.model_file or 'MJCF'}: {'has' if named[odd[0]] else 'lacks'} bodies "
                             f"{[BODY_NAMES[b] for b in odd]}, the robot is "
                             f"{'with' if self.description.geometry.rods else 'without'} connecting rods")
        self._bodies = np.array([m.body(BODY_NAMES[b]).id for b in self._slots])
        self._root = m.body_rootid[self._bodies]
        # each body has one joint
        self._joints = {int(b): m.joint(int(m.body_jntadr[i])) for b, i in zip(self._slots, self._bodies)}
        self._motor_q = np.array([self._joints[arm_index(i)].qposadr[0] for i in range(3)])
        self._motor_v = np.array([self._joints[arm_index(i)].dofadr[0] for i in range(3)])
        self._th0 = self.layout.home
        self._count_constraints()

    def _count_constraints(self):
        """The loop closures' rows, their rank at home and the mobility they leave (the counts a
        robot without rods changes): constraint_rows, redundant_constraints, dof."""
        m, d = self.model, self.data
        self._set_state(self._th0, np.zeros(3))
        J = np.zeros((d.nefc, m.nv))
        if mujoco.mj_isSparse(m):
            mujoco.mju_sparse2dense(J, d.efc_J, d.efc_J_rownnz, d.efc_J_rowadr, d.efc_J_colind)
        else:
            J[:] = d.efc_J.reshape(d.nefc, m.nv)
        sv = np.linalg.svd(J, compute_uv=False)
        rank = int(np.sum(sv > 1e-9 * sv.max())) if len(sv) else 0
        self.constraint_rows, self.redundant_constraints, self.dof = int(d.nefc), int(d.nefc) - rank, m.nv - rank
        mujoco.mj_resetData(m, d)

    def model_settings(self) -> dict:
        """The settings its model file holds (deltabench export records them)."""
        return {"step_s": self.step, "integrator": self.integrator, "tolerance": self.tolerance,
                "solref_s": self.solref_steps * self.step}

    def set_description(self, description: RobotDescription) -> None:
        """A new MJCF (masses, inertias and gravity are compiled into the model: rebuilding is
        milliseconds)."""
        require_same_geometry(self.name, self.description, description)
        if self.model_file is not None:
            raise ValueError(f"mujoco: an engine built from {self.model_file} has that file's masses; "
                             "build one from the description to change them")
        self.description = description
        self._build()

    def refined(self, factor: int = 2) -> "MujocoEngine":
        return MujocoEngine(self.description, step=self.step / factor, integrator=self.integrator,
                            tolerance=self.tolerance, iterations=self.iterations, solref_steps=self.solref_steps)

    # -- state -----------------------------------------------------------------------------
    def _set_state(self, q0, qd0):
        """MuJoCo's qpos, qvel of the mechanism at motor angles q0, velocities qd0 (exact
        kinematics: every joint's coordinate from the body poses, Layout.joint_states)."""
        m, d = self.model, self.data
        bs = kinematics.body_states(np.asarray(q0, float), np.asarray(qd0, float), geometry=self.description.geometry)
        mujoco.mj_resetData(m, d)
        for js in self.layout.joint_states(bs):
            jt = self._joints[js.body]
            iq, iv = jt.qposadr[0], jt.dofadr[0]
            if js.kind == "free":  # MuJoCo's: (w, x, y, z) absolute, linear velocity in world axes
                d.qpos[iq:iq + 3], d.qpos[iq + 3:iq + 7] = js.position[0], wxyz(js.rotation[0])
                d.qvel[iv:iv + 3], d.qvel[iv + 3:iv + 6] = js.velocity[0], js.omega[0]
            elif js.kind == "ball":
                d.qpos[iq:iq + 4], d.qvel[iv:iv + 3] = wxyz(js.rotation[0]), js.omega[0]
            else:
                d.qpos[iq], d.qvel[iv] = js.angle[0], js.rate[0]
        mujoco.mj_forward(m, d)

    # -- runs ------------------------------------------------------------------------------
    def _motor_acc(self, tau, full: bool = False):
        """The motors' accelerations under actuator torques ``tau``; ``full``: after a step
        (positions and velocities new), else only the acceleration stage is redone."""
        d = self.data
        d.ctrl[:] = tau
        if full:
            mujoco.mj_forward(self.model, d)
        else:
            mujoco.mj_forwardSkip(self.model, d, mujoco.mjtStage.mjSTAGE_VEL, 1)
        return d.qacc[self._motor_v].copy()

    def _sensitivity(self, a0):
        """B = d motor qacc / d actuator torque at the current state (the map is affine)."""
        return np.column_stack([self._motor_acc(np.eye(3)[k]) - a0 for k in range(3)])

    def run(self, scenario: Scenario, progress=None) -> Trajectory:
        scenario = scenario.for_geometry(self.description.geometry, self.name)
        scenario.validate()
        wall0 = time.perf_counter()
        m, d = self.model, self.data
        t = scenario.times()
        nsub, h = scenario.substeps(self.step)
        m.opt.timestep = h  # a whole number of steps per sample (300 Hz, 1024 Hz logs); the loops'
        # time constant stays the model's, at least 2 steps while h <= 2 step
        q0, qd0 = scenario.initial_state()
        self._set_state(q0, qd0)
        if not np.any(qd0):
            self._settle(q0)
        drive = scenario.drive
        kinematic = isinstance(drive, Kinematic)
        sampler = DriveSampler(scenario) if not kinematic else None
        if sampler is not None:
            sampler.reset(self._read_q())
        ja = joint_array(self.description.effects)
        friction = has_friction(ja)
        N = len(t)
        rec = {k: np.zeros((N, 3)) for k in ("q", "qd", "tau")}
        rec.update(pos=np.zeros((N, N_BODIES, 3)), R=np.zeros((N, N_BODIES, 3, 3)), vel=np.zeros((N, N_BODIES, 3)),
                   omg=np.zeros((N, N_BODIES, 3)), F=np.zeros((N, 3, 3)), M=np.zeros((N, 3, 3)))
        wn = TRACKING_BANDWIDTH / h
        if kinematic:  # the reference at every step's start and middle, at once
            fine = t[0] + np.arange((N - 1) * nsub + 1) * h
            ref_q, ref_qd, _ = scenario.reference(fine)
            ref_qdd = scenario.reference(np.concatenate([t, fine[:-1] + 0.5 * h]))[2]
            at_sample, at_mid = ref_qdd[:N], ref_qdd[N:]
        for n in range(N):
            if kinematic:
                a0 = self._motor_acc(np.zeros(3), full=True)
                B = self._sensitivity(a0)
                # the torque of the reference's acceleration in the state reached (the
                # correction that keeps the steps on the reference is the control's)
                tau = np.linalg.solve(B, at_sample[n] - a0)
                self._motor_acc(tau)
            else:
                assert sampler is not None
                tau = sampler(n, self._read_q())
                self._motor_acc(tau, full=True)
            mujoco.mj_rnePostConstraint(m, d)
            if not np.isfinite(d.qpos).all() or np.abs(d.xpos).max() > 10:
                return self._fail(scenario, t, n, rec, wall0, h, "state diverged")
            self._record(rec, n, tau)
            if n == N - 1:
                break
            if kinematic:
                for k in range(nsub):
                    s = n * nsub + k
                    if k:
                        a0 = self._motor_acc(np.zeros(3), full=True)
                    d.ctrl[:] = np.linalg.solve(B, at_mid[s] - a0 + self._correction(ref_q[s], ref_qd[s], wn))
                    mujoco.mj_step(m, d)
            elif friction:  # explicit, at each step's velocity
                for _ in range(nsub):
                    v = d.qvel[self._motor_v]
                    d.ctrl[:] = [tau[i] - friction_at(ja, i, v[i]) for i in range(3)]
                    mujoco.mj_step(m, d)
            else:
                d.ctrl[:] = tau
                mujoco.mj_step(m, d, nsub)
            if progress is not None and n % 100 == 0:
                progress(n / N)
        traj = self._trajectory(scenario, t, rec, {"wall_time_s": time.perf_counter() - wall0, "step_s": h})
        check_drift(self.name, traj, self.description.geometry, self.DRIFT_LIMIT)
        return traj

    def _settle(self, q0):
        """Hold the start at rest for SETTLE_STEPS steps, so that the soft loops take up the
        static load before the run (from the exact pose, the regulariser leaves 3.4e-4 N m
        of the holding torque to the first samples; settled: 6.5e-10, measured)."""
        m, d = self.model, self.data
        B = self._sensitivity(self._motor_acc(np.zeros(3), full=True))
        wn = TRACKING_BANDWIDTH / self.step
        for _ in range(self.SETTLE_STEPS):
            a0 = self._motor_acc(np.zeros(3), full=True)
            d.ctrl[:] = np.linalg.solve(B, -a0 + self._correction(q0, np.zeros(3), wn))
            mujoco.mj_step(m, d)
        d.time = 0.0

    def _read_q(self):
        return self.data.qpos[self._motor_q] + self._th0

    def _correction(self, qr, qdr, wn):
        """The PD correction of the computed-torque law: what the steps left of the reference."""
        d = self.data
        e, ed = qr - self._read_q(), qdr - d.qvel[self._motor_v]
        return wn * wn * e + 2.0 * wn * ed

    def _record(self, rec, n, tau):
        d, b, slots = self.data, self._bodies, self._slots
        rec["q"][n], rec["qd"][n], rec["tau"][n] = self._read_q(), d.qvel[self._motor_v], tau
        pos = d.xpos[b]
        R = d.xmat[b].reshape(-1, 3, 3)  # the MJCF's body frames are the kernels'

        c = d.subtree_com[self._root]
        w, v = d.cvel[b, :3], d.cvel[b, 3:]
        rec["pos"][n, slots], rec["R"][n, slots], rec["omg"][n, slots] = pos, R, w
        rec["vel"][n, slots] = v + np.cross(w, pos - c)
        geo = self.description.geometry
        for i in range(3):
            a = b[i]  # the arms are the layout's first slots, present in every robot
            wr = d.cfrc_int[a]
            F = wr[3:]
            A = geo.R * geo.e[i]
            rec["F"][n, i] = F
            rec["M"][n, i] = wr[:3] + np.cross(d.subtree_com[self._root[i]] - A, F)

    def _fail(self, scenario, t, n, rec, wall0, h, what):
        traj = self._trajectory(scenario, t[:n], {k: v[:n] for k, v in rec.items()},
                                {"wall_time_s": time.perf_counter() - wall0, "step_s": h})
        raise EngineError(self.name, float(t[n]), what, partial=traj)

    def _trajectory(self, scenario, t, rec, diag):
        # the platform only translates in the exact model: its rotation here is the loops' give
        Rp = rec["R"][:, PLATFORM]
        diag["platform_rotation_max_rad"] = float(Rotation.from_matrix(Rp).magnitude().max()) if len(Rp) else 0.0
        diag.update({"integrator": f"{self.integrator} (MuJoCo {mujoco.__version__})", "tolerance": self.tolerance,
                     "solref_s": self.solref_steps * self.step, "solimp": list(SOLIMP),
                     "reactions": "cfrc_int of each arm (mj_rnePostConstraint)"})
        return mechanics.recorded_trajectory(self.name, scenario, t, rec, self.description,
                                             isinstance(scenario.drive, Kinematic), diag)
