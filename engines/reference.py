"""Reference engine: the paper's Lagrange multibody DAE in redundant body coordinates.

Each of the 16 moving bodies has 7 coordinates, its centre of mass r and the Euler
parameters p of its frame (the paper's ZZZ Euler angles are singular at the home
orientation). The joints of the paper's Table 1 (3 motor revolutes, 12 spherical joints,
12 rod revolutes; the base is ground) and the 16 Euler-parameter normalisations form
Phi(q) = 0; the augmented system (paper Eq. 4)

    [ M(q)   Phi_q^T ] [ qdd    ]   [ Q(q, qd) + Q_v(q, qd) ]
    [ Phi_q  0       ] [ lambda ] = [ gamma(q, qd, t)      ]

with the quadratic-velocity vector Q_v = [0, 8 G(pd)^T J' G(pd) p] (Eq. 5) gives the
accelerations and multipliers; reactions follow from the multipliers (Eq. 6).

Redundancy. Table 1 holds 18 redundant constraint equations (111 joint equations remove
only 93 freedoms). Their multipliers are not unique: we keep a maximal independent subset
of rows, chosen once at assembly by a greedy rank test in a fixed priority order
(normalisation, motor revolutes, spherical joints, then rod revolutes), and give the 18
dropped rows zero multipliers: one of the equally valid multiplier sets. Accelerations,
and every determinate reaction (motor torques, motor-revolute forces, total base wrench),
do not depend on that choice; the motor-revolute moments about axes normal to the motor
axis do (spec/d3s800.md). ``multipliers="minimum_norm"`` solves the full system by least
squares instead, the other natural choice; tests compare the two.

Integration: the index-3 DAE is integrated as an ODE in (q, qd) with an error-controlled
Runge-Kutta method (DOP853 by default; ``method`` accepts any scipy solve_ivp method,
LSODA gives an Adams method like the paper's ode113) between output/drive samples; at
each sample the state is projected onto the position and velocity constraint manifolds
(post-stabilisation), so the residual the run reports is that after projection.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg as sla
from scipy.integrate import solve_ivp
from threadpoolctl import threadpool_limits

from . import dae_kernels, dae_step
from .model import kernels, kinematics, mechanics
from .model.description import RobotDescription
from .model.effects import friction, joint_array
from .model.engine import AccuracySweep, EngineError, require_same_geometry
from .model.geometry import N_BODIES, PLATFORM, arm_index, forearm_index, rod_index
from .model.mechanics import body_inertias
from .model.scenario import PD, DriveSampler, Kinematic, Motion, Scenario
from .model.trajectory import Trajectory

NQ = dae_kernels.NQ
GROUND = -1
ZHAT = np.array([0.0, 0.0, 1.0])


def _augmented(M, J, F, gam):
    """The DAE's augmented system [[M, J^T], [J, 0]] [qdd; lambda] = [F; gamma]."""
    m = J.shape[0]
    K = np.zeros((NQ + m, NQ + m))
    K[:NQ, :NQ] = M
    K[:NQ, NQ:] = J.T
    K[NQ:, :NQ] = J
    return K, np.concatenate([F, gam])


class _Stalled(Exception):
    def __init__(self, t):
        self.t = t


# --- Euler parameters (compiled in dae_kernels; batch wrappers for post-processing) ---
def rot(p):
    """A(p) for Euler parameters of any leading shape (..., 4) -> (..., 3, 3)."""
    p = np.asarray(p, float)
    return dae_kernels.rot_many(np.ascontiguousarray(p.reshape(-1, 4))).reshape(p.shape[:-1] + (3, 3))


def gmat(p):
    """G(p) (..., 3, 4): body angular velocity omega' = 2 G(p) pd."""
    p = np.asarray(p, float)
    return dae_kernels.gmat_many(np.ascontiguousarray(p.reshape(-1, 4))).reshape(p.shape[:-1] + (3, 4))


rot_jac = dae_kernels.rot_jac


def quat_from_matrix(R):
    from scipy.spatial.transform import Rotation

    x = Rotation.from_matrix(R).as_quat()  # scalar last
    p = np.concatenate([x[..., 3:], x[..., :3]], axis=-1)
    return p * np.sign(p[..., :1] + (p[..., :1] == 0))


