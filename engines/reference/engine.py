"""Reference engine: the paper's Lagrange multibody DAE in redundant body coordinates.

Each of the 16 moving bodies has 7 coordinates, its centre of mass r and the Euler
parameters p of its frame (the paper's ZZZ Euler angles are singular at the home
orientation). The joints of the paper's Table 1 (3 motor revolutes, 12 spherical joints,
12 rod revolutes; the base is ground) and the 16 Euler-parameter normalisations form
Phi(q) = 0; the augmented system (paper Eq. 4)

    [ M(q)   Phi_q^T ] [ qdd    ]   [ Q(q, qd) + Q_v(q, qd) ]
    [ Phi_q  0       ] [ lambda ] = [ gamma(q, qd, t)      ]

with the quadratic-velocity vector Q_v = [0, 8 G(pd)^T J' G(pd) p] (Eq. 5) gives the
accelerations and multipliers; reactions follow from the multipliers (Eq. 6), over a maximal
independent subset of the rows (joints.py: the 18 redundant rows get zero multipliers).

Integration: the index-3 DAE is integrated as an ODE in (q, qd) with scipy's DOP853, compiled
(dop853.py), between output/drive samples; at each sample the state is projected onto the
position and velocity constraint manifolds (post-stabilisation, projection.py), so the
residual the run reports is that after projection. The same equations with scipy's solve_ivp
and a Python right-hand side (any method, minimum-norm multipliers) are the test oracle
(tests/oracle/reference_python.py) this engine is checked against.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from ..model import kinematics
from ..model.description import RobotDescription
from ..model.effects import joint_array
from ..model.engine import AccuracySweep, EngineError, require_same_geometry
from ..model.geometry import N_BODIES
from ..model.mechanics import body_inertias
from ..model.scenario import DriveSampler, Kinematic, Scenario
from ..model.trajectory import Trajectory
from . import prescribed
from .assembly import assemble
from .dop853 import STALLED, STEP_TOO_SMALL, dop853_segment
from .euler import g_matrices, quat_from_matrix
from .joints import JointSet, RowLayout
from .motors import arm_rates
from .outputs import new_samples, sample_outputs, trajectory
from .projection import project
from .solve import accelerations, new_solver
from .workspaces import ITERATIONS, NQ, REBUILDS, Bodies, Drive, Model, Motors, Rows, Solver, Tolerances

METHOD = "DOP853"  # the integrator (scipy's, compiled in dop853.py)
MULTIPLIERS = "independent_rows"  # the multiplier set (joints.py)


class ReferenceDAE:
    name = "reference"
    driven_from_any_state = True  # a replay started mid-log: the whole one to round-off (tests/test_segments.py)
    # the paper's formulation, independent of the fast path's, integrated to 1e-10: the
    # virtual robot whose data the estimators have not been written against
    virtual_data_rank = 2
    compiles = True  # numba kernels (engines/reference): engines.compile.precompile warms them ahead
    kernel_cache = (Path(__file__).parent, "reference")  # the group of this package's __init__
    table3_runs = {"full": (("idim", 1.0),)}  # the slowest engine: an IDIM design on a short window
    s_per_simulated_s_budget = 3.0
    # its segments are the 1 ms samples, where DOP853 stays at round-off whatever the
    # tolerance: only the free swing's long segments show it
    accuracy_sweeps = {"reference": AccuracySweep("rtol", (1e-4, 1e-6, 1e-8, 1e-10),
                                                  lambda v: {"rtol": v, "atol": v * 1e-2}, ("free_swing",))}

    def __init__(self, description: RobotDescription | None = None, rtol: float = 1e-10, atol: float = 1e-12,
                 projection_tol: float = 1e-13, residual_limit: float = 1e-6, max_nfev_per_segment: int = 3000):
        self.rtol, self.atol, self.projection_tol = rtol, atol, projection_tol
        self.residual_limit = residual_limit
        # Near the stretched-chain boundary the integrator's steps collapse; a bounded
        # number of evaluations per output/drive segment turns that into an EngineError.
        self.max_nfev_per_segment = int(max_nfev_per_segment)
        self.description = description or RobotDescription.default()
        self.joints = JointSet(self.description.geometry)
        self.layout = RowLayout(self.joints)
        geo = self.description.geometry
        self._axes = (np.ascontiguousarray(geo.e), np.ascontiguousarray(geo.u))
        self.set_description(self.description)
        self._select_rows()

    # -- the mechanism ----------------------------------------------------------------------
    def set_description(self, description: RobotDescription) -> None:
        require_same_geometry(self.name, self.description, description)
        self.description = description
        m, c, inertia = body_inertias(description)
        # the placeholders of joints.py: unit inertia (the weld holds their weight)
        absent = ~description.geometry.present
        m[absent], inertia[absent] = 1.0, np.eye(3)
        self.bodies = Bodies(m, np.ascontiguousarray(inertia), c, description.gravity_vector())
        self.motors = Motors(*self._axes, joint_array(description.effects))
        self.joint_tables = self.layout.com_tables(c)

    def _select_rows(self):
        q0, _ = self.home_state()
        Jfull = self.assemble(q0, np.zeros(NQ), full=True)[1]
        self.kept_rows = self.layout.independent_rows(Jfull)
        self.n_redundant = len(self.layout.priority) - len(self.kept_rows)
        self.dof = NQ - len(self.kept_rows)
        dropped = sorted(set(self.layout.priority.tolist()) - set(self.kept_rows.tolist()))
        self.dropped_rows = [self.layout.describe(r) for r in dropped]
        # the compiled solve eliminates body by body: the first kept rows are the bodies'
        # normalisations, in body order
        if not np.array_equal(self.kept_rows[:N_BODIES], np.arange(N_BODIES)):
            raise RuntimeError("reference: the kept rows do not start with the bodies' normalisations")
        pos = {int(r): k for k, r in enumerate(self.kept_rows)}
        kept = [[pos[r] for r in rows if r in pos] for rows in self.layout.motor_rows()]
        motor = np.full((3, max(len(r) for r in kept)), -1, dtype=np.int64)
        for i, r in enumerate(kept):
            motor[i, :len(r)] = r
        drive_rows = self.layout.n_rows_full + np.arange(3)
        self._rows = {}
        for kinematic, rows in ((False, self.kept_rows), (True, np.concatenate([self.kept_rows, drive_rows]))):
            self._rows[kinematic] = Rows(rows, np.ascontiguousarray(self.layout.row_bodies[rows]), motor)

    def rows(self, kinematic: bool) -> Rows:
        """The kept rows of a drive (with the driving rows last for a prescribed motion)."""
        return self._rows[bool(kinematic)]

    def model(self, kinematic: bool) -> Model:
        """What the compiled loop reads of the mechanism, for a drive."""
        return Model(self.joint_tables, self.bodies, self.motors, self.rows(kinematic))

    def home_state(self, theta=None, thd=None):
        """(q, qd) (NQ,) each of the mechanism at motor angles ``theta`` and rates ``thd``
        (default: the home configuration at rest)."""
        c = self.bodies.com
        geo = self.description.geometry
        th = kinematics.home_angles(geo) if theta is None else np.asarray(theta, float)
        thd = np.zeros(3) if thd is None else np.asarray(thd, float)
        bs = kinematics.body_states(th, thd, geometry=geo)
        R, pos, vel, w = bs.rotation[0], bs.position[0], bs.velocity[0], bs.angular_velocity[0]
        p = quat_from_matrix(R)
        rc = np.einsum("bij,bj->bi", R, c)
        r = pos + rc
        rd = vel + np.cross(w, rc)
        wb = np.einsum("bji,bj->bi", R, w)  # body frame
        pd = 0.5 * np.einsum("bji,bj->bi", g_matrices(p), wb)  # pd = 1/2 G^T omega'
        q = np.concatenate([r, p], axis=1).ravel()
        qd = np.concatenate([rd, pd], axis=1).ravel()
        return q, qd

    def assemble(self, q, qd, drive=None, full=False):
        """(phi, Phi_q, gamma, Phi_t) of the kept rows (or all rows with full=True), followed by
        the three driving rows when ``drive`` = (theta_r, thd_r, thdd_r) of a prescribed motion."""
        ref = np.zeros((3, 3)) if drive is None else np.array(drive, dtype=float)
        phi, J, gam, phit = assemble(q, qd, self.joint_tables, drive is not None, ref, self.motors.e)
        if not full:
            rows = self.rows(drive is not None).kept
            phi, J, gam, phit = phi[rows], J[rows], gam[rows], phit[rows]
        return phi, J, gam, phit

    def constraint_jacobian(self, angles) -> np.ndarray:
        """Phi_q of every joint row and normalisation (redundant rows kept) at the configuration
        of motor ``angles``: what the rank analysis of the joint set reads."""
        q, qd = self.home_state(angles)
        return self.assemble(q, qd, full=True)[1]

    # -- runs -------------------------------------------------------------------------------
    def run(self, scenario: Scenario, progress=None) -> Trajectory:
        scenario = scenario.for_geometry(self.description.geometry, self.name)
        # The 221 x 221 solves are too small for threaded BLAS: one thread is ~3x faster
        # here than two, whose workers sleep and wake between calls.
        with threadpool_limits(1, user_api="blas"):
            return self._run(scenario, progress)

    def _run(self, scenario: Scenario, progress) -> Trajectory:
        scenario.validate()
        wall0 = time.perf_counter()
        t = scenario.times()
        kinematic = isinstance(scenario.drive, Kinematic)
        motion = prescribed.table(scenario.drive.motion, t) if isinstance(scenario.drive, Kinematic) else \
            prescribed.no_motion()
        drive = Drive(kinematic, np.zeros(3), motion)
        model = self.model(kinematic)
        ws = new_solver(model.rows.bodies, self.layout.n_rows_full + (3 if kinematic else 0))
        out = new_samples(len(t))
        res = np.zeros((2, len(t)))  # position and velocity residuals after projection
        n_done, nfev, err = self._loop(scenario, t, drive, model, ws, out, res, progress)
        keep = slice(0, n_done)
        self.last_solver_stats = {"inverse_rebuilds": int(ws.counters[REBUILDS]),
                                  "refinement_iterations": int(ws.counters[ITERATIONS])}
        diag = {"method": METHOD + " (compiled step loop)", "rtol": self.rtol, "atol": self.atol,
                "multipliers": MULTIPLIERS, "redundant_constraints": self.n_redundant,
                "dof": self.dof, "nfev": int(nfev),
                "constraint_residual_max": float(res[0, keep].max()),
                "velocity_residual_max": float(res[1, keep].max()),
                "wall_time_s": time.perf_counter() - wall0}
        traj = self.trajectory(scenario, t[keep], {k: v[keep] for k, v in out.items()}, diag)
        if err is not None:
            err.partial = traj
            raise err
        return traj

    def _loop(self, scenario, t, drive: Drive, model: Model, ws: Solver, out, res, progress):
        """Project, record and integrate sample by sample; returns (samples done, evaluations,
        the EngineError that ended the run or None)."""
        N = len(t)
        q, qd = self.home_state(*scenario.initial_state())
        sampler = None if drive.kinematic else DriveSampler(scenario)
        tol = Tolerances(self.rtol, self.atol, self.max_nfev_per_segment)
        nfev = 0
        for n in range(N):
            q, qd, res[0, n], res[1, n] = project(q, qd, t[n], drive, model, self.projection_tol)
            if sampler is not None:
                th, _ = arm_rates(q, qd, model.motors)
                if n == 0:
                    sampler.reset(th)
                drive = drive._replace(tau=np.asarray(sampler(n, th), float))
            qdd, lam = accelerations(q, qd, t[n], drive, model, ws)
            record(out, n, q, qd, sample_outputs(q, qd, qdd, lam, drive, model, ws))
            if progress is not None:
                progress((n + 1) / N)
            if res[0, n] > self.residual_limit:
                return n + 1, nfev, EngineError(self.name, t[n], "constraint drift past the bound", res[0, n])
            if n == N - 1:
                break
            y1, nf, status = dop853_segment(t[n], t[n + 1], np.concatenate([q, qd]), tol, drive, model, ws)
            nfev += nf
            err = self._segment_error(status, y1, t[n], t[n + 1], res[0, n])
            if err is not None:
                return n + 1, nfev, err
            q, qd = y1[:NQ], y1[NQ:]
        return N, nfev, None

    def _segment_error(self, status, y1, t0, t1, residual):
        """The EngineError of an integration from t0 to t1 that did not end well, else None."""
        if status == STALLED:
            return EngineError(self.name, t0, f"integrator stalled: more than {self.max_nfev_per_segment} "
                               f"evaluations between samples {t0:.6g} and {t1:.6g} s (near a singular "
                               "configuration?)", residual)
        if status or not np.isfinite(y1).all():
            return EngineError(self.name, t0, "integrator: required step size is less than spacing between numbers"
                               if status == STEP_TOO_SMALL else
                               "integrator: non-finite state (singular augmented matrix?)")
        return None

    def trajectory(self, scenario, t, samples, diagnostics) -> Trajectory:
        """The run's Trajectory from its per-sample records (outputs.new_samples, cut to ``t``)."""
        return trajectory(self.name, self.description, self.bodies.com, scenario, t, samples, diagnostics)


def record(out, n, q, qd, outputs) -> None:
    """Sample n's state and outputs.sample_outputs into the run's records (outputs.new_samples)."""
    th, thd, thdd, tau, F, Mom, P, Pd = outputs
    out["state"][n], out["stated"][n] = q, qd
    out["q"][n], out["qd"][n], out["qdd"][n], out["tau"][n] = th, thd, thdd, tau
    out["P"][n], out["Pd"][n], out["force"][n], out["moment"][n] = P, Pd, F, Mom
