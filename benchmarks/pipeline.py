"""`deltabench run`: the main job on the built-in D3S-800 defaults.

Stages run in order (the CAD stage's job runs in a worker process from the start and is
collected later, RUN_AFTER); each returns a report section and its
results, a failing stage is marked failed and the others still run. Figures are drawn by a
worker process (reports/render.py) while the next stage computes. The report is rewritten
after every stage, so an interrupted run (Ctrl-C: exit 130) keeps what finished.
"""

from __future__ import annotations

from typing import Any

import contextlib
import time
import traceback
from pathlib import Path

import numpy as np

from deltabench.cad import job as cad_job
from deltabench.engines.model import checks, kinematics
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.files import json_text
from deltabench.engines.model.geometry import KINDS
from deltabench.engines.model.scenario import free_swing, paper_pd_scenario, paper_scenario
from deltabench.engines.registry import available, create, data_engine, exact_engine, is_exact
from deltabench.engines.registry import warm as warm_engine  # the stage loop's `warm` is its timings
from deltabench.reports import plots, render
from deltabench.reports.report import Section, Table, write_report

from deltabench import interrupt
from .harness import compare
from .progress import Progress


def _stage_model(desc, ctx):
    th0 = kinematics.home_angles(desc.geometry)
    rng = np.random.default_rng(ctx["seed"])
    P = np.array(desc.geometry.home) + rng.uniform([-0.3, -0.3, -0.25], [0.3, 0.3, 0.25], (2000, 3))
    th = kinematics.inverse(P, desc.geometry)
    err = float(np.abs(kinematics.forward(th, desc.geometry) - P).max())
    rows = []
    for k in KINDS:
        b = desc.bodies[k]
        I = b.inertia_matrix
        rows.append([k, b.mass, *b.com, I[0, 0], I[1, 1], I[2, 2], b.source[:60]])
    res = {"home_angle_deg": float(np.rad2deg(th0[0])), "ik_fk_roundtrip_max_m": err,
           "roundtrip_samples": len(P), "seed": ctx["seed"], "description": desc.to_dict()}
    sec = Section("Robot description and kinematics", [
        f"Inertial parameters: {desc.name} ({desc.source}).",
        f"Home motor angle {res['home_angle_deg']:.6f} deg (spec check value -1.528476 deg). "
        f"IK -> FK round trip over {len(P)} random workspace points (seed {ctx['seed']}): "
        f"max error {err:.2e} m."],
        [Table(["body", "mass kg", "cx m", "cy m", "cz m", "Ixx", "Iyy", "Izz (kg m^2, about COM)",
                "source"], rows, "per body kind, body frames of engines/model/kernels/")])
    return sec, res


def _start_cad(ctx):
    # a worker process from the start: 4.7 s of CadQuery/OCP alone (6.3 s of CPU), independent of
    # the engines' stages
    return render.Job(cad_job.regenerate_and_check, ctx["out"] / "cad", not ctx["quick"])


def _stage_cad(desc, ctx):
    with ctx["progress"].task("CAD regeneration (in a worker process)") as cb:
        res, problems, tables, rows = ctx["cad_job"].result()
        cb(1.0)
    sec = Section("CAD model and mass properties", [
        "Parts generated with CadQuery in their engine body frames; mass properties from the "
        "re-imported STEP files (OCP), cross-checked on the shape and on the STL (trimesh). "
        + ("The committed mass-properties file and STEP files match this regeneration."
           if not problems else f"MISMATCH with the committed files: {problems[:5]}"),
        f"The engines in this run use: {desc.name} ({desc.source})."],
        tables, [res["paths"]["assembly_png"]] if "assembly_png" in res["paths"] else [],
        status="ok" if not problems else "failed")
    if problems:
        raise RuntimeError(f"CAD check failed: {problems[:3]}")
    return sec, {"check_problems": problems, "table": rows, "checks": res["data"]["checks"]}


def _stage_statics(desc, ctx):
    from deltabench.engines.model.scenario import Hold, Kinematic, Scenario

    hold = Scenario("hold", 0.002, Kinematic(Hold()), output_rate_hz=1000)
    rows, res = [], {}
    for label, d in ((desc.name, desc), ("paper-table2", RobotDescription.paper())):
        vw = checks.virtual_work_torque(d)
        res[label] = {"virtual_work_Nm": vw.tolist()}
        for name in ctx["engines"]:
            eng = ctx["engine"][name]
            eng.set_description(d)
            tau = eng.run(hold).tau[0]
            res[label][name] = tau.tolist()
            rows.append([label, name, *tau, float(np.abs(tau - vw).max())])
            eng.set_description(desc)
        rows.append([label, "virtual work dV/dtheta", *vw, 0.0])
    return Section("Static holding torque at home", [
        "Torque each motor needs to hold the robot at home, against the virtual-work value "
        "(6th-order difference of the potential energy), for the run's description and for "
        "Table 2 (spec check value -19.851 N m)."],
        [Table(["description", "source", "tau1 N m", "tau2 N m", "tau3 N m", "max diff to virtual work"],
               rows)]), res


