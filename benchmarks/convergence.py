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
from typing import Any

import numpy as np

from deltabench.engines.harness import compare
from deltabench.engines.model import scenario as S
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.registry import create, exact_engine, installed, trait
from deltabench.files import OUT_ROOT, atomic_write_json
from deltabench.reports.figures import atomic_savefig, pyplot
from deltabench.reports.report import provenance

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


def sweeps() -> dict:
    """label -> (engine, AccuracySweep), from what each installed engine says of itself."""
    return {label: (n, sw) for n in installed() for label, sw in trait(n, "accuracy_sweeps").items()}


def main(argv=None) -> int:
    known = sweeps()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(OUT_ROOT / "convergence"))
    ap.add_argument("--engines", default=",".join(known), help="sweep labels: " + ", ".join(known))
    args = ap.parse_args(argv)
    unknown = [lab for lab in args.engines.split(",") if lab not in known]
    if unknown:
        ap.error(f"--engines: unknown sweep label(s) {', '.join(unknown)}; known: {', '.join(known)}")
    warnings.simplefilter("ignore", DeprecationWarning)
    desc = RobotDescription.default()
    exact = create(exact_engine(), desc, integrator="DOP853", rtol=1e-13, atol=1e-14)
    results: dict[str, dict[str, Any]] = {}
    for case, make, metric in CASES:
        sc = make()
        ref = exact.run(sc)
        results[case] = {"metric": metric}
        for label in args.engines.split(","):
            engine, sw = known[label]
            if sw.cases is not None and case not in sw.cases:
                continue  # where the setting does not show (AccuracySweep.cases says why)
            errs = []
            for v in sw.values:
                tr = create(engine, desc, **sw.keywords(v)).run(sc)
                cmp = compare(ref, tr)
                c = cmp[metric]
                errs.append({"setting": v, "max": c["max"], "rms": c["rms"],
                             "platform_max_m": cmp["platform_position_m"]["max"],
                             "motor_force_max_N": (cmp.get("motor_force_N") or {}).get("max"),
                             "wall_s": tr.diagnostics.get("wall_time_s")})
                print(f"{case:16s} {label:15s} {sw.setting} {v:8.1e}  max {c['max']:.3e}  rms {c['rms']:.3e}  "
                      f"platform {errs[-1]['platform_max_m']:.2e} m")
            results[case][label] = {"setting": sw.setting, "points": errs, "fit_order": sw.fit_order,
                                    "order": order(sw.values, [e["max"] for e in errs]) if sw.fit_order else None}
    out = Path(args.out)
    atomic_write_json(out / "convergence.json", {"results": results, "provenance": provenance()}, "convergence")
    plt = pyplot()
    # iteration counts (no order): a panel each, with platform, torque and force errors
    counts = [(case, label, r) for case in results for label, r in results[case].items()
              if label != "metric" and not r["fit_order"]]
    fig, axs = plt.subplots(1, len(CASES) + len(counts), figsize=(5 * (len(CASES) + len(counts)), 3.8))
    axs = np.atleast_1d(axs)
    for ax, (case, label, r) in zip(axs[len(CASES):], counts):
        xs = [p["setting"] for p in r["points"]]
        ax.loglog(xs, [p["platform_max_m"] for p in r["points"]], "o-", label="platform max, m")
        ax.loglog(xs, [p["max"] for p in r["points"]], "s-", label=f"{results[case]['metric']} max")
        ax.loglog(xs, [p["motor_force_max_N"] for p in r["points"]], "^-", label="motor force max, N")
        ax.set(title=f"{label}: {r['setting']} ({case})", xlabel=r["setting"])
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    for ax, (case, _, metric) in zip(axs, CASES):
        for eng, r in results[case].items():
            if eng == "metric" or not r["fit_order"]:
                continue
            xs = [p["setting"] for p in r["points"]]
            ys = [max(p["max"], 1e-16) for p in r["points"]]
            o = r["order"]
            ax.loglog(xs, ys, "o-", label=f"{eng} ({r['setting']}; order {o:.2f})" if o else eng)
        ax.set_title(f"{case}: max error of {metric}", fontsize=9)
        ax.set_xlabel("setting")
        ax.grid(alpha=0.3, which="both")
        if ax.get_legend_handles_labels()[0]:  # a case no chosen engine sweeps stays empty
            ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_savefig(fig, out / "convergence.png", dpi=110)
    print(f"written {out / 'convergence.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