# --- joints ------------------------------------------------------------------------------
class JointSet:
    """Table 1 of the paper as arrays of point (3-row) and perpendicularity (1-row)
    constraints, each tagged with the joint it belongs to, in the priority order used to
    pick independent rows."""

    def __init__(self, geometry):
        th0 = kinematics.home_angles(geometry)
        bs = kinematics.body_states(th0, geometry=geometry)
        pos, R = bs.position[0], bs.rotation[0]
        g = geometry
        E, U = g.e, g.u

        def local(b, x):
            return R[b].T @ (x - pos[b])

        def ldir(b, d):
            return R[b].T @ d

        self.points = []  # (joint, bi, s_i (origin frame), bj, s_j or world point)
        self.dots = []  # (joint, bi, h_i local, bj, f_j local or world vector)
        self.joints = []  # (name, kind)
        b_ = kernels.elbows(th0, g.kernel_array(), E)
        P = pos[PLATFORM]
        for i in range(3):
            a = g.R * E[i]
            j = self._joint(f"motor{i + 1}", "revolute")
            self.points.append((j, arm_index(i), local(arm_index(i), a), GROUND, a))
            h = ldir(arm_index(i), U[i])
            self.dots.append((j, arm_index(i), h, GROUND, E[i].copy()))
            self.dots.append((j, arm_index(i), h, GROUND, ZHAT.copy()))
        self.n_motor_joints = 3
        for i in range(3):
            for side, sg in enumerate((-0.5, 0.5)):
                f = forearm_index(i, side)
                up = b_[i] + sg * g.w * U[i]
                lo = P + g.r * E[i] + sg * g.w * U[i]
                j = self._joint(f"ball_upper{i + 1}{'ab'[side]}", "spherical")
                self.points.append((j, arm_index(i), local(arm_index(i), up), f, local(f, up)))
                j = self._joint(f"ball_lower{i + 1}{'ab'[side]}", "spherical")
                self.points.append((j, f, local(f, lo), PLATFORM, local(PLATFORM, lo)))
        for i in range(3):
            v = (P + g.r * E[i] - b_[i]) / g.L_forearm
            n = np.cross(v, U[i])
            n /= np.linalg.norm(n)
            perp1 = U[i] - (U[i] @ n) * n
            perp1 /= np.linalg.norm(perp1)
            perp2 = np.cross(n, perp1)
            for lower in (0, 1):
                rod = rod_index(i, lower)
                for side, sg in enumerate((-0.5, 0.5)):
                    f = forearm_index(i, side)
                    ball = b_[i] + sg * g.w * U[i]
                    x = ball + (g.L_forearm - g.s if lower else g.s) * v
                    j = self._joint(f"rod{i + 1}{'ul'[lower]}{'ab'[side]}", "revolute")
                    self.points.append((j, rod, local(rod, x), f, local(f, x)))
                    hr = ldir(rod, n)
                    self.dots.append((j, rod, hr, f, ldir(f, perp1)))
                    self.dots.append((j, rod, hr, f, ldir(f, perp2)))
        self.home_pos, self.home_R, self.home_angles = pos, R, th0

    def _joint(self, name, kind):
        self.joints.append((name, kind))
        return len(self.joints) - 1


