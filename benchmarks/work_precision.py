"""Work-precision of every engine: its error against the exact solution (platform position,
motor torque, determinate reactions) against its wall time per simulated second, over the
settings each engine declares (engine.AccuracySweep), on two cases: the kinematic paper path
(torques and reactions of a prescribed motion) and the paper path under the sampled PD drive
(a simulation). The exact solution is the fast path, in closed form (kinematic) or integrated
by DOP853 at rtol 1e-13 (PD). `deltabench bench` runs it and draws the figure; the "which
engine for which job" table is read off the same measured points.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from deltabench.engines.harness import compare
from deltabench.engines.model import scenario as S
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.registry import create, exact_engine, installed, trait

METRICS = {"platform_position_m": "platform position max, m", "motor_torque_Nm": "motor torque max, N m",
           "motor_force_N": "motor force max, N"}
CASES: dict[str, Callable[..., S.Scenario]] = {"kinematic": S.paper_scenario, "pd": S.paper_pd_scenario}
FLOOR = 1e-16  # an error below it (the exact engine against itself) is drawn there
# the jobs of the table: (what, case, the errors it needs, at most)
JOBS = (
    ("torques and reactions of a measured motion (IDIM, inverse dynamics)", "kinematic",
     {"motor_torque_Nm": 1e-3, "motor_force_N": 1e-2}),
    ("closed-loop simulation to the encoder's resolution (output error, controller tests)", "pd",
     {"platform_position_m": 1e-6}),
    ("closed-loop simulation to 0.1 mm (design, a quick look)", "pd", {"platform_position_m": 1e-4}),
)


def _settings(name: str) -> list[tuple[str, str, Any, dict]]:
    """(sweep, label, value, constructor keywords) of an engine's sweeps, or its defaults."""
    out = []
    for sweep, sw in trait(name, "accuracy_sweeps").items():
        out += [(sweep, f"{sweep} {sw.setting} {v:g}", v, sw.keywords(v)) for v in sw.values]
    return out or [(name, f"{name} (defaults)", None, {})]


def _timed(engine, sc) -> tuple[Any, float]:
    # caches, compiled kernels: not in the figure
    engine.run(S.paper_scenario(0.01, geometry=engine.description.geometry))
    t0 = time.perf_counter()
    tr = engine.run(sc)
    return tr, time.perf_counter() - t0


def measure(duration: float = 1.0, engines=None, progress=None, desc: RobotDescription | None = None) -> dict:
    """{"duration_s", "points": [{engine, label, case, setting, wall_s_per_s, errors}],
    "failures": [...]}; an engine or setting that fails is listed, the others go on.
    ``desc``: the robot (default the built-in D3S-800)."""
    desc = desc or RobotDescription.default()
    g = desc.geometry
    exact = create(exact_engine(), desc)
    refs = {"kinematic": exact.run(CASES["kinematic"](duration, geometry=g)),
            "pd": create(exact_engine(), desc, integrator="DOP853", rtol=1e-13, atol=1e-14).run(
                CASES["pd"](duration, geometry=g))}
    names = [n for n in installed() if engines is None or n in engines]
    plan = [(n, sweep, lab, v, kw) for n in names for sweep, lab, v, kw in _settings(n)]
    points, failures = [], []
    for k, (name, sweep, label, value, kw) in enumerate(plan):
        try:
            eng = create(name, desc, **kw)
            for case, make in CASES.items():
                tr, wall = _timed(eng, make(duration, geometry=g))
                c = compare(refs[case], tr)
                points.append({"engine": name, "sweep": sweep, "label": label, "case": case, "setting": value,
                               "wall_s_per_s": wall / duration,
                               "errors": {m: c[m]["max"] for m in METRICS if m in c}})
        except Exception as exc:  # noqa: BLE001 - one setting failing keeps the others
            failures.append({"engine": name, "label": label, "error": f"{type(exc).__name__}: {exc}"})
        if progress is not None:
            progress((k + 1) / len(plan))
    return {"duration_s": duration, "points": points, "failures": failures}


def jobs(res: dict) -> list[list]:
    """Per job: the cheapest measured engine setting that meets it (error, wall s per s), and
    the most accurate foreign engine's figure beside it."""
    rows = []
    exact = exact_engine()
    for what, case, need in JOBS:
        pts = [p for p in res["points"] if p["case"] == case]
        ok = [p for p in pts if all(p["errors"].get(m, np.inf) <= v for m, v in need.items())]
        foreign = [p for p in ok if p["engine"] != exact]
        need_s = ", ".join(f"{m} <= {v:g}" for m, v in need.items())
        for pool, who in ((ok, "any engine"), (foreign, "of the other engines")):
            if not pool:
                rows.append([what, need_s, who, "none measured meets it", "-", "-"])
                continue
            best = min(pool, key=lambda p: p["wall_s_per_s"])
            errs = ", ".join(f"{p:.2g}" for p in (best["errors"].get(m) for m in need) if p is not None)
            rows.append([what, need_s, who, best["label"], errs, best["wall_s_per_s"]])
    return rows


def figure(res: dict, out):
    from deltabench.reports.plots import plt, save

    fig, axs = plt.subplots(len(CASES), len(METRICS), figsize=(5 * len(METRICS), 3.8 * len(CASES)), squeeze=False)
    for r, case in enumerate(CASES):
        for c, (metric, words) in enumerate(METRICS.items()):
            ax = axs[r, c]
            pts = [p for p in res["points"] if p["case"] == case and metric in p["errors"]]
            for sweep in dict.fromkeys(p["sweep"] for p in pts):  # one line per setting swept
                mine = sorted((p for p in pts if p["sweep"] == sweep), key=lambda p: p["setting"] or 0.0)
                ax.loglog([p["wall_s_per_s"] for p in mine], [max(p["errors"][metric], FLOOR) for p in mine], "o-",
                          label=sweep, ms=4)
            ax.set(title=f"{case}: {words}", xlabel="wall s per simulated s", ylabel=words)
            ax.grid(alpha=0.3, which="both")
            if pts:
                ax.legend(fontsize=7)
    fig.suptitle(f"Work-precision, {res['duration_s']:g} s of the paper path (each engine over its settings; "
                 f"an error below {FLOOR:g} drawn at it)")
    return save(fig, out, "work_precision.png")
