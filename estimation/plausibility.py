"""Plausibility of measured data before any fit: the checks every verb that reads
measurements runs, and what a refusal says.

A file can be well formed (measurement.py) and still not be a D3S-800 log in the contract's
units: angles in degrees, torques in mN m or with the wrong sign, a robot standing still, a
few hundred samples. Fitting such a file gives numbers, not answers. Each check here states
what it measured, the plausible range and the likely cause; a file that fails is refused
unless the user forces it, and then the failures go into the outputs as warnings.

Checks (per file):
    sampling      uniform time steps (the filters and the drive model assume it)
    samples       enough for the method (the zero-phase filter's trim at both ends and ten
                  decimated samples between, or the replay's fade-in)
    workspace     every sample's angles reach a platform position (forward kinematics) away
                  from singularities, within ANGLE_RANGE of home
    motion        every motor moves (std of its angle above MIN_MOTION): nothing is
                  identifiable from a robot at rest
    gravity       the static part of the torque has the sign and order of the gravity load
                  the description predicts along the measured motion (the least-squares
                  scale between them in GRAVITY_SCALE)
    excitation    the base-parameter design along the motion is not rank deficient
                  (condition number below MAX_CONDITION)
    sensor:CH     per channel (estimation/sensor_faults.py): noisy against its siblings,
                  stuck, saturated, or shifted in time against the other joints (by the
                  drive's law where the log has it, else by the rigid-body model once the
                  excitation passed); a refusal naming the channel, or, for a noisy torque
                  (each fit weights each motor by its own noise), a warning with the
                  measured figure in the outputs; sensor:timing says how finely a slow
                  motion times the channels
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from deltabench.engines.model import base_parameters as bp
from deltabench.engines.model import kinematics, regressor

from . import sensor_faults
from .measurement import Measurement, MeasurementError

ANGLE_RANGE = 1.2  # rad from home: the arms' mechanical travel is well inside this
MIN_MOTION = 2e-3  # rad, std of a motor angle: below it the log is a robot at rest
GRAVITY_SCALE = (0.3, 3.0)  # logged static torque / the description's gravity load
MAX_CONDITION = 1e10  # of the scaled base-parameter design (random excitations: 1e5-1e7)
UNIFORM_SAMPLING = 1e-3  # largest relative deviation of a time step from the median
LOWPASS_HZ = 2.0  # the "static part" of a torque: what is below this
STATIC_SAMPLES = 200_000  # samples of the static-torque check (_static_torque_scale)


class ImplausibleData(MeasurementError):
    """Data that fail a plausibility check: names the file, each check, its value, the
    plausible range and the likely cause."""

    def __init__(self, path, failed):
        self.failed = failed
        lines = "; ".join(c.line() for c in failed)
        super().__init__(f"{path}: implausible data: {lines} (use --force to go on anyway; the warnings are "
                         "recorded in the outputs)")


@dataclass
class Check:
    name: str
    value: str
    plausible: str
    ok: bool
    cause: str = ""

    def line(self) -> str:
        return f"{self.name} {self.value} (plausible: {self.plausible})" + (f": {self.cause}" if self.cause else "")

    def to_dict(self) -> dict:
        return {"check": self.name, "value": self.value, "plausible": self.plausible, "ok": self.ok,
                "cause": self.cause}


def min_samples(method: str, rate_hz: float, cutoff_hz: float = 20.0) -> int:
    """Samples a method needs at this rate: the IDIM filter (prepared.Prepared) trims
    max(0.1 s, 3 / cutoff) at each end and fits at least ten decimated samples between; a
    replay (output error) needs as much to be compared with the same noise model."""
    trim = int(np.ceil(max(0.1, 3.0 / cutoff_hz) * rate_hz))
    step = max(1, int(np.floor(rate_hz / (2.0 * cutoff_hz))))
    return 2 * trim + 10 * step + 2


def _static_torque_scale(meas: Measurement, description) -> tuple[float, float, float]:
    """(k, |gravity load| rms, variation ratio): the least-squares scale k with tau_static ~
    k g(q), both low-passed at LOWPASS_HZ, and how much the static torque varies along the
    motion against how much the gravity load does (0 for a constant torque)."""
    rate = meas.sample_rate_hz
    sos = signal.butter(2, min(LOWPASS_HZ, 0.2 * rate), fs=rate, output="sos")
    q = signal.sosfiltfilt(sos, meas.q, axis=0) if meas.n > 15 else meas.q
    tau = signal.sosfiltfilt(sos, meas.tau, axis=0) if meas.n > 15 else meas.tau
    # every stride-th sample of a long log: the signals are low-passed at LOWPASS_HZ, which
    # STATIC_SAMPLES over an hour still sample at 55 Hz, and an hour's regressor at every
    # sample would be 3.5 GB (a log up to 200 s keeps all its samples)
    stride = max(1, meas.n // STATIC_SAMPLES)
    q, tau = q[::stride], tau[::stride]
    z = np.zeros_like(q)
    Y = regressor.standard_regressor(q, z, z, description.geometry, description.gravity_vector())
    g = Y @ description.standard_parameters()
    den = float(np.sum(g * g))
    gv, tv = np.std(g, axis=0), np.std(tau, axis=0)
    var = float(np.min(tv / np.maximum(gv, 1e-12)))
    return (float(np.sum(tau * g)) / den if den > 0 else 0.0), float(np.sqrt(den / g.size)), var


def _torque_cause(meas: Measurement, k: float, g_rms: float, var: float) -> str:
    """The likely cause of a static torque that is not the gravity load (``k``: its scale)."""
    lo, hi = GRAVITY_SCALE
    amp = float(np.sqrt(np.mean(meas.tau ** 2)))
    if amp < 1e-3 * g_rms:
        return "torques are (nearly) zero: the torque columns are not logged?"
    if -hi <= k <= -lo:
        return "torques have the wrong sign: the contract's tau is the drive torque on the arm, positive down"
    if 300 <= k <= 3000:
        return "torques look like mN m: load with --torque-unit mNm"
    if 3e-4 <= k <= 3e-3:
        return "torques look like kN m: load with --torque-unit kNm"
    if abs(k) < lo or var < lo:
        return "the torque does not follow the gravity load along the motion (constant, or another signal?)"
    return "the static torque is not of the gravity load's size: another robot or a gear ratio missing?"


def _excitation_condition(meas: Measurement, description, cutoff_hz: float) -> float:
    """Condition number of the column-normalised base-parameter design along the low-passed
    motion (about 400 samples; infinite where a sample is out of reach)."""
    sub = slice(None, None, max(1, meas.n // 400))
    rate = meas.sample_rate_hz
    sos = signal.butter(4, min(cutoff_hz, 0.4 * rate), fs=rate, output="sos")
    qf = signal.sosfiltfilt(sos, meas.q, axis=0)
    qd = np.gradient(qf, meas.t, axis=0)
    qdd = np.gradient(qd, meas.t, axis=0)
    basis = bp.for_description(description)
    try:
        Y = regressor.regressor(basis.columns, qf[sub], qd[sub], qdd[sub], description.geometry,
                                description.gravity_vector())
        A = basis.design(Y).reshape(-1, basis.count)
        A = A / np.maximum(np.linalg.norm(A, axis=0), 1e-300)
        s = np.linalg.svd(A, compute_uv=False)
        return float(s[0] / max(s[-1], 1e-300))
    except kinematics.KinematicsError:
        return np.inf


def _sensor_checks(meas: Measurement, lags) -> list[Check]:
    """The channel checks that need no model: noisy, stuck, saturated, and shifted against the
    drive's law (its per-joint ``lags``, sensor_faults.pd_lags)."""
    out = [Check(f"sensor:{ch}", what, f"within {sensor_faults.NOISY_RATIO:g} x its siblings", not refused,
                 "a noisy encoder: the filters and the spline differentiate it; check its cable and shield"
                 if refused else "a noisy torque reading (a broken shield?): the fits weight this motor by its "
                 "own noise, so its information is that much smaller")
           for ch, what, refused in sensor_faults.noisy(meas)]
    out += [Check(f"sensor:{ch}", what, "a live reading", False, "a frozen channel: the sensor or its logging "
                  "stopped") for ch, what in sensor_faults.stuck(meas)]
    out += [Check(f"sensor:{ch}", what, "no flat tops", False, "a saturated channel: the logged value is not "
                  "the robot's beyond its limit") for ch, what in sensor_faults.saturated(meas)]
    out += [Check(f"sensor:{ch}", what, "every joint on one clock", False, "a channel shifted in time: log "
                  "every channel on one clock") for ch, what in sensor_faults.shifted(meas, lags)]
    return out


