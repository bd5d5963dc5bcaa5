"""The reference DAE in Python, the oracle the compiled engine is tested against: the same
equations (deltabench.engines.reference's assembly, joint tables and kept rows) with scipy's
solve_ivp and a Python right-hand side (any ``method``, a ``max_step``), the augmented system
by LU, or ``multipliers="minimum_norm"``: least squares over the full, rank-deficient row set,
the other natural choice of multipliers (the compiled engine keeps a maximal independent
subset of rows, engines/reference/joints.py)."""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg as sla
from scipy.integrate import solve_ivp
from threadpoolctl import threadpool_limits

from deltabench.engines.model.effects import friction
from deltabench.engines.model.engine import EngineError
from deltabench.engines.model.geometry import N_BODIES, PLATFORM, arm_index
from deltabench.engines.model.scenario import DriveSampler, Kinematic, Scenario
from deltabench.engines.model.trajectory import Trajectory
from deltabench.engines.reference import NQ, ReferenceDAE
from deltabench.engines.reference.assembly import mass_forces
from deltabench.engines.reference.euler import g_matrices, rotations
from deltabench.engines.reference.outputs import new_samples
from deltabench.engines.reference.projection import NEWTON_MAX


class _Stalled(Exception):
    def __init__(self, t):
        self.t = t


def augmented(M, J, F, gam):
    """The DAE's augmented system [[M, J^T], [J, 0]] [qdd; lambda] = [F; gamma]."""
    m = J.shape[0]
    K = np.zeros((NQ + m, NQ + m))
    K[:NQ, :NQ] = M
    K[:NQ, NQ:] = J.T
    K[NQ:, :NQ] = J
    return K, np.concatenate([F, gam])


