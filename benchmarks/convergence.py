"""Convergence study: each engine's error against an exact solution as its step size or
tolerance tightens, so that every tolerance used in the tests rests on a measured curve.

    python benchmarks/convergence.py [--out DIR] [--engines reference,fastpath,exudyn]

The exact solution is the fast path integrated by DOP853 at rtol 1e-13 (torque-driven) or
evaluated in closed form (kinematic). Scenarios: the free swing (0.3 s) and the sampled PD
drive (0.5 s) for positions; the kinematic paper path (0.5 s) for motor torques. Writes
convergence.json and convergence.png (log-log error against setting, with the fitted order).
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

from deltabench.benchmarks.harness import compare
from deltabench.engines.fastpath import FastPath
from deltabench.engines.model import scenario as S
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.files import atomic_savefig, atomic_write_json
from deltabench.engines.registry import create
from deltabench.reports.report import provenance

# label -> (engine, setting name, values, constructor keywords as a function of the value)
SWEEPS = {
    "reference": ("reference", "rtol", [1e-4, 1e-6, 1e-8, 1e-10], lambda v: {"rtol": v, "atol": v * 1e-2}),
    "fastpath": ("fastpath", "max step s", [1e-3, 5e-4, 2.5e-4, 1.25e-4], lambda v: {"max_step": v}),
    "exudyn": ("exudyn", "step s", [1e-3, 5e-4, 2.5e-4, 1.25e-4], lambda v: {"step": v}),
    "pybullet": ("pybullet", "step s", [1e-3, 5e-4, 2.5e-4, 1.25e-4], lambda v: {"step": v}),
    # the solver's passes per step at the default 1 ms step: the iterative error, which
    # decides platform drift and forces on kinematic runs
    "pybullet-passes": ("pybullet", "passes per step", [20, 40, 70, 140, 280],
                        lambda v: {"inner_iterations": int(v)}),
}
# the free swing is sampled at 10 Hz: between 1 ms samples DOP853's error stays at round-off
# whatever its tolerance, so the reference's curve needs long segments
CASES = [
    ("free_swing", lambda: S.free_swing(0.3, rate_hz=10), "platform_position_m"),
    ("paper_pd", lambda: S.paper_pd_scenario(0.5), "platform_position_m"),
    ("paper_kinematic", lambda: S.paper_scenario(0.5), "motor_torque_Nm"),
]


def order(x, y):
    """Least-squares slope of log(error) against log(setting) over the finite points."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = y > 1e-14
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="reports/convergence")
    ap.add_argument("--engines", default="reference,fastpath,exudyn,pybullet,pybullet-passes",
                    help="sweep labels: " + ", ".join(SWEEPS))
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", DeprecationWarning)
    desc = RobotDescription.default()
    exact = FastPath(desc, integrator="DOP853", rtol=1e-13, atol=1e-14)
    results = {}
    for case, make, metric in CASES:
        sc = make()
        ref = exact.run(sc)
        results[case] = {"metric": metric}
        for eng in args.engines.split(","):
            if eng == "reference" and case != "free_swing":
                continue  # its segments are the 1 ms samples: the tolerance does not show
            if eng == "pybullet-passes" and case != "paper_kinematic":
                continue  # torque runs: the step's first-order error hides the solver's
            engine, name, values, kw = SWEEPS[eng]
            if eng == "fastpath" and case == "paper_kinematic":
                continue  # closed form: no setting to converge
            errs = []
            for v in values:
                tr = create(engine, desc, **kw(v)).run(sc)
                cmp = compare(ref, tr)
                c = cmp[metric]
                errs.append({"setting": v, "max": c["max"], "rms": c["rms"],
                             "platform_max_m": cmp["platform_position_m"]["max"],
                             "motor_force_max_N": (cmp.get("motor_force_N") or {}).get("max"),
                             "wall_s": tr.diagnostics.get("wall_time_s")})
                print(f"{case:16s} {eng:15s} {name} {v:8.1e}  max {c['max']:.3e}  rms {c['rms']:.3e}  "
                      f"platform {errs[-1]['platform_max_m']:.2e} m")
            # passes are not a step: the iterative error falls with them, no order is fitted
            results[case][eng] = {"setting": name, "points": errs,
                                  "order": None if eng == "pybullet-passes" else
                                  order(values, [e["max"] for e in errs])}
    out = Path(args.out)
    atomic_write_json(out / "convergence.json", {"results": results, "provenance": provenance()})
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    passes = results["paper_kinematic"].get("pybullet-passes")
    fig, axs = plt.subplots(1, len(CASES) + bool(passes), figsize=(5 * (len(CASES) + bool(passes)), 3.8))
    if passes:
        ax = axs[-1]
        xs = [p["setting"] for p in passes["points"]]
        ax.loglog(xs, [p["platform_max_m"] for p in passes["points"]], "o-", label="platform max, m")
        ax.loglog(xs, [p["max"] for p in passes["points"]], "s-", label="motor torque max, N m")
        ax.loglog(xs, [p["motor_force_max_N"] for p in passes["points"]], "^-", label="motor force max, N")
        ax.set(title="pybullet at 1 ms: solver passes per step (paper, kinematic)", xlabel="passes")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    for ax, (case, _, metric) in zip(axs, CASES):
        for eng, r in results[case].items():
            if eng in ("metric", "pybullet-passes"):
                continue
            xs = [p["setting"] for p in r["points"]]
            ys = [max(p["max"], 1e-16) for p in r["points"]]
            o = r["order"]
            ax.loglog(xs, ys, "o-", label=f"{eng} ({r['setting']}; order {o:.2f})" if o else eng)
        ax.set_title(f"{case}: max error of {metric}", fontsize=9)
        ax.set_xlabel("setting")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_savefig(fig, out / "convergence.png", dpi=110)
    print(f"written {out / 'convergence.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
