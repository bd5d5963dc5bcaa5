"""`deltabench run`: the main job on the built-in D3S-800 defaults, or on a robot file's robot.

Stages run in order (the CAD stage's job runs in a worker process from the start and is
collected later, RUN_AFTER); each returns a report section and its results, a failing stage
is marked failed and the others still run. Figures are drawn by a worker process
(reports/render.py) while the next stage computes. The report is rewritten after every stage,
so an interrupted run (Ctrl-C: exit 130) keeps what finished. The stages share a RunContext
(context.py); each is a module of stages/.
"""

from __future__ import annotations

import contextlib
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deltabench import interrupt
from deltabench.engines.compile import cold as cold_engines
from deltabench.engines.compile import precompile
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.registry import available, create
from deltabench.engines.registry import warm as warm_engine
from deltabench.files import json_text
from deltabench.progress import Progress
from deltabench.reports import render
from deltabench.reports.report import Section, write_report

from .context import RunContext
from .stages import cad, campaign, diagnosis, estimation, identifiability, model, performance, scenarios, statics
from .summary import summary_section, timing_section

DEFAULT_ENGINES = tuple(available())

# the CAD stage is reported first but collected after the estimation stage: its job runs in a
# worker process from the start (then beside the figures' worker); collected after the
# scenario stages, the quick run still waited for it (measured at 3041bc0)
RUN_AFTER = {"cad": "estimation"}


@dataclass(frozen=True)
class Stage:
    key: str  # its key in results.json
    run: Callable[[RunContext], tuple[Section, dict]]
    headline: Callable[[dict], str]


def main_job_stages(quick: bool) -> list[Stage]:
    """The stages in report order, read from their modules at each run (a test replaces one)."""
    stages = [Stage("cad", cad.run, cad.headline), Stage("model", model.run, model.headline),
              Stage("statics", statics.run, statics.headline),
              Stage("paper", scenarios.paper, scenarios.headline),
              Stage("paper_pd", scenarios.paper_pd, scenarios.headline),
              Stage("free_swing", scenarios.free_swing, scenarios.headline),
              Stage("estimation", estimation.run, estimation.headline),
              Stage("identifiability", identifiability.run, identifiability.headline),
              Stage("diagnosis", diagnosis.run, diagnosis.headline),
              Stage("campaign", campaign.run, campaign.headline)]
    if not quick:
        stages.append(Stage("performance", performance.run, performance.headline))
    return stages


def run_order(stages: list[Stage]) -> list[str]:
    """The keys in the order they run: report order, each of RUN_AFTER moved after its stage."""
    order = [s.key for s in stages if s.key not in RUN_AFTER]
    for key, after in RUN_AFTER.items():
        order.insert(order.index(after) + 1, key)
    return order


def run_pipeline(out, quick: bool = False, seed: int = 0, engines=DEFAULT_ENGINES,
                 description: RobotDescription | None = None) -> int:
    """The main job on ``description`` (default the built-in D3S-800)."""
    out = Path(out)
    with render.in_background() as figures:
        t_start = time.perf_counter()
        ctx = RunContext(out=out, progress=Progress(), description=description or RobotDescription.default(),
                         engines=list(engines), seed=seed, quick=quick)
        ctx.cad_job = cad.start(ctx)
        try:
            return _run_stages(ctx, figures, t_start)
        finally:
            if ctx.cad_job is not None:
                ctx.cad_job.close()


def warm_engines(ctx: RunContext) -> None:
    """Build every engine of the run and time its first runs (compilation, caches) apart from
    the stages' runs; an engine whose library is missing or whose first run fails is left out,
    said (the latter recorded as an engine failure)."""
    prog = ctx.progress
    cold = cold_engines(ctx.engines)
    if len(cold) > 1:  # one cold engine compiles in the loop below as soon as in a worker
        t0 = time.perf_counter()
        with prog.task(f"compiling the kernels of {', '.join(cold)} side by side (a first run)"):
            precompile(cold, workers=2)
        ctx.warm_up_s[f"{'+'.join(cold)} (compiled side by side)"] = time.perf_counter() - t0
    with prog.task("building and warming the engines (compiled kernels, caches)") as cb:
        engines = list(ctx.engines)
        for k, n in enumerate(engines):
            t0 = time.perf_counter()
            try:
                ctx.engine[n] = create(n, ctx.description)
            except ImportError as exc:  # an optional engine library is missing
                prog.note(f"engine {n} skipped: {exc}")
                continue
            try:
                warm_engine(ctx.engine[n])
            except Exception as exc:  # noqa: BLE001 - an engine that cannot run is left out, said
                interrupt.reraise_if_requested(exc)
                ctx.fail_engine(f"warm-up on {n}: {type(exc).__name__}: {exc}")
                prog.note(f"engine {n} left out: its first run failed: {exc}")
                del ctx.engine[n]
                continue
            ctx.warm_up_s[n] = time.perf_counter() - t0
            cb((k + 1) / len(engines))
        ctx.engines = list(ctx.engine)