class ReferencePython:
    """ReferenceDAE's equations run in Python (see the module's docstring)."""

    def __init__(self, description=None, method: str = "DOP853", rtol: float = 1e-10, atol: float = 1e-12,
                 projection_tol: float = 1e-13, multipliers: str = "independent_rows", max_step: float = np.inf,
                 residual_limit: float = 1e-6, max_nfev_per_segment: int = 3000):
        if multipliers not in ("independent_rows", "minimum_norm"):
            raise ValueError("reference: multipliers must be 'independent_rows' or 'minimum_norm'")
        self.engine = ReferenceDAE(description, rtol=rtol, atol=atol, projection_tol=projection_tol,
                                   residual_limit=residual_limit, max_nfev_per_segment=max_nfev_per_segment)
        self.name = self.engine.name
        self.method, self.rtol, self.atol, self.max_step = method, rtol, atol, max_step
        self.multipliers = multipliers
        self.motion = None

    # -- the equations ----------------------------------------------------------------------
    def _ref(self, t):
        q, qd, qdd = self.motion.evaluate(np.array([t]))
        return q[0], qd[0], qdd[0]

    def _arm_rates(self, q, qd):
        """Motor angles and velocities read from the arms' coordinates."""
        Q = q.reshape(N_BODIES, 7)
        QD = qd.reshape(N_BODIES, 7)
        E, U = self.engine.motors.e, self.engine.motors.u
        A = rotations(Q[:3, 3:])
        xa = A[:, :, 0]
        th = np.arctan2(-xa[:, 2], np.sum(xa * E, axis=1))
        wb = 2 * np.einsum("bij,bj->bi", g_matrices(Q[:3, 3:]), QD[:3, 3:])
        w = np.einsum("bij,bj->bi", A, wb)
        return th, np.sum(w * U, axis=1)

    def _friction(self, thd):
        return friction(self.engine.motors.joint, thd)

    def _mass_and_forces(self, q, qd, tau_motor):
        tau = np.zeros(3) if tau_motor is None else np.asarray(tau_motor, float)
        return mass_forces(q, qd, self.engine.bodies, tau, self.engine.motors.u)

    def _solve(self, q, qd, t, kinematic, tau):
        """Accelerations, multipliers and the rows of Phi_q they belong to. A kinematic drive
        uses the driving rows with the reference at t; otherwise tau (3,) is the drive torque
        (friction taken off here)."""
        drive = self._ref(t) if kinematic else None
        full = self.multipliers == "minimum_norm"
        _, Jm, gam, _ = self.engine.assemble(q, qd, drive, full=full)
        if kinematic:
            M, F = self._mass_and_forces(q, qd, None)
        else:
            _, thd = self._arm_rates(q, qd)
            M, F = self._mass_and_forces(q, qd, tau - self._friction(thd))
        K, rhs = augmented(M, Jm, F, gam)
        if full:
            x = sla.lstsq(K, rhs, cond=1e-12)[0]
        else:
            x = sla.lu_solve(sla.lu_factor(K, check_finite=False), rhs, check_finite=False)
        return x[:NQ], x[NQ:], Jm

    def _project(self, q, qd, t, kinematic):
        drive = self._ref(t) if kinematic else None
        for _ in range(NEWTON_MAX):
            phi, Jm, _, _ = self.engine.assemble(q, qd, drive)
            if np.abs(phi).max() < self.engine.projection_tol:
                break
            q = q - Jm.T @ sla.cho_solve(sla.cho_factor(Jm @ Jm.T), phi)
        phi, Jm, _, phit = self.engine.assemble(q, qd, drive)
        if drive is None:
            phit = np.zeros(len(phi))
        qd = qd - Jm.T @ sla.cho_solve(sla.cho_factor(Jm @ Jm.T), Jm @ qd + phit)
        phi_full, Jfull, _, _ = self.engine.assemble(q, qd, drive, full=True)
        vres = Jfull @ qd + (np.concatenate([np.zeros(len(phi_full) - 3), phit[-3:]]) if drive is not None else 0.0)
        return q, qd, float(np.abs(phi_full).max()), float(np.abs(vres).max())

    def _reactions(self, q, lam, Jm, kinematic, tau, thd):
        """Motor torque, base -> arm force and moment (about the motor joint) per chain."""
        Q = q.reshape(N_BODIES, 7)
        full = self.engine.layout.motor_rows()
        if self.multipliers == "minimum_norm":
            rowsets = full
        else:
            pos = {int(r): k for k, r in enumerate(self.engine.kept_rows)}
            rowsets = [[pos[r] for r in rows if r in pos] for rows in full]
        U, com = self.engine.motors.u, self.engine.bodies.com
        F, Mom, taus = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3)
        for i in range(3):
            rows = list(rowsets[i]) + ([Jm.shape[0] - 3 + i] if kinematic else [])
            b = arm_index(i)
            gen = -(Jm[rows, 7 * b:7 * b + 7].T @ lam[rows])
            p = Q[b, 3:]
            A = rotations(p)
            n_com = A @ (0.5 * g_matrices(p) @ gen[3:])
            F[i] = gen[:3]
            s = A @ (-com[b])  # COM -> motor joint (body origin)
            Mom[i] = n_com - np.cross(s, F[i])
            if kinematic:
                taus[i] = Mom[i] @ U[i] + self._friction(thd)[i]
            else:
                taus[i] = tau[i]
                Mom[i] += (tau[i] - self._friction(thd)[i]) * U[i]
        return taus, F, Mom

    def _record(self, out, n, q, qd, qdd, th, thd, tau, F, Mom):
        Q, QD, QDD = q.reshape(N_BODIES, 7), qd.reshape(N_BODIES, 7), qdd.reshape(N_BODIES, 7)
        out["state"][n], out["stated"][n] = q, qd
        out["q"][n], out["qd"][n], out["tau"][n] = th, thd, tau
        # motor acceleration from the arm's angular acceleration: omega' = 2 G pd
        A = rotations(Q[:3, 3:])
        wdb = 2 * np.einsum("bij,bj->bi", g_matrices(Q[:3, 3:]), QDD[:3, 3:])
        out["qdd"][n] = np.sum(np.einsum("bij,bj->bi", A, wdb) * self.engine.motors.u, axis=1)
        out["P"][n] = Q[PLATFORM, :3] - rotations(Q[PLATFORM, 3:]) @ self.engine.bodies.com[PLATFORM]
        out["Pd"][n] = QD[PLATFORM, :3]
        out["force"][n], out["moment"][n] = F, Mom

    # -- runs -------------------------------------------------------------------------------
    def run(self, scenario: Scenario, progress=None) -> Trajectory:
        with threadpool_limits(1, user_api="blas"):
            return self._run(scenario)

    def _segment(self, t0, t1, q, qd, kinematic, tau):
        """solve_ivp over one sample interval: (y(t1), nfev)."""
        count = [0]

        def rhs(tt, y):
            count[0] += 1
            if count[0] > self.engine.max_nfev_per_segment:
                raise _Stalled(tt)
            a, _, _ = self._solve(y[:NQ], y[NQ:], tt, kinematic, tau)
            return np.concatenate([y[NQ:], a])

        sol = solve_ivp(rhs, (t0, t1), np.concatenate([q, qd]), method=self.method, rtol=self.rtol,
                        atol=self.atol, max_step=self.max_step)
        if not sol.success:
            raise EngineError(self.name, t0, f"integrator: {sol.message}")
        return sol.y[:, -1], sol.nfev

    def _run(self, scenario: Scenario) -> Trajectory:
        scenario.validate()
        wall0 = time.perf_counter()
        t = scenario.times()
        N = len(t)
        kinematic = isinstance(scenario.drive, Kinematic)
        self.motion = scenario.drive.motion if isinstance(scenario.drive, Kinematic) else None
        q, qd = self.engine.home_state(*scenario.initial_state())
        out = new_samples(N)
        res = np.zeros((2, N))
        sampler = None if kinematic else DriveSampler(scenario)
        nfev, n_done, err = 0, 0, None
        for n in range(N):
            q, qd, res[0, n], res[1, n] = self._project(q, qd, t[n], kinematic)
            th, thd = self._arm_rates(q, qd)
            tau = None
            if sampler is not None:
                if n == 0:
                    sampler.reset(th)
                tau = sampler(n, th)
            qdd, lam, Jm = self._solve(q, qd, t[n], kinematic, tau)
            tau_out, F, Mom = self._reactions(q, lam, Jm, kinematic, tau, thd)
            self._record(out, n, q, qd, qdd, th, thd, tau_out, F, Mom)
            n_done = n + 1
            if res[0, n] > self.engine.residual_limit:
                err = EngineError(self.name, t[n], "constraint drift past the bound", res[0, n])
                break
            if n == N - 1:
                break
            try:
                y1, nf = self._segment(t[n], t[n + 1], q, qd, kinematic, tau)
            except (np.linalg.LinAlgError, sla.LinAlgError) as exc:
                err = EngineError(self.name, t[n], f"singular augmented matrix ({exc})")
                break
            except _Stalled as exc:
                err = EngineError(self.name, exc.t, f"integrator stalled: more than "
                                  f"{self.engine.max_nfev_per_segment} evaluations between samples "
                                  f"{t[n]:.6g} and {t[n + 1]:.6g} s (near a singular configuration?)", res[0, n])
                break
            except EngineError as exc:
                err = exc
                break
            nfev += nf
            q, qd = y1[:NQ], y1[NQ:]
        keep = slice(0, n_done)
        diag = {"method": self.method, "rtol": self.rtol, "atol": self.atol, "multipliers": self.multipliers,
                "redundant_constraints": self.engine.n_redundant, "dof": self.engine.dof, "nfev": int(nfev),
                "constraint_residual_max": float(res[0, keep].max()),
                "velocity_residual_max": float(res[1, keep].max()),
                "wall_time_s": time.perf_counter() - wall0}
        traj = self.engine.trajectory(scenario, t[keep], {k: v[keep] for k, v in out.items()}, diag)
        if err is not None:
            err.partial = traj
            raise err
        return traj
