"""Output error on a log of any length: the closed-loop replay split into segments, each
replayed on its own and reduced to a few small matrices, so memory does not grow with the
log and the segments run on local processes or a dask cluster.

Segment k >= 1 fits the samples [fit_start, stop) and is replayed from SETTLE_S earlier,
started from the measured state there (the reading, and the velocity of a local quadratic
fit); the replayed but unfitted settling window lets the drive's velocity filter and the
closed loop forget that start. Segment 0 starts where the whole replay starts (at rest), and
a segment's replay runs MARGIN samples past its last fitted one (the reference's quintic
spline is global: its value at a sample depends on neighbours, by 0.43^k at k samples). Every
sample is fitted once. Measured on the D3S-800 under its 4000 / 60 drive (fast path, the CAD
replaying a mismatched robot, tests/test_segments.py): a replay started mid-log differs from
the whole replay by 1e-6 rad after 0.5 s, 3e-10 rad after 1 s, 2e-13 rad after 1.5 s; at
SETTLE_S = 2 s the segments' residuals are the whole replay's to round-off.

Each segment returns, per fitted channel c of its unweighted Jacobian block J_c = Q_c R_c,
the factor R_c, z_c = Q_c^T r_c and r_c^T r_c, and the pieces of the Newey-West sum
(estimation/segmented_problem.py reduces the fit to them). A segment's Jacobian is also written
to a file the fit names (``SegmentTask.jac_file``): where the fit holds that Jacobian at its
next point, the worker reads it back and replays the point alone (one parameter set, not the
fourteen of a fresh Jacobian). This module is what a worker runs.
"""

from __future__ import annotations

import hashlib
import io
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import signal

from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.engine import ParameterSetSimulator
from deltabench.files import atomic_write_bytes
from deltabench.resources import peak_memory_bytes

from .measurement import Measurement
from .replay import Replay

SEGMENT_S = 60.0  # fitted seconds per segment
SETTLE_S = 2.0  # replayed before a segment and not fitted (the residual is the whole replay's after it)
MARGIN = 64  # samples replayed past a segment's last fitted one (0.43^64 = 3e-24)
VELOCITY_HALF_WINDOW = 10  # samples each side of a start for its velocity (quadratic fit)
LONG_LOG_S = 2 * SEGMENT_S  # "auto" segments a fit whose longest file is longer than this


@dataclass(frozen=True)
class Segment:
    """Samples [start, end) of file ``file`` are replayed; [fit_start, stop) are fitted."""

    file: int
    start: int
    fit_start: int
    stop: int
    end: int
    q0: tuple | None  # the measured start state (None: the whole replay's, at rest)
    qd0: tuple | None


def plan(meas: list[Measurement], segment_s: float = SEGMENT_S, settle_s: float = SETTLE_S) -> list[Segment]:
    """The segments of each file, in order; a file shorter than two segments is one."""
    out = []
    for f, m in enumerate(meas):
        n, rate = m.n, m.sample_rate_hz
        per, settle = max(int(round(segment_s * rate)), 1), int(round(settle_s * rate))
        bounds = list(range(0, n, per))
        if len(bounds) > 1 and n - bounds[-1] < per // 2:
            bounds.pop()  # a short last piece joins the one before
        for k, a in enumerate(bounds):
            b = bounds[k + 1] if k + 1 < len(bounds) else n
            if k == 0:
                out.append(Segment(f, 0, 0, b, min(b + MARGIN, n) if b < n else n, None, None))
                continue
            s = max(a - settle, VELOCITY_HALF_WINDOW)
            out.append(Segment(f, s, a, b, min(b + MARGIN, n) if b < n else n,
                               tuple(map(float, m.q[s])), tuple(map(float, start_velocity(m, s)))))
    return out