def _run_all(scenario, ctx, label):
    trajs = []
    for name in ctx["engines"]:
        try:
            with ctx["progress"].task(f"{label}: {name}") as cb:
                trajs.append(ctx["engine"][name].run(scenario, progress=cb))
        except Exception as exc:  # one engine failing keeps the others' results
            interrupt.reraise_if_requested(exc)
            ctx.setdefault("engine_failures", []).append(f"{label} on {name}: {type(exc).__name__}: {exc}")
            ctx["progress"].note(f"{label} on {name} FAILED: {exc}")
    if not trajs:
        raise RuntimeError(f"{label}: every engine failed")
    return trajs


def _scenario_stage(title, scenario, ctx, text):
    out = ctx["out"] / scenario.name
    trajs = _run_all(scenario, ctx, scenario.name)
    ref = trajs[0]
    res = {"scenario": scenario.describe(), "engines": {}}
    rows = []
    for tr in trajs:
        eb = checks.energy_balance(tr, ctx['engine'][tr.engine].description)
        tr.save(out)
        if "closure_residual_max_m" not in tr.diagnostics:  # engines with a drift guard record it
            closure = checks.closure_residual(tr, ctx["engine"][tr.engine].description.geometry)
            tr.diagnostics["closure_residual_max_m"] = None if closure is None else float(closure.max())
        entry = {"energy_balance": eb, "wall_time_s": tr.diagnostics.get("wall_time_s"),
                 "diagnostics": tr.diagnostics, "final_platform_m": tr.platform[-1].tolist()}
        if tr is not ref:
            entry["vs_" + ref.engine] = compare(ref, tr)
        res["engines"][tr.engine] = entry
        c = entry.get("vs_" + ref.engine, {})
        rows.append([tr.engine, tr.diagnostics.get("wall_time_s", float("nan")),
                     scenario.duration / max(tr.diagnostics.get("wall_time_s", 1e-9), 1e-9),
                     eb["work_J"], eb["energy_change_J"], eb["error_J"],
                     tr.diagnostics.get("closure_residual_max_m", float("nan")),
                     c.get("platform_position_m", {}).get("max", 0.0),
                     c.get("motor_torque_Nm", {}).get("max", 0.0),
                     c.get("motor_force_N", {}).get("max", 0.0)])
    figs = plots.trajectory_figures(trajs, out)
    sec = Section(title, text + [
        f"P(end) = {np.array2string(ref.platform[-1], precision=5)} m ({ref.engine})."],
        [Table(["engine", "wall s", "real-time factor", "drive work J", "energy change J",
                "work - energy J", "joint closure gap m", f"max |P - P_{ref.engine}| m",
                "max torque diff N m", "max motor force diff N"], rows)], figs)
    return sec, res


