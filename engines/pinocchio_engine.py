"""Pinocchio engine: the delta's spanning tree (model.spanning_tree) as a Pinocchio model, the
loop closures as rigid 3D point constraints solved by `constraintDynamics`, integrated here.

Model: built with Pinocchio's own API (its MJCF reader takes one root body only; the delta has
four): revolute joints (unaligned axes) for the motors and rods, spherical joints for the
forearms, a free flyer for the platform; each joint frame at its joint point with the body's
axes at home, the body's inertia moved there. Constraints: 18 `RigidConstraintModel`s of type
CONTACT_3D (the 6 lower balls; each rod's far revolute as two points on its axis), 54 rows of
rank 30 (the paper's 18 redundant equations, and one per rod of its two points: 24 redundant
rows; the engine's constraint_rows, redundant_constraints, dof count them at home);
`constraintDynamics` handles the redundancy by its proximal iterations (ProximalSettings:
accuracy PROX_ACCURACY, mu PROX_MU), and Baumgarte correction (time constant
BAUMGARTE_TIME_S) holds the drift of the integration. A robot without connecting rods has no
rod joints and only the 6 lower balls' constraints: 18 rows of full rank, 9 degrees of freedom
(the platform's translations and each forearm's spin about its axis), the settings the same.

Integration: RK4 in the tangent space of the configuration at each step's start (Runge-Kutta-
Munthe-Kaas with the exact dexp of `dIntegrate`), at ``step`` (default 1 ms). Drives: torque
drives hold each sample's torque (DriveSampler); a kinematic drive sets, at every stage, the
torque that gives the motors the reference's acceleration (the accelerations are affine in the
torques, their sensitivity computed once per sample), plus a PD correction of what the steps
left. Reactions: the motor joint's transmitted wrench from `rnea` with the constraint forces
as external forces (a check: the passive joints' torques vanish).

Inverse dynamics (engine.InverseDynamics): the torques whose constrained accelerations are the
motion's. Tree regressor: the tree's `computeJointTorqueRegressor` along the consistent
tree motion, projected onto the motors through the loop closures (G, the tree velocities per
motor velocity, from the constraint Jacobian's null space: the constraint forces do no work
along it), and mapped to the 40 standard parameters (inertias moved from the joint points to
the body origins, identical bodies summed; without rods, through regressor.parameter_map as the
fast path's): a second regressor, independent of the fast path's kernels.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from .model import kinematics, mechanics
from .model.description import RobotDescription
from .model.effects import friction, friction_at, has_friction, joint_array
from .model.engine import AccuracySweep, EngineError, check_drift, require_same_geometry
from .model.geometry import BODY_KIND, BODY_NAMES, FIRST_FOREARM, FIRST_ROD, N_BODIES
from .model.layout import PARAMS_PER_BODY
from .model.mechanics import body_inertias
from .model.regressor import parameter_map
from .model.scenario import DriveSampler, Kinematic, Scenario
from .model.spanning_tree import Layout
from .model.trajectory import Trajectory

PROX_ACCURACY = 1e-12
PROX_MU = 1e-8  # proximal regularisation (the redundant rows' gauge of the multipliers)
# The proximal iterations bring the accelerations to round-off in 2 (1: 3.8e-7; 3-50: within
# 1.7e-13 of 50); the solver's own residual stays at ~19 however many, being the redundant
# rows' multipliers, which the iterations move along their gauge (1.5e-3 N between 2 and 50
# iterations) without changing the accelerations or any determinate reaction; their cost:
# docs/engines.md.
PROX_ITERATIONS = 3
# Baumgarte drift correction's time constant, fixed in time (gains that scale with the step
# change the dynamics with it: at 10 steps the free swing converged at order 2 and 100 x less
# accurately). Without it the exciting motion's loops open by 1.4e-7 m in 3 s; at 0.1 s:
# 8.7e-10 m, and the free swing's order is RK4's (measured).
BAUMGARTE_TIME_S = 0.1
TRACKING_BANDWIDTH = 0.2  # x 1 / step, the kinematic drive's PD correction
# Pinocchio's dynamic parameters [m, mc, Ixx, Ixy, Iyy, Ixz, Iyz, Izz] -> ours [m, mc, xx, xy, xz, yy, yz, zz]
_PIN_ORDER = np.array([0, 1, 2, 3, 4, 5, 7, 6, 8, 9])


class PinocchioEngine:
    name = "pinocchio"
    driven_from_any_state = True  # a replay started mid-log: the whole one to round-off (tests/test_segments.py)
    accuracy_sweeps = {"pinocchio": AccuracySweep("step s", (1e-3, 5e-4, 2.5e-4), lambda v: {"step": v})}
    table3_runs = {"full": (("idim", 3.0),), "quick": (("idim", 0.6),)}
    DRIFT_LIMIT = 1e-4  # closure gap past which a run fails

    def __init__(self, description: RobotDescription | None = None, step: float = 1e-3):
        self.description = description or RobotDescription.default()
        self.step = float(step)
        self._build()

    # -- model -----------------------------------------------------------------------------
    def _build(self):
        desc = self.description
        lay = self.layout = Layout(desc)
        m, c, I = body_inertias(desc)
        model = pin.Model()
        model.gravity = pin.Motion(np.asarray(desc.gravity_vector(), float), np.zeros(3))
        self._joint: dict[int, int] = {}
        self._point: dict[int, np.ndarray] = {}  # each joint frame's origin at home (its axes: the body's)
        self._offsets = np.zeros((N_BODIES, 3))  # each body's origin in its joint frame
        for body, parent, kind, point, axis in lay.tree():
            R = lay.R[body]
            if kind == "free":  # its configuration is the world pose itself (the platform's home
                jm, M = pin.JointModelFreeFlyer(), pin.SE3.Identity()  # axes are the world's)
            else:
                oMp = pin.SE3.Identity() if parent is None else pin.SE3(lay.R[parent], self._point[parent])
                M = oMp.inverse() * pin.SE3(R, point)
                jm = pin.JointModelSpherical() if kind == "ball" else pin.JointModelRevoluteUnaligned(R.T @ axis)
            jid = model.addJoint(0 if parent is None else self._joint[parent], jm, M, f"{BODY_NAMES[body]}_joint")
            d = self._offsets[body] = R.T @ (lay.pos[body] - point)
            model.appendBodyToJoint(jid, pin.Inertia(float(m[body]), c[body] + d, I[body]), pin.SE3.Identity())
            self._joint[body], self._point[body] = jid, point
        self.model, self.data = model, model.createData()
        # the layout's slots of the bodies this robot has (no rods: their slots are absent)
        self._slots = np.flatnonzero(desc.geometry.present)
        self._jids = [self._joint[int(b)] for b in self._slots]
        self.constraints = pin.StdVec_RigidConstraintModel()
        for b1, b2, x in lay.closures():
            p1 = pin.SE3(lay.R[b1].T, lay.R[b1].T @ (x - self._point[b1]))
            p2 = pin.SE3(lay.R[b2].T, lay.R[b2].T @ (x - self._point[b2]))
            cm = pin.RigidConstraintModel(pin.ContactType.CONTACT_3D, model, self._joint[b1], p1, self._joint[b2], p2,
                                          pin.ReferenceFrame.LOCAL)
            bp = cm.m_baumgarte_parameters
            w = 1.0 / BAUMGARTE_TIME_S
            bp.Kp, bp.Kd = w * w, 2.0 * w
            cm.setBaumgarteCorrectorParameters(bp)
            self.constraints.append(cm)
        self.cdatas = pin.StdVec_RigidConstraintData()
        for cm in self.constraints:
            self.cdatas.append(cm.createData())
        pin.initConstraintDynamics(model, self.data, self.constraints, self.cdatas)
        self.prox = pin.ProximalSettings(PROX_ACCURACY, PROX_MU, PROX_ITERATIONS)
        self._motor_v = np.array([model.joints[self._joint[i]].idx_v for i in range(3)])
        self._motor_q = np.array([model.joints[self._joint[i]].idx_q for i in range(3)])
        self._th0 = lay.home
        self._count_constraints()

    def _count_constraints(self):
        """The loop closures' rows, their rank at home and the mobility they leave (the counts a
        robot without rods changes): constraint_rows, redundant_constraints, dof."""
        model = self.model
        # data of their own, so that the runs' solver state is the same as without this count
        data, cdatas = model.createData(), pin.StdVec_RigidConstraintData()
        for cm in self.constraints:
            cdatas.append(cm.createData())
        pin.initConstraintDynamics(model, data, self.constraints, cdatas)
        q, _ = self.state_of(self._th0, np.zeros(3))
        # constraintDynamics places the constraint frames that the Jacobian reads
        pin.constraintDynamics(model, data, q, np.zeros(model.nv), np.zeros(model.nv), self.constraints, cdatas,
                               self.prox)
        pin.computeJointJacobians(model, data, q)
        J = pin.getConstraintsJacobian(model, data, self.constraints, cdatas)
        sv = np.linalg.svd(J, compute_uv=False)
        rank = int(np.sum(sv > 1e-9 * sv.max())) if len(sv) else 0
        self.constraint_rows, self.redundant_constraints, self.dof = J.shape[0], J.shape[0] - rank, model.nv - rank

    def set_description(self, description: RobotDescription) -> None:
        require_same_geometry(self.name, self.description, description)
        self.description = description
        self._build()

    # -- state -----------------------------------------------------------------------------
    def state_of(self, q_motor, qd_motor) -> tuple[np.ndarray, np.ndarray]:
        """Tree configuration and velocity at motor angles and velocities (exact kinematics)."""
        q, v = self.states_of(np.atleast_2d(q_motor), np.atleast_2d(qd_motor))
        return q[0], v[0]

    def states_of(self, q_motor, qd_motor) -> tuple[np.ndarray, np.ndarray]:
        """(T, nq), (T, nv): tree configurations and velocities along motor samples."""
        model = self.model
        bs = kinematics.body_states(np.asarray(q_motor, float), np.asarray(qd_motor, float),
                                    geometry=self.description.geometry)
        T = len(bs.position)
        q, v = np.tile(pin.neutral(model), (T, 1)), np.zeros((T, model.nv))
        for js in self.layout.joint_states(bs):
            jt = model.joints[self._joint[js.body]]
            iq, iv = jt.idx_q, jt.idx_v
            if js.kind == "free":  # Pinocchio's: (x, y, z, w); velocities in the local frame
                q[:, iq:iq + 3] = js.position
                q[:, iq + 3:iq + 7] = Rotation.from_matrix(js.rotation).as_quat()
                v[:, iv:iv + 3] = np.einsum("tji,tj->ti", js.rotation, js.velocity)
                v[:, iv + 3:iv + 6] = js.omega
            elif js.kind == "ball":
                q[:, iq:iq + 4] = Rotation.from_matrix(js.rotation).as_quat()
                v[:, iv:iv + 3] = js.omega
            else:
                q[:, iq], v[:, iv] = js.angle, js.rate
        return q, v

    def _acc(self, q, v, tau_motor):
        tau = np.zeros(self.model.nv)
        tau[self._motor_v] = tau_motor
        return pin.constraintDynamics(self.model, self.data, q, v, tau, self.constraints, self.cdatas, self.prox)

    def _affine(self, q, v):
        """(ddq at zero torque, d ddq / d motor torque (nv, 3)): exact, the constraints rigid."""
        a0 = self._acc(q, v, np.zeros(3))
        return a0, np.column_stack([self._acc(q, v, np.eye(3)[k]) - a0 for k in range(3)])

    # -- runs ------------------------------------------------------------------------------
    def run(self, scenario: Scenario, progress=None) -> Trajectory:
        scenario = scenario.for_geometry(self.description.geometry, self.name)
        scenario.validate()
        wall0 = time.perf_counter()
        t = scenario.times()
        nsub, h = scenario.substeps(self.step)
        q0, qd0 = scenario.initial_state()
        q, v = self.state_of(q0, qd0)
        kinematic = isinstance(scenario.drive, Kinematic)
        sampler = DriveSampler(scenario) if not kinematic else None
        if sampler is not None:
            sampler.reset(q[self._motor_q] + self._th0)
        ja = joint_array(self.description.effects)
        friction = has_friction(ja)
        N = len(t)
        rec: dict[str, np.ndarray] = {k: np.zeros((N, 3)) for k in ("q", "qd", "tau")}
        rec.update(pos=np.zeros((N, N_BODIES, 3)), R=np.zeros((N, N_BODIES, 3, 3)), vel=np.zeros((N, N_BODIES, 3)),
                   omg=np.zeros((N, N_BODIES, 3)), F=np.zeros((N, 3, 3)), M=np.zeros((N, 3, 3)),
                   passive=np.zeros(N))
        wn = TRACKING_BANDWIDTH / h
        if kinematic:  # the reference at every RK4 stage time (step starts, middles), at once
            stages = t[0] + 0.5 * h * np.arange(2 * (N - 1) * nsub + 1)
            ref_q, ref_qd, ref_qdd = scenario.reference(stages)

            def ref_at(tt):
                k = int(round((tt - t[0]) / (0.5 * h)))
                return ref_q[k], ref_qd[k], ref_qdd[k]
        for n in range(N):
            if kinematic:
                a0, D = self._affine(q, v)
                Dm = D[self._motor_v]
                tau = np.linalg.solve(Dm, ref_at(t[n])[2] - a0[self._motor_v])
            else:
                assert sampler is not None
                tau = sampler(n, q[self._motor_q] + self._th0)
            a = self._acc(q, v, tau)
            if not (np.isfinite(q).all() and np.isfinite(a).all()):
                return self._fail(scenario, t, n, rec, wall0, h, "state diverged")
            self._record(rec, n, q, v, a, tau)
            if n == N - 1:
                break
            for k in range(nsub):
                tk = t[n] + k * h
                if kinematic:
                    def law(tt, qq, vv, Dm=Dm):
                        a_0 = self._acc(qq, vv, np.zeros(3))
                        qr_, qdr_, qddr_ = ref_at(tt)
                        e = qr_ - (qq[self._motor_q] + self._th0)
                        ed = qdr_ - vv[self._motor_v]
                        target = qddr_ + wn * wn * e + 2 * wn * ed
                        u = np.linalg.solve(Dm, target - a_0[self._motor_v])
                        # D is the sample's: one more Newton step on the torque with it (a_0 + D u
                        # would leave the constraint manifold by D's change over the step, and
                        # the motors missed their target by it: 2.8e-8 rad on the paper path)
                        a = self._acc(qq, vv, u)
                        return self._acc(qq, vv, u + np.linalg.solve(Dm, target - a[self._motor_v]))
                else:
                    def law(tt, qq, vv, tau=tau):
                        u = tau if not friction else np.array(
                            [tau[i] - friction_at(ja, i, vv[self._motor_v[i]]) for i in range(3)])
                        return self._acc(qq, vv, u)
                q, v = self._rk4(q, v, tk, h, law)
            if progress is not None and n % 100 == 0:
                progress(n / N)
        traj = self._trajectory(scenario, t, rec, {"wall_time_s": time.perf_counter() - wall0, "step_s": h})
        check_drift(self.name, traj, self.description.geometry, self.DRIFT_LIMIT)
        return traj

    def _rk4(self, q, v, t, h, law):
        """One Runge-Kutta-Munthe-Kaas step: RK4 on (delta, v), q = integrate(q_n, delta), with
        delta' = dexp(delta)^-1 v (dIntegrate's Jacobian in v)."""
        model = self.model

        def f(tt, dl, vv):
            qq = pin.integrate(model, q, dl)
            J = pin.dIntegrate(model, q, dl, pin.ArgumentPosition.ARG1)
            return np.linalg.solve(J, vv), law(tt, qq, vv)

        z = np.zeros(model.nv)
        k1 = f(t, z, v)
        k2 = f(t + 0.5 * h, 0.5 * h * k1[0], v + 0.5 * h * k1[1])
        k3 = f(t + 0.5 * h, 0.5 * h * k2[0], v + 0.5 * h * k2[1])
        k4 = f(t + h, h * k3[0], v + h * k3[1])
        dl = h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        v = v + h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        return pin.integrate(model, q, dl), v

    def _record(self, rec, n, q, v, a, tau):
        model, data = self.model, self.data
        rec["q"][n], rec["qd"][n], rec["tau"][n] = q[self._motor_q] + self._th0, v[self._motor_v], tau
        pin.forwardKinematics(model, data, q, v)
        R = np.array([data.oMi[j].rotation for j in self._jids])
        p = np.array([data.oMi[j].translation for j in self._jids])
        w = np.array([data.v[j].angular for j in self._jids])  # in each joint's frame
        lin = np.array([data.v[j].linear for j in self._jids])
        slots = self._slots
        off = self._offsets[slots]
        rec["R"][n, slots] = R
        rec["pos"][n, slots] = p + np.einsum("bij,bj->bi", R, off)
        rec["omg"][n, slots] = np.einsum("bij,bj->bi", R, w)
        rec["vel"][n, slots] = np.einsum("bij,bj->bi", R, lin + np.cross(w, off))
        F, M, passive = self._reactions(q, v, a, tau)
        rec["F"][n], rec["M"][n], rec["passive"][n] = F, M, passive

    def _reactions(self, q, v, a, tau):
        """Motor joints' transmitted wrenches (world force, moment about the joint) from rnea
        with the constraint forces (data.lambda_c of the last constraintDynamics, at this state:
        on body 1 in its contact frame, the opposite on body 2) as external forces; and the
        largest passive-joint torque that rnea then leaves (zero when forces and signs are
        right: 9e-15 N m, measured)."""
        model, data = self.model, self.data
        lam = np.asarray(data.lambda_c, float).reshape(-1, 3)
        fext = pin.StdVec_Force()
        for _ in range(model.njoints):
            fext.append(pin.Force.Zero())
        pin.forwardKinematics(model, data, q)
        for cm, f in zip(self.constraints, lam):
            # +f on body 1 in its contact frame, -f on body 2, turned into body 2's contact frame
            turn = (data.oMi[cm.joint2_id] * cm.joint2_placement).rotation.T @ (
                data.oMi[cm.joint1_id] * cm.joint1_placement).rotation
            fext[cm.joint1_id] = fext[cm.joint1_id] + cm.joint1_placement.act(pin.Force(f, np.zeros(3)))
            fext[cm.joint2_id] = fext[cm.joint2_id] + cm.joint2_placement.act(pin.Force(-turn @ f, np.zeros(3)))
        tau_full = pin.rnea(model, data, q, v, a, fext)
        expected = np.zeros(model.nv)
        expected[self._motor_v] = tau
        passive = float(np.max(np.abs(tau_full - expected)))
        F, M = np.zeros((3, 3)), np.zeros((3, 3))
        for i in range(3):
            jid = self._joint[i]
            R = data.oMi[jid].rotation
            F[i], M[i] = R @ data.f[jid].linear, R @ data.f[jid].angular
        return F, M, passive

    def _fail(self, scenario, t, n, rec, wall0, h, what):
        traj = self._trajectory(scenario, t[:n], {k: v[:n] for k, v in rec.items()},
                                {"wall_time_s": time.perf_counter() - wall0, "step_s": h})
        raise EngineError(self.name, float(t[n]), what, partial=traj)

    def _trajectory(self, scenario, t, rec, diag):
        diag.update({"integrator": f"RKMK4 on constraintDynamics (Pinocchio {pin.__version__})",
                     "passive_torque_max_Nm": float(rec["passive"].max()) if len(rec["passive"]) else 0.0,
                     "reactions": "rnea with the constraint forces as external forces"})
        return mechanics.recorded_trajectory(self.name, scenario, t, rec, self.description,
                                             isinstance(scenario.drive, Kinematic), diag)

    # -- regressor -------------------------------------------------------------------------
    def _tree_motion(self, q, qd, qdd):
        """Per sample: the tree's (q, v, a) on the constraint manifold with the motors' motion,
        and the rigid-body drive torque."""
        Q, V = self.states_of(q, qd)
        for s in range(len(Q)):
            a0, D = self._affine(Q[s], V[s])
            u = np.linalg.solve(D[self._motor_v], qdd[s] - a0[self._motor_v])
            yield Q[s], V[s], a0 + D @ u, u

    def inverse_dynamics(self, q, qd, qdd, t=None) -> np.ndarray:
        """Drive torques (T, 3) along a motion, joint effects included: the torques whose
        constrained accelerations (constraintDynamics, affine in them) are the motion's."""
        q, qd, qdd = (np.atleast_2d(np.asarray(x, float)) for x in (q, qd, qdd))
        tau = np.array([u for *_, u in self._tree_motion(q, qd, qdd)])
        # the rotor is part of the arm body (mechanics.body_inertias): friction only here
        return tau + friction(joint_array(self.description.effects), qd)

    def tree_regressor(self, q, qd, qdd) -> np.ndarray:
        """Y (T, 3, 40): rigid-body motor torques = Y @ standard parameters, from the tree's
        computeJointTorqueRegressor along the consistent tree motion projected through the loop
        closures (not engine.Regressor: the estimators would then take the fast path's kernels
        for it; this one is for confirming them)."""
        q, qd, qdd = (np.atleast_2d(np.asarray(x, float)) for x in (q, qd, qdd))
        T = self._standard_map()
        S = parameter_map(self.description.geometry)
        if S is not None:  # no rods: the fast path's map of the standard parameters (its docstring)
            T = T @ S
        out = np.zeros((len(q), 3, T.shape[1]))
        for s, (qq, vv, aa, _) in enumerate(self._tree_motion(q, qd, qdd)):
            if S is not None:
                aa = self._without_spin(qq, vv, aa)
            Y = pin.computeJointTorqueRegressor(self.model, self.data, qq, vv, aa)
            out[s] = self._projection(qq).T @ Y @ T
        return out

    def _without_spin(self, q, v, a) -> np.ndarray:
        """The tree accelerations a with no forearm's spin accelerating about its own axis (y),
        for a robot without rods. The regressor is the symmetrised forearm's (parameter_map),
        which turns without spin; the tree motion takes its spin accelerations from
        constraintDynamics, where any asymmetry left in a forearm spins it (a CAD tube's
        round-off, before descriptions were symmetrised, gave 1.5e-8 rad/s^2 and an Io_forearm_yy
        column of 1.4e-8 where the fast path's is zero). The spin moves no other body (the lower
        ball is on the axis), so the motion stays on the constraint manifold."""
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q, v, a)
        a = a.copy()
        for b in range(FIRST_FOREARM, FIRST_ROD):
            jid = self._joint[b]
            # a spherical joint's accelerations are the child's angular ones in its own frame,
            # which keeps the body's axes: index 1 moves the spin alone
            a[model.joints[jid].idx_v + 1] -= data.a[jid].angular[1]
        return a

    def _projection(self, q) -> np.ndarray:
        """G (nv, 3): tree velocities per motor velocity on the constraint manifold."""
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        J = pin.getConstraintsJacobian(model, data, self.constraints, self.cdatas)
        m = self._motor_v
        p = np.setdiff1d(np.arange(model.nv), m)
        G = np.zeros((model.nv, 3))
        G[m] = np.eye(3)
        G[p] = -np.linalg.lstsq(J[:, p], J[:, m], rcond=None)[0]
        return G

    def _standard_map(self) -> np.ndarray:
        """(10 njoints, 40): Pinocchio's dynamic parameters of every joint's body (about its
        joint point, in its joint frame) as a linear function of the 40 standard parameters
        (about each body's origin, per body kind)."""
        n_std = 4 * PARAMS_PER_BODY
        T = np.zeros((10 * (self.model.njoints - 1), n_std))
        for b in map(int, self._slots):
            col = PARAMS_PER_BODY * int(BODY_KIND[b])
            row = 10 * (self._joint[b] - 1)
            T[row:row + 10, col:col + PARAMS_PER_BODY] = _moved(self._offsets[b])[_PIN_ORDER]
        return T


def _moved(d) -> np.ndarray:
    """(10, 10): [m, m c, I_xx, xy, xz, yy, yz, zz] about a body origin -> the same about the
    point J with origin - J = d (body axes): m c_J = m c + m d; I_J = I_O + 2 (h . d) E... (the
    parallel-axis terms, linear in m and h)."""
    d = np.asarray(d, float)
    E = np.eye(3)
    ent = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
    T = np.zeros((10, 10))
    T[0, 0] = 1.0
    T[1:4, 0] = d
    T[1:4, 1:4] = E
    for r, (i, j) in enumerate(ent):
        row = 4 + r
        T[row, 4 + r] = 1.0
        # m (|d|^2 E - d d^T) + (2 (h . d) E - h d^T - d h^T), with h the first moment about O
        # (moving the reference from O to J = O - d: c_J = c + d)
        T[row, 0] = (d @ d) * E[i, j] - d[i] * d[j]
        for k in range(3):
            T[row, 1 + k] = 2.0 * d[k] * E[i, j] - (E[i, k] * d[j] + d[i] * E[j, k])
    return T