def start_velocity(m: Measurement, k: int) -> np.ndarray:
    """The motor velocities at sample k: slope of a quadratic fitted over +-VELOCITY_HALF_WINDOW
    samples (the encoder reading is quantised; the settling window absorbs what is left)."""
    w = VELOCITY_HALF_WINDOW
    lo, hi = max(k - w, 0), min(k + w + 1, m.n)
    dt = m.t[lo:hi] - m.t[k]
    return np.array([np.polyfit(dt, m.q[lo:hi, j], 2)[1] for j in range(3)])


def segment_measurement(m: Measurement, seg: Segment) -> Measurement:
    return m.sliced(slice(seg.start, seg.end), f"{m.path}[{seg.fit_start}:{seg.stop}]")


def fingerprint(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p.tobytes() if isinstance(p, np.ndarray) else pickle.dumps(p))
    return h.hexdigest()[:24]


# -- one segment ------------------------------------------------------------------------------
@dataclass
class SegmentTask:
    """Everything a worker needs for one segment at one point (picklable)."""

    index: int
    meas: Measurement  # the segment's samples (replayed part)
    seg: Segment
    cols: tuple
    engines: tuple  # (fitted engine spec, Jacobian engine spec): (name, settings, description)
    richardson: bool
    payload: object  # what the fitted engine is given at x
    jac_payloads: list | None  # at x_J and x_J + step_k e_k (None: residual only)
    jac_scale: np.ndarray | None  # d x / d p step factors: scale_k / step_k
    nlags: int
    stride: int  # every stride-th sample of the file goes into the report's series
    key: str = ""
    jac_file: str | None = None  # this segment's Jacobian at x_J: read if there, else written (a folder that exists)
    at_jacobian_point: bool = False  # x is x_J


_WORKER_ENGINES: dict = {}  # a worker's engines, built once per spec


def _engine(spec, refined=False):
    name, settings, desc = spec
    key = (name, repr(sorted(settings.items())), fingerprint(desc), refined)
    if key not in _WORKER_ENGINES:
        from deltabench.engines.registry import create

        eng = create(name, desc, **settings)
        _WORKER_ENGINES[key] = eng.refined(2) if refined else eng
    return _WORKER_ENGINES[key]


def _give(engine, payload) -> None:
    if not isinstance(payload, RobotDescription):
        engine.set_parameters(payload)
    else:
        engine.set_description(payload)


def _given(engine, payload, rp: Replay) -> np.ndarray:
    _give(engine, payload)
    return rp.outputs(engine)


def evaluate(task: SegmentTask, local=None) -> dict:
    """One segment at one point: its reduced statistics. ``local``: (engine, Jacobian engine,
    refined twin) objects to use in this process; None builds them from the task's specs (a
    worker, once per spec)."""
    if local is None:
        eng, jeng = _engine(task.engines[0]), _engine(task.engines[1])
        half = _engine(task.engines[0], refined=True) if task.richardson else None
    else:
        eng, jeng, half = local
    seg = task.seg
    start = None if seg.q0 is None else (seg.q0, seg.qd0)
    rp = Replay(eng, task.meas, half, start=start)
    keep = slice(seg.fit_start - seg.start, seg.stop - seg.start)
    out = J = None
    if task.jac_payloads is not None:
        J = read_jacobian(task.jac_file)
        if J is None:
            rj = rp if jeng is eng else Replay(jeng, task.meas, start=start)
            if isinstance(jeng, ParameterSetSimulator):
                outs = rj.batch_outputs(jeng, task.jac_payloads)
            else:
                outs = np.asarray([_given(jeng, pl, rj) for pl in task.jac_payloads])
            J = ((outs[1:] - outs[0][None]) * np.asarray(task.jac_scale)[:, None, None])[:, keep]  # (P, n, 6)
            if jeng is eng and half is None and task.at_jacobian_point:
                out = outs[0]  # the point is x_J: its replay is the Jacobian's first (the same run)
            write_jacobian(task.jac_file, J)
    if out is None:
        _give(eng, task.payload)
        out = rp.outputs()
    res = (out - rp.y)[keep]
    stats = statistics(res, J, task.cols, task.nlags)
    first = seg.fit_start
    pick = np.flatnonzero((np.arange(first, seg.stop) % task.stride) == 0)
    stats.update(series_t=task.meas.t[keep][pick], series_y=rp.y[keep][pick], series_out=out[keep][pick],
                 n=np.array(seg.stop - seg.fit_start), peak_bytes=np.array(peak_memory_bytes() or 0))
    return stats


