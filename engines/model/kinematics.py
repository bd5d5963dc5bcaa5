"""Closed-form kinematics of the D3S-800 (elbow-out branch), vectorised over time.

Every function accepts one sample (shape (3,)) or a trajectory (shape (T, 3)), refuses
non-finite input, and raises :class:`KinematicsError` naming the sample, its time and the
point when a target is out of reach or singular, instead of returning NaN.
The compiled kernels are imported on first use so that importing the ground floor stays light.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import BODY_NAMES, D3S800, Geometry
from .layout import PLATFORM, Status

STATUS_TEXT: dict[int, str] = {Status.OUT_OF_REACH: "out of reach (no real solution)",
                               Status.SINGULAR: "singular closure Jacobian",
                               Status.FOREARM_PARALLEL: "forearm parallel to the motor axis",
                               Status.PLATFORM_SINGULAR: "platform singularity (forearm directions nearly coplanar)"}


class KinematicsError(ValueError):
    """A configuration outside the workspace or at a singularity."""


def _kernels():
    from . import kernels
    return kernels


def as_samples(x, name: str, t=None) -> tuple[np.ndarray, bool]:
    a = np.asarray(x, dtype=float)
    single = a.ndim == 1
    a = np.atleast_2d(a)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (3,) or (T, 3), got {np.shape(x)}")
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        n = int(np.argmax(bad))
        raise ValueError(f"{name}: non-finite value at sample {n}{_when(t, n)}: {a[n].tolist()}")
    a = np.ascontiguousarray(a)
    return (a if a.flags.writeable else a.copy()), single  # the kernels' one specialisation: writable


def _when(t, n) -> str:
    if t is None:
        return ""
    return f" (t = {np.atleast_1d(t)[n]:.6g} s)"


def raise_status(status, what: str, values: np.ndarray, t=None) -> None:
    bad = np.flatnonzero(status)
    if bad.size:
        n = int(bad[0])
        raise KinematicsError(
            f"{what}: {STATUS_TEXT.get(int(status[n]), 'failed')} at sample {n}{_when(t, n)}, "
            f"point {np.array2string(values[n], precision=6)}"
            + (f" ({bad.size} samples affected)" if bad.size > 1 else ""))


def inverse(P, geometry: Geometry = D3S800, t=None) -> np.ndarray:
    """Motor angles (rad) placing the platform centre at P (m)."""
    P2, single = as_samples(P, "platform position", t)
    th, st = _kernels().ik_traj(P2, geometry.kernel_array(), geometry.e)
    raise_status(st, "inverse kinematics", P2, t)
    return th[0] if single else th


def inverse_reachable(P, geometry: Geometry = D3S800) -> tuple[np.ndarray, np.ndarray]:
    """Motor angles for each platform position in P (T, 3) and a mask of the reachable
    ones (angles of unreachable points are zero): sampling that skips rather than raises."""
    P2, _ = as_samples(P, "platform position")
    th, st = _kernels().ik_traj(P2, geometry.kernel_array(), geometry.e)
    return th, st == 0


def forward(theta, geometry: Geometry = D3S800, t=None) -> np.ndarray:
    """Platform centre (m) for motor angles theta (rad)."""
    th, single = as_samples(theta, "motor angles", t)
    P, st = _kernels().fk_traj(th, geometry.kernel_array(), geometry.e)
    raise_status(st, "forward kinematics", th, t)
    return P[0] if single else P


def home_angles(geometry: Geometry = D3S800) -> np.ndarray:
    return inverse(np.array(geometry.home), geometry)


def motor_rates(P, Pd, Pdd, geometry: Geometry = D3S800, t=None):
    """Motor angles, velocities and accelerations for a platform path and its derivatives."""
    P2, _ = as_samples(P, "platform position", t)
    Pd2, _ = as_samples(Pd, "platform velocity", t)
    Pdd2, _ = as_samples(Pdd, "platform acceleration", t)
    th = np.atleast_2d(inverse(P2, geometry, t))
    thd, thdd, st = _kernels().motor_rates_traj(P2, Pd2, Pdd2, th, geometry.kernel_array(), geometry.e)
    raise_status(st, "motor rates", P2, t)
    return th, thd, thdd


@dataclass(frozen=True)
class BodyStates:
    """World-frame pose and twist of every body origin, shape (T, 16, ...)."""

    position: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    acceleration: np.ndarray
    angular_acceleration: np.ndarray
    names: tuple[str, ...] = BODY_NAMES


def body_states(theta, thd=None, thdd=None, geometry: Geometry = D3S800, t=None) -> BodyStates:
    th, _ = as_samples(theta, "motor angles", t)
    thd = np.zeros_like(th) if thd is None else as_samples(thd, "motor velocities", t)[0]
    thdd = np.zeros_like(th) if thdd is None else as_samples(thdd, "motor accelerations", t)[0]
    k = _kernels()
    out = k.body_buffers(len(th))
    st = k.bodies_traj(th, thd, thdd, k.linkage(geometry), out)
    raise_status(st, "body kinematics", th, t)
    return BodyStates(*out)


def jacobian(theta, geometry: Geometry = D3S800, t=None) -> np.ndarray:
    """J (T, 3, 3) with platform velocity = J @ motor velocity."""
    th, single = as_samples(theta, "motor angles", t)
    J = np.empty((th.shape[0], 3, 3))
    for k in range(3):
        unit = np.zeros_like(th)
        unit[:, k] = 1.0
        J[:, :, k] = body_states(th, unit, None, geometry, t).velocity[:, PLATFORM]
    return J[0] if single else J


def singularity_measures(theta, geometry: Geometry = D3S800, t=None):
    """Normalised distances from the two kinds of singularity, both in [0, 1]:
    transmission (T, 3) = |d_i . t_i| / (L_f L_a), zero when chain i is stretched or folded
    (arm tangent normal to the forearm: the motor cannot move the platform along it);
    platform (T,) = |det(D / L_f)| of the three forearm directions, zero when they are
    coplanar (the platform gains a freedom). The Jacobian's condition number alone misses
    the first kind when all chains degenerate together (J then shrinks uniformly)."""
    th, _ = as_samples(theta, "motor angles", t)
    transmission, platform, st = _kernels().singularity_traj(th, geometry.kernel_array(), geometry.e)
    raise_status(st, "forward kinematics", th, t)
    return transmission, platform


# Below these the torques needed for ordinary platform accelerations grow by more than an
# order of magnitude over their values in the working region (0.5-1 for transmission,
# ~0.1-0.3 for the platform measure); a scenario that goes there is refused.
MIN_TRANSMISSION = 0.05
MIN_PLATFORM_MEASURE = 0.01


def check_workspace(theta, geometry: Geometry = D3S800, t=None):
    th, _ = as_samples(theta, "motor angles", t)
    tr, pl = singularity_measures(th, geometry, t)
    bad = np.flatnonzero((tr.min(axis=1) < MIN_TRANSMISSION) | (pl < MIN_PLATFORM_MEASURE))
    if bad.size:
        n = int(bad[0])
        raise KinematicsError(
            f"near-singular configuration at sample {n}{_when(t, n)}: transmission "
            f"{np.array2string(tr[n], precision=3)} (min {MIN_TRANSMISSION}), platform measure "
            f"{pl[n]:.3g} (min {MIN_PLATFORM_MEASURE}), motor angles "
            f"{np.array2string(th[n], precision=6)} rad")
    return tr, pl


# The excitations of estimation/excitation.py: their first harmonic's amplitude and the margin
# they keep from the singularities (x the engines' minimum transmission / platform measures).
# A robot's home must leave that room: every motor angle home +- the amplitude, alone and all
# together, clear by the margin.
EXCITATION_AMPLITUDE_RAD = 0.15
EXCITATION_MARGIN = 3.0
HOME_TOLERANCE = 1e-9  # m: forward kinematics of the home angles against home


def home_problem(g: Geometry) -> str | None:
    """Why a geometry's home cannot serve (None when it can): above the base, out of reach,
    on the upper assembly branch, near a singularity, or without room to move around it."""
    home = np.asarray(g.home, float)
    if home[2] >= 0:
        return f"home {list(g.home)} is not below the base (z must be negative: the platform hangs under it)"
    try:
        th = inverse(home, g)
    except KinematicsError:
        return f"home {list(g.home)} is out of reach of arms of {g.L_arm} m and forearms of {g.L_forearm} m"
    try:
        back = forward(th, g)
    except KinematicsError as exc:
        return f"home {list(g.home)}: the elbow-out arms there are singular ({exc})"
    if np.abs(back - home).max() > HOME_TOLERANCE:
        return (f"home {list(g.home)} lies on the other assembly branch: the elbow-out arms there hold the "
                f"platform at {np.round(back, 6).tolist()}")

    def tight(tr, pl):  # nearer a singularity than an excitation may come
        return (tr.min(axis=-1) < EXCITATION_MARGIN * MIN_TRANSMISSION) | \
            (pl < EXCITATION_MARGIN * MIN_PLATFORM_MEASURE)

    tr, pl = singularity_measures(th, g)
    if tight(tr, pl).any():
        return (f"home {list(g.home)} is near a singularity (transmission {tr.min():.3g}, platform measure "
                f"{float(np.min(pl)):.3g}; an excitation needs {EXCITATION_MARGIN:g} x {MIN_TRANSMISSION} and "
                f"{EXCITATION_MARGIN:g} x {MIN_PLATFORM_MEASURE})")
    corners = np.array([[a, b, c] for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], float)
    q = th + EXCITATION_AMPLITUDE_RAD * corners
    try:
        tr, pl = singularity_measures(q, g)
    except KinematicsError:
        return f"the workspace around home is too small: motor angles home +- {EXCITATION_AMPLITUDE_RAD} rad leave it"
    near = tight(tr, pl)
    if near.any():
        at = np.round(corners[np.argmax(near)] * EXCITATION_AMPLITUDE_RAD, 3).tolist()
        return (f"the workspace around home is too small to excite: motor angles home +- {EXCITATION_AMPLITUDE_RAD} "
                f"rad come near a singularity (at offsets {at} rad)")
    return None