def _stage_estimation(ctx):
    from deltabench.estimation import table3
    from deltabench.reports import estimation_plots

    mode = "quick" if ctx["quick"] else "full"
    res = table3.reproduce(mode, seed=ctx["seed"], engines=ctx["engines"], task=ctx["progress"].task)
    meas = res.pop("measurement")
    out = ctx["out"] / "estimation"
    out.mkdir(parents=True, exist_ok=True)
    meas.save(out / "table3_data.csv")
    names = list(res["truth"])
    head = ["estimated by", "data s", "wall s"] + [f"{n} kg" for n in names] + ["fit initial", "fit final", "status"]
    rows = [["paper Table 2 (initial)", "", ""] + [res["initial"][n] for n in names] + ["", "", ""],
            ["paper Table 3 (estimated)", "", ""] + [res["paper"][n][1] for n in names] + ["", "", ""],
            ["truth of this virtual experiment", res["data_s"], ""] + [res["truth"][n] for n in names] + ["", "", ""]]
    figs, failures = [], []
    for run in res["runs"]:
        est = run.get("estimate")
        label = f"{run['method']} on {run['engine']}"
        if est is None:
            rows.append([label, run["data_s"], run["wall_time_s"]] + ["-"] * len(names) + ["", "", run["error"][:80]])
            failures.append(label)
            continue
        vals = []
        for n in names:
            p = est["parameters"][n]
            vals.append(f"{p['value']:.4f} +- {p['std']:.4f}" if p["std"] is not None else f"{p['value']:.4f} (n.i.)")
        rows.append([label, run["data_s"], run["wall_time_s"]] + vals +
                    [est["fit"].get("initial"), est["fit"].get("final"),
                     "ok" if est["converged"] else est["message"][:60]])
        if is_exact(run["engine"]):
            sub = out / run["method"]
            sub.mkdir(exist_ok=True)
            figs += estimation_plots.estimate_figures(est, sub)
    from deltabench.estimation.virtual import DEFAULT_COUNTS, DEFAULT_TORQUE_NOISE

    text = [
        f"A virtual D3S-800 (fast path, sampled PD drive at 1 kHz, encoder {DEFAULT_COUNTS} counts/rev, torque "
        f"noise {DEFAULT_TORQUE_NOISE:g} N m, seed {res['seed']}) whose true masses are the paper's Table 3 estimates; "
        "every estimation starts from Table 2. Centres of mass and inertias about them are held at "
        "Table 2 (the data cannot separate an arm's mass from its centre of mass: see assumptions).",
        "Output error on Exudyn and pybullet replays the drive at 1 ms and 0.5 ms steps and "
        "extrapolates (Richardson): both engines are first order under a held torque, and the "
        "extrapolation cancels the leading error term (the replay errors it leaves: docs/estimation.md, "
        "tests/test_estimation_engines.py). The reference DAE, the slowest engine, supplies an IDIM design "
        "on a short window only; its output error is not run here. Shorter windows are stated per row."]
    cal = res.get("calibration")
    tables = [Table(head, rows, "masses +- one sigma; fit = the method's metric (see its JSON)")]
    if cal:
        text.append(f"Calibration over {cal['seeds']} seeds (excitation and noise drawn from each, IDIM on "
                    f"the fast path, {cal['duration_s']:g} s each): the 95 % interval contains the truth in "
                    + ", ".join(f"{n} {k}/{cal['seeds']}" for n, k in cal["inside_95"].items()) + ".")
    fp_oe = next((r for r in res["runs"] if is_exact(r["engine"]) and r["method"] == "output_error"
                  and r.get("estimate")), None)
    if fp_oe:
        text.append("Identifiability (output error, fast path): " + ", ".join(
            f"{n} {v}" for n, v in fp_oe["estimate"]["identifiability"]["verdict"].items()) + ". " +
            " ".join(fp_oe["estimate"]["assumptions"][:2]))
    sec = Section("Parameter estimation: paper Table 3 reproduced", text, tables, figs,
                  status="failed" if failures else "ok")
    if failures:
        ctx.setdefault("engine_failures", []).extend(f"estimation: {f}" for f in failures)
    return sec, res


def _stage_identifiability(ctx):
    """A robot whose CAD is off: base parameters against the truth's, derived masses with
    their data and prior parts, and the four-mass fit that hides the assumption."""
    from deltabench.estimation import table3
    from deltabench.estimation.virtual import MISMATCH_COM
    from deltabench.reports import estimation_plots

    mode = "quick" if ctx["quick"] else "full"
    engine = data_engine(ctx["engines"])
    dur = table3.MISMATCH_PLAN[mode]["data_s"]
    with ctx["progress"].task(f"mismatched-prior data on {engine} ({dur:g} s)") as cb:
        res = table3.mismatched_prior(dur, ctx["seed"], engine, task=ctx["progress"].task)
        cb(1.0)
    out = ctx["out"] / "identifiability"
    out.mkdir(parents=True, exist_ok=True)
    beta_true = res["truth"]["base_parameters"]
    runs = [r for r in res["runs"] if r.get("estimate")]
    base_runs = [r for r in runs if r["estimate"].get("mode") == "base_parameters"]
    head = ["base parameter", "truth"] + [f"{r['method']}" for r in base_runs]
    rows: list[list] = []
    worst: dict[str, Any] = {}
    for k, bt in enumerate(beta_true):
        row = [base_runs[0]["estimate"]["base_parameters"]["items"][k]["name"] if base_runs else k, bt]
        for r in base_runs:
            it = r["estimate"]["base_parameters"]["items"][k]
            z = (it["value"] - bt) / it["std"] if it["std"] else None
            # a base parameter the data did not identify counts as missed, not as 0 sigma
            worst[r["method"]] = max(worst.get(r["method"], 0.0), np.inf if z is None else abs(z))
            row.append(f"{it['value']:.5g} +- {it['std']:.2g} ({z:+.2f} sigma)" if z is not None
                       else f"{it['value']:.5g}")
        rows.append(row)
    # output error against IDIM: its unquantised replay leaves a ~1.2-sigma bias on three
    # base parameters per 4 s (docs/estimation.md), so it is held to agreeing with IDIM
    by = {r["method"]: r["estimate"]["base_parameters"]["items"] for r in base_runs}
    agree = None
    if "idim" in by and "output_error" in by:
        agree = max((abs(a["value"] - b["value"]) / np.hypot(a["std"], b["std"]) if a["std"] and b["std"] else np.inf)
                    for a, b in zip(by["output_error"], by["idim"]))
    mrows = []
    for n, t in res["truth"]["masses"].items():
        row = [n, t]
        for r in runs:
            p = r["estimate"]["parameters"][n]
            if p.get("std"):
                row.append(f"{p['value']:.4g} +- {p['std']:.2g} ({(p['value'] - t) / p['std']:+.1f} sigma; data alone "
                           f"+- {p['std_data']:.2g})")
            else:
                row.append(f"{p['value']:.4g} (no std)")
        mrows.append(row)
    figs = []
    for r in base_runs:
        sub = out / r["method"]
        sub.mkdir(exist_ok=True)
        figs += [f for f in estimation_plots.estimate_figures(r["estimate"], sub) if f.name.startswith("derived")]
    sec = Section("Identifiability: a robot whose CAD is off", [
        f"Virtual data from the {engine} engine ({dur:g} s, PD drive, quantised encoder, torque noise, seed "
        f"{res['seed']}) of a robot with Table 3's masses, every centre of mass moved by {100 * MISMATCH_COM:.0f} % "
        "of its body's length and inertias 30 % off; every fit starts from the CAD and runs on the fast path.",
        "Base parameters (what the torques depend on): largest deviation from the truth's " + ", ".join(
            f"{m} {w:.2f} sigma" for m, w in worst.items())
        + (f"; output error against IDIM at most {agree:.2f} combined sigma (its known quantisation bias, "
           "docs/estimation.md)" if agree is not None else "") + ".",
        "Masses: derived values carry the prior's part of the uncertainty; the four-mass fit with the CAD's "
        "centres of mass and inertias held shows the data-only std a user used to get, beside the honest one."],
        [Table(head, rows, "base parameters: estimate +- one sigma (deviation from the truth's)"),
         Table(["mass", "truth"]
               + [f"{r['method']} ({'base' if r['estimate'].get('mode') == 'base_parameters' else 'four masses'})"
                  for r in runs], mrows, "masses: estimate +- std (data and prior)")], figs,
        status="ok" if worst.get("idim", np.inf) <= 3.0 and (agree is None or agree <= 3.0)
        and len(base_runs) == sum(1 for r in res["runs"] if r.get("mode") == "base_parameters") else "failed")
    res["worst_base_sigma"] = worst
    res["output_error_vs_idim_sigma"] = agree
    return sec, res


