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
        for par, pts in robot["series"].get(eid, {}).items():
            d = _dates(pts)
            v = [p["value"] for p in pts]
            e = [float("nan") if p["std"] is None else BAR_SIGMA * p["std"] for p in pts]  # no bar: not identified
            line = ax.errorbar(d, v, yerr=e, fmt="-", lw=1, capsize=2, label=f"{par} ({pts[0]['unit']})")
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


def scaling_figure(record: dict, out):
    """Wall time and peak memory of each verb against the log's length, and the fleet's wall
    time against its workers."""
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(12, 3.8))
    lengths = sorted(record["lengths"], key=float)
    verbs = list(dict.fromkeys(v for L in lengths for v in record["lengths"][L]))
    for v in verbs:
        pts = [(float(L), record["lengths"][L][v]) for L in lengths if "rc" in record["lengths"][L].get(v, {})]
        if not pts:
            continue
        x = [p[0] for p in pts]
        a.loglog(x, [p[1]["wall_s"] for p in pts], "o-", label=v)
        b.semilogx(x, [p[1]["peak_bytes"] / 2**30 for p in pts], "o-", label=v)
    a.set(xlabel="log length, s", ylabel="wall time, s", title="time against the log's length")
    b.axhline(record["memory_budget_gib"], color="r", ls="--", lw=1, label="budget")
    b.set(xlabel="log length, s", ylabel="peak resident memory, GiB", title="memory against the log's length")
    a.legend(fontsize=7)
    b.legend(fontsize=7)
    ws = [w for w in record["workers"] if w != "fleet"]
    c.plot([int(w) for w in ws], [record["workers"][w]["wall_s"] for w in ws], "s-")
    f = record["workers"]["fleet"]
    c.set(xlabel="workers", ylabel="wall time, s", xticks=[int(w) for w in ws],
          title=f"monitor: {f['robots'] * f['days']} logs of {f['duration']:g} s")
    return save(fig, out, "scaling.png")
