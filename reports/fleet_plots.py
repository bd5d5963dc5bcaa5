"""A monitored fleet's figures: per robot, the gap of each log against its baseline and every
effect named anywhere in the fleet over time, each reading with its 2-sigma bar, the logs
that named it filled, and the date it first left its noise band marked."""

from __future__ import annotations

import re
from datetime import datetime

from .plots import plt, save

BAR_SIGMA = 2.0  # error bars: two standard deviations


def _dates(items) -> list:
    return [datetime.fromisoformat(x["date"]) for x in items]


def robot_figure(rid: str, robot: dict, shown: list[str], out, name: str) -> str:
    """One robot's figure (gap, then one row per effect of ``shown``) as ``name``."""
    rows = 1 + len(shown)
    fig, axes = plt.subplots(rows, 1, figsize=(7.5, 1.9 + 1.7 * rows), sharex=True, squeeze=False)
    ax = axes[0, 0]
    logs = robot["logs"]
    if logs:
        d = _dates(logs)
        ax.plot(d, [x["gap_before"] for x in logs], "s-", label="gap against the baseline alone")
        ax.plot(d, [x["gap_after"] for x in logs], "o-", label="gap with the effects named")
        ax.plot(d, [x["absolute_floor"] for x in logs], "k--", lw=1, label="sensors' floor")
    ax.set(ylabel="rms torque gap, N m", title=f"{rid}: against its baseline")
    ax.legend(fontsize=7)
    first = {c["effect"]: datetime.fromisoformat(c["first_date"]) for c in robot["changes"]}
    for k, eid in enumerate(shown, start=1):
        ax = axes[k, 0]
        for name, pts in robot["series"].get(eid, {}).items():
            d = _dates(pts)
            v = [p["value"] for p in pts]
            e = [float("nan") if p["std"] is None else BAR_SIGMA * p["std"] for p in pts]  # no bar: not identified
            line = ax.errorbar(d, v, yerr=e, fmt="-", lw=1, capsize=2, label=f"{name} ({pts[0]['unit']})")
            hit = [(di, vi) for di, vi, p in zip(d, v, pts) if p["named"]]
            if hit:
                ax.plot(*zip(*hit), "o", color=line[0].get_color())
        ax.axhline(0.0, color="k", lw=0.6)
        if eid in first:
            ax.axvline(first[eid], color="r", ls=":", lw=1.2, label=f"first named {first[eid].date()}")
        ax.set(ylabel=eid.replace("_", " "))
        ax.legend(fontsize=6, ncol=4)
    fig.autofmt_xdate()
    save(fig, out, name)
    return name


def fleet_figures(record: dict, out) -> dict:
    """Every robot's figure; the effects shown are those named on any robot (so the robots that
    changed and those that did not are read on the same quantities)."""
    shown = list(dict.fromkeys(c["effect"] for r in record["robots"].values() for c in r["changes"]))
    names: dict[str, str] = {}
    for k, rid in enumerate(record["robots"]):
        # a robot id is the plant's text: only a safe part of it goes into a file name
        stem = re.sub(r"[^A-Za-z0-9._-]+", "_", rid).strip("._") or "robot"
        names[rid] = f"fleet_{stem}.png" if f"fleet_{stem}.png" not in names.values() else f"fleet_{stem}_{k}.png"
    return {rid: robot_figure(rid, r, shown, out, names[rid]) for rid, r in record["robots"].items()}