def _stage_diagnosis(ctx):
    from deltabench.engines.model.effects import Effect
    from deltabench.estimation.diagnosis import diagnose
    from deltabench.estimation.excitation import random_motion
    from deltabench.estimation.idim import IDIM
    from deltabench.estimation.virtual import LINK_MASSES_TABLE3, VirtualExperiment
    from deltabench.reports import diagnosis_plots

    # hidden from the workflow: viscous friction on all joints and a payload
    hidden = (Effect("viscous_friction", {"b1": 2.0, "b2": 2.2, "b3": 1.8}), Effect("payload_mass", {"m_payload": 0.3}))
    nominal = RobotDescription.paper()
    robot = nominal.with_params(LINK_MASSES_TABLE3)
    engine = data_engine(ctx["engines"])
    dur = 1.0 if ctx["quick"] else 2.0
    out = ctx["out"] / "diagnosis"

    def experiment(truth, seed, name):
        exp = VirtualExperiment(truth, motion=random_motion(seed + 11),
                                duration=dur, engine=engine, seed=seed, name=name)
        with ctx["progress"].task(f"virtual data '{name}' on {engine} ({dur:g} s)") as cb:
            return exp.write(out, progress=cb)["measurement"]

    hidden_meas = experiment(robot.with_effects(*hidden), ctx["seed"], "hidden_effects")
    clean_meas = experiment(robot, ctx["seed"] + 1, "clean_baseline_run")
    with ctx["progress"].task("diagnosis against the nominal description") as cb:
        cad = diagnose([hidden_meas], nominal, progress=cb,
                       nominal={"kind": "file", "source": nominal.source}).to_json()
    baseline = IDIM(description=nominal).fit([clean_meas])
    with ctx["progress"].task("diagnosis against a baseline estimated on a clean run") as cb:
        base = diagnose([hidden_meas], baseline.model(), progress=cb, rigid="held",
                        nominal={"kind": "baseline", "source": clean_meas.path}).to_json()
    secs = []
    for res, sub, title in ((cad, "against_nominal", "Diagnosis against the nominal description"),
                            (base, "against_baseline", "Diagnosis against a baseline of this robot")):
        (out / sub).mkdir(parents=True, exist_ok=True)
        secs.append(diagnosis_plots.section(res, diagnosis_plots.figures(res, out / sub), title))
    found_cad = {e["id"] for e in cad["effects"]}
    found_base = {e["id"] for e in base["effects"]}
    platform_change = [c for c in cad["rigid_body_changes"] if "payload_mass" in c["could_also_be"]]
    ok_cad = found_cad == {"viscous_friction"} and bool(platform_change)
    ok_base = found_base == {e.id for e in hidden}
    b_hidden = ", ".join(f"{v:g}" for v in hidden[0].parameters.values())
    text = [f"Virtual data from the {engine} engine ({dur:g} s, PD drive, quantised encoder, torque noise) of a robot "
            f"with the paper's estimated masses, hidden viscous friction ({b_hidden} N m s/rad) and a "
            f"{hidden[1].parameters['m_payload']:g} kg payload.",
            "Against the nominal description (Table 2) the rigid-body base parameters are re-identified first: the "
            "friction is named as an effect; the payload cannot be told from the platform-end mass, so it shows as "
            "that rigid-body change with payload_mass in 'could also be' "
            + ("(as found)." if ok_cad else f"(FOUND: effects {sorted(found_cad)}, payload-like change "
                                            f"{'yes' if platform_change else 'no'})."),
            "Against a baseline estimated (IDIM, base parameters) on a clean run of the same robot, the rigid body is "
            "held and both are named with their size "
            + ("(as found)." if ok_base else f"(FOUND: {sorted(found_base)})."),
            ]
    sec = Section("Diagnosis: hidden effects, against the nominal model and against a baseline", text,
                  [t for s_ in secs for t in s_.tables], [f for s_ in secs for f in s_.figures],
                  status="ok" if ok_cad and ok_base else "failed")
    sec.text += [f"{s_.title}: {p}" for s_ in secs for p in s_.text[:3]]
    return sec, {"against_nominal": cad, "against_baseline": base, "hidden": [e.to_dict() for e in hidden],
                 "wall_time_s": cad["wall_time_s"] + base["wall_time_s"]}


