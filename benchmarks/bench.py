"""`deltabench bench`: performance figures with plots -- engine wall time and real-time
factor, how estimation and diagnosis cost grows with trajectory length, number of
parameters and number of experiments, and a campaign's wall time against its workers.
Every number is measured in the run that reports it."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.scenario import paper_pd_scenario, paper_scenario
from deltabench.engines.registry import (
    available,
    create,
    estimation_engine,
    estimation_settings,
    exact_engine,
    installed,
    trait,
    warm,
)
from deltabench.reports.plots import plt, save
from deltabench.reports.report import Section, Table, write_report

from . import work_precision

# The budgets, stated for a machine whose yardstick engine's 3 s paper path takes its
# yardstick_paper_s (engine trait); on another machine every budget scales with its own time.
# name -> (budget there, unit, what the bench measures it with, or None)
BUDGETS: dict[str, tuple[float, str, str | None]] = {
    "deltabench run": (480.0, "s", None),
    "deltabench run --quick": (90.0, "s", None),
    "test suite (python -m pytest -q)": (600.0, "s", None),
    "IDIM, base parameters, 8 s of data": (1.0, "s", "idim_base_8s"),
    "output error, base parameters, 8 s of data": (15.0, "s", "output_error_base_8s"),
}


def yardstick() -> tuple[str, float] | None:
    """(engine, its 3 s paper path at the budgets' machine) of the installed yardstick engine."""
    for name in installed():
        s = trait(name, "yardstick_paper_s")
        if s is not None:
            return name, float(s)
    return None


# A steady-state figure is the fastest of at least REPEATS runs (one run of a 20 ms engine
# varied by 40 % between processes on a shared machine: thread wake-ups, caches); an engine
# slower than REPEAT_BELOW_S per run is timed once. A faster one is repeated until its runs
# add up to MIN_TIMED_S (at most MAX_REPEATS runs): the fast path's first five runs of a process
# are far slower than its later ones (the allocator settling on its 9 MB of outputs;
# docs/performance.md), so three runs measured the start-up.
REPEATS, REPEAT_BELOW_S, MIN_TIMED_S, MAX_REPEATS = 3, 2.0, 0.2, 30


def _keep_timing(walls: list[float]) -> bool:
    if not walls:
        return True
    if walls[0] >= REPEAT_BELOW_S:
        return False
    return len(walls) < REPEATS or (sum(walls) < MIN_TIMED_S and len(walls) < MAX_REPEATS)


def _engines(quick, prog, desc: RobotDescription | None = None):
    """Each engine on the 3 s paper path (kinematic and PD) of ``desc`` (default the D3S-800):
    the first run of a fresh engine (compilation, caches) timed apart from the steady-state
    runs that the figures quote."""
    dur = 0.5 if quick else 3.0
    rows: list[list] = []
    res: dict[str, Any] = {}
    desc = desc or RobotDescription.default()
    for name in available():
        try:
            t0 = time.perf_counter()
            eng = create(name, desc)
            build = time.perf_counter() - t0
        except ImportError as exc:
            rows.append([name, "-", "-", "-", "-", "-", "-", f"skipped: {exc}"])
            continue
        rec: dict[str, Any] = {"build_s": build}
        t0 = time.perf_counter()
        warm(eng)  # compiled kernels and caches, timed apart
        rec["first_run_s"] = time.perf_counter() - t0
        for sc in (paper_scenario(dur, geometry=desc.geometry), paper_pd_scenario(dur, geometry=desc.geometry)):
            walls: list[float] = []
            with prog.task(f"{sc.name} on {name}") as cb:
                while _keep_timing(walls):
                    t0 = time.perf_counter()
                    eng.run(sc, progress=cb)
                    walls.append(time.perf_counter() - t0)
            rec[sc.name] = min(walls)
            rec[f"{sc.name}_runs_s"] = walls
        res[name] = rec
        rows.append([name, dur, rec["build_s"], rec["first_run_s"], rec["paper"], dur / rec["paper"], rec["paper_pd"],
                     dur / rec["paper_pd"]])
    timed = list(res)
    ratios = {}
    fp = res.get(exact_engine())
    for other in res:
        target = trait(other, "speed_ratio_target")
        if fp and target is not None:
            ratios[other] = {"paper": res[other]["paper"] / fp["paper"],
                             "paper_pd": res[other]["paper_pd"] / fp["paper_pd"], "target": target}
    res["ratios"] = ratios
    res["s_per_simulated_s"] = {n: {k: res[n][k] / dur for k in ("paper", "paper_pd")} for n in timed
                                if trait(n, "s_per_simulated_s_budget") is not None}
    return rows, res


def base_estimation(quick, prog, duration: float | None = None, cad: RobotDescription | None = None):
    """Base-parameter IDIM and output error on the fast path, 8 s (quick: 2 s; or
    ``duration``) of 1 kHz data of a robot whose CAD is off (the first fit of a process timed
    apart: compilation)."""
    from deltabench.estimation.excitation import random_motion
    from deltabench.estimation.idim import IDIM
    from deltabench.estimation.output_error import OutputError
    from deltabench.estimation.virtual import VirtualExperiment, mismatched_truth

    dur = duration or (2.0 if quick else 8.0)
    cad = cad or RobotDescription.default()
    meas, _ = VirtualExperiment(mismatched_truth(cad), motion=random_motion(500, geometry=cad.geometry),
                                duration=dur).run()
    meas.path = f"mismatch_{dur:g}s"
    out: dict[str, Any] = {"data_s": dur}
    t0 = time.perf_counter()
    IDIM(description=cad).fit([meas])
    out["idim_first_s"] = time.perf_counter() - t0
    for label, cls in (("idim", IDIM), ("output_error", OutputError)):
        with prog.task(f"{label}, base parameters, {dur:g} s") as cb:
            t0 = time.perf_counter()
            est = cls(description=cad).fit([meas], progress=cb)
            out[f"{label}_base_{dur:g}s"] = time.perf_counter() - t0
            out[f"{label}_evaluations"] = getattr(est.fit, "nfev", None)  # IDIM runs no evaluations
    return out


def _output_error_engines(quick, prog):
    """Output error on Exudyn and pybullet, before and after the speed measures (warm start
    from IDIM, replays reused, a Jacobian kept while the parameters barely move, a second
    weighting pass only when the noise estimate moved), on the same data: four masses, the
    Richardson pair at 1 and 0.5 ms as in the Table 3 stage."""
    from deltabench.estimation.output_error import OutputError
    from deltabench.estimation.table3 import experiment
    from deltabench.estimation.virtual import MASSES

    window = 0.6 if quick else 2.0
    init = RobotDescription.paper()
    meas = experiment(window, 0).run()[0]
    meas.path = f"table3_{window:g}s"
    out: dict[str, Any] = {"data_s": window, "engines": {}}
    before: dict[str, Any] = {"start": "prior", "jacobian_reuse": 0.0, "reuse_replays": False, "reweight_always": True,
              "step_tol_sigma": 0.0}
    for name in available():
        try:
            if trait(name, "sampled_drive_order") != 1:
                continue  # the first-order engines, whose replays are extrapolated
            create(name, init)
        except ImportError as exc:
            out["engines"][name] = {"skipped": str(exc)}
            continue
        rec = {}
        for label, opts in (("before", before), ("after", {})):
            with prog.task(f"output error on {name}, {label}") as cb:
                t0 = time.perf_counter()
                est = OutputError(MASSES, engine=name, description=init,
                                  engine_settings=estimation_settings(name, "output_error"), **opts).fit(
                                      [meas], progress=cb)
                rec[label] = {"wall_s": time.perf_counter() - t0, "evaluations": est.fit.nfev,
                              "values": est.values.tolist(), "std": est.std}
        rec["speedup"] = rec["before"]["wall_s"] / rec["after"]["wall_s"]
        rec["largest_change_in_sigma"] = max(abs(a - b) / s for a, b, s in
                                             zip(rec["after"]["values"], rec["before"]["values"], rec["before"]["std"]))
        out["engines"][name] = rec
    return out


def budgets(eres: dict, base: dict, full: bool = True) -> dict:
    """Each budget at the reference machine, scaled by this machine's yardstick time (the 3 s
    paper path: full runs only), with what this run measured where the bench measures it."""
    ys = yardstick()
    here_s = eres.get(ys[0], {}).get("paper") if (full and ys is not None) else None
    scale = None if (here_s is None or ys is None) else here_s / ys[1]
    measured = {"idim_base_8s": base.get("idim_base_8s"), "output_error_base_8s": base.get("output_error_base_8s")}
    table: dict[str, tuple[float, str, str | None]] = dict(BUDGETS)
    for name, r in eres.get("s_per_simulated_s", {}).items():
        key = f"{name}_s_per_s"
        table[f"{name}, wall s per simulated s"] = (float(trait(name, "s_per_simulated_s_budget")), "s/s", key)
        measured[key] = max(r.values())
    rows = []
    for label, (b, unit, what) in table.items():
        here = None if scale is None else b * scale
        m = None if what is None else measured.get(what)
        rows.append({"budget": label, "at_reference_machine": b, "unit": unit, "scaled_here": here, "measured": m,
                     "met": None if m is None or here is None else m <= here})
    return {"yardstick_engine": None if ys is None else ys[0], "yardstick_paper_s": here_s,
            "yardstick_paper_s_reference": None if ys is None else ys[1], "scale": scale, "rows": rows}


def scaling(quick, prog):
    from deltabench.estimation.diagnosis import Diagnosis
    from deltabench.estimation.idim import IDIM
    from deltabench.estimation.output_error import OutputError
    from deltabench.estimation.table3 import experiment
    from deltabench.estimation.virtual import MASSES

    init = RobotDescription.paper()
    lengths = (1.0, 2.0, 4.0) if quick else (2.0, 4.0, 8.0)
    meas = {L: experiment(L, 0).run()[0] for L in lengths}
    out: dict[str, Any] = {"length": {}, "params": {}, "experiments": {}}
    for L, m in meas.items():
        m.path = f"{L:g}s"
        rec = {}
        for label, fn in (("idim", lambda m=m: IDIM(MASSES, description=init).fit([m])),
                          ("output_error", lambda m=m: OutputError(MASSES, description=init).fit([m])),
                          ("diagnosis", lambda m=m: Diagnosis(description=init).fit([m]))):
            with prog.task(f"{label}, {L:g} s") as cb:
                t0 = time.perf_counter()
                fn()
                rec[label] = time.perf_counter() - t0
                cb(1.0)
        out["length"][L] = rec
    m = meas[lengths[-1]]
    from deltabench.engines.model.effects import Effect

    fr = init.with_effects(Effect("viscous_friction"), Effect("coulomb_friction"), Effect("rotor_inertia"))
    sets = {4: MASSES, 7: MASSES + ["b1", "b2", "b3"],
            13: MASSES + ["b1", "b2", "b3", "fc1", "fc2", "fc3", "J1", "J2", "J3"]}
    for k, names in sets.items():
        rec = {}
        for label, cls in (("idim", IDIM), ("output_error", OutputError)):
            t0 = time.perf_counter()
            cls(names, description=fr).fit([m])
            rec[label] = time.perf_counter() - t0
        out["params"][k] = rec
    short = meas[lengths[0]]
    for n in (1, 2, 4):
        files = [short] * n
        t0 = time.perf_counter()
        IDIM(MASSES, description=init).fit(files)
        t1 = time.perf_counter()
        OutputError(MASSES, description=init).fit(files)
        out["experiments"][n] = {"idim": t1 - t0, "output_error": time.perf_counter() - t1}
    return out


def workers(quick, out_dir, prog):
    """A campaign of short diagnosis tasks against the pool's workers; the pool is
    started and warmed (imports, compiled kernels) before the clock starts."""
    from . import campaign

    tasks = campaign.tasks_of(range(4 if quick else 8), methods=["diagnose"], effects=["viscous_friction"],
                              duration=2.0)
    res = {}
    for w in (1, 2):
        ex = campaign.ProcessExecutor(w)
        try:
            list(ex.map(campaign.run_task, campaign.tasks_of(range(100, 100 + w), duration=1.0)))  # warm-up
            with prog.task(f"campaign, {w} worker(s)") as cb:
                t0 = time.perf_counter()
                campaign.run_campaign(tasks, Path(out_dir) / f"campaign_w{w}", ex, progress=cb)
                res[w] = time.perf_counter() - t0
        finally:
            ex.close()
        for p in (Path(out_dir) / f"campaign_w{w}" / "cache").glob("*.json"):
            p.unlink()  # a cache would time nothing the next time
    return {"tasks": len(tasks), "kind": "diagnosis of 2 s of data", "wall_s": res}


def baselines(engine: str | None = None, window_s: float = 1.0, minimize_iter: int = 150, settings=None) -> dict:
    """deltabench's output error against the baselines a user would write, on one window of
    virtual data (Table 3 truth, seed 0): wall time, engine runs and the ratio to ours."""
    from deltabench.estimation.output_error import OutputError
    from deltabench.estimation.table3 import experiment
    from deltabench.estimation.virtual import MASSES

    from .bench_estimation import baseline_exudyn_minimize, baseline_least_squares

    engine = engine or estimation_engine()
    settings = settings or {}
    init = RobotDescription.paper()
    meas = experiment(window_s, 0).run()[0]
    t0 = time.perf_counter()
    est = OutputError(MASSES, engine=engine, description=init, engine_settings=settings).fit([meas])
    ours = time.perf_counter() - t0
    rows = [{"method": f"deltabench output error ({engine})", "wall_s": ours, "nfev": est.fit.nfev,
             "ratio": 1.0, "values": est.values.tolist()}]
    for label, fn in (("scipy least_squares, finite differences", baseline_least_squares),
                      ("exudyn.processing.Minimize (Nelder-Mead)",
                       lambda e, m: baseline_exudyn_minimize(e, m, minimize_iter))):
        eng = create(engine, init, **settings)
        try:
            wall, vals, nfev = fn(eng, meas)
        except ImportError as exc:
            rows.append({"method": label, "wall_s": None, "nfev": None, "ratio": None, "error": str(exc)})
            continue
        rows.append({"method": label, "wall_s": wall, "nfev": nfev, "ratio": wall / ours, "values": list(vals)})
    return {"engine": engine, "window_s": window_s, "minimize_iter": minimize_iter, "rows": rows}


def baselines_figure(base, out):
    """Wall time of ours and of each baseline on the same data, with the ratio on each bar."""
    rows = [r for r in base["rows"] if r.get("wall_s")]
    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.barh(range(len(rows)), [r["wall_s"] for r in rows], color=["C0"] + ["C3"] * (len(rows) - 1))
    for k, r in enumerate(rows):
        ax.text(r["wall_s"], k, f"  {r['wall_s']:.2f} s ({r['ratio']:.1f}x, {r['nfev'] or '?'} runs)", va="center",
                fontsize=8)
    ax.set_yticks(range(len(rows)), [r["method"] for r in rows], fontsize=8)
    ax.set_xscale("log")
    ax.set_xlim(right=max(r["wall_s"] for r in rows) * 20)
    ax.invert_yaxis()
    ax.set(xlabel="wall s (log)",
           title=f"output error vs baselines: {base['window_s']:g} s of data on {base['engine']}")
    ax.grid(alpha=0.3, axis="x")
    return save(fig, out, "baselines.png")


def scaling_tables(sc) -> list:
    L, K, N = sorted(sc["length"]), sorted(sc["params"]), sorted(sc["experiments"])
    return [Table(["data s", "IDIM s", "output error s", "diagnosis s"],
                  [[x, *[sc["length"][x][k] for k in ("idim", "output_error", "diagnosis")]] for x in L]),
            Table(["parameters", "IDIM s", "output error s"], [[k, *sc["params"][k].values()] for k in K]),
            Table(["experiments", "IDIM s", "output error s"], [[n, *sc["experiments"][n].values()] for n in N])]


def workers_text(wk) -> str:
    return (f"Campaign of {wk['tasks']} tasks ({wk['kind']}) on a warmed process pool: "
            + ", ".join(f"{w} worker(s) {t:.1f} s" for w, t in wk["wall_s"].items()) + ".")


def baselines_table(base) -> Table:
    return Table(["method", "wall s", "engine runs", "x deltabench"],
                 [[r["method"], r["wall_s"], r["nfev"], r["ratio"]] for r in base["rows"]],
                 f"{base['window_s']:g} s of data on {base['engine']}, four masses; "
                 "ratio = wall time / deltabench output error on the same data")


def scaling_figure(sc, wk, out):
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    L = sorted(sc["length"])
    for label in ("idim", "output_error", "diagnosis"):
        axes[0].plot(L, [sc["length"][x][label] for x in L], "o-", label=label)
    axes[0].set(xlabel="trajectory length, s", ylabel="wall s", title="cost vs length (fast path)")
    K = sorted(sc["params"])
    for label in ("idim", "output_error"):
        axes[1].plot(K, [sc["params"][k][label] for k in K], "o-", label=label)
    axes[1].set(xlabel="parameters", ylabel="wall s", title="cost vs parameters")
    N = sorted(sc["experiments"])
    for label in ("idim", "output_error"):
        axes[2].plot(N, [sc["experiments"][n][label] for n in N], "o-", label=label)
    W = sorted(wk["wall_s"])
    axes[2].plot(W, [wk["wall_s"][w] for w in W], "s--", label=f"campaign of {wk['tasks']} vs workers")
    axes[2].set(xlabel="experiments / workers", ylabel="wall s", title="cost vs experiments and workers")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return save(fig, out, "bench_scaling.png")


def run_bench(out, quick: bool = False, desc: RobotDescription | None = None) -> int:
    """The bench; ``desc``: a robot other than the D3S-800 for the engines' times, the base-parameter
    estimation and the work-precision (the machine's yardstick, the D3S-800's paper path, is then
    not measured, and the budgets are not scaled)."""
    from deltabench.progress import Progress

    out = Path(out)
    prog = Progress()
    erows, eres = _engines(quick, prog, desc)
    base = base_estimation(quick, prog, cad=desc)
    oe = _output_error_engines(quick, prog)
    sc = scaling(quick, prog)
    wk = workers(quick, out, prog)
    with prog.task("work-precision of every engine") as cb:
        wp = work_precision.measure(0.2 if quick else 1.0, progress=cb, desc=desc)
    with prog.task("baselines (fast path, 1 s window)") as cb:
        base_lines = baselines(exact_engine(), 1.0, 150 if quick else 300)
        cb(1.0)
    bud = budgets(eres, base, full=not quick and (desc is None or desc.is_d3s800))
    ratio_rows = [[o, r["paper"], r["paper_pd"], r["target"], "met" if r["paper"] >= r["target"] else "MISSED"]
                  for o, r in eres.get("ratios", {}).items()]
    oe_rows = []
    for name, r in oe["engines"].items():
        if "skipped" in r:
            oe_rows.append([name, "-", "-", "-", "-", "-", f"skipped: {r['skipped']}"])
            continue
        oe_rows.append([name, r["before"]["wall_s"], r["before"]["evaluations"], r["after"]["wall_s"],
                        r["after"]["evaluations"], r["speedup"], f"{r['largest_change_in_sigma']:.2g} sigma"])
    sections = [
        Section("Machine and budgets", [
            f"This machine's {bud['yardstick_engine']} 3 s paper path: {bud['yardstick_paper_s']} s (budgets are "
            f"stated for {bud['yardstick_paper_s_reference']} s; scale {bud['scale']}). Run and test-suite times are "
            "measured outside the bench (README); the others below are measured in this run." if bud["scale"] else
            "No yardstick time (quick mode, or the yardstick engine is not installed): budgets are not scaled."],
            [Table(["budget", "there", "unit", "scaled here", "measured here", "met"],
                   [[r["budget"], r["at_reference_machine"], r["unit"], r["scaled_here"], r["measured"], r["met"]]
                    for r in bud["rows"]])]),
        Section("Engines: wall time and real-time factor", [
            "First run: a fresh engine's first two 10 ms runs (compiled kernels, caches), timed apart from the "
            f"steady-state runs; a wall time is the fastest of at least {REPEATS} runs, of as many as add up to "
            f"{MIN_TIMED_S:g} s (at most {MAX_REPEATS}), or of one run for an engine slower than {REPEAT_BELOW_S:g} s "
            "(every run's time is in the JSON)."], [Table(
            ["engine", "simulated s", "build s", "first run s", "kinematic wall s", "RTF", "PD wall s", "RTF"], erows),
            Table(["engine", "fast path faster on the paper path (x)", "on the PD path (x)", "target (x)", ""],
                  ratio_rows, "the fast path with all outputs (poses, reactions, energy, base wrench)")]),
        Section("Estimation in base parameters (fast path)", [],
                [Table(["quantity", "value"], [[k, v] for k, v in base.items()])]),
        Section("Output error on Exudyn and pybullet: before and after", [
            "Before: started from the prior, every replay recomputed, a fresh Jacobian at every step, two weighting "
            "passes always. After: started from the fast IDIM estimate, the replay at a point reused, a Jacobian "
            "kept within 0.1 of the parameters' scales, a second pass only when the noise estimate moved by 25 %."],
            [Table(["engine", "before s", "evaluations", "after s", "evaluations", "speed-up", "estimates moved by"],
                   oe_rows)]),
        Section("Estimation and diagnosis cost (fast path, four masses)", [workers_text(wk)], scaling_tables(sc),
                [scaling_figure(sc, wk, out)]),
        Section("Work-precision: which engine for which job", [
            f"Each engine over the settings it declares (step, tolerance, solver passes), on {wp['duration_s']:g} s "
            "of the paper path kinematically driven and under the sampled PD drive: the largest error against the "
            "exact solution (the fast path in closed form, or by DOP853 at rtol 1e-13) against the wall time per "
            "simulated second, measured in this run. The table takes, per job, the cheapest setting measured that "
            "meets the job's errors."] + [f"Failed: {f['label']}: {f['error']}" for f in wp["failures"]],
            [Table(["job", "needs", "from", "cheapest setting that meets it", "its errors", "wall s per s"],
                   work_precision.jobs(wp))], [work_precision.figure(wp, out)]),
        Section("Baselines", ["The same output-error problem solved the ways a user would otherwise "
                              "write it."], [baselines_table(base_lines)], [baselines_figure(base_lines, out)]),
    ]
    write_report(out, "deltabench bench", sections,
                 {"engines": eres, "base_estimation": base, "output_error_engines": oe, "budgets": bud,
                  "scaling": sc, "workers": wk, "baselines": base_lines, "work_precision": wp, "quick": quick})
    prog.note(f"{bud['yardstick_engine']} 3 s paper path {bud['yardstick_paper_s']} s -> budgets x {bud['scale']}")
    for o, r in eres.get("ratios", {}).items():
        prog.note(f"{exact_engine()} {r['paper']:.0f}x faster than {o} on the paper path (target {r['target']:.0f}x)")
    for name, r in eres.get("s_per_simulated_s", {}).items():
        prog.note(f"{name} {max(r.values()):.2f} s per simulated s")
    prog.note(f"bench: {out / 'index.html'}")
    return 0
