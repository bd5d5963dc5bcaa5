"""Sensor faults, channel by channel, before any fit: what a broken shield, a frozen reading,
a drive at its limit or a channel logged late does to a log that is otherwise well formed.

Each check compares a channel with its two siblings (the other motors' angles, or torques);
all but the time shift need no model of the robot's motion:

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
               whole log, which `diagnose` names as time_delay). Without them: a lag per
               channel fitted with the rigid-body model's base parameters and the joints'
               friction (a torque's lag enters as d dtau/dt, an angle's as d times the
               model's derivative along its time shift: linear, so one least squares gives
               all six), each against the mean of its siblings, with its Newey-West std;
               refused beyond SHIFT_SIGMA std and SHIFT_MIN_SAMPLES; a motion too slow to time
               the channels to that is said, with the std it reached.

An encoder that wraps is unwrapped when the file is read (measurement.load), with a note.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from deltabench.engines.model import base_parameters as bp

from . import uncertainty
from .prepared import DEFAULT_CUTOFF_HZ, Prepared

NOISY_RATIO = 10.0  # a channel's high-frequency rms over its siblings' that is a fault
NOISE_FLOOR = {"q": 1e-5, "tau": 1e-2}  # rad, N m: below it high-frequency content is no fault
STUCK_TORQUE_S = 0.05  # s of one repeated torque value
STUCK_ANGLE_S = 0.5  # s of one repeated angle value (an encoder at rest may repeat its count)
SATURATED_FRACTION = 0.005  # of the samples held at an extreme in runs
SATURATED_RUN = {"q": 0.1, "tau": 0.003}  # s: the shortest run at an extreme that counts
SHIFT_SEARCH = 20  # samples searched each way for a joint's lag against its PD law
SHIFT_MATCH = 0.5  # correlation of a torque with its PD law below which its lag is not known
SHIFT_SIGMA = 6.0  # std off zero of a channel's relative lag that is a fault (clean logs: |z| <= 4.0)
SHIFT_MIN_SAMPLES = 0.5  # the smallest relative lag refused: one channel's torque held half a sample
SHIFT_WINDOW_S = 60.0  # s of a longer log timed (its middle): the lag of a channel is the log's
SHIFT_FRICTION = ("b1", "b2", "b3", "fc1", "fc2", "fc3")  # a joint's viscous friction looks like a lag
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


def shifted(meas, lags: np.ndarray | None = None) -> list[tuple[str, str]]:
    """(channel, what was measured) of a joint whose angle and torque are logged at another
    time than the other joints' (both others agreeing on their lag); ``lags``: pd_lags(meas)
    when the caller has them."""
    lags = pd_lags(meas) if lags is None else lags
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


def model_lags(meas, description, cutoff_hz: float = DEFAULT_CUTOFF_HZ) -> tuple[np.ndarray, np.ndarray]:
    """(lags, cov): the time (s) by which each channel is logged late, tau1..tau3 then q1..q3,
    fitted with the description's base parameters and the joints' friction free (only the
    model's form matters, not its values) on the middle SHIFT_WINDOW_S of the log, and their
    Newey-West covariance. Rows are weighted by each motor's own residual (a noisy torque
    times only itself). A lag common to every channel is not determined: only the relative
    lags (relative_lags) mean something."""
    if meas.t[-1] - meas.t[0] > SHIFT_WINDOW_S:
        mid = 0.5 * (meas.t[0] + meas.t[-1])
        lo, hi = np.searchsorted(meas.t, [mid - 0.5 * SHIFT_WINDOW_S, mid + 0.5 * SHIFT_WINDOW_S])
        meas = meas.sliced(slice(int(lo), int(hi)), f"{meas.path}[middle {SHIFT_WINDOW_S:g} s]")
    prep = Prepared(meas, cutoff_hz, "instant", None)
    basis = bp.for_description(description)
    geometry, gravity = description.geometry, description.gravity_vector()

    def model(motion=None):
        return np.concatenate([basis.design(prep.columns(list(basis.columns), geometry, gravity, motion)),
                               prep.columns(list(SHIFT_FRICTION), geometry, gravity, motion)], axis=-1)

    X = model()
    # a torque logged d late: tau_log(t) = tau(t - d) ~ tau_log + ... so tau = tau_log + d dtau/dt
    dtau = np.gradient(signal.sosfiltfilt(prep.sos, meas.tau, axis=0), prep.t, axis=0)[prep.idx]
    lag_tau = np.zeros(X.shape[:2] + (3,))
    for j in range(3):
        lag_tau[:, j, j] = -dtau[:, j]
    M = np.concatenate([X, lag_tau], axis=-1)
    y, w = prep.tau, np.ones(3)
    for _ in range(2):  # unweighted, then each motor by its own residual
        sol = _wls(M, y, w)
        w = 1.0 / np.maximum(np.sqrt(np.mean((y - M @ sol) ** 2, axis=0)), 1e-12)
    # an angle logged late moves every motor's torque: d model / d (its time shift) along the
    # parameters just fitted, by central differences
    theta, eps = sol[: X.shape[-1]], 1e-4
    lag_q = np.zeros(X.shape[:2] + (3,))
    for j in range(3):
        ends = []
        for e in (eps, -eps):
            q, qd, qdd = (np.array(x) for x in prep.motion.evaluate(prep.t_fit))
            moved = prep.motion.evaluate(prep.t_fit + e)
            q[:, j], qd[:, j], qdd[:, j] = (x[:, j] for x in moved)
            ends.append(model((q, qd, qdd)) @ theta)
        lag_q[:, :, j] = (ends[0] - ends[1]) / (2 * eps)
    M = np.concatenate([M, lag_q], axis=-1)
    sol = _wls(M, y, w)
    Mw, r = (M * w[None, :, None]).reshape(-1, M.shape[-1]), ((y - M @ sol) * w).reshape(-1)
    an = uncertainty.analyse(Mw, r, [f"p{i}" for i in range(M.shape[-1])], sol, n_samples=len(prep.idx))
    return sol[-6:], np.asarray(an.cov, float)[-6:, -6:]


def _pair(lags: np.ndarray, cov: np.ndarray, j: int, k: int) -> tuple[float, float]:
    """The lag of channel j behind channel k, and its std."""
    return float(lags[j] - lags[k]), float(np.sqrt(max(cov[j, j] + cov[k, k] - 2 * cov[j, k], 0.0)))


def _apart(lags: np.ndarray, cov: np.ndarray, j: int, k: int, rate: float) -> bool:
    """Channels j and k logged at times that differ beyond SHIFT_SIGMA std and SHIFT_MIN_SAMPLES."""
    d, s = _pair(lags, cov, j, k)
    return abs(d) * rate >= SHIFT_MIN_SAMPLES and abs(d) > SHIFT_SIGMA * s


def model_shifted(meas, description, cutoff_hz: float = DEFAULT_CUTOFF_HZ) -> tuple[list[tuple[str, str]], str]:
    """((channel, what was measured) of each channel logged at another time than its two
    siblings (which agree with each other), or of all three when no two agree, by the
    rigid-body model; a note when the motion cannot time the channels to SHIFT_MIN_SAMPLES,
    else "")."""
    lags, cov = model_lags(meas, description, cutoff_hz)
    rate = meas.sample_rate_hz
    out, worst = [], 0.0
    for g, names in enumerate((CHANNELS["tau"], CHANNELS["q"])):
        d, C = lags[3 * g: 3 * g + 3], cov[3 * g: 3 * g + 3, 3 * g: 3 * g + 3]
        apart = {(j, k) for j in range(3) for k in range(3) if j != k and _apart(d, C, j, k, rate)}
        for j, name in enumerate(names):
            k, m = (x for x in range(3) if x != j)
            if (j, k) in apart and (j, m) in apart:
                w = np.array([-0.5 if x != j else 1.0 for x in range(3)])
                rel, std = float(w @ d) * rate, float(np.sqrt(max(w @ C @ w, 0.0))) * rate
                siblings = f"{names[k]} and {names[m]}" + (", which agree" if (k, m) not in apart else
                                                           " (no two of the three agree)")
                out.append((name, f"{name} is logged {rel:+.2f} +- {std:.2f} samples ({1e3 * rel / rate:+.3g} ms) late "
                                  f"against {siblings} (a lag per channel fitted with the rigid-body model)"))
        worst = max([worst] + [_pair(d, C, j, k)[1] * rate for j in range(3) for k in range(j)])
    note = "" if out or worst * SHIFT_SIGMA <= SHIFT_MIN_SAMPLES else (
        f"the motion times the channels against each other only to +- {worst:.2g} samples "
        f"({1e3 * worst / rate:.2g} ms, the rigid-body model's lag per channel): a channel up to "
        f"{SHIFT_SIGMA * worst:.2g} samples off its siblings could pass; a faster excitation times them")
    return out, note


def _wls(M, y, w):
    """Least squares of y ~ M p, each motor's rows weighted by w."""
    return np.linalg.lstsq((M * w[None, :, None]).reshape(-1, M.shape[-1]), (y * w).reshape(-1), rcond=None)[0]