@dataclass
class JobReport:
    """The report of a run in progress: rewritten (index.html, summary.md, results.json) after
    every stage from the finished stages' sections and results."""

    ctx: RunContext
    stages: list[Stage]
    figures: Any  # the background figure queue (reports.render)
    t_start: float
    sections: dict[str, Section] = field(default_factory=dict)  # finished stages, by key
    failed: list[str] = field(default_factory=list)
    results: dict[str, Any] = field(default_factory=dict)
    frozen: dict[str, str] = field(default_factory=dict)  # a finished stage's results, serialised once
    interrupted: str | None = None

    def add(self, key: str, sec: Section, res: dict) -> None:
        self.sections[key] = sec
        self.results[key] = res
        self.frozen[key] = json_text(res)

    def write(self, final: bool = False) -> dict:
        ctx, results, figures = self.ctx, self.results, self.figures
        done = [(s.key, self.sections[s.key]) for s in self.stages if s.key in self.sections]  # in report order
        summary = summary_section(done, results, {s.key: s.headline for s in self.stages})
        secs = [summary, *(sec for _, sec in done), timing_section(results)]
        if self.interrupted:
            secs.insert(1, Section("Interrupted", [f"The run was interrupted during stage {self.interrupted}; the "
                                                   "stages reported here finished."], status="failed"))
        results["warm_up_s"] = ctx.warm_up_s
        results["wall_time_s"] = time.perf_counter() - self.t_start
        results["failed_stages"] = self.failed
        results["engine_failures"] = ctx.engine_failures
        results["interrupted_in_stage"] = self.interrupted
        if final:  # the page embeds every figure: wait for the ones still being drawn
            results["figure_failures"] = figures.wait()
        results["robot"] = {"name": ctx.description.robot_name, "geometry": ctx.description.geometry.to_dict()}
        return write_report(ctx.out, f"deltabench: {ctx.description.robot_name} main job", secs, results,
                            pending=frozenset() if final else frozenset(figures.pending()), failed=figures.failed(),
                            fragments=self.frozen)


def _run_stage(stage: Stage, ctx: RunContext) -> tuple[Section, dict, bool]:
    """A stage's section, results and whether it failed: a failure (not an interruption, which
    is raised as KeyboardInterrupt) is a failed section holding the error."""
    try:
        sec, res = stage.run(ctx)
        return sec, res, False
    except Exception as exc:  # a failed stage keeps the others' results
        if interrupt.requested():  # e.g. the SystemError of a Ctrl-C inside a compiled kernel
            raise KeyboardInterrupt from exc
        return (Section(stage.key, [f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=3)], status="failed"),
                {"error": f"{type(exc).__name__}: {exc}"}, True)


def _run_stages(ctx: RunContext, figures, t_start: float) -> int:
    prog = ctx.progress
    warm_engines(ctx)
    stages = main_job_stages(ctx.quick)
    by_key = {s.key: s for s in stages}
    report = JobReport(ctx, stages, figures, t_start, results={"quick": ctx.quick, "seed": ctx.seed})
    for key in run_order(stages):
        prog.note(f"stage {key}")
        try:
            sec, res, failed = _run_stage(by_key[key], ctx)
        except KeyboardInterrupt:
            report.interrupted = key
            paths = report.write(final=True)
            prog.note(f"interrupted in stage {key}: the {len(report.sections)} finished stages are in {paths['index']}")
            return 130
        if failed:
            report.failed.append(key)
        report.add(key, sec, res)
        report.write()  # what has finished is on disk after every stage
    left = len(figures.pending())
    with prog.task(f"drawing the last {left} figures") if left else contextlib.nullcontext():
        paths = report.write(final=True)
    bad = [s_.title for s_ in report.sections.values() if s_.status == "failed"]
    for f in report.results["figure_failures"]:
        prog.note(f"figure FAILED: {f}")
    prog.note(f"report: {paths['index']}  ({report.results['wall_time_s']:.1f} s)"
              + (f"; FAILED: {', '.join(bad)}" if bad else ""))
    return 1 if report.failed or bad or ctx.engine_failures or report.results["figure_failures"] else 0
