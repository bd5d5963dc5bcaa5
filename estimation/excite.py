"""An excitation a controller can run: designed for the base parameters within the robot's
limits, sampled at the controller's rate, with the torques it should take, the condition
number, the std each base parameter is expected to get, and a check on the reference engine
under the PD drive that the limits hold where the robot will really go.

``deltabench excite`` writes it (reports/excitation_report.py).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from deltabench.engines.model import kinematics
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.scenario import FourierMotion
from deltabench.engines.registry import create, exact_engine, virtual_data_engine

from .base_model import BaseParameterModel
from .excitation import Limits, optimise
from .virtual import DEFAULT_COUNTS, DEFAULT_TORQUE_NOISE, SensorModel, VirtualExperiment

FIT_RATE_HZ = 40.0  # IDIM's decimated rate (twice its 20 Hz cutoff): the rows the std is counted on
SHRINK = 0.97  # the factor a motion's amplitudes are scaled by, repeatedly, until every limit holds


@dataclass
class Excitation:
    motion: FourierMotion
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray  # the description's inverse dynamics along the motion
    condition_number: float
    expected_std: list  # per base parameter: name, value, std, unit
    limits: Limits
    peaks: dict
    optimisation: dict  # the record of how it was found (excitation.json's field)
    unscaled: FourierMotion  # the optimiser's motion; ``motion`` is it times amplitude_scale
    torque_noise: float  # of the virtual experiment expected_std comes from, N m


def _scaled(m: FourierMotion, k: float) -> FourierMotion:
    return replace(m, a=tuple(tuple(k * v for v in r) for r in m.a), b=tuple(tuple(k * v for v in r) for r in m.b))


def _peaks(q, qd, qdd, tau, home) -> dict:
    return {"angle_rad": float(np.abs(q - home).max()), "velocity_rad_s": float(np.abs(qd).max()),
            "acceleration_rad_s2": float(np.abs(qdd).max()), "torque_Nm": float(np.abs(tau).max())}


def expected_std(desc: RobotDescription, motion, t, torque_noise: float, seed: int = 0) -> tuple[float, list]:
    """Condition number of the base-parameter design along the motion (columns scaled to unit
    norm, on IDIM's decimated samples), and the std each base parameter gets from IDIM on a
    virtual experiment of it: the exact engine under the sampled PD drive, the encoder's
    quantisation and ``torque_noise`` N m of white torque noise. (The white-noise formula
    sigma^2 (A'A)^-1 on the decimated rows promised 2 to 3 times the std the fit then gave:
    the low-pass leaves less than the raw noise on them.)"""
    from .idim import IDIM

    q, qd, qdd = motion.evaluate(t)
    bm = BaseParameterModel(desc)
    fp = create(exact_engine(), desc)
    sub = slice(None, None, max(1, int(round(1.0 / (FIT_RATE_HZ * float(np.median(np.diff(t))))))))
    A = bm.basis.design(fp.regressor(q[sub], qd[sub], qdd[sub])).reshape(-1, bm.count)
    s = np.linalg.svd(A / np.linalg.norm(A, axis=0), compute_uv=False)
    sensor = SensorModel(DEFAULT_COUNTS, torque_noise)
    meas, _ = VirtualExperiment(desc, motion=motion, duration=float(t[-1]), engine=exact_engine(), sensor=sensor,
                                seed=seed, rate_hz=1.0 / float(np.median(np.diff(t)))).run()
    fit = IDIM(description=desc).fit([meas])
    if fit.base is None:  # the default IDIM fits the base parameters: a base block is always there
        raise ValueError("the virtual experiment's fit has no base parameters")
    items = fit.base.base_parameters["items"]
    return float(s[0] / s[-1]), [{"name": it["name"], "value": float(v), "std": it["std"], "unit": u}
                                 for it, v, u in zip(items, bm.beta0, bm.basis.units())]


def design(desc: RobotDescription, limits: Limits, duration: float, rate_hz: float, seed: int = 0,
           starts: int = 2, maxiter: int = 150, torque_noise: float = DEFAULT_TORQUE_NOISE,
           progress=None) -> Excitation:
    """The optimised Fourier excitation (excitation.optimise with the limits as penalties),
    its amplitudes then scaled down until every limit holds on the whole trajectory at the
    controller's rate (the optimiser sees one period on a coarse grid, not the fade-in)."""
    res = optimise(None, desc, seed=seed, starts=starts, maxiter=maxiter, progress=progress, limits=limits)
    home = kinematics.home_angles(desc.geometry)
    fp = create(exact_engine(), desc)
    t = np.arange(int(round(duration * rate_hz)) + 1) / rate_hz
    scale = 1.0
    for _ in range(200):
        q, qd, qdd = _scaled(res.motion, scale).evaluate(t)
        if limits.excess(q, qd, qdd, fp.inverse_dynamics(q, qd, qdd), home) == 0.0:
            break
        scale *= SHRINK
    else:
        raise ValueError("no scaling of the optimised excitation holds the limits: are they reachable from home?")
    return rescaled(desc, res.motion, scale, t, limits, torque_noise, {
        "seed": seed, "starts": starts, "maxiter": maxiter, "evaluations": res.evaluations,
        "condition_number_optimised": res.condition_number,
        "condition_number_first_start": res.initial_condition_number, "torque_noise_Nm": torque_noise})


def rescaled(desc, motion: FourierMotion, scale: float, t, limits: Limits, torque_noise: float,
             optimisation: dict) -> Excitation:
    """The excitation of ``motion``'s amplitudes times ``scale``, sampled at ``t``."""
    m = _scaled(motion, scale)
    q, qd, qdd = m.evaluate(t)
    tau = create(exact_engine(), desc).inverse_dynamics(q, qd, qdd)
    cond, stds = expected_std(desc, m, t, torque_noise, optimisation["seed"])
    home = kinematics.home_angles(desc.geometry)
    return Excitation(m, t, q, qd, qdd, tau, cond, stds, limits, _peaks(q, qd, qdd, tau, home),
                      {**optimisation, "amplitude_scale": scale, "unscaled_motion": motion.describe()}, motion,
                      torque_noise)


def verified(desc, exc: Excitation, engine: str | None = None, rounds: int = 4, progress=None):
    """(excitation, its run) with the limits held where the robot really goes: where the PD
    drive's tracking takes a peak over its limit, the amplitudes shrink by the overshoot and
    the run is repeated (at most ``rounds`` times; the last run is returned either way).
    ``engine``: default the engine that stands in for the robot (the reference DAE)."""
    engine = engine or virtual_data_engine()
    for _ in range(rounds):
        run = verify(desc, exc, engine, progress)
        if run["ok"]:
            break
        lim = exc.limits.to_dict()
        over = max(run["peaks"][k] / lim[k] for k in run["peaks"])
        exc = rescaled(desc, exc.unscaled, exc.optimisation["amplitude_scale"] * SHRINK / over, exc.t, exc.limits,
                       exc.torque_noise, exc.optimisation)
    return exc, run


def verify(desc: RobotDescription, exc: Excitation, engine: str, progress=None) -> dict:
    """The excitation run under the PD drive (the virtual experiments' sampled drive, encoder
    quantisation included) on ``engine`` (the one that stands in for the robot): what the
    robot really does with it, its true angles, velocities and torques against the limits."""
    rate = 1.0 / float(np.median(np.diff(exc.t)))
    exp = VirtualExperiment(desc, motion=exc.motion, duration=float(exc.t[-1]), engine=engine, rate_hz=rate)
    traj = create(engine, desc).run(exp.scenario(), progress=progress)
    home = kinematics.home_angles(desc.geometry)
    peaks = {"angle_rad": float(np.abs(traj.q - home).max()), "velocity_rad_s": float(np.abs(traj.qd).max()),
             "torque_Nm": float(np.abs(traj.tau).max())}
    lim = exc.limits.to_dict()
    held = {k: v <= lim[k] for k, v in peaks.items()}
    qref, _, _ = exc.motion.evaluate(traj.t)
    err = traj.q - qref
    return {"engine": engine, "drive": exp.scenario().drive.describe(), "peaks": peaks, "limits_held": held,
            "ok": all(held.values()),
            "tracking_error_rad": {"rms": float(np.sqrt(np.mean(err ** 2))), "max": float(np.abs(err).max())}}
