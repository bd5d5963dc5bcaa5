"""The output-error problem of a segmented replay (estimation/replay_segments.py) on the
segments' reduced statistics.

The problem stacks every segment's per-channel R_c / s_c and z_c / s_c (s_c: the file's
noise weight of channel c) into one QR of a few thousand rows, R and z, and gives
least_squares the reduced problem f = [z; sqrt(|r|^2 - |z|^2)], J = [R; 0]. Its steps,
gradient (J^T r = R^T z), Gauss-Newton matrix (R^T R) and cost (|f|^2 = |r|^2) are the full
problem's, so scipy's trust region takes on 14 rows the steps it would take on millions. A
Jacobian is reused exactly when ReplayProblem would reuse it (decided at the residual,
where the segments are replayed, with the rule ReplayProblem applies at the Jacobian), so
the fit is the whole replay's to round-off; a reused Jacobian is read back from each
segment's file, so it costs a replay of the point alone, as in the whole replay. The Newey-West sum of the scores is put
together from each segment's own and the lags across each boundary.
"""

from __future__ import annotations

import inspect
import shutil
import tempfile
import weakref
from pathlib import Path

import numpy as np

from deltabench import interrupt

from .replay_problem import (
    FD_STEP,
    REPLAY_ERRORS,
    Counters,
    ReplayStop,
    TorqueChange,
    reusable,
    stop_when_step_is_small,
    warm_start,
)
from .replay_segments import (
    SEGMENT_S,
    SETTLE_S,
    SegmentCache,
    SegmentTask,
    evaluate,
    fingerprint,
    lagged,
    plan,
    segment_measurement,
)

KEEP = 3  # evaluations kept: the accepted point's survives a rejected trial after it


