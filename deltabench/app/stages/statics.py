"""Stage `statics`: the holding torque at home on every engine against the virtual work."""

from __future__ import annotations

import numpy as np

from deltabench.engines.model import checks
from deltabench.engines.model.description import RobotDescription
from deltabench.reports.report import Section, Table

from ..summary import pct


def run(ctx):
    from deltabench.engines.model.scenario import Hold, Kinematic, Scenario

    desc = ctx.description
    hold = Scenario("hold", 0.002, Kinematic(Hold(geometry=desc.geometry)), output_rate_hz=1000)
    rows, res = [], {}
    # the paper's Table 2 beside the D3S-800 only
    for label, d in ((desc.name, desc),) + ((("paper-table2", RobotDescription.paper()),) if desc.is_d3s800 else ()):
        vw = checks.virtual_work_torque(d)
        res[label] = {"virtual_work_Nm": vw.tolist()}
        for name in ctx.engines:
            eng = ctx.engine[name]
            eng.set_description(d)
            tau = eng.run(hold).tau[0]
            res[label][name] = tau.tolist()
            rows.append([label, name, *tau, float(np.abs(tau - vw).max())])
            eng.set_description(desc)
        rows.append([label, "virtual work dV/dtheta", *vw, 0.0])
    paper = len(res) > 1
    return Section("Static holding torque at home", [
        "Torque each motor needs to hold the robot at home, against the virtual-work value "
        "(6th-order difference of the potential energy), for the run's description"
        + (" and for Table 2 (check value -19.851 N m, docs/conventions.md)." if paper else f" ({desc.name}).")],
        [Table(["description", "source", "tau1 N m", "tau2 N m", "tau3 N m", "max diff to virtual work"],
               rows)]), res


def headline(res) -> str:
    worst = max(abs(t - v) / abs(v) for d in res.values() for eng, tau in d.items() if eng != "virtual_work_Nm"
                for t, v in zip(tau, d["virtual_work_Nm"]))
    return f"holding torque against virtual work: largest difference {pct(worst)}"