def _model_shift_checks(meas: Measurement, description, cutoff_hz: float) -> list[Check]:
    """The time shift of a log without the drive's law, against the rigid-body model: a
    refusal per channel off, or a note of how finely the motion times them."""
    try:
        shifted, note = sensor_faults.model_shifted(meas, description, cutoff_hz)
    except (kinematics.KinematicsError, ValueError):
        return []  # the checks before say why a model cannot be fitted
    limit = (f"within {sensor_faults.SHIFT_SIGMA:g} std or {sensor_faults.SHIFT_MIN_SAMPLES:g} samples of its "
             "siblings")
    out = [Check(f"sensor:{ch}", what, limit, False, "a channel shifted in time: log every channel on one clock")
           for ch, what in shifted]
    if note:
        out.append(Check("sensor:timing", note, limit, True, "the channels' timing is checked only that far"))
    return out


def check(meas: Measurement, description, method: str = "idim", cutoff_hz: float = 20.0) -> list[Check]:
    """Every check of the module docstring on one file, in order; later checks are skipped
    when an earlier one makes them meaningless (no angles in reach: no gravity load)."""
    out = []
    dt = np.diff(meas.t)
    med = float(np.median(dt))
    dev = float(np.max(np.abs(dt / med - 1.0))) if dt.size else 0.0
    out.append(Check("sampling", f"time steps within {dev:.2g} of their median {med:.6g} s",
                     f"uniform within {UNIFORM_SAMPLING:g}", dev <= UNIFORM_SAMPLING,
                     "" if dev <= UNIFORM_SAMPLING else "irregular sampling: resample to a fixed rate first"))
    lags = sensor_faults.pd_lags(meas)  # the drive's law, where the log has it (None: the model's turn)
    out += _sensor_checks(meas, lags)
    need = min_samples(method, meas.sample_rate_hz, cutoff_hz)
    out.append(Check("samples", f"{meas.n}", f">= {need} for {method} at {meas.sample_rate_hz:g} Hz",
                     meas.n >= need, "" if meas.n >= need else
                     f"too short: at least {need / meas.sample_rate_hz:.2f} s of data are needed"))
    home = kinematics.home_angles(description.geometry)
    far = float(np.max(np.abs(meas.q - home)))
    in_reach = True
    try:
        tr, pl = kinematics.singularity_measures(meas.q, description.geometry)
        worst = float(min(tr.min() / kinematics.MIN_TRANSMISSION, pl.min() / kinematics.MIN_PLATFORM_MEASURE))
    except kinematics.KinematicsError:
        in_reach, worst = False, 0.0
    ok = in_reach and worst >= 1.0 and far <= ANGLE_RANGE
    cause = ""
    if not ok:
        deg = meas.q * np.pi / 180.0
        if np.max(np.abs(deg - home)) <= ANGLE_RANGE:
            cause = (f"angles look like degrees (as radians they span {np.ptp(meas.q):.3g}; in degrees "
                     f"{np.ptp(deg):.3g} rad): load with --angle-unit deg")
        else:
            cause = (f"angles outside the {description.robot_name}'s workspace: another robot, another zero or "
                     "encoder counts?")
    out.append(Check("workspace", f"largest |q - home| {far:.3g} rad, singularity margin {worst:.3g} x the limit"
                     + ("" if in_reach else ", some samples out of reach"),
                     f"within {ANGLE_RANGE} rad of home, margin >= 1", ok, cause))
    if not ok:
        return out
    motion = float(np.min(np.std(meas.q, axis=0)))
    moving = motion >= MIN_MOTION
    out.append(Check("motion", f"smallest angle std {motion:.3g} rad", f">= {MIN_MOTION:g} rad on every motor", moving,
                     "" if moving else "a motor does not move: nothing is identifiable from a robot at rest"))
    k, g_rms, var = _static_torque_scale(meas, description)
    lo, hi = GRAVITY_SCALE
    ok = lo <= k <= hi and (not moving or var >= lo)
    cause = "" if ok else _torque_cause(meas, k, g_rms, var)
    out.append(Check("gravity", f"static torque = {k:.3g} x the description's gravity load ({g_rms:.3g} N m rms), "
                     f"varying {var:.3g} x as much along the motion", f"{lo:g} to {hi:g}, and >= {lo:g}", ok, cause))
    if moving and meas.n >= need:
        cond = _excitation_condition(meas, description, cutoff_hz)
        ok = cond <= MAX_CONDITION
        out.append(Check("excitation", f"condition number {cond:.3g} of the base-parameter design",
                         f"<= {MAX_CONDITION:g}", ok, "" if ok else
                         "the motion does not excite every base parameter: a richer trajectory is needed"))
        if ok and lags is None:
            out += _model_shift_checks(meas, description, cutoff_hz)
    return out


def require(measurements, description, method: str = "idim", force: bool = False, cutoff_hz: float = 20.0) -> list:
    """Run the checks on every file; refuse (ImplausibleData) unless ``force``. Returns the
    warnings to record in the outputs (empty when every check passed)."""
    from .measurement import require_geometry

    warnings = []
    for m in measurements:
        require_geometry(m, description.geometry)  # not a plausibility question: --force does not pass it
        checks = check(m, description, method, cutoff_hz)
        failed = [c for c in checks if not c.ok]
        if failed and not force:
            raise ImplausibleData(m.path, failed)
        warnings += [{"file": m.path, **c.to_dict()} for c in failed]
        # passed with a word to say (a noisy torque): a warning with its figure, never silence
        warnings += [{"file": m.path, **c.to_dict()} for c in checks if c.ok and c.cause]
        warnings += [{"file": m.path, "check": "loading", "value": n, "plausible": "", "ok": True, "cause": ""}
                     for n in m.notes]
    return warnings
