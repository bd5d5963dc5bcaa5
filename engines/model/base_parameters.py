"""Base parameters of the closed-chain D3S-800: the combinations of standard parameters the
motor torques depend on, found numerically from the regressor.

Torques are linear in the standard parameters pi (per kind [m, mc, Io], plus linear joint
effects): tau = Y(q, qd, qdd) pi. Some columns of Y are zero for every motion (an arm's mass
and its first moment along the motor axis, a translating platform's inertia) and others are
fixed linear combinations of the rest (the upper end of a forearm rides with the elbow, the
lower end with the platform). Stacking Y over random workspace samples and factoring it by
QR with column pivoting gives the rank r; r independent columns are then chosen in a
preference order that makes each base parameter a physical quantity with small
corrections ("platform-end mass", "arm first moment along the arm", ...), and the others
are regressed on them exactly:

    Y_dep = Y_ind K   =>   tau = Y_ind beta,   beta = pi_ind + K pi_dep.

Tolerance (RANK_TOL): columns are scaled to unit norm before the QR; on the D3S-800 the
diagonal of R falls from 3.4e-2 (the last identifiable direction) to 3e-16 (round-off of a
6000 x 40 factorisation), so any threshold between ~1e-13 and ~1e-3 gives the same rank;
1e-8 sits in the middle of that gap in decades and is the tolerance of every span test here.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
import scipy.linalg as sla

from . import kinematics
from . import parameters as registry
from .geometry import D3S800, GRAVITY, Geometry
from .regressor import regressor

RANK_TOL = 1e-8
SAMPLES = 600  # workspace points; x 3 motors rows, well above the 40-odd columns
# workspace box around home, and the singularity margin of the samples (x the engines' limits)
BOX = np.array([0.3, 0.3, 0.2])
MARGIN = 3.0

# Columns tried first as representatives, so that each base parameter reads as a physical
# quantity with corrections (see WORDS); every other column follows in the registry's order.
PREFERENCE = (
    "m_platform", "mc_arm_x", "mc_arm_z", "J1", "J2", "J3", "Io_arm_yy",
    "mc_forearm_x", "mc_forearm_z", "Io_forearm_xx", "Io_forearm_zz", "Io_forearm_yy",
    "Io_forearm_xy", "Io_forearm_xz", "Io_forearm_yz", "mc_rod_y", "mc_rod_z", "Io_rod_xx",
    "b1", "b2", "b3", "fc1", "fc2", "fc3",
)
WORDS = {
    "m_platform": "platform-end mass",
    "mc_arm_x": "arm first moment along the arm",
    "mc_arm_z": "arm first moment across the arm",
    "Io_arm_yy": "arm inertia about the motor axis",
    "J1": "inertia about motor axis 1", "J2": "inertia about motor axis 2", "J3": "inertia about motor axis 3",
    "mc_forearm_x": "forearm first moment across, in the parallelogram plane",
    "mc_forearm_z": "forearm first moment normal to the parallelogram",
    "Io_forearm_xx": "forearm inertia xx (about its middle)",
    "Io_forearm_zz": "forearm inertia zz (about its middle)",
    "Io_forearm_yy": "forearm inertia about its own axis",
    "Io_forearm_xy": "forearm product of inertia xy",
    "Io_forearm_xz": "forearm product of inertia xz",
    "Io_forearm_yz": "forearm product of inertia yz",
    "mc_rod_y": "rod first moment across the rod (y)",
    "mc_rod_z": "rod first moment normal to the parallelogram",
    "Io_rod_xx": "rod inertia about its axis",
    "b1": "viscous friction, joint 1", "b2": "viscous friction, joint 2", "b3": "viscous friction, joint 3",
    "fc1": "Coulomb friction, joint 1", "fc2": "Coulomb friction, joint 2", "fc3": "Coulomb friction, joint 3",
}


def workspace_samples(geometry: Geometry = D3S800, n: int = SAMPLES, seed: int = 0):
    """(q, qd, qdd) at n random configurations inside the working region (both singularity
    measures above MARGIN x the engines' limits), random velocities and accelerations."""
    rng = np.random.default_rng(seed)
    home = np.asarray(geometry.home)
    qs: list[np.ndarray] = []
    while sum(len(q) for q in qs) < n:
        box = BOX * geometry.reach_ratio  # the D3S-800's box, scaled to the robot
        q, ok = kinematics.inverse_reachable(home + rng.uniform(-1, 1, (2 * n, 3)) * box, geometry)
        q = q[ok]
        tr, pl = kinematics.singularity_measures(q, geometry)
        clear = ((tr.min(axis=1) > MARGIN * kinematics.MIN_TRANSMISSION)
                 & (pl > MARGIN * kinematics.MIN_PLATFORM_MEASURE))
        qs.append(q[clear])
    q = np.concatenate(qs)[:n]
    return q, rng.normal(0.0, 1.0, q.shape), rng.normal(0.0, 10.0, q.shape)


@dataclass(frozen=True, eq=False)
class BaseParameters:
    """beta = K @ pi over ``columns`` (standard and linear effect parameters)."""

    columns: tuple
    independent: tuple  # column indices of the representatives, one per base parameter
    K: np.ndarray  # (r, n)
    names: tuple  # words, one per base parameter
    tolerance: float
    r_diagonal: np.ndarray  # |R_kk| / |R_00| of the pivoted QR (the rank gap)
    span_residual: float  # largest relative residual of a dependent column on the independent ones
    samples: int
    seed: int

    @property
    def count(self) -> int:
        return len(self.independent)

    @property
    def representatives(self) -> list[str]:
        return [self.columns[i] for i in self.independent]

    @property
    def unidentifiable(self) -> list[str]:
        """Columns with no weight in any base parameter: invisible to the torques."""
        return [n for j, n in enumerate(self.columns) if not np.any(self.K[:, j])]

    def values(self, pi) -> np.ndarray:
        return self.K @ np.asarray(pi, float)

    def design(self, Y) -> np.ndarray:
        """Y_b = the representatives' columns of a regressor over ``columns``."""
        return np.asarray(Y)[..., list(self.independent)]

    def combination(self, k: int) -> dict:
        return {self.columns[j]: float(c) for j, c in enumerate(self.K[k]) if c != 0.0}

    def realise(self, beta, pi0) -> np.ndarray:
        """A standard-parameter vector with base parameters beta: pi0 with only the
        representatives moved (not necessarily physical; see estimation/consistent.py)."""
        pi = np.array(pi0, float)
        pi[list(self.independent)] += np.asarray(beta, float) - self.values(pi0)
        return pi

    def units(self) -> list[str]:
        return [registry.unit(n) for n in self.representatives]

    def items(self, values, std=None, extra=None) -> list[dict]:
        std = [None] * self.count if std is None else std
        out = []
        for k in range(self.count):
            rec = {"name": self.names[k], "representative": self.representatives[k],
                   "combination": self.combination(k), "value": float(values[k]),
                   "std": None if std[k] is None else float(std[k]), "unit": self.units()[k]}
            if extra:
                rec.update({key: v[k] for key, v in extra.items()})
            out.append(rec)
        return out

    def to_json(self) -> dict:
        return {"count": self.count, "columns": list(self.columns), "representatives": self.representatives,
                "names": list(self.names), "unidentifiable": self.unidentifiable,
                "combinations": [self.combination(k) for k in range(self.count)],
                "tolerance": self.tolerance, "qr_diagonal_ratio": self.r_diagonal.tolist(),
                "span_residual_max": self.span_residual, "samples": self.samples, "seed": self.seed,
                "method": "pivoted QR of the regressor stacked over random workspace samples, columns "
                          "scaled to unit norm; representatives chosen in a preference order"}


def _order(columns) -> list[int]:
    pref = [columns.index(n) for n in PREFERENCE if n in columns]
    return pref + [j for j in range(len(columns)) if j not in pref]


def compute(columns=None, geometry: Geometry = D3S800, gravity=GRAVITY, samples: int = SAMPLES,
            seed: int = 0) -> BaseParameters:
    """Base parameters over ``columns`` (default: the 40 standard parameters); cached."""
    cols = tuple(columns or registry.standard_names())
    return _compute(cols, geometry, tuple(float(x) for x in gravity), int(samples), int(seed))


@lru_cache(maxsize=32)
def _compute(cols, geometry, gravity, samples, seed) -> BaseParameters:
    q, qd, qdd = workspace_samples(geometry, samples, seed)
    b = from_design(cols, regressor(cols, q, qd, qdd, geometry, np.array(gravity)), samples, seed)
    if not geometry.rods:  # the forearm's one inertia is xx and zz together (regressor.parameter_map)
        b = replace(b, names=tuple(RODLESS_WORDS.get(b.columns[j], n) for j, n in zip(b.independent, b.names)))
    return b


RODLESS_WORDS = {"Io_forearm_xx": "forearm inertia normal to its axis (xx + zz, about its middle)"}
# Why a robot without rods has fewer base parameters: said by `deltabench info` and the docs.
RODLESS_COUNT = (
    "without connecting rods a forearm hangs on two ball joints and spins freely about its own axis; its mass "
    "must then be symmetric about that axis (a robot file with another forearm is refused), so its first "
    "moments across the axis and its products of inertia are zero and its inertia about the axis never turns: "
    "of a forearm only its mass, its first moment along the axis and one inertia normal to it reach the "
    "torques, and there are no rod parameters. With rods the parallelogram's frame turns each forearm about "
    "its axis as well, which makes 8 more combinations count")


def from_design(cols, Y, samples: int, seed: int) -> BaseParameters:
    """Base parameters over ``cols`` from a regressor Y (S, 3, len(cols)) stacked over
    workspace samples (any engine's: the Pinocchio engine's confirms the fast path's)."""
    cols = tuple(cols)
    A = np.asarray(Y, float).reshape(-1, len(cols))
    norms = np.linalg.norm(A, axis=0)
    live = norms > RANK_TOL * norms.max()
    An = np.zeros_like(A)
    An[:, live] = A[:, live] / norms[live]
    _, R, _ = sla.qr(An, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    ratio = d / d[0]
    rank = int(np.sum(ratio > RANK_TOL))
    # representatives in the preference order: a column joins when its residual on those
    # already chosen exceeds the tolerance (the same test as the QR's)
    chosen: list[int] = []
    Q = np.zeros((An.shape[0], 0))
    for j in _order(list(cols)):
        if not live[j]:
            continue
        v = An[:, j] - Q @ (Q.T @ An[:, j])
        v -= Q @ (Q.T @ v)
        if np.linalg.norm(v) > RANK_TOL:  # unit columns: the residual norm is the QR's |R_kk|
            Q = np.column_stack([Q, v / np.linalg.norm(v)])
            chosen.append(j)
    if len(chosen) != rank:
        raise RuntimeError(f"base parameters: the preference order found {len(chosen)} independent "
                           f"columns, the pivoted QR {rank}")
    Ai = A[:, chosen]
    dep = [j for j in range(len(cols)) if j not in chosen]
    K = np.zeros((rank, len(cols)))
    K[np.arange(rank), chosen] = 1.0
    span = 0.0
    if dep:
        C, *_ = np.linalg.lstsq(Ai, A[:, dep], rcond=None)
        res = A[:, dep] - Ai @ C
        rel = np.linalg.norm(res, axis=0) / np.maximum(norms[dep], 1e-300)
        span = float(np.max(np.where(live[dep], rel, 0.0)))
        C[np.abs(C) < RANK_TOL * max(1.0, np.abs(C).max())] = 0.0  # exact zeros read as zeros
        K[:, dep] = C
    names = tuple(WORDS.get(cols[j], f"{registry.parameter(cols[j]).words} (with corrections)") for j in chosen)
    return BaseParameters(cols, tuple(chosen), K, names, RANK_TOL, ratio, span, samples, seed)


def for_description(desc, effects=()) -> BaseParameters:
    """Base parameters of a description's geometry and gravity, with the linear joint-effect
    parameters ``effects`` (names such as b1, J2) as extra columns."""
    return compute(tuple(registry.standard_names()) + tuple(effects), desc.geometry, desc.gravity_vector())
