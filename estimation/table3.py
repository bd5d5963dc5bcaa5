"""Paper Table 3 reproduced: a virtual experiment whose truth is the paper's estimated
masses, estimation from Table 2 on every engine with every method, and the calibration of
the reported intervals over seeds. The computation behind the `deltabench run` stage and
benchmarks/bench_estimation.py."""

from __future__ import annotations

import time
from typing import Any, TypedDict

import numpy as np

from deltabench import interrupt
from deltabench.engines.model.description import PAPER_TABLE3, ParameterView, RobotDescription
from deltabench.engines.registry import (
    available,
    estimation_settings,
    exact_engine,
    installed,
    trait,
    virtual_data_engine,
)

from .estimate import EstimationError
from .excitation import random_motion
from .idim import IDIM
from .virtual import MASSES, VirtualExperiment, table3_truth
from .workflow import METHODS


# Per engine (its trait table3_runs): how much of the file each method uses (the engine's step
# for it is its own estimation_settings). The reference DAE, the slowest engine, only supplies an IDIM design
# on a short window; the first-order engines replay at 1 ms and 0.5 ms, extrapolated (Richardson; the
# remaining error is propagated in tests/test_estimation_engines.py).
class Plan(TypedDict):
    data_s: float  # seconds of virtual data
    seeds: int  # the calibration's extra realisations (0: none)
    runs: list[tuple[str, str, float]]  # (engine, method, seconds of the file it uses)


MISMATCH_PLAN = {"full": {"data_s": 8.0}, "quick": {"data_s": 1.0}}
PLAN_DATA = {"full": {"data_s": 8.0, "seeds": 20}, "quick": {"data_s": 2.0, "seeds": 0}}


def plan_of(mode: str) -> Plan:
    """The runs of a plan, from each installed engine's own ``table3_runs`` (sized to its
    speed), in the order of the table: the exact engine (the estimators' own model) first, the
    other engines, and last the preferred source of virtual data elsewhere (the paper's own
    formulation, whose runs are the shortest). An engine that is not installed has no runs
    here; the run names it in ``missing_engines``."""
    here = installed()
    first, last = exact_engine(), virtual_data_engine()
    order = [first, *(n for n in here if n not in (first, last)), last]
    runs = [(n, method, float(s)) for n in order if n in here for method, s in trait(n, "table3_runs").get(mode, ())]
    return {**PLAN_DATA[mode], "runs": runs}  # type: ignore[typeddict-item]


def initial(nominal: RobotDescription | None = None) -> RobotDescription:
    """Where Table 3's estimations start: the paper's Table 2 on the D3S-800, else the robot's own
    description."""
    return RobotDescription.paper() if nominal is None or nominal.is_d3s800 else nominal


def experiment(duration: float, seed: int, motion=None, nominal: RobotDescription | None = None):
    init = initial(nominal)
    truth = table3_truth(init)
    motion = motion or random_motion(seed, geometry=init.geometry)
    return VirtualExperiment(truth, motion=motion, duration=duration, seed=seed, name=f"table3_seed{seed}")


def reproduce(mode: str = "full", seed: int = 0, engines=None, motion=None, progress=None, task=None,
              nominal: RobotDescription | None = None) -> dict:
    """Runs the plan; ``task(label)`` (optional) is a context manager giving a progress
    callback. One failing run is recorded and the others go on. ``nominal``: the robot (default
    the D3S-800, whose estimations start from Table 2)."""
    plan = plan_of(mode)
    exp = experiment(plan["data_s"], seed, motion, nominal)
    meas, truth = exp.run()
    meas.path = f"{exp.name}.csv"
    init = initial(nominal)
    masses = init.own(MASSES)  # no m_rod for a robot without rods
    view = ParameterView(masses)
    out: dict[str, Any] = {"truth": dict(zip(masses, view.get(exp.truth).tolist())),
           "initial": dict(zip(masses, view.get(init).tolist())),
           "paper": {k: list(v) for k, v in PAPER_TABLE3.items()} if init.is_d3s800 else None,
           "robot": init.name, "seed": seed, "data_s": plan["data_s"],
           "experiment": {k: truth[k] for k in ("engine", "sensor", "motion", "seed")}, "runs": [], "measurement": meas}
    here = installed()
    missing = [n for n in available() if n not in here and (engines is None or n in engines)]
    if missing:
        out["missing_engines"] = missing
    for engine, method, window in plan["runs"]:
        if engines is not None and engine not in engines:
            continue
        settings = estimation_settings(engine, method) if engine in here else {}
        m = meas if window >= plan["data_s"] else meas.window(window)
        label = f"{method} on {engine} ({window:g} s)"
        rec = {"engine": engine, "method": method, "data_s": window, "engine_settings": settings}
        t0 = time.perf_counter()
        try:
            est = _fit(METHODS[method](masses, engine=engine, description=init, engine_settings=settings), [m],
                       task, label)
            rec["estimate"] = est.to_json()
        except EstimationError as exc:
            rec["error"] = str(exc)
            if exc.partial is not None:
                rec["estimate"] = exc.partial.to_json()
        except Exception as exc:  # noqa: BLE001 - one engine failing keeps the others
            interrupt.reraise_if_requested(exc)
            rec["error"] = f"{type(exc).__name__}: {exc}"
        rec["wall_time_s"] = time.perf_counter() - t0
        out["runs"].append(rec)
        if progress is not None:
            progress(len(out["runs"]) / len(plan["runs"]))
    if plan["seeds"]:
        out["calibration"] = calibration(plan["seeds"], plan["data_s"], seed, nominal)
    return out