class ReferenceDAE:
    name = "reference"
    # the paper's formulation, independent of the fast path's, integrated to 1e-10: the
    # virtual robot whose data the estimators have not been written against
    virtual_data_rank = 2
    s_per_simulated_s_budget = 3.0
    # its segments are the 1 ms samples, where DOP853 stays at round-off whatever the
    # tolerance: only the free swing's long segments show it
    accuracy_sweeps = {"reference": AccuracySweep("rtol", (1e-4, 1e-6, 1e-8, 1e-10),
                                                  lambda v: {"rtol": v, "atol": v * 1e-2}, ("free_swing",))}

    def __init__(self, description: RobotDescription | None = None, method: str = "DOP853",
                 rtol: float = 1e-10, atol: float = 1e-12, projection_tol: float = 1e-13,
                 multipliers: str = "independent_rows", max_step: float = np.inf,
                 residual_limit: float = 1e-6, max_nfev_per_segment: int = 3000, compiled: bool = True):
        """``compiled``: the step loop in numba (engines/dae_step.py: the same equations,
        scipy's DOP853 step for step); False runs scipy's solve_ivp with a Python right-hand
        side (any ``method``), the implementation the compiled one is tested against."""
        if multipliers not in ("independent_rows", "minimum_norm"):
            raise ValueError("reference: multipliers must be 'independent_rows' or 'minimum_norm'")
        self.method, self.rtol, self.atol = method, rtol, atol
        self.compiled = (bool(compiled) and method == "DOP853" and np.isinf(max_step)
                         and multipliers == "independent_rows")
        self.projection_tol, self.multipliers, self.max_step = projection_tol, multipliers, max_step
        self.residual_limit = residual_limit
        # Near the stretched-chain boundary the integrator's steps collapse; a bounded
        # number of evaluations per output/drive segment turns that into an EngineError.
        self.max_nfev_per_segment = int(max_nfev_per_segment)
        self.description = description or RobotDescription.default()
        self.joints = JointSet(self.description.geometry)
        self._setup_tables()
        self.set_description(self.description)
        self._select_rows()

    # -- assembly ---------------------------------------------------------------------------
    def _setup_tables(self):
        J = self.joints
        pts, dts = J.points, J.dots
        self._pj = np.array([p[0] for p in pts])
        self._pi_ = np.array([p[1] for p in pts])
        self._pbj = np.array([p[3] for p in pts])
        self._ps_i0 = np.array([p[2] for p in pts])  # body-origin frame
        self._ps_j0 = np.array([p[4] for p in pts])  # body-origin frame, or world if ground
        self._dj = np.array([d[0] for d in dts])
        self._di = np.array([d[1] for d in dts])
        self._dbj = np.array([d[3] for d in dts])
        self._dh = np.array([d[2] for d in dts])
        self._df = np.array([d[4] for d in dts])
        self.n_point, self.n_dot = len(pts), len(dts)
        for name in ("_pj", "_pi_", "_pbj", "_dj", "_di", "_dbj"):
            setattr(self, name, getattr(self, name).astype(np.int64))
        self._dh = np.ascontiguousarray(self._dh, dtype=float)
        self._df = np.ascontiguousarray(self._df, dtype=float)
        self._E = np.ascontiguousarray(self.description.geometry.e)
        self._U = np.ascontiguousarray(self.description.geometry.u)
        # row layout: normalisation (16), then per joint in order its point rows and dot rows
        order = []
        for jid in range(len(J.joints)):
            for k in np.flatnonzero(self._pj == jid):
                order += [("p", k, c) for c in range(3)]
            for k in np.flatnonzero(self._dj == jid):
                order.append(("d", k, 0))
        self._row_order = order
        self.n_rows_full = N_BODIES + len(order)

    def _full_rows_index(self):
        """Map from (point rows 3k+c | dot rows) stacked as in _assemble to the row order."""
        idx = []
        for kind, k, c in self._row_order:
            idx.append(N_BODIES + (3 * k + c if kind == "p" else 3 * self.n_point + k))
        return np.array(idx)

    def _select_rows(self):
        q0, _ = self._home_state(self.description)
        _, Jfull, _ = self._assemble(q0, np.zeros(NQ), None, full=True)
        order = np.concatenate([np.arange(N_BODIES), self._full_rows_index()])
        basis = np.zeros((0, NQ))
        keep = []
        for r in order:
            row = Jfull[r]
            res = row - basis.T @ (basis @ row)
            res = res - basis.T @ (basis @ res)
            nr = np.linalg.norm(res)
            if nr > 1e-9 * max(float(np.linalg.norm(row)), 1.0):
                basis = np.vstack([basis, res / nr])
                keep.append(r)
        self._keep = np.array(sorted(keep))
        self._keep_drive = np.concatenate([self._keep, self.n_rows_full + np.arange(3)])
        self.n_redundant = len(order) - len(keep)
        self.dof = NQ - len(keep)
        dropped = sorted(set(order) - set(keep))
        self.dropped_rows = [self._describe_row(r) for r in dropped]

    def _describe_row(self, r):
        if r < N_BODIES:
            return f"normalisation of body {r}"
        r -= N_BODIES
        if r < 3 * self.n_point:
            k, c = divmod(r, 3)
            return f"{self.joints.joints[self._pj[k]][0]} point {'xyz'[c]}"
        k = r - 3 * self.n_point
        return f"{self.joints.joints[self._dj[k]][0]} axis"

    def set_description(self, description: RobotDescription) -> None:
        require_same_geometry(self.name, self.description, description)
        self.description = description
        m, c, I = body_inertias(description)
        self._m, self._c, self._J = m, c, I
        self._g = description.gravity_vector()
        self._joint_fx = joint_array(description.effects)
        # joint vectors from the centre of mass, body axes
        self._ps_i = np.ascontiguousarray(self._ps_i0 - c[self._pi_])
        sj = self._ps_j0.copy()
        mask = self._pbj != GROUND
        sj[mask] -= c[self._pbj[mask]]
        self._ps_j = np.ascontiguousarray(sj)
        self._J = np.ascontiguousarray(I)

    def _home_state(self, desc, theta=None, thd=None):
        m, c, _ = body_inertias(desc)
        geo = desc.geometry
        th = kinematics.home_angles(geo) if theta is None else np.asarray(theta, float)
        thd = np.zeros(3) if thd is None else np.asarray(thd, float)
        bs = kinematics.body_states(th, thd, geometry=geo)
        R, pos, vel, w = bs.rotation[0], bs.position[0], bs.velocity[0], bs.angular_velocity[0]
        p = quat_from_matrix(R)
        rc = np.einsum("bij,bj->bi", R, c)
        r = pos + rc
        rd = vel + np.cross(w, rc)
        wb = np.einsum("bji,bj->bi", R, w)  # body frame
        pd = 0.5 * np.einsum("bji,bj->bi", gmat(p), wb)  # pd = 1/2 G^T omega'
        q = np.concatenate([r, p], axis=1).ravel()
        qd = np.concatenate([rd, pd], axis=1).ravel()
        return q, qd

    def constraint_jacobian(self, angles) -> np.ndarray:
        """Phi_q of every joint row and normalisation (redundant rows kept) at the configuration
        of motor ``angles``: what the rank analysis of the joint set reads."""
        q, qd = self._home_state(self.description, angles)
        return self._assemble(q, qd, None, full=True)[1]

    def _assemble(self, q, qd, drive, full=False):
        """Phi, Phi_q, gamma (and Phi_t) for the kept rows (or all rows with full=True),
        followed by the three driving rows when ``drive`` = (theta_r, thd_r, thdd_r)."""
        ref = np.zeros((3, 3)) if drive is None else np.array(drive, dtype=float)
        phi, J, gam, phit = dae_kernels.assemble(
            q, qd, self._pi_, self._ps_i, self._pbj, self._ps_j, self._di, self._dh, self._dbj,
            self._df, drive is not None, ref, self._E)
        if not full:
            rows = self._keep if drive is None else self._keep_drive
            phi, J, gam, phit = phi[rows], J[rows], gam[rows], phit[rows]
        return phi, J, gam if drive is None else (gam, phit)

    def _mass_and_forces(self, q, qd, tau_motor):
        tau = np.zeros(3) if tau_motor is None else np.asarray(tau_motor, float)
        return dae_kernels.mass_forces(q, qd, self._m, self._J, self._g, tau, self._U)

    def _arm_rates(self, q, qd):
        """Motor angles and velocities read from the arms' coordinates."""
        Q = q.reshape(N_BODIES, 7)
        QD = qd.reshape(N_BODIES, 7)
        E, U = self.description.geometry.e, self.description.geometry.u
        A = rot(Q[:3, 3:])
        xa = A[:, :, 0]
        th = np.arctan2(-xa[:, 2], np.sum(xa * E, axis=1))
        wb = 2 * np.einsum("bij,bj->bi", gmat(Q[:3, 3:]), QD[:3, 3:])
        w = np.einsum("bij,bj->bi", A, wb)
        return th, np.sum(w * U, axis=1)

    def _friction(self, thd):
        return friction(self._joint_fx, thd)

    def _solve(self, q, qd, t, mode, tau):
        """Accelerations and multipliers. mode 'kinematic' uses the driving rows with the
        reference at t; otherwise tau (3,) is the drive torque (friction taken off here)."""
        if mode == "kinematic":
            phi, Jm, (gam, _) = self._assemble(q, qd, self._ref(t))
            M, F = self._mass_and_forces(q, qd, None)
        else:
            phi, Jm, gam = self._assemble(q, qd, None)
            _, thd = self._arm_rates(q, qd)
            M, F = self._mass_and_forces(q, qd, tau - self._friction(thd))
        K, rhs = _augmented(M, Jm, F, gam)
        if self.multipliers == "independent_rows":
            # LU of the whole augmented matrix. A Schur complement on J M^-1 J^T was tried:
            # 15 % faster, but it squares the conditioning (rod inertias 1e-5 beside 3 kg
            # masses) and cost two digits of torque agreement with the fast path.
            x = sla.lu_solve(sla.lu_factor(K, check_finite=False), rhs, check_finite=False)
        else:
            x = self._min_norm(q, qd, t, mode, tau, M, F)
        return x[:NQ], x[NQ:], Jm

    def _min_norm(self, q, qd, t, mode, tau, M, F):
        """Least-squares multipliers over the full, rank-deficient row set."""
        if mode == "kinematic":
            phi, Jm, (gam, _) = self._assemble(q, qd, self._ref(t), full=True)
        else:
            phi, Jm, gam = self._assemble(q, qd, None, full=True)
        K, rhs = _augmented(M, Jm, F, gam)
        x = sla.lstsq(K, rhs, cond=1e-12)[0]
        self._last_full_J = Jm
        return x

    # -- post-stabilisation ---------------------------------------------------------------
    def _project(self, q, qd, t, mode):
        drive = self._ref(t) if mode == "kinematic" else None
        for _ in range(20):
            phi, Jm, _ = self._assemble(q, qd, drive)
            res = np.abs(phi).max()
            if res < self.projection_tol:
                break
            q = q - Jm.T @ sla.cho_solve(sla.cho_factor(Jm @ Jm.T), phi)
        phi, Jm, g = self._assemble(q, qd, drive)
        phit = g[1] if drive is not None else np.zeros(len(phi))
        qd = qd - Jm.T @ sla.cho_solve(sla.cho_factor(Jm @ Jm.T), Jm @ qd + phit)
        phi_full, Jfull, _ = self._assemble(q, qd, drive, full=True)
        vres = Jfull @ qd + (np.concatenate([np.zeros(len(phi_full) - 3), phit[-3:]]) if drive is not None else 0.0)
        return q, qd, float(np.abs(phi_full).max()), float(np.abs(vres).max())

    # -- runs -------------------------------------------------------------------------------
    @property
    def _prescribed(self) -> Motion:
        if self._motion is None:
            raise RuntimeError("reference: the run's drive prescribes no motion")
        return self._motion

    def _ref(self, t):
        q, qd, qdd = self._prescribed.evaluate(np.array([t]))
        return q[0], qd[0], qdd[0]

    def run(self, scenario: Scenario, progress=None) -> Trajectory:
        # The 221 x 221 solves are too small for threaded BLAS: one thread is ~3x faster
        # here than two, whose workers sleep and wake between calls.
        with threadpool_limits(1, user_api="blas"):
            return self._run(scenario, progress)

    def _run(self, scenario: Scenario, progress) -> Trajectory:
        scenario.validate()
        wall0 = time.perf_counter()
        drive = scenario.drive
        t = scenario.times()
        N = len(t)
        mode = "kinematic" if isinstance(drive, Kinematic) else "torque"
        self._motion: Motion | None = drive.motion if isinstance(drive, (Kinematic, PD)) else None
        q0a, qd0a = scenario.initial_state()
        q, qd = self._home_state(self.description, q0a, qd0a)
        out = {k: np.zeros((N, 3)) for k in ("q", "qd", "qdd", "tau", "P", "Pd")}
        out["state"] = np.zeros((N, NQ))
        out["stated"] = np.zeros((N, NQ))
        out["force"] = np.zeros((N, 3, 3))
        out["moment"] = np.zeros((N, 3, 3))
        res_pos, res_vel = np.zeros(N), np.zeros(N)
        nfev = 0
        sampler = None if mode == "kinematic" else DriveSampler(scenario)
        err = None
        n_done = 0
        table = self._reference_table(t) if mode == "kinematic" else \
            (np.zeros((2, 3)),) * 3 + (0.0, 1.0, np.zeros((0, dae_step.N_STAGES + 1, 3, 3)), 1.0)
        if self.compiled:
            rows, row_bodies = self._kept(mode)
            state = dae_step.workspace(row_bodies, self.n_rows_full + (3 if mode == "kinematic" else 0))
            tabs = self._tables()
            mr = self._motor_rows_kept()
            motor_rows = np.full((3, max(len(r) for r in mr)), -1, dtype=np.int64)
            for i, r in enumerate(mr):
                motor_rows[i, :len(r)] = r
            c_arm = np.ascontiguousarray(self._c[:3])
        for n in range(N):
            if self.compiled:
                q, qd, res_pos[n], res_vel[n] = dae_step.project(q, qd, t[n], mode == "kinematic", *table, *tabs,
                                                                 rows, row_bodies, self._E, self.projection_tol)
                th, thd = dae_step.arm_rates(q, qd, self._E, self._U)
            else:
                q, qd, res_pos[n], res_vel[n] = self._project(q, qd, t[n], mode)
                th, thd = self._arm_rates(q, qd)
            if sampler is None:
                tau = None
            else:
                if n == 0:
                    sampler.reset(th)
                tau = sampler(n, th)
            if self.compiled:
                qdd, th, thd, thdd, tau_out, F, Mom, P, Pd = dae_step.sample_outputs(
                    q, qd, t[n], mode == "kinematic", np.zeros(3) if tau is None else np.asarray(tau, float), *table,
                    *tabs, rows, row_bodies, motor_rows, self._m, self._J, self._g, self._U, self._E, self._joint_fx,
                    c_arm, np.ascontiguousarray(self._c[PLATFORM]), state)
                out["state"][n], out["stated"][n] = q, qd
                out["q"][n], out["qd"][n], out["qdd"][n], out["tau"][n] = th, thd, thdd, tau_out
                out["P"][n], out["Pd"][n], out["force"][n], out["moment"][n] = P, Pd, F, Mom
            else:
                qdd, lam, Jm = self._solve(q, qd, t[n], mode, tau)
                tau_out, F, Mom = self._reactions(q, qd, lam, Jm, mode, tau, thd)
                self._record(out, n, q, qd, qdd, th, thd, tau_out, F, Mom)
            n_done = n + 1
            if progress is not None:
                progress(n_done / N)
            if res_pos[n] > self.residual_limit:
                err = EngineError(self.name, t[n], "constraint drift past the bound", res_pos[n])
                break
            if n == N - 1:
                break

            if self.compiled:
                y1, nf, status = dae_step.dop853_segment(
                    t[n], t[n + 1], np.concatenate([q, qd]), self.rtol, self.atol, self.max_nfev_per_segment,
                    mode == "kinematic", np.zeros(3) if tau is None else np.asarray(tau, float), *table,
                    *tabs, rows, row_bodies, self._m, self._J, self._g, self._U, self._E, self._joint_fx, state)
                nfev += nf
                if status == dae_step.STALLED:
                    err = EngineError(self.name, t[n], f"integrator stalled: more than "
                                      f"{self.max_nfev_per_segment} evaluations between samples "
                                      f"{t[n]:.6g} and {t[n + 1]:.6g} s (near a singular configuration?)", res_pos[n])
                    break
                if status or not np.isfinite(y1).all():
                    err = EngineError(self.name, t[n],
                                      "integrator: required step size is less than spacing between numbers"
                                      if status == dae_step.STEP_TOO_SMALL
                                      else "integrator: non-finite state (singular augmented matrix?)")
                    break
                q, qd = y1[:NQ], y1[NQ:]
                continue

            count = [0]

            def rhs(tt, y, tau=tau, count=count):
                count[0] += 1
                if count[0] > self.max_nfev_per_segment:
                    raise _Stalled(tt)
                a, _, _ = self._solve(y[:NQ], y[NQ:], tt, mode, tau)
                return np.concatenate([y[NQ:], a])

            try:
                sol = solve_ivp(rhs, (t[n], t[n + 1]), np.concatenate([q, qd]), method=self.method,
                                rtol=self.rtol, atol=self.atol, max_step=self.max_step)
            except (np.linalg.LinAlgError, sla.LinAlgError) as exc:
                err = EngineError(self.name, t[n], f"singular augmented matrix ({exc})")
                break
            except _Stalled as exc:
                err = EngineError(self.name, exc.t, f"integrator stalled: more than "
                                  f"{self.max_nfev_per_segment} evaluations between samples "
                                  f"{t[n]:.6g} and {t[n + 1]:.6g} s (near a singular configuration?)",
                                  res_pos[n])
                break
            nfev += sol.nfev
            if not sol.success:
                err = EngineError(self.name, t[n], f"integrator: {sol.message}")
                break
            q, qd = sol.y[:NQ, -1], sol.y[NQ:, -1]
        keep = slice(0, n_done)
        if self.compiled:
            self.last_solver_stats = {"inverse_rebuilds": int(state[1][1]), "refinement_iterations": int(state[1][2])}
        diag = {"method": self.method + (" (compiled step loop)" if self.compiled else ""),
                "rtol": self.rtol, "atol": self.atol,
                "multipliers": self.multipliers, "redundant_constraints": self.n_redundant,
                "dof": self.dof, "nfev": int(nfev),
                "constraint_residual_max": float(res_pos[keep].max()),
                "velocity_residual_max": float(res_vel[keep].max()),
                "wall_time_s": time.perf_counter() - wall0}
        traj = self._trajectory(scenario, t[keep], {k: v[keep] for k, v in out.items()}, diag)
        if err is not None:
            err.partial = traj
            raise err
        return traj

    def _kept(self, mode):
        """The kept rows of a mode and the bodies each touches (-1: none): the compiled
        loop fills only those columns of the augmented matrix."""
        rows = self._keep_drive if mode == "kinematic" else self._keep
        if not hasattr(self, "_row_bodies"):
            nb = N_BODIES
            rb = np.full((self.n_rows_full + 3, 2), -1, dtype=np.int64)
            rb[:nb, 0] = np.arange(nb)
            for k in range(self.n_point):
                rb[nb + 3 * k:nb + 3 * k + 3] = (self._pi_[k], self._pbj[k])
            for k in range(self.n_dot):
                rb[nb + 3 * self.n_point + k] = (self._di[k], self._dbj[k])
            rb[self.n_rows_full:, 0] = [arm_index(i) for i in range(3)]
            self._row_bodies = rb
        # the compiled solve eliminates body by body: the first kept rows are the bodies'
        # normalisations, in body order
        if not np.array_equal(rows[:N_BODIES], np.arange(N_BODIES)):
            raise RuntimeError("reference: the kept rows do not start with the bodies' normalisations")
        return rows, np.ascontiguousarray(self._row_bodies[rows])

    def _tables(self):
        """The joint tables dae_kernels.assemble reads (centre-of-mass frames)."""
        return (self._pi_, self._ps_i, self._pbj, self._ps_j, self._di, self._dh, self._dbj, self._df)

    def _reference_table(self, t):
        """The prescribed motion (Python) for the compiled loop: exactly at the stage times of
        one DOP853 step per sample, and at REF_SUBSAMPLES points per sample for its quintic
        Hermite interpolation anywhere else."""
        Ts = float(t[1] - t[0]) if len(t) > 1 else 1e-3
        dt = Ts / dae_step.REF_SUBSAMPLES
        grid = t[0] + dt * np.arange(int(round((t[-1] - t[0]) / dt)) + 2)
        q, qd, qdd = self._prescribed.evaluate(grid)
        frac = np.concatenate([dae_step.C, [1.0]])
        st = (t[:, None] + Ts * frac[None, :]).ravel()
        sq, sqd, sqdd = self._prescribed.evaluate(st)
        stage = np.stack([sq, sqd, sqdd], axis=1).reshape(len(t), len(frac), 3, 3)
        return (np.ascontiguousarray(q), np.ascontiguousarray(qd), np.ascontiguousarray(qdd), float(t[0]), float(dt),
                np.ascontiguousarray(stage), Ts)

    def _reactions(self, q, qd, lam, Jm, mode, tau, thd):
        """Motor torque, base -> arm force and moment (about the motor joint) per chain."""
        Q = q.reshape(N_BODIES, 7)
        if self.multipliers == "minimum_norm":
            Jm = self._last_full_J
            rowsets = self._motor_rows_full()
        else:
            rowsets = self._motor_rows_kept()
        geo = self.description.geometry
        F = np.zeros((3, 3))
        Mom = np.zeros((3, 3))
        taus = np.zeros(3)
        for i in range(3):
            rows = list(rowsets[i])
            if mode == "kinematic":
                rows.append(Jm.shape[0] - 3 + i)
            b = arm_index(i)
            gen = -(Jm[rows, 7 * b:7 * b + 7].T @ lam[rows])
            p = Q[b, 3:]
            A = rot(p)
            n_com = A @ (0.5 * gmat(p) @ gen[3:])
            F[i] = gen[:3]
            s = A @ (-self._c[b])  # COM -> motor joint (body origin)
            Mom[i] = n_com - np.cross(s, F[i])
            if mode == "kinematic":
                taus[i] = Mom[i] @ geo.u[i] + self._friction(thd)[i]
            else:
                taus[i] = tau[i]
                Mom[i] += (tau[i] - self._friction(thd)[i]) * geo.u[i]
        return taus, F, Mom

    def _motor_rows_kept(self):
        if not hasattr(self, "_mrk"):
            full = self._motor_rows_full()
            pos = {r: k for k, r in enumerate(self._keep)}
            self._mrk = [[pos[r] for r in rows if r in pos] for rows in full]
        return self._mrk

    def _motor_rows_full(self):
        rows = []
        for i in range(3):
            rr = [N_BODIES + 3 * k + c for k in np.flatnonzero(self._pj == i) for c in range(3)]
            rr += [N_BODIES + 3 * self.n_point + k for k in np.flatnonzero(self._dj == i)]
            rows.append(rr)
        return rows

    def _record(self, out, n, q, qd, qdd, th, thd, tau, F, Mom):
        Q = q.reshape(N_BODIES, 7)
        QD = qd.reshape(N_BODIES, 7)
        QDD = qdd.reshape(N_BODIES, 7)
        out["state"][n], out["stated"][n] = q, qd
        out["q"][n], out["qd"][n], out["tau"][n] = th, thd, tau
        # motor acceleration from the arm's angular acceleration: omega' = 2 G pd
        A = rot(Q[:3, 3:])
        wdb = 2 * np.einsum("bij,bj->bi", gmat(Q[:3, 3:]), QDD[:3, 3:])
        out["qdd"][n] = np.sum(np.einsum("bij,bj->bi", A, wdb) * self.description.geometry.u, axis=1)
        rp = Q[PLATFORM, :3] - rot(Q[PLATFORM, 3:]) @ self._c[PLATFORM]
        out["P"][n] = rp
        out["Pd"][n] = QD[PLATFORM, :3]
        out["force"][n], out["moment"][n] = F, Mom

    def _trajectory(self, scenario, t, o, diag):
        geo = self.description.geometry
        Q = o["state"].reshape(len(t), N_BODIES, 7)
        QD = o["stated"].reshape(len(t), N_BODIES, 7)
        R = rot(Q[..., 3:])
        origin = Q[..., :3] - np.einsum("tbij,bj->tbi", R, self._c)
        wb = 2 * np.einsum("tbij,tbj->tbi", gmat(Q[..., 3:]), QD[..., 3:])
        w = np.einsum("tbij,tbj->tbi", R, wb)
        vel = QD[..., :3] - np.cross(w, np.einsum("tbij,bj->tbi", R, self._c))
        F, Mom = o["force"], o["moment"]
        a = geo.R * geo.e
        base = -np.concatenate([F.sum(axis=1), (np.cross(a[None], F) + Mom).sum(axis=1)], axis=1)
        normal = np.stack([np.einsum("tij,ij->ti", Mom, geo.e), Mom[..., 2]], axis=-1)
        z = np.zeros_like(vel)
        kin, pot = mechanics.energy(kinematics.BodyStates(origin, R, vel, w, z, z), self.description)
        return Trajectory(
            engine=self.name, scenario=scenario.describe(), t=t, q=o["q"], qd=o["qd"], qdd=o["qdd"],
            tau=o["tau"], platform=o["P"], platform_velocity=o["Pd"], body_position=origin,
            body_rotation=R, body_velocity=vel, body_angular_velocity=w, motor_force=F,
            base_wrench=base, motor_moment_normal=normal, energy=kin + pot, diagnostics=diag)