def _stage_campaign(ctx):
    """A small campaign on the process pool: a Monte Carlo of the estimators over seeds and a
    sweep of hidden effects, interrupted half way and resumed from its cache; a few tasks are
    then rerun from scratch and must match the resumed results bit for bit."""
    from deltabench.engines.model.files import canonical_json

    from . import campaign

    quick = ctx["quick"]
    seeds = range(ctx["seed"], ctx["seed"] + (3 if quick else 6))
    tasks = campaign.tasks_of(seeds, methods=("idim",) if quick else ("idim", "output_error"), duration=2.0)
    tasks += campaign.tasks_of(range(ctx["seed"], ctx["seed"] + (1 if quick else 2)), methods=("diagnose",),
                               effects=("viscous_friction", "payload_mass") if quick else
                               ("viscous_friction", "coulomb_friction", "payload_mass", "encoder_offset"),
                               duration=2.0)
    out = ctx["out"] / "campaign"
    for p in (out / "cache").glob("*.json"):
        p.unlink()  # this run's numbers are computed in this run
    # the quick job's campaign on one worker: a second one spent its 1.8 s of start-up (imports,
    # compiled kernels loaded) for no gain on 2 cores already busy with the figures (its stage took
    # 3.2 s either way; the whole job 23.8-24.0 -> 22.5-22.8 s, measured); the full job keeps two
    ex = campaign.ProcessExecutor(1 if quick else 2)
    half = len(tasks) // 2
    try:
        with ctx["progress"].task(f"campaign: {len(tasks)} tasks, interrupted after {half}") as cb:
            try:
                campaign.run_campaign(tasks, out, ex, progress=cb, stop_after=half)
            except campaign.Interrupted:
                pass
        with ctx["progress"].task("campaign: resumed") as cb:
            rec = campaign.run_campaign(tasks, out, ex, progress=cb)
    finally:
        ex.close()
    check = [tasks[0], tasks[-1]]  # one task run before the interruption, one after
    fresh = [r for _, r in campaign.SerialExecutor().map(campaign.run_task, check)]
    key = {campaign.task_key(t): i for i, t in enumerate(tasks)}

    def same(a, b):
        strip = lambda r: {k: v for k, v in r.items() if k != "wall_s"}  # noqa: E731
        return canonical_json(strip(a)) == canonical_json(strip(b))

    identical = all(same(f, rec["results"][key[campaign.task_key(t)]]) for t, f in zip(check, fresh))
    fig = campaign.plot(rec, out)
    rows = []
    for k, v in rec["summary"].items():
        if "inside_95" in v:
            rows.append([k, v["runs"], ", ".join(f"{n} {c}/{v['runs']}" for n, c in v["inside_95"].items()),
                         ", ".join(f"{n} {v['mean_error'][n]:+.4f}" for n in v["mean_error"])])
        else:
            rows.append([k, v["runs"], f"named exactly {v['named_exactly']}/{v['runs']}",
                         f"false alarms {v['false_alarms']}"])
    res = {k: rec[k] for k in ("executor", "tasks", "from_cache", "run_now", "wall_s", "summary")}
    res.update({"interrupted_after": half, "rerun_identical": identical, "seeds": list(seeds), "workers": ex.workers})
    sec = Section("Campaign: Monte Carlo and hidden-effect sweep", [
        f"{len(tasks)} tasks (seeds {seeds.start}-{seeds.stop - 1}, 2 s of virtual data each) on a process "
        f"pool of {ex.workers} worker{'s' if ex.workers > 1 else ''}, stopped after {half} finished tasks and "
        f"resumed: {rec['from_cache']} came from the cache, {rec['run_now']} ran on resuming "
        f"({rec['wall_s']:.1f} s). Two tasks rerun from scratch "
        f"(one from each side of the interruption) {'match' if identical else 'DO NOT match'} the resumed "
        "campaign bit for bit. `deltabench campaign` runs larger studies, on dask.distributed with --scheduler."],
        [Table(["study", "runs", "inside 95 % / named", "mean error kg / alarms"], rows)], [fig],
        status="ok" if identical else "failed")
    return sec, res


