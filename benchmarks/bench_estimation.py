"""Estimation speed (issue #5 targets) and the baselines a user would write by hand.

On one virtual 8 s, 1 kHz log (Table 3 truth, seed 0), four masses:
  IDIM end to end (read the file, fit) on the fast path          target <= 0.5 s
  output error on the fast path                                   target <= 10 s
  output error on pybullet / Exudyn (Richardson, 1 ms + 0.5 ms)   targets <= 60 s / <= 120 s
Baselines on the same problem: scipy least_squares with finite differences around the
engine (jac='2-point', one engine run per column), and exudyn.processing.Minimize
(Nelder-Mead on the weighted cost). Baselines on slow engines are run on a shorter window
(--baseline-s) and their time is scaled per simulated second, which is stated.

    python -m deltabench.benchmarks.bench_estimation [--duration 8] [--engines fastpath,exudyn,pybullet]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import optimize

from deltabench import interrupt
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.registry import create, estimation_settings, is_exact
from deltabench.estimation.idim import IDIM
from deltabench.estimation.measurement import channel_noise, load
from deltabench.estimation.output_error import OutputError
from deltabench.estimation.replay import replay_scenario
from deltabench.estimation.table3 import experiment
from deltabench.estimation.virtual import MASSES
from deltabench.files import OUT_ROOT, atomic_write_json

TARGETS = {"idim_fastpath": 0.5, "output_error_fastpath": 10.0, "output_error_pybullet": 60.0,
           "output_error_exudyn": 120.0}


def _baseline_fun(engine, meas):
    """The residual a user would write: replay via engine.run, compare q and tau."""
    sc = replay_scenario(meas)
    sig = channel_noise(meas)
    y = np.hstack([meas.q, meas.tau])
    init = RobotDescription.paper()
    from deltabench.engines.model.description import ParameterView

    view = ParameterView(MASSES)

    def fun(p):
        engine.set_description(view.set(init, np.asarray(p, float)))
        tr = engine.run(sc)
        return ((np.hstack([tr.q, tr.tau]) - y[: tr.n]) / sig).ravel()

    return fun, view.get(init)


def baseline_least_squares(engine, meas):
    fun, p0 = _baseline_fun(engine, meas)
    t0 = time.perf_counter()
    sol = optimize.least_squares(fun, p0, jac="2-point", method="trf", ftol=1e-6, xtol=1e-6, gtol=1e-6,
                                 bounds=(0, np.inf), max_nfev=60)
    return time.perf_counter() - t0, sol.x.tolist(), int(sol.nfev + sol.njev * len(p0) if sol.njev else sol.nfev)


def baseline_exudyn_minimize(engine, meas, maxiter=400):
    import exudyn.processing as xp

    fun, p0 = _baseline_fun(engine, meas)
    calls = [0]

    def objective(pd):
        calls[0] += 1
        r = fun([pd[n] for n in MASSES])
        return float(r @ r)

    t0 = time.perf_counter()
    pars, val, _, _ = xp.Minimize(objective, {n: (0.5 * v, 2.0 * v) for n, v in zip(MASSES, p0)},
                                  initialGuess=list(p0), method="Nelder-Mead", tol=1e-6,
                                  options={"maxiter": maxiter}, showProgress=False)
    return time.perf_counter() - t0, [pars[n] for n in MASSES], calls[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--engines", default="fastpath,exudyn,pybullet")
    ap.add_argument("--baseline-s", type=float, default=1.0, help="window for baselines on slow engines")
    ap.add_argument("--no-baselines", action="store_true")
    ap.add_argument("--minimize-iter", type=int, default=300, help="Nelder-Mead iterations of the Minimize baseline")
    ap.add_argument("--out", default=str(OUT_ROOT / "bench-estimation"))
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    init = RobotDescription.paper()
    meas, truth = experiment(a.duration, 0).run()
    res = {"duration_s": a.duration, "truth": truth["masses"], "targets_s": TARGETS, "runs": {}}
    with tempfile.TemporaryDirectory() as td:
        meas.save(Path(td) / "log.csv")
        IDIM(MASSES, description=init).fit([load(Path(td) / "log.csv")])  # compile once
        t0 = time.perf_counter()
        est = IDIM(MASSES, description=init).fit([load(Path(td) / "log.csv")])
        res["runs"]["idim_fastpath"] = {"wall_s": time.perf_counter() - t0, "values": est.values.tolist()}
        meas = load(Path(td) / "log.csv")
    for eng in a.engines.split(","):
        t0 = time.perf_counter()
        est = OutputError(MASSES, engine=eng, description=init,
                          engine_settings=estimation_settings(eng, "output_error")).fit([meas])
        res["runs"][f"output_error_{eng}"] = {"wall_s": time.perf_counter() - t0, "values": est.values.tolist(),
                                             "nfev": est.fit.nfev, "settings": est.settings}
        print(eng, res["runs"][f"output_error_{eng}"], flush=True)
        if a.no_baselines:
            continue
        exact = is_exact(eng)  # fast enough for the baselines on the whole file
        win = meas if exact else meas.window(a.baseline_s)
        scale = 1.0 if exact else a.duration / a.baseline_s
        e = create(eng, init, **estimation_settings(eng, "output_error"))
        for label, fn in (("least_squares_fd", baseline_least_squares),
                          ("exudyn_minimize", lambda e, m: baseline_exudyn_minimize(e, m, a.minimize_iter))):
            try:
                wall, vals, nfev = fn(e, win)
            except Exception as exc:  # noqa: BLE001 - a baseline failing is a result too
                interrupt.reraise_if_requested(exc)
                res["runs"][f"baseline_{label}_{eng}"] = {"error": f"{type(exc).__name__}: {exc}"}
                continue
            rec = {"wall_s_measured": wall, "window_s": win.t[-1] - win.t[0], "wall_s_per_8s_equivalent": wall * scale,
                   "values": vals, "nfev": nfev}
            rec["ratio_to_deltabench"] = rec["wall_s_per_8s_equivalent"] \
                / res["runs"][f"output_error_{eng}"]["wall_s"] * (a.duration / 8.0 if exact else 1.0)
            res["runs"][f"baseline_{label}_{eng}"] = rec
            print(eng, label, rec, flush=True)
    atomic_write_json(out / "bench_estimation.json", res, "bench")
    for k, v in res["runs"].items():
        tgt = TARGETS.get(k)
        wall = v.get("wall_s", v.get("wall_s_per_8s_equivalent"))
        print(f"{k:40s} {wall if wall is not None else float('nan'):10.2f} s" + (f"  target {tgt} s" if tgt else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
