"""Sensor faults, channel by channel, before any fit: what a broken shield, a frozen reading,
a drive at its limit or a channel logged late does to a log that is otherwise well formed.

Each check compares a channel with its two siblings (the other motors' angles, or torques),
so it needs no model of the robot's motion (the time shift, the drive's law only):

    noisy      a channel's content above a tenth of the sample rate against its siblings'
               (a torque: a warning, since every fit weights each motor by its own noise; an
               angle: a refusal, since the filters and the spline differentiate it)
    stuck      the longest run of one repeated value (a real reading dithers: a torque is
               never exactly constant for STUCK_TORQUE_S, an encoder in motion not for
               STUCK_ANGLE_S)
    saturated  flat tops: samples held at the channel's own extreme in runs, the signature of
               a reading clipped at a limit
    shifted    when the log has the drive's reference and gains: the lag, in whole samples,
               between each motor's torque and the PD law along its own logged angle and
               reference, against the other motors' (the law holds sample by sample, encoder
               jitter included, so the lag is exact; a lag common to all is a delay of the
               whole log, which `diagnose` names as time_delay). Without them: not checked.

An encoder that wraps is unwrapped when the file is read (measurement.load), with a note.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

NOISY_RATIO = 10.0  # a channel's high-frequency rms over its siblings' that is a fault
NOISE_FLOOR = {"q": 1e-5, "tau": 1e-2}  # rad, N m: below it high-frequency content is no fault
STUCK_TORQUE_S = 0.05  # s of one repeated torque value
STUCK_ANGLE_S = 0.5  # s of one repeated angle value (an encoder at rest may repeat its count)
SATURATED_FRACTION = 0.005  # of the samples held at an extreme in runs
SATURATED_RUN = {"q": 0.1, "tau": 0.003}  # s: the shortest run at an extreme that counts
SHIFT_SEARCH = 20  # samples searched each way for a joint's lag against its PD law
SHIFT_MATCH = 0.5  # correlation of a torque with its PD law below which its lag is not known
CHANNELS = {"q": ("q1", "q2", "q3"), "tau": ("tau1", "tau2", "tau3")}


def high_frequency_rms(x: np.ndarray, rate_hz: float) -> np.ndarray:
    """Per column: the rms of what is above a tenth of the sample rate."""
    sos = signal.butter(4, 0.1 * rate_hz, fs=rate_hz, output="sos")
    return np.sqrt(np.mean((x - signal.sosfiltfilt(sos, x, axis=0)) ** 2, axis=0))


def noisy(meas) -> list[tuple[str, str, bool]]:
    """(channel, what was measured, refused?) of every channel far noisier than its siblings."""
    out = []
    for group, x in (("q", meas.q), ("tau", meas.tau)):
        hf = high_frequency_rms(x, meas.sample_rate_hz)
        for i, name in enumerate(CHANNELS[group]):
            siblings = float(np.median(np.delete(hf, i)))
            ratio = hf[i] / max(siblings, NOISE_FLOOR[group] / NOISY_RATIO)
            if ratio > NOISY_RATIO and hf[i] > NOISE_FLOOR[group]:
                unit = "rad" if group == "q" else "N m"
                out.append((name, f"{name}'s content above {0.1 * meas.sample_rate_hz:g} Hz is {hf[i]:.3g} {unit} "
                                  f"rms, {ratio:.0f} x its siblings' ({siblings:.3g})", group == "q"))
    return out


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of every run of True."""
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return list(zip(starts.tolist(), (ends - starts).tolist()))


def stuck(meas) -> list[tuple[str, str]]:
    """(channel, what was measured) of every channel that repeats one value too long."""
    out = []
    rate = meas.sample_rate_hz
    for group, x, limit in (("q", meas.q, STUCK_ANGLE_S), ("tau", meas.tau, STUCK_TORQUE_S)):
        for i, name in enumerate(CHANNELS[group]):
            runs = _runs(np.diff(x[:, i]) == 0.0)
            start, length = max(runs, key=lambda r: r[1], default=(0, 0))
            if (length + 1) / rate >= limit:
                out.append((name, f"{name} holds {x[start, i]:.6g} for {(length + 1) / rate:.3g} s from "
                                  f"t = {meas.t[start]:.6g} s (a live reading is never that still: at most "
                                  f"{limit:g} s)"))
    return out


def saturated(meas) -> list[tuple[str, str]]:
    """(channel, what was measured) of every channel with flat tops at its own extreme."""
    out = []
    rate = meas.sample_rate_hz
    for group, x in (("q", meas.q), ("tau", meas.tau)):
        shortest = max(3, int(np.ceil(SATURATED_RUN[group] * rate)))
        for i, name in enumerate(CHANNELS[group]):
            col = x[:, i]
            span = float(np.ptp(col)) or 1.0
            for side, extreme in (("upper", col.max()), ("lower", col.min())):
                held = sum(n for _, n in _runs(np.abs(col - extreme) <= 1e-9 * span) if n >= shortest)
                if held >= max(shortest, SATURATED_FRACTION * meas.n):
                    out.append((name, f"{name} is held at its {side} extreme {extreme:.6g} for {held} samples "
                                      f"({100 * held / meas.n:.2g} % of the file) in runs of {shortest} or more: "
                                      "a reading clipped at a limit"))
    return out


def pd_lags(meas) -> np.ndarray | None:
    """Per joint, the lag in samples (positive: the torque logged late) at which the logged
    torque best matches kp (qref - q) - kd qd along the logged angle and reference, both
    high-passed above a twentieth of the sample rate, where the drive's answer to the encoder's
    counts is all there is; NaN for a joint whose best match correlates below SHIFT_MATCH (a
    noisy channel hides its lag: it is named as noisy instead); None without a PD controller
    or qref."""
    c = meas.controller
    if not c or c.get("type") != "pd" or meas.qref is None or meas.n < 8 * SHIFT_SEARCH:
        return None
    rate = meas.sample_rate_hz
    law = np.asarray(c["kp"], float) * (meas.qref - meas.q) - np.asarray(c["kd"], float) * np.gradient(
        meas.q, meas.t, axis=0)
    hp = signal.butter(4, 0.05 * rate, btype="highpass", fs=rate, output="sos")
    a, b = signal.sosfiltfilt(hp, meas.tau, axis=0), signal.sosfiltfilt(hp, law, axis=0)
    k = SHIFT_SEARCH
    inner = slice(k, meas.n - k)
    lags = []
    for j in range(3):
        cc = np.array([np.dot(a[inner, j], np.roll(b[:, j], s)[inner]) for s in range(-k, k + 1)])
        best = int(np.argmax(cc))
        rho = cc[best] / max(np.linalg.norm(a[inner, j]) * np.linalg.norm(b[inner, j]), 1e-300)
        lags.append(best - k if rho >= SHIFT_MATCH else np.nan)
    return np.array(lags, float)


def shifted(meas) -> list[tuple[str, str]]:
    """(channel, what was measured) of a joint whose angle and torque are logged at another
    time than the other joints' (both others agreeing on their lag)."""
    lags = pd_lags(meas)
    if lags is None:
        return []
    out = []
    for j in range(3):
        others = np.delete(lags, j)
        if np.isfinite(lags).all() and others[0] == others[1] != lags[j]:
            n, m = int(lags[j]), int(others[0])
            out.append((f"tau{j + 1}", f"joint {j + 1}'s torque matches its PD law along q{j + 1}, qref{j + 1} "
                                       f"{n} samples apart, the other joints' {m}: q{j + 1} or tau{j + 1} is "
                                       f"logged {n - m:+d} samples off"))
    return out