def _fit(estimator, meas, task, label: str):
    """estimator.fit(meas), under a progress task when the caller gave ``task``."""
    if task is None:
        return estimator.fit(meas)
    with task(label) as cb:
        return estimator.fit(meas, progress=cb)


def calibration(n_seeds: int, duration: float, seed0: int = 0, nominal: RobotDescription | None = None) -> dict:
    """How often the 95 % intervals of IDIM (fast path) contain the truth, over seeds that
    draw both the excitation and the noise."""
    init = initial(nominal)
    masses = init.own(MASSES)
    hits = np.zeros(len(masses), int)
    zs = []
    for k in range(n_seeds):
        s = 1000 + seed0 + k
        meas, _ = experiment(duration, s, nominal=nominal).run()
        meas.path = f"seed{s}"
        est = IDIM(list(masses), description=init).fit([meas])
        truth = ParameterView(masses).get(table3_truth(init))
        z = (est.values - truth) / np.array(est.std, float)
        zs.append(z.tolist())
        hits += np.abs(z) <= 1.96
    return {"seeds": n_seeds, "first_seed": 1000 + seed0, "duration_s": duration,
            "inside_95": dict(zip(masses, hits.tolist())), "z": zs, "method": "idim", "engine": exact_engine()}


def mismatched_prior(duration: float = 8.0, seed: int = 0, data_engine: str | None = None, engine_settings=None,
                     methods=("idim", "output_error"), task=None, prior: RobotDescription | None = None) -> dict:
    """A robot whose CAD is off (estimation.virtual.mismatched_truth: Table 3 masses, centres
    of mass moved, inertias 30 % off), logged on ``data_engine``, estimated on the fast path
    from the CAD prior: the base parameters against the truth's, the derived masses with
    their data and prior parts, and the paper's four-mass fit with the CAD's centres of mass
    and inertias held, whose data-only std hides the assumption."""
    from deltabench.engines.model import base_parameters as bp

    from .virtual import mismatched_truth

    data_engine = data_engine or virtual_data_engine()
    prior = prior or RobotDescription.default()
    truth = mismatched_truth(prior)
    motion = random_motion(seed + 500, geometry=prior.geometry)
    exp = VirtualExperiment(truth, motion=motion, duration=duration, engine=data_engine, seed=seed,
                            engine_settings=dict(engine_settings or {}), name=f"mismatch_seed{seed}")
    t0 = time.perf_counter()
    meas, _ = exp.run()
    meas.path = f"{exp.name}.csv"
    beta_true = bp.for_description(prior).values(truth.standard_parameters())
    masses = prior.own(MASSES)
    masses_true = dict(zip(masses, ParameterView(masses).get(truth).tolist()))
    out: dict[str, Any] = {
        "data_engine": data_engine, "data_s": duration, "seed": seed, "data_wall_s": time.perf_counter() - t0,
        "truth": {"masses": masses_true, "base_parameters": beta_true.tolist(), "description": truth.to_dict()},
        "prior": prior.source, "runs": []}
    for method in methods:
        rec = {"method": method, "mode": "base_parameters"}
        t1 = time.perf_counter()
        try:
            e = _fit(METHODS[method](description=prior), [meas], task, f"mismatched prior: {method} (base parameters)")
            rec["estimate"] = e.to_json()
        except EstimationError as exc:
            rec["error"] = str(exc)
        rec["wall_time_s"] = time.perf_counter() - t1
        out["runs"].append(rec)
    t1 = time.perf_counter()
    try:  # the paper's question asked of this robot: four masses, the CAD's distribution held
        e = IDIM(list(masses), description=prior).fit([meas])
        out["runs"].append({"method": "idim", "mode": "four masses, CAD centres of mass and inertias held",
                            "estimate": e.to_json(), "wall_time_s": time.perf_counter() - t1})
    except EstimationError as exc:
        out["runs"].append({"method": "idim", "mode": "four masses", "error": str(exc)})
    return out
