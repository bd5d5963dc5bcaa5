"""A virtual fleet to monitor: robots of one design whose parts differ a little, each
commissioned (a clean log, its baseline estimate) and then logged once a day, where some
robots change on a known day (a gained friction, a payload). Its truth is written beside it,
so what `deltabench monitor` reports can be scored.

Layout under the output folder::

    logs/ROBOT/DAY.csv + .json          the daily logs (sidecars with robot_id, start_time)
    commissioning/ROBOT.csv + .json     the clean run each baseline is estimated on
    baselines/ROBOT/estimate.json       IDIM on the commissioning run (robot_id recorded)
    fleet_truth.json                    per robot: its masses and its change, if any
"""

from __future__ import annotations

from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from deltabench.files import atomic_write_json

from .executors import SerialExecutor, task_key

PART_SPREAD = 0.03  # one sigma of a robot's body masses about Table 3's: parts differ robot to robot
FIRST_DAY = datetime(2026, 3, 2, 8, 0, tzinfo=timezone.utc)
DEFAULT_CHANGES = {"robot-2": ("viscous_friction", 3), "robot-5": ("payload_mass", 4)}  # robot: (effect, day)


def robot_names(n: int) -> list[str]:
    return [f"robot-{k + 1}" for k in range(n)]


def tasks_of(robots: int = 6, days: int = 5, duration: float = 600.0, seed: int = 0,
             changes: dict | None = None, engine: str | None = None) -> list[dict]:
    """One task per log: day 0 is each robot's commissioning run, days 1..days its logs."""
    from deltabench.engines.registry import exact_engine

    changes = DEFAULT_CHANGES if changes is None else changes
    out = []
    for k, rid in enumerate(robot_names(robots)):
        for day in range(days + 1):
            eff, on = changes.get(rid, (None, None))
            t = {"robot_id": rid, "robot_index": k, "day": day, "duration": float(duration),
                 "seed": int(seed), "engine": engine or exact_engine(),
                 "effect": eff if on is not None and day >= on else None}
            out.append({**t, "key": task_key(t)})
    return out


def truth_of(task: dict):
    """The robot of a task: Table 3's masses, each body's moved by this robot's own draw."""
    from deltabench.engines.model.description import ParameterView, RobotDescription
    from deltabench.engines.model.effects import Effect
    from deltabench.estimation.virtual import HIDDEN_EFFECTS, MASSES, table3_truth

    base = table3_truth(RobotDescription.paper())
    rng = np.random.default_rng([task["seed"], task["robot_index"]])  # the robot's parts: same every day
    masses = base.own(MASSES)
    vals = ParameterView(masses).get(base) * (1.0 + PART_SPREAD * rng.standard_normal(len(masses)))
    truth = base.with_params(dict(zip(masses, vals.tolist())))
    if task["effect"]:
        truth = truth.with_effects(Effect(task["effect"], dict(HIDDEN_EFFECTS[task["effect"]][0])))
    return truth


def make_log(task: dict) -> dict:
    """Simulate one log and write it (with its sidecar); day 0 also its robot's baseline."""
    from deltabench.estimation.excitation import random_motion
    from deltabench.estimation.fleet import ROBOT_ID, START_TIME, robot_id_of
    from deltabench.estimation.virtual import VirtualExperiment
    from deltabench.estimation.workflow import make_estimator

    out, rid, day = Path(task["out"]), task["robot_id"], task["day"]
    truth = truth_of(task)
    # one stream per (fleet seed, robot, day): no two logs of any fleet share their motion or noise
    seed, motion_seed = (int(x) for x in np.random.SeedSequence([task["seed"], task["robot_index"], day])
                         .generate_state(2) % (2**31))
    exp = VirtualExperiment(truth, motion=random_motion(motion_seed, geometry=truth.geometry),
                            duration=task["duration"], engine=task["engine"], seed=seed, name=f"{rid}-day{day}")
    meas, _ = exp.run()
    start = FIRST_DAY + timedelta(days=day)
    meas.meta.update({ROBOT_ID: rid, START_TIME: start.isoformat().replace("+00:00", "Z")})
    path = out / ("commissioning" if day == 0 else f"logs/{rid}") / (f"{rid}.csv" if day == 0
                                                                      else f"{start.date().isoformat()}.csv")
    path.parent.mkdir(parents=True, exist_ok=True)
    meas.save(path)
    meas.path = str(path)
    rec = {"log": str(path), "robot_id": rid, "day": day, "effect": task["effect"]}
    if day == 0:
        # as a user commissions a robot: base-parameter IDIM from the CAD
        est = make_estimator("idim", None, task["engine"]).fit([meas])
        erec = {**est.to_json(), ROBOT_ID: robot_id_of([meas])}  # as deltabench estimate records it
        rec["baseline"] = str(atomic_write_json(out / "baselines" / rid / "estimate.json", erec, "estimate"))
    return rec


def make_fleet(out, executor=None, progress=None, robots: int = 6, days: int = 5, duration: float = 600.0,
               seed: int = 0, changes: dict | None = None, engine: str | None = None) -> dict:
    """Every log of the fleet (on ``executor``), and fleet_truth.json."""
    out = Path(out)
    changes = DEFAULT_CHANGES if changes is None else changes
    tasks = [{**t, "out": str(out)} for t in tasks_of(robots, days, duration, seed, changes, engine)]
    stream = (executor or SerialExecutor()).map(make_log, tasks, key=lambda t: t["key"])
    try:
        for k, _ in enumerate(stream, start=1):
            if progress is not None:
                progress(k / len(tasks))
    finally:
        stream.close()
    truth = {"robots": {t["robot_id"]: {"masses": _masses(t), "change": None if t["robot_id"] not in changes else
                                        _change(*changes[t["robot_id"]])}
                        for t in tasks if t["day"] == 0},
             "days": days, "duration_s": duration, "seed": seed, "part_spread": PART_SPREAD}
    atomic_write_json(out / "fleet_truth.json", truth, "fleet_truth")
    return truth


def _masses(task: dict) -> dict:
    from deltabench.engines.model.description import ParameterView
    from deltabench.estimation.virtual import MASSES

    truth = truth_of(task)
    names = truth.own(MASSES)
    return dict(zip(names, ParameterView(names).get(truth).tolist()))


def _change(effect: str, day: int) -> dict:
    from deltabench.estimation.virtual import HIDDEN_EFFECTS

    return {"effect": effect, "from_day": day, "from_date": (FIRST_DAY + timedelta(days=day)).date().isoformat(),
            "parameters": dict(HIDDEN_EFFECTS[effect][0])}