def read_jacobian(path) -> np.ndarray | None:
    """A segment's Jacobian written by write_jacobian (None: no path, or not there)."""
    if path is None:
        return None
    try:
        return np.load(path)
    except (OSError, ValueError, EOFError):
        return None


def write_jacobian(path, J: np.ndarray) -> None:
    """Atomically, where the folder exists (a worker on another machine does not see it: it
    recomputes when the Jacobian is reused)."""
    if path is None or not Path(path).parent.is_dir():
        return
    buf = io.BytesIO()
    np.save(buf, J)
    try:
        atomic_write_bytes(path, buf.getvalue())
    except OSError:  # a full or read-only disk: the Jacobian is recomputed where it is reused
        pass


def statistics(res: np.ndarray, J: np.ndarray | None, cols, nlags: int) -> dict:
    """Per fitted channel: r^T r; with the Jacobian (P, n, 6): R_c, z_c, and the Newey-West
    pieces of the scores g_tc = J_tc r_tc -- G0 = G^T G, T = sum_l w_l sum_t g_t g_(t-l)^T
    over all channel pairs, and the first and last nlags rows of G for the sums across a
    segment's boundary."""
    cols = list(cols)
    # r^T r of the fitted channels, and of all six (the report's rms of angles and torques)
    out = {"rr": np.array([float(res[:, c] @ res[:, c]) for c in cols]), "rr_all": np.sum(res ** 2, axis=0)}
    if J is None:
        return out
    Rs, zs, G = [], [], []
    for c in cols:
        Jc = np.ascontiguousarray(J[:, :, c].T)  # (n, P)
        Q, R = np.linalg.qr(Jc)
        Rs.append(R)
        zs.append(Q.T @ res[:, c])
        G.append(Jc * res[:, c, None])
    Gm = np.hstack(G)  # (n, len(cols) P)
    w = bartlett(nlags)
    H = signal.lfilter(np.concatenate([[0.0], w[1:]]), [1.0], Gm, axis=0)
    out.update(R=np.array(Rs), z=np.array(zs), G0=Gm.T @ Gm, T=Gm.T @ H, head=Gm[:nlags].copy(),
               tail=Gm[-nlags:].copy())
    return out


def bartlett(nlags: int) -> np.ndarray:
    """statsmodels' Bartlett weights (S_hac_simple's default kernel)."""
    return 1.0 - np.arange(nlags + 1) / (nlags + 1.0)


def lagged(B: np.ndarray, nlags: int) -> np.ndarray:
    """sum_l w_l sum_t B_t B_(t-l)^T for l = 1..nlags over the rows of B."""
    w = bartlett(nlags)
    S = np.zeros((B.shape[1], B.shape[1]))
    for lag in range(1, min(nlags, len(B) - 1) + 1):
        S += w[lag] * (B[lag:].T @ B[:-lag])
    return S


# -- the cache of finished segments ------------------------------------------------------------
class SegmentCache:
    """One .npz per finished segment evaluation under ``folder``, written atomically: an
    interrupted fit run again with the same inputs follows the same path and reads them."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def get(self, key: str) -> dict | None:
        try:
            with np.load(self.folder / f"{key}.npz") as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError):
            return None

    def put(self, key: str, stats: dict) -> None:
        buf = io.BytesIO()
        np.savez(buf, **stats)
        atomic_write_bytes(self.folder / f"{key}.npz", buf.getvalue())


def engine_spec(engine, description, settings) -> tuple:
    """(name, settings, description): how a worker builds the engine."""
    return (getattr(engine, "name", str(engine)), dict(settings), description)
