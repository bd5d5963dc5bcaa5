"""Inertial parameters of one rigid body, and the standard (linear) parameterisation.

A body is described physically by its mass m, centre of mass c and inertia I_c about c
(body frame), or linearly by the *standard parameters* [m, m c, I_o] (first moment and
inertia about the body-frame origin): the generalised forces of a multibody system are
linear in the latter. Physical consistency (a mass distribution can have these values)
holds exactly when the pseudo-inertia matrix

    J = [[Sigma, h], [h^T, m]],   Sigma = tr(I_o)/2 * 1 - I_o,   h = m c

is positive semi-definite (Wensing, Kim, Slotine 2017); it implies m >= 0, I_c positive
semi-definite and the triangle inequality of its principal moments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TENSOR_ENTRIES = ("xx", "xy", "xz", "yy", "yz", "zz")
TENSOR_INDEX = {"xx": (0, 0), "xy": (0, 1), "xz": (0, 2), "yy": (1, 1), "yz": (1, 2), "zz": (2, 2)}


def tensor(six) -> np.ndarray:
    """3x3 symmetric matrix from its entries in TENSOR_ENTRIES order."""
    a = np.asarray(six, float)
    return np.array([[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]])


def entries(M) -> np.ndarray:
    """The six entries of a symmetric 3x3 matrix in TENSOR_ENTRIES order."""
    M = np.asarray(M, float)
    return np.array([M[0, 0], M[0, 1], M[0, 2], M[1, 1], M[1, 2], M[2, 2]])


def steiner(m: float, d) -> np.ndarray:
    """m (|d|^2 1 - d d^T): the parallel-axis term of a point mass m at d."""
    d = np.asarray(d, float)
    return m * (d @ d * np.eye(3) - np.outer(d, d))


def pseudo_inertia(p) -> np.ndarray:
    """4x4 pseudo-inertia of standard parameters p (10,)."""
    p = np.asarray(p, float)
    Io = tensor(p[4:10])
    J = np.zeros((4, 4))
    J[:3, :3] = 0.5 * np.trace(Io) * np.eye(3) - Io
    J[:3, 3] = J[3, :3] = p[1:4]
    J[3, 3] = p[0]
    return J


@dataclass(frozen=True)
class BodyInertia:
    """Inertial parameters of one body kind: mass (kg), centre of mass (m) and inertia about
    the centre of mass (kg m^2), both in the body frame of the kernels."""

    mass: float
    com: tuple[float, float, float]
    inertia: tuple[tuple[float, float, float], ...]
    source: str = ""

    def __post_init__(self) -> None:
        I = self.inertia_matrix
        if not np.isfinite(self.mass) or self.mass <= 0:
            raise ValueError(f"mass must be positive and finite, got {float(self.mass):.6g} ({self.source})")
        if not np.all(np.isfinite(self.com_vector)) or not np.all(np.isfinite(I)):
            raise ValueError(f"non-finite centre of mass or inertia ({self.source})")
        if not np.allclose(I, I.T, atol=1e-15, rtol=1e-12):
            raise ValueError(f"inertia tensor is not symmetric ({self.source})")

    @property
    def com_vector(self) -> np.ndarray:
        return np.asarray(self.com, dtype=float)

    @property
    def inertia_matrix(self) -> np.ndarray:
        return np.asarray(self.inertia, dtype=float)

    def physically_consistent(self) -> bool:
        """Positive mass and a positive-definite inertia that obeys the triangle inequality."""
        ev = np.linalg.eigvalsh(self.inertia_matrix)
        return bool(self.mass > 0 and ev.min() > 0 and 2 * ev.max() <= ev.sum() * (1 + 1e-12))

    def inconsistency(self) -> str | None:
        """Why the body cannot exist (None when it can): the first failed condition."""
        ev = np.linalg.eigvalsh(self.inertia_matrix)
        if ev.min() <= 0:
            return f"inertia about the centre of mass is not positive definite (eigenvalues {ev.round(9).tolist()})"
        if 2 * ev.max() > ev.sum() * (1 + 1e-12):
            return (f"principal moments {ev.round(9).tolist()} break the triangle inequality "
                    "(no mass distribution has them)")
        return None

    def inertia_about(self, point) -> np.ndarray:
        """Inertia about a body-frame point (parallel-axis theorem)."""
        return self.inertia_matrix + steiner(self.mass, self.com_vector - np.asarray(point, dtype=float))

    def standard(self) -> np.ndarray:
        """[m, m c (3), I_origin (xx xy xz yy yz zz)]: the parameters torques are linear in."""
        return np.array([self.mass, *(self.mass * self.com_vector), *entries(self.inertia_about(np.zeros(3)))])

    @classmethod
    def from_standard(cls, p, source: str = "") -> "BodyInertia":
        m = float(p[0])
        if not np.isfinite(m) or m <= 0:
            raise ValueError(f"mass must be positive and finite, got {m:.6g} ({source})")
        c = np.asarray(p[1:4], dtype=float) / m
        Ic = tensor(p[4:10]) - steiner(m, c)
        return cls(m, (float(c[0]), float(c[1]), float(c[2])), tuple(map(tuple, Ic)), source)

    def to_dict(self) -> dict:
        return {"mass": self.mass, "com": list(self.com),
                "inertia": [list(r) for r in self.inertia], "inertia_about": "com",
                "source": self.source}
