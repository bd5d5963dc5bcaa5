"""Measurements made ready for inverse dynamics (the IDIM processing, shared by the IDIM
fit, the diagnosis and validation): a zero-phase low-pass of the encoder angles and of the
torques ("parallel filtering"), derivatives from a quintic spline through the filtered
angles, the half-sample shift of a held torque, decimation to the filter's Nyquist rate;
and the drive torques of any engine along the filtered motion.

Why each step: see estimation/idim.py.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from deltabench.engines.model import parameters as registry
from deltabench.engines.model import regressor
from deltabench.engines.model.description import DynamicParameters
from deltabench.engines.model.effects import COULOMB_VELOCITY_SCALE, coulomb_friction, joint_array_torque
from deltabench.engines.model.engine import InverseDynamics, Refinable
from deltabench.engines.model.scenario import Kinematic, SampledMotion, Scenario

from .measurement import Measurement

DEFAULT_CUTOFF_HZ = 20.0
FILTER_ORDER = 4
SIGN_VELOCITY_CUTOFF_HZ = 100.0  # velocity whose sign is taken: above the motion, below the jitter
# regressors kept (by gravity vector): one; a diagnosis model keeps its own base point's
# (effect_model.MOTION_CACHE), so a tilt's trials need no second one here (an hour of data:
# 140 MB each)
GRAVITY_CACHE = 1


def torque_timing(meas: Measurement, setting: str) -> str:
    if setting != "auto":
        return setting
    ctrl = meas.controller or {}
    return "zoh" if ctrl.get("type") == "pd" else "instant"


class Prepared:
    """One file made ready for inverse dynamics: filtered motion and torque at the samples
    used by the fit."""

    def __init__(self, meas: Measurement, cutoff_hz: float, timing: str, trim_s: float | None):
        self.meas = meas
        rate = meas.sample_rate_hz
        if not cutoff_hz < 0.5 * rate:
            raise ValueError(f"{meas.path}: cutoff {cutoff_hz} Hz is not below the Nyquist rate "
                             f"{0.5 * rate} Hz of the data")
        Ts = 1.0 / rate
        self.sos = sos = signal.butter(FILTER_ORDER, cutoff_hz, fs=rate, output="sos")
        qf = signal.sosfiltfilt(sos, meas.q, axis=0)
        tf = signal.sosfiltfilt(sos, meas.tau, axis=0)
        self.shift = 0.5 * Ts if timing == "zoh" else 0.0
        t = meas.t - meas.t[0]
        self.motion = SampledMotion(t, qf, shift=self.shift, label=f"filtered encoder of {meas.path}")
        step = max(1, int(np.floor(rate / (2.0 * cutoff_hz))))
        trim = trim_s if trim_s is not None else max(0.1, 3.0 / cutoff_hz)
        lo, hi = int(np.ceil(trim * rate)), len(t) - int(np.ceil(trim * rate)) - 1
        if hi - lo < 10 * step:
            raise ValueError(f"{meas.path}: {meas.n} samples are too few for a {cutoff_hz} Hz filter "
                             f"(trim {trim} s at each end)")
        self.idx = np.arange(lo, hi, step)
        self.t = t
        self.t_fit = t[self.idx]
        self.q, self.qd, self.qdd = self.motion.evaluate(self.t_fit)
        self.tau = tf[self.idx]
        self.rate, self.timing, self.step, self.cutoff_hz = rate, timing, step, cutoff_hz
        self._sign: np.ndarray | None = None
        self._Y: dict[tuple, np.ndarray] = {}


    def coulomb_sign(self) -> np.ndarray:
        """tanh(qd / scale) of the measured velocity through the same zero-phase filter as the
        torque, at the fit samples (held-torque shift included): the Coulomb column. The sign
        is taken before filtering (a filtered square wave is not the sign of the filtered
        velocity: without this a 1.5 N m Coulomb friction left 0.27 N m where the floor is 0.03)."""
        if self._sign is None:
            m = self.meas
            sos_v = signal.butter(2, min(SIGN_VELOCITY_CUTOFF_HZ, 0.4 * self.rate), fs=self.rate, output="sos")
            qd = np.gradient(signal.sosfiltfilt(sos_v, m.q, axis=0), self.t, axis=0)
            sf = signal.sosfiltfilt(self.sos, np.tanh(qd / COULOMB_VELOCITY_SCALE), axis=0)
            self._sign = np.column_stack([np.interp(self.t_fit + self.shift, self.t, sf[:, i]) for i in range(3)])
        return self._sign

    def standard_regressor(self, geometry, gravity) -> np.ndarray:
        """Y (S, 3, 40) at the fit samples (the last GRAVITY_CACHE gravity vectors' kept)."""
        key = tuple(np.round(np.asarray(gravity, float), 15))
        if key not in self._Y:
            if len(self._Y) >= GRAVITY_CACHE:
                self._Y.pop(next(iter(self._Y)))
            self._Y[key] = regressor.standard_regressor(self.q, self.qd, self.qdd, geometry, gravity)
        return self._Y[key]

    def columns(self, names, geometry, gravity, motion=None) -> np.ndarray:
        """(S, 3, n) regressor over standard and linear joint-effect parameter names at the fit
        samples, or along ``motion`` = (q, qd, qdd) there (an encoder offset, a delay), the
        Coulomb columns from the filtered sign."""
        std = registry.standard_names()
        if motion is None:
            Y = self.standard_regressor(geometry, gravity)
            qd, qdd = self.qd, self.qdd
        else:
            q, qd, qdd = motion
            Y = regressor.standard_regressor(q, qd, qdd, geometry, gravity)
        # filled column by column: a list of (S, 3) columns stacked held the regressor twice, and
        # an hour's 144 000 fit samples made those a heap of 3.5 MB pieces the process kept
        out = np.zeros(Y.shape[:2] + (len(names),))
        for k, n in enumerate(names):
            if n in std:
                out[:, :, k] = Y[:, :, std.index(n)]
            elif n.startswith("fc"):
                j = registry.parameter(n).slot
                out[:, j, k] = self.coulomb_sign()[:, j]
            else:
                out[:, :, k] = regressor.joint_effect_column(n, qd, qdd)
        return out

    def torques(self, dp: DynamicParameters, geometry) -> np.ndarray:
        """Drive torques (S, 3) of dynamic parameters at the fit samples: the model side of
        tau = Y(q) p, the joint effects with the filtered Coulomb sign."""
        sign = self.coulomb_sign() if np.any(coulomb_friction(dp.joint)) else 0.0
        return self.standard_regressor(geometry, dp.gravity) @ dp.pi + joint_array_torque(dp.joint, self.qd, self.qdd,
                                                                                         sign)

def engine_torques(engine, prep: Prepared) -> np.ndarray:
    """Drive torques (S, 3) of the engine's current description along the prepared (filtered)
    motion at the fit samples: vectorised inverse dynamics where the engine has it, else a
    kinematically driven run."""
    if isinstance(engine, InverseDynamics):
        return engine.inverse_dynamics(prep.q, prep.qd, prep.qdd)
    # A kinematically driven run does not depend on its future: it stops one output interval
    # after the last fit sample (Exudyn's last sample of a run differs by 2e-9 N m) and returns
    # the coarsest grid that holds every fit sample and keeps the engine's steps. Against the
    # full-rate run to the end of the file (0.6 and 2 s of table3 data at 1 kHz): pybullet and
    # Exudyn bitwise equal, the reference DAE within 3e-12 N m (its steps between samples are
    # its own); 1.3-1.6x faster on pybullet and Exudyn, 4-5x on the reference.
    stride = output_stride(engine, prep)
    # the grid is k / rate, as the fit's samples are counted
    n_end = min(int(prep.idx[-1]) + stride, len(prep.t) - 1)
    n_end -= n_end % stride
    sc = Scenario("along_measured_motion", n_end / prep.rate, Kinematic(prep.motion), output_rate_hz=prep.rate / stride)
    return engine.run(sc).tau[prep.idx // stride]


def output_stride(engine, prep: Prepared) -> int:
    """Every how many samples an engine run along the prepared motion needs to return one: the
    largest that divides the first fit index and the decimation (so the grid holds every fit
    sample), and 1 for an engine of fixed step (Refinable) unless a sample interval is a whole
    number of its steps -- it splits each output interval into round(Ts / step) steps, which a
    longer interval would change (at 1 kHz, 0.5 ms and 1 ms steps: unchanged)."""
    stride = math.gcd(int(prep.idx[0]), int(prep.step))
    if stride > 1 and isinstance(engine, Refinable):
        per_sample = 1.0 / (prep.rate * engine.step)
        if abs(per_sample - round(per_sample)) > 1e-9 * per_sample:
            return 1
    return stride