def _stage_performance(ctx):
    """How estimation cost grows (length, parameters, experiments, workers) and the baselines a
    user would otherwise run, measured now on the fast path."""
    from . import bench

    out = ctx["out"] / "performance"
    with ctx["progress"].task("performance: scaling") as cb:
        sc = bench.scaling(True, ctx["progress"])
        cb(1.0)
    wk = bench.workers(True, out, ctx["progress"])
    with ctx["progress"].task("performance: baselines (1 s window)") as cb:
        base = bench.baselines(exact_engine(), window_s=1.0, minimize_iter=150)
        cb(1.0)
    text = [bench.workers_text(wk),
            "Baselines: scipy least_squares with 2-point finite differences around engine.run, and "
            "exudyn.processing.Minimize (Nelder-Mead) on the same cost; `deltabench bench` and "
            "benchmarks/bench_estimation.py run them on the other engines."]
    tables = bench.scaling_tables(sc) + [bench.baselines_table(base)]
    figs = [bench.scaling_figure(sc, wk, out), bench.baselines_figure(base, out)]
    return Section("Performance: estimation cost and baselines", text, tables, figs), \
        {"scaling": sc, "workers": wk, "baselines": base}


def _timing_section(results) -> Section:
    """Wall time of every timed step of this run (nothing pasted: read from the results)."""
    rows = []
    for key in ("paper", "paper_pd", "free_swing"):
        for eng, e in (results.get(key, {}).get("engines") or {}).items():
            wall = e.get("wall_time_s")
            dur = results[key]["scenario"]["duration"]
            rows.append([f"{key} ({dur:g} s)", eng, wall, dur / wall if wall else None])
    for run in (results.get("estimation") or {}).get("runs", []):
        rows.append([f"{run['method']} ({run['data_s']:g} s of data)", run["engine"], run["wall_time_s"], None])
    diag = results.get("diagnosis") or {}
    if diag.get("wall_time_s"):
        rows.append(["diagnosis (whole library)", exact_engine(), diag["wall_time_s"], None])
    for eng, w in (results.get("warm_up_s") or {}).items():
        rows.insert(0, ["build and first runs (compilation, caches; not in the rows below)", eng, w, None])
    return Section("Timing", ["Wall time of each step of this run on this machine (see the provenance below); "
                              "each engine's build and first runs are timed apart from the steady-state runs."],
                   [Table(["step", "engine", "wall s", "real-time factor"], rows)])


def _pct(x) -> str:
    return f"{100 * x:.3g} %"


def _headline(key: str, res: dict) -> str:
    """One line of figures per stage, read from its results (relative differences in %)."""
    if "error" in res:
        return res["error"][:160]
    if key == "cad":
        return "committed files match a fresh regeneration" if not res["check_problems"] else \
            f"{len(res['check_problems'])} mismatches"
    if key == "model":
        return f"home angle {res['home_angle_deg']:.6f} deg; IK -> FK round trip {res['ik_fk_roundtrip_max_m']:.1e} m"
    if key == "statics":
        worst = max(abs(t - v) / abs(v) for d in res.values() for eng, tau in d.items() if eng != "virtual_work_Nm"
                    for t, v in zip(tau, d["virtual_work_Nm"]))
        return f"holding torque against virtual work: largest difference {_pct(worst)}"
    if key in ("paper", "paper_pd", "free_swing"):
        parts = []
        for eng, e in res["engines"].items():
            c = next((v for k, v in e.items() if k.startswith("vs_")), None)
            if c:
                t = c.get("motor_torque_Nm", {})
                rel = f" ({_pct(t['max'] / t['scale'])})" if t.get("scale", 0) > 1e-9 else ""
                parts.append(f"{eng} torque {t.get('max', 0):.2g} N m{rel}")
        return "largest difference to the first engine: " + ", ".join(parts)
    if key == "estimation":
        errs = [max(abs(r["estimate"]["parameters"][n]["value"] - t) / t for n, t in res["truth"].items())
                for r in res["runs"] if r.get("estimate")]
        if not errs:
            return "no estimate"
        return (f"Table 3 masses within {_pct(max(errs))} of the truth on {len(errs)} of {len(res['runs'])} "
                "engine-method runs")
    if key == "identifiability":
        w = res["worst_base_sigma"]
        return (f"CAD off by 16 % (centres of mass) and 30 % (inertias): IDIM's base parameters within "
                f"{w.get('idim', float('nan')):.2f} sigma of the truth's "
                f"(output error {w.get('output_error', float('nan')):.2f}, "
                f"{res.get('output_error_vs_idim_sigma') or float('nan'):.2f} sigma from IDIM's)")
    if key == "diagnosis":
        a = sorted(e["id"] for e in res["against_nominal"]["effects"])
        b = sorted(e["id"] for e in res["against_baseline"]["effects"])
        g = res["against_baseline"]["gap"]
        return (f"against the nominal: effects {a}, "
                f"rigid-body changes {len(res['against_nominal']['rigid_body_changes'])}; "
                f"against a baseline: {b}, gap {g['before']:.3g} -> {g['after']:.3g} N m "
                f"(floor {g['noise_floor']:.3g})")
    if key == "campaign":
        return (f"{res['tasks']} tasks, {res['from_cache']} from the cache after the interruption; rerun identical: "
                f"{res['rerun_identical']}")
    if key == "performance":
        rows = [r for r in res.get("baselines", {}).get("rows", []) if r.get("ratio") and r["ratio"] != 1.0]
        return "baselines on the same data: " + "; ".join(f"{r['method']} {r['ratio']:.2g} x ours" for r in rows)
    return ""