class SegmentedProblem:
    """ReplayProblem's interface (residuals, jacobian, small_step, noise_at) on the reduced
    statistics of segment replays. ``executor``: anything with ``map(fn, tasks)`` yielding
    (task, result) (None: this process, with the problem's own engines); ``cache``: a folder
    of finished segment evaluations (resume)."""

    def __init__(self, engine, jac_engine, half, measurements, par, cols, specs, *, jacobian_reuse, step_tol_sigma,
                 max_nfev, progress=None, executor=None, cache=None, nlags=50, segment_s=SEGMENT_S,
                 settle_s=SETTLE_S):
        self.engine, self.jac_engine, self.half, self.par, self.cols = engine, jac_engine, half, par, list(cols)
        self.meas, self.specs, self.executor, self.nlags = list(measurements), specs, executor, int(nlags)
        self.segments = plan(self.meas, segment_s, settle_s)
        self.seg_meas = [segment_measurement(self.meas[s.file], s) for s in self.segments]
        # a segment is its samples and its sidecar (the drive, the encoder): a cached evaluation
        # of a file since changed is not read back
        self.seg_keys = [fingerprint(m.t, m.q, m.tau, m.qref, m.meta, s) for m, s in zip(self.seg_meas, self.segments)]
        self.file_n = [m.n for m in self.meas]
        self.stride = max(1, self.meas[0].n // 2000)
        self.cache = None if cache is None else SegmentCache(cache)
        # each segment's Jacobian at the held point, read back when it is reused (a few tens of MB
        # a segment: on disk, beside the cache or in a folder of this fit's own)
        if self.cache is not None:
            self.jac_dir = (self.cache.folder / "jacobians").resolve()  # a worker's cwd is not ours
            self.jac_dir.mkdir(exist_ok=True)
        else:
            self.jac_dir = Path(tempfile.mkdtemp(prefix="deltabench-jacobians-"))
            weakref.finalize(self, shutil.rmtree, str(self.jac_dir), True)
        bm = getattr(par, "bm", None)
        self.prior_key = fingerprint(specs, cols, bool(half), list(par.names), par.x0,
                                     None if bm is None else bm.cov0)
        self.p0 = par.x0.copy()
        self.scale = par.scale()
        self.fd_steps = FD_STEP * self.scale
        self.ls_scale = np.ones(len(self.scale))
        self.jacobian_reuse, self.step_tol_sigma, self.max_nfev = jacobian_reuse, step_tol_sigma, max_nfev
        self.torque_change = TorqueChange.of(par, self.meas) if jacobian_reuse > 0 else None
        self.progress = progress
        try:  # a progress callback that also takes what is being done (deltabench.progress)
            self._detailed = progress is not None and len(inspect.signature(progress).parameters) >= 2
        except (TypeError, ValueError):
            self._detailed = False
        self.counters = Counters()
        self.history = [{"iteration": 0, "values": self.p0.tolist(), "cost": None, "point": "prior"}]
        self._stats: dict[tuple, list] = {}  # (x_J, x) -> per-segment statistics (the last KEEP evaluations)
        self._last: tuple[np.ndarray, float] | None = None
        self._held: tuple[np.ndarray, np.ndarray, object] | None = None  # (x_J, reduced J, weights)
        self._asked_at: np.ndarray | None = None
        self.prior_outputs = None
        self.segments_done = 0
        self.worker_peak_bytes = 0  # the largest peak a worker reported

    @property
    def n_samples(self) -> int:
        return int(sum(self.file_n))

    def warm_start(self, start_std) -> None:
        warm_start(self, start_std)

    def prefetch(self, x) -> None:
        """Nothing to fetch ahead: each evaluation replays its segments once."""

    # -- evaluations ----------------------------------------------------------------------------
    def evaluate(self, x_jac, x) -> list:
        """Per segment its statistics at x, with the Jacobian taken at x_jac (None: residual
        only); the last evaluation is kept."""
        key = (None if x_jac is None else x_jac.tobytes(), x.tobytes())
        if key in self._stats:
            return self._stats[key]
        p = x * self.scale
        payload = self.par.payload(self.engine, p)
        jac_payloads = jac_scale = None
        if x_jac is not None:
            pj = x_jac * self.scale
            steps = self.fd_steps
            points = [pj] + [pj + steps[k] * np.eye(len(pj))[k] for k in range(len(pj))]
            jac_payloads = [self.par.payload(self.jac_engine, pk) for pk in points]
            jac_scale = self.scale / steps
        point = fingerprint(self.prior_key, x, None if x_jac is None else (x_jac, self.fd_steps))
        at_j = x_jac is not None and np.array_equal(x_jac, x)
        jac_point = None if x_jac is None else fingerprint(self.prior_key, x_jac, self.fd_steps)
        if jac_point is not None:
            self._drop_jacobians(keep=jac_point)
        tasks = [SegmentTask(i, m, s, tuple(self.cols), self.specs, self.half is not None, payload, jac_payloads,
                             jac_scale, self.nlags, self.stride, key=f"{k}-{point}", at_jacobian_point=at_j,
                             jac_file=None if jac_point is None else str(self.jac_dir / f"{k}-{jac_point}.npy"))
                 for i, (m, s, k) in enumerate(zip(self.seg_meas, self.segments, self.seg_keys))]
        results: list = [None] * len(tasks)
        todo = []
        for t in tasks:
            hit = None if self.cache is None else self.cache.get(t.key)
            if hit is None:
                todo.append(t)
            else:
                results[t.index] = hit
        self.segments_done = len(tasks) - len(todo)
        self._report(len(tasks))
        for t, r in self._map(todo):
            results[t.index] = r
            if self.executor is not None:  # a worker's own peak (this process's is the verb's)
                self.worker_peak_bytes = max(self.worker_peak_bytes, int(r["peak_bytes"]))
            if self.cache is not None:
                self.cache.put(t.key, r)
            self.segments_done += 1
            self._report(len(tasks))
        self._stats[key] = results
        while len(self._stats) > KEEP:
            self._stats.pop(next(iter(self._stats)))
        return results

    def _drop_jacobians(self, keep: str) -> None:
        """Remove the segments' Jacobian files of every point but ``keep`` and the held one
        (a rejected trial's, a Jacobian no longer held): 37 MB a segment each."""
        held = self._held
        kept = {keep} if held is None else {keep, fingerprint(self.prior_key, held[0], self.fd_steps)}
        for f in self.jac_dir.glob("*.npy"):
            if f.stem.rsplit("-", 1)[-1] not in kept:
                f.unlink(missing_ok=True)

    def _map(self, tasks):
        if self.executor is None:
            local = (self.engine, self.jac_engine, self.half)
            for t in tasks:
                yield t, evaluate(t, local)
        else:
            yield from self.executor.map(evaluate, tasks, key=lambda t: t.key)

    def _report(self, total: int) -> None:
        if self.progress is None:
            return
        f = min(0.99, (self.counters.nfev + self.segments_done / max(total, 1)) / self.max_nfev)
        if self._detailed:
            self.progress(f, f"evaluation {self.counters.nfev + 1}: {self.segments_done} of {total} segments")
        else:
            self.progress(f)

    # -- reduced quantities -------------------------------------------------------------------
    def _weights(self, sig) -> list:
        return [np.asarray(sig[s.file], float) for s in self.segments]

    def reduced(self, stats, sig) -> tuple[np.ndarray, np.ndarray, float]:
        """(R, z, |r|^2) of the weighted problem from the segments' statistics."""
        rr = sum(float(np.sum(st["rr"] / w ** 2)) for st, w in zip(stats, self._weights(sig)))
        M = np.vstack([st["R"][c] / w[c] for st, w in zip(stats, self._weights(sig)) for c in range(len(self.cols))])
        b = np.concatenate([st["z"][c] / w[c] for st, w in zip(stats, self._weights(sig))
                            for c in range(len(self.cols))])
        Q, R = np.linalg.qr(M)
        return R, Q.T @ b, rr

    def _f(self, R, z, rr) -> np.ndarray:
        return np.concatenate([z, [np.sqrt(max(rr - float(z @ z), 0.0))]])

    def _jac_point(self, x, sig) -> np.ndarray:
        held = self._held
        return held[0] if held is not None and reusable(self, x, held, sig) else x

    # -- what least_squares calls -------------------------------------------------------------
    def residuals(self, x, sig) -> np.ndarray:
        p = x * self.scale
        try:
            stats = self.evaluate(self._jac_point(x, sig), x)
        except REPLAY_ERRORS as exc:
            interrupt.reraise_if_requested(exc)
            if self._last is None:
                raise ReplayStop(p, f"replay failed at {dict(zip(self.par.names, p.round(6)))}: {exc}") from None
            self.counters.failed_trials.append({"values": p.tolist(), "error": str(exc)[:200]})
            n = len(self.scale) + 1
            return np.full(n, np.sqrt(2.0 * max(self._last[1], 1.0) * 1e3 / n))
        self.counters.nfev += 1
        R, z, rr = self.reduced(stats, sig)
        f = self._f(R, z, rr)
        self._last = (x.copy(), float(0.5 * f @ f))
        self._reduced_at = (x.copy(), R)
        return f

    def jacobian(self, x, sig) -> np.ndarray:
        self._asked_at = x.copy()
        xj = self._jac_point(x, sig)
        if xj is not x:
            self.counters.jac_reused += 1
            return self._held[1]  # type: ignore[index]
        at = getattr(self, "_reduced_at", None)
        if at is None or not np.array_equal(at[0], x):
            R = self.reduced(self.evaluate(x, x), sig)[0]
        else:
            R = at[1]
        J = np.vstack([R, np.zeros((1, R.shape[1]))])
        self._held = (x.copy(), J, sig)
        self.counters.jacobians += 1
        last = self._last
        cost = last[1] if last is not None and np.array_equal(last[0], x) else None
        self.history.append({"iteration": len(self.history), "values": (x * self.scale).tolist(), "cost": cost})
        return J

    def small_step(self, intermediate_result) -> None:
        """least_squares' callback: the Gauss-Newton stop, on the reduced Jacobian."""
        stop_when_step_is_small(self._held, self._asked_at, intermediate_result, self.step_tol_sigma)

    def noise_at(self, x) -> list:
        """Per file the rms residual of each fitted channel at x."""
        stats = self._last_stats_at(x)
        out = []
        for f, n in enumerate(self.file_n):
            rr = sum(st["rr"] for st, s in zip(stats, self.segments) if s.file == f)
            out.append(np.maximum(np.sqrt(rr / n), 1e-12))
        return out

    def _last_stats_at(self, x) -> list:
        """The latest evaluation at x (with a Jacobian, if one has it), else a new one."""
        found = [(kj is not None, st) for (kj, kx), st in self._stats.items() if kx == x.tobytes()]
        if found:
            return max(found, key=lambda f: f[0])[1]
        return self.evaluate(x, x)

    # -- the end ----------------------------------------------------------------------------------
    def final(self, x, sigma) -> dict:
        """At the solution with the final weights: the weighted R (parameters' own units), |r|^2,
        the Newey-West S, the rows, the per-channel rms residuals of angles and torques and
        the report's series; and the same residuals at the prior."""
        stats = self._last_stats_at(x)
        if "R" not in stats[0]:
            stats = self.evaluate(x, x)
        R, _, rr = self.reduced(stats, sigma)
        S = self.hac(stats, sigma)
        prior = self.evaluate(None, self.p0 / self.scale)
        return {"R": R / self.scale[None, :], "S": S / np.outer(self.scale, self.scale), "rr": rr,
                "rows": self.n_samples * len(self.cols), "rms": [self._rms(sts) for sts in (stats, prior)],
                "series": self._series(stats, prior)}

    def hac(self, stats, sigma) -> np.ndarray:
        """statsmodels' S_hac_simple of the weighted per-sample scores, from the segments' pieces:
        within each segment (G0, T) and across each boundary (its head and the tail before)."""
        P, nc = len(self.scale), len(self.cols)
        S = np.zeros((P, P))
        prev = None
        for st, w in zip(stats, self._weights(sigma)):
            C = np.vstack([np.eye(P) / w[c] ** 2 for c in range(nc)])  # (nc P, P)
            S += C.T @ (st["G0"] + st["T"] + st["T"].T) @ C
            head = st["head"] @ C
            if prev is not None:
                B = np.vstack([prev, head])
                cross = lagged(B, self.nlags) - lagged(prev, self.nlags) - lagged(head, self.nlags)
                S += cross + cross.T
            prev = st["tail"] @ C
        return S

    def _rms(self, stats) -> dict:
        """The rms residual of the angles and of the torques, fitted or not (as the whole
        replay's summary reports them)."""
        n = self.n_samples

        def rms(sl):
            return float(np.sqrt(sum(float(np.sum(st["rr_all"][sl])) for st in stats) / (n * 3)))

        return {"tau": rms(slice(3, None)), "q": rms(slice(None, 3))}

    def _series(self, stats, prior) -> dict:
        first = [k for k, s in enumerate(self.segments) if s.file == 0]

        def cat(sts, k):
            return np.concatenate([sts[i][k] for i in first])

        t, y, out, out0 = (cat(stats, "series_t") - self.meas[0].t[0], cat(stats, "series_y"), cat(stats, "series_out"),
                           cat(prior, "series_out"))
        return {"t": t.tolist(), "q_measured": y[:, :3].tolist(), "q_model_final": out[:, :3].tolist(),
                "q_model_initial": out0[:, :3].tolist(), "tau_measured": y[:, 3:].tolist(),
                "tau_model_final": out[:, 3:].tolist(), "tau_model_initial": out0[:, 3:].tolist()}
