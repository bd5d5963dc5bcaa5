"""Stages `paper`, `paper_pd` and `free_swing`: a scenario on every engine, each engine's
energy balance and closure gap, and its differences to the first engine's trajectory
(``scenario_stage``, which `deltabench compare` runs too)."""

from __future__ import annotations

import numpy as np

from deltabench import interrupt
from deltabench.engines.harness import compare
from deltabench.engines.model import checks
from deltabench.engines.model.scenario import free_swing as free_swing_scenario
from deltabench.engines.model.scenario import paper_pd_scenario, paper_scenario
from deltabench.reports import plots
from deltabench.reports.report import Section, Table

from ..summary import pct


def paper(ctx):
    dur = 0.5 if ctx.quick else 3.0
    return scenario_stage(
        f"Paper scenario, kinematically driven ({dur:g} s)", paper_scenario(dur, geometry=ctx.description.geometry),
        ctx,
        [f"Platform along (1,1,-1)/sqrt(3) at {100 * ctx.description.geometry.reach_ratio:.4g} mm/s after a 0.1 s "
         "quintic ramp "
         "(the paper path of docs/conventions.md). "
         "The reference is the redundant-coordinate Lagrange DAE; the fast path is the "
         "exact 3-DOF reduction."])


def paper_pd(ctx):
    from deltabench.engines.model.scenario import drive_gains

    pd_dur = 0.3 if ctx.quick else 1.0
    kp, kd = drive_gains(ctx.description.geometry)
    return scenario_stage(
        f"Paper path under the sampled PD drive ({pd_dur:g} s)",
        paper_pd_scenario(pd_dur, geometry=ctx.description.geometry), ctx,
        [f"kp {kp:.4g} N m/rad, kd {kd:.4g} N m s/rad, 1 kHz zero-order hold, 150 Hz velocity low-pass "
         "(the example of docs/formats/measurement.md"
         + (")." if ctx.description.geometry.reach_ratio == 1.0 else ", its gains scaled to the robot's inertia).")])


def free_swing(ctx):
    sc = free_swing_scenario(geometry=ctx.description.geometry)  # 0.3 s on the D3S-800, scaled to another robot
    return scenario_stage(
        f"Zero-torque free swing from home ({sc.duration:.3g} s)", sc, ctx,
        ["No drive torque: total mechanical energy must stay constant."])


def run_all(scenario, ctx, label):
    """``scenario`` on every engine of the run; a failing engine is recorded, the others go on."""
    trajs = []
    for name in ctx.engines:
        try:
            with ctx.progress.task(f"{label}: {name}") as cb:
                trajs.append(ctx.engine[name].run(scenario, progress=cb))
        except Exception as exc:  # one engine failing keeps the others' results
            interrupt.reraise_if_requested(exc)
            ctx.fail_engine(f"{label} on {name}: {type(exc).__name__}: {exc}")
            ctx.progress.note(f"{label} on {name} FAILED: {exc}")
    if not trajs:
        raise RuntimeError(f"{label}: every engine failed")
    return trajs


def _entry(tr, ref, ctx, out):
    """One engine's results: saved trajectory, energy balance, closure gap, differences to ``ref``."""
    eb = checks.energy_balance(tr, ctx.engine[tr.engine].description)
    tr.save(out)
    if "closure_residual_max_m" not in tr.diagnostics:  # engines with a drift guard record it
        closure = checks.closure_residual(tr, ctx.engine[tr.engine].description.geometry)
        tr.diagnostics["closure_residual_max_m"] = None if closure is None else float(closure.max())
    entry = {"energy_balance": eb, "wall_time_s": tr.diagnostics.get("wall_time_s"),
             "diagnostics": tr.diagnostics, "final_platform_m": tr.platform[-1].tolist()}
    if tr is not ref:
        entry["vs_" + ref.engine] = compare(ref, tr)
    return entry


def _row(tr, ref, entry, scenario):
    eb = entry["energy_balance"]
    c = entry.get("vs_" + ref.engine, {})
    return [tr.engine, tr.diagnostics.get("wall_time_s", float("nan")),
            scenario.duration / max(tr.diagnostics.get("wall_time_s", 1e-9), 1e-9),
            eb["work_J"], eb["energy_change_J"], eb["error_J"],
            tr.diagnostics.get("closure_residual_max_m", float("nan")),
            c.get("platform_position_m", {}).get("max", 0.0),
            c.get("motor_torque_Nm", {}).get("max", 0.0),
            c.get("motor_force_N", {}).get("max", 0.0)]


def scenario_stage(title, scenario, ctx, text):
    out = ctx.out / scenario.name
    trajs = run_all(scenario, ctx, scenario.name)
    ref = trajs[0]
    res = {"scenario": scenario.describe(), "engines": {}}
    rows = []
    for tr in trajs:
        entry = _entry(tr, ref, ctx, out)
        res["engines"][tr.engine] = entry
        rows.append(_row(tr, ref, entry, scenario))
    figs = plots.trajectory_figures(trajs, out)
    sec = Section(title, text + [
        f"P(end) = {np.array2string(ref.platform[-1], precision=5)} m ({ref.engine})."],
        [Table(["engine", "wall s", "real-time factor", "drive work J", "energy change J",
                "work - energy J", "joint closure gap m", f"max |P - P_{ref.engine}| m",
                "max torque diff N m", "max motor force diff N"], rows)], figs)
    return sec, res


def headline(res) -> str:
    parts = []
    for eng, e in res["engines"].items():
        c = next((v for k, v in e.items() if k.startswith("vs_")), None)
        if c:
            t = c.get("motor_torque_Nm", {})
            rel = f" ({pct(t['max'] / t['scale'])})" if t.get("scale", 0) > 1e-9 else ""
            parts.append(f"{eng} torque {t.get('max', 0):.2g} N m{rel}")
    return "largest difference to the first engine: " + ", ".join(parts)