def _summary(done, results) -> Section:
    rows = [[sec.title, sec.status, _headline(key, results.get(key, {}))] for key, sec in done]
    n_bad = sum(r[1] != "ok" for r in rows)
    return Section("Summary", [f"{len(rows) - n_bad} of {len(rows)} stages ok; each stage's figures below."],
                   [Table(["stage", "verdict", "headline"], rows)])


DEFAULT_ENGINES = tuple(available())


# the CAD stage is reported first but collected after the estimation stage: its job runs in a
# worker process from the start (then 5-7 s beside the figures' worker); collected after the
# scenario stages, the quick run still waited 1.9-2.3 s for it (measured at 3041bc0)
RUN_AFTER = {"cad": "estimation"}


def run_pipeline(out, quick: bool = False, seed: int = 0, engines=DEFAULT_ENGINES) -> int:
    out = Path(out)
    with render.in_background() as figures:
        return _run_pipeline(out, quick, seed, engines, figures)


def _run_pipeline(out, quick, seed, engines, figures) -> int:
    t_start = time.perf_counter()
    desc = RobotDescription.default()
    prog = Progress()
    ctx: dict[str, Any] = {"out": out, "seed": seed, "engines": list(engines), "progress": prog, "quick": quick}
    ctx["cad_job"] = _start_cad(ctx)
    try:
        return _stages(ctx, desc, figures, t_start)
    finally:
        if ctx["cad_job"] is not None:
            ctx["cad_job"].close()


def _stages(ctx, desc, figures, t_start) -> int:
    prog, out, quick = ctx["progress"], ctx["out"], ctx["quick"]
    warm = {}
    with prog.task("building and warming the engines (compiled kernels, caches)") as cb:
        ctx["engine"] = {}
        engines = list(ctx["engines"])
        for k, n in enumerate(engines):
            t0 = time.perf_counter()
            try:
                ctx["engine"][n] = create(n, desc)
            except ImportError as exc:  # an optional engine library is missing
                prog.note(f"engine {n} skipped: {exc}")
                continue
            # the first runs compile and fill caches: timed here, apart from the stages' runs
            try:
                warm_engine(ctx["engine"][n])
            except Exception as exc:  # noqa: BLE001 - an engine that cannot run is left out, said
                interrupt.reraise_if_requested(exc)
                ctx.setdefault("engine_failures", []).append(f"warm-up on {n}: {type(exc).__name__}: {exc}")
                prog.note(f"engine {n} left out: its first run failed: {exc}")
                del ctx["engine"][n]
                continue
            warm[n] = time.perf_counter() - t0
            cb((k + 1) / len(engines))
        ctx["engines"] = list(ctx["engine"])
    dur = 0.5 if quick else 3.0
    pd_dur = 0.3 if quick else 1.0
    stages = [
        ("cad", lambda: _stage_cad(desc, ctx)),
        ("model", lambda: _stage_model(desc, ctx)),
        ("statics", lambda: _stage_statics(desc, ctx)),
        ("paper", lambda: _scenario_stage(
            f"Paper scenario, kinematically driven ({dur:g} s)", paper_scenario(dur), ctx,
            ["Platform along (1,1,-1)/sqrt(3) at 100 mm/s after a 0.1 s quintic ramp (spec). "
             "The reference is the redundant-coordinate Lagrange DAE; the fast path is the "
             "exact 3-DOF reduction."])),
        ("paper_pd", lambda: _scenario_stage(
            f"Paper path under the sampled PD drive ({pd_dur:g} s)", paper_pd_scenario(pd_dur), ctx,
            ["kp 4000 N m/rad, kd 60 N m s/rad, 1 kHz zero-order hold, 150 Hz velocity low-pass "
             "(measurement-format.md example)."])),
        ("free_swing", lambda: _scenario_stage(
            "Zero-torque free swing from home (0.3 s)", free_swing(0.3), ctx,
            ["No drive torque: total mechanical energy must stay constant."])),
        ("estimation", lambda: _stage_estimation(ctx)),
        ("identifiability", lambda: _stage_identifiability(ctx)),
        ("diagnosis", lambda: _stage_diagnosis(ctx)),
        ("campaign", lambda: _stage_campaign(ctx)),
    ]
    if not quick:
        stages.append(("performance", lambda: _stage_performance(ctx)))
    order = [key for key, _ in stages if key not in RUN_AFTER]
    for key, after in RUN_AFTER.items():
        order.insert(order.index(after) + 1, key)
    fns = dict(stages)
    sections: dict[str, Section] = {}  # finished stages, by key
    failed: list[str] = []
    results: dict[str, Any] = {"quick": quick, "seed": ctx["seed"]}
    frozen: dict[str, str] = {}
    interrupted = None

    def report(final=False):
        done = [(key, sections[key]) for key, _ in stages if key in sections]  # in report order
        summary = _summary(done, results)
        secs = [summary, *(sec for _, sec in done), _timing_section(results)]
        if interrupted:
            secs.insert(1, Section("Interrupted", [f"The run was interrupted during stage {interrupted}; the "
                                                   "stages reported here finished."], status="failed"))
        results["warm_up_s"] = warm
        results["wall_time_s"] = time.perf_counter() - t_start
        results["failed_stages"] = failed
        results["engine_failures"] = ctx.get("engine_failures", [])
        results["interrupted_in_stage"] = interrupted
        if final:  # the page embeds every figure: wait for the ones still being drawn
            results["figure_failures"] = figures.wait()
        return write_report(out, "deltabench: D3S-800 main job", secs, results,
                            pending=frozenset() if final else frozenset(figures.pending()), failed=figures.failed(),
                            fragments=frozen)

    for key in order:
        prog.note(f"stage {key}")
        try:
            sec, res = fns[key]()
        except (KeyboardInterrupt, Exception) as exc:  # a failed stage keeps the others' results
            if isinstance(exc, KeyboardInterrupt) or interrupt.requested():
                interrupted = key
                paths = report(final=True)
                prog.note(f"interrupted in stage {key}: the {len(sections)} finished stages are in {paths['index']}")
                return 130
            failed.append(key)
            sec = Section(key, [f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=3)],
                          status="failed")
            res = {"error": f"{type(exc).__name__}: {exc}"}
        sections[key] = sec
        results[key] = res
        frozen[key] = json_text(res)  # a finished stage's results, serialised once
        report()  # what has finished is on disk after every stage
    left = len(figures.pending())
    with prog.task(f"drawing the last {left} figures") if left else contextlib.nullcontext():
        paths = report(final=True)
    bad = [s_.title for s_ in sections.values() if s_.status == "failed"]
    for f in results["figure_failures"]:
        prog.note(f"figure FAILED: {f}")
    prog.note(f"report: {paths['index']}  ({results['wall_time_s']:.1f} s)"
              + (f"; FAILED: {', '.join(bad)}" if bad else ""))
    return 1 if failed or bad or ctx.get("engine_failures") or results["figure_failures"] else 0


def run_compare(out, engines, scenarios, duration=None) -> int:
    """`deltabench compare`: the given scenarios on every engine, against the first engine."""
    from deltabench.engines.model.scenario import SCENARIOS

    out = Path(out)
    desc = RobotDescription.default()
    prog = Progress()
    ctx = {"out": out, "progress": prog, "engine": {n: create(n, desc) for n in engines}, "engines": list(engines)}
    sections, results = [], {"engines": list(engines), "reference_engine": engines[0]}
    for name in scenarios:
        sc = SCENARIOS[name](**({} if duration is None else {"duration": duration}))
        try:
            sec, res = _scenario_stage(f"{name} ({sc.duration:g} s)", sc, ctx, [
                f"Errors against {engines[0]}; determinate quantities only (motor-revolute moments "
                "normal to the axis are indeterminate and not compared)."])
        except Exception as exc:
            interrupt.reraise_if_requested(exc)
            sec, res = Section(name, [f"{type(exc).__name__}: {exc}"], status="failed"), {"error": str(exc)}
        sections.append(sec)
        results[name] = res
    results["engine_failures"] = ctx.get("engine_failures", [])
    paths = write_report(out, "deltabench compare", sections, results)
    prog.note(f"report: {paths['index']}")
    return 1 if results["engine_failures"] or any(s.status == "failed" for s in sections) else 0
