"""Figures and report section of a diagnosis, from its JSON alone."""

from __future__ import annotations

import numpy as np

from .estimation_report import data_warnings
from .plots import CHAIN_COLORS, plt, save


def gap_bars(res: dict, out, name="gap_shrink.png"):
    steps = [s for s in res["steps"] if "added" in s]
    labels = ["nominal"] + [f"+ {s['added']}" for s in steps]
    gaps = [res["gap"]["before"]] + [s["gap_after"] for s in steps]
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    ax.bar(range(len(gaps)), gaps, color=["tab:red"] + ["tab:blue"] * len(steps))
    ax.axhline(res["gap"]["noise_floor"], color="k", ls="--", lw=1, label="noise floor")
    ax.axhline(1.3 * res["gap"]["noise_floor"], color="0.5", ls=":", lw=1, label="1.3 x floor")
    ax.set_xticks(range(len(gaps)), labels, rotation=20, ha="right")
    ax.set(ylabel=res["gap"]["metric"], title="gap between model and data, effect by effect")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    return save(fig, out, name)


def where(res: dict, out, name="where_residual.png"):
    w = res["where"]
    t = np.asarray(w["t"])
    r0 = np.asarray(w["residual"])
    r1 = np.asarray(res["final_residual"])
    fig, axes = plt.subplots(3, 2, figsize=(13, 7), gridspec_kw={"width_ratios": [3, 1.3]})
    for i, m in enumerate(w["motors"]):
        ax = axes[i, 0]
        ax.plot(t, r0[:, i], color="tab:red", lw=0.8, label="nominal model")
        ax.plot(t, r1[:, i], color=CHAIN_COLORS[i], lw=0.8, label="final model")
        for a, b in m["windows_above_2x_floor"]:
            ax.axvspan(a, b, color="tab:red", alpha=0.12, lw=0)
        ax.set(ylabel=f"motor {i + 1} residual, N m")
        ax.grid(alpha=0.3)
        c = m["correlation"]
        axes[i, 1].barh(list(c), list(c.values()), color="0.4")
        axes[i, 1].set_xlim(-1, 1)
        axes[i, 1].set_title(f"correlation (Ljung-Box p {m['ljung_box_p']:.2g})", fontsize=8)
        axes[i, 1].tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("t, s (shaded: nominal residual above 2 x the noise floor)")
    return save(fig, out, name)


def steps(res: dict, out, name="residual_by_step.png"):
    """The residual of each motor after every step of the loop."""
    added = [s for s in res["steps"] if "added" in s]
    t = np.asarray(res["where"]["t"])
    series = [("nominal", np.asarray(res["where"]["residual"]))] + \
        [(f"+ {s['added']}", np.asarray(s["residual_after"])) for s in added if "residual_after" in s]
    fig, axes = plt.subplots(3, 1, figsize=(11, 6.5), sharex=True)
    for i in range(3):
        for _k, (label, r) in enumerate(series):
            axes[i].plot(t, r[:, i], lw=0.8, alpha=0.9, label=label)
        axes[i].set(ylabel=f"motor {i + 1}, N m")
        axes[i].grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=len(series))
    axes[-1].set_xlabel("t, s")
    fig.suptitle("residual after each step of the diagnosis")
    return save(fig, out, name)


def spectrum(res: dict, out, name="residual_spectrum.png"):
    fig, ax = plt.subplots(figsize=(6, 3.4))
    for i, m in enumerate(res["where"]["motors"]):
        ax.semilogy(m["spectrum"]["f_hz"], m["spectrum"]["psd"], color=CHAIN_COLORS[i], label=f"motor {i + 1}")
    ax.set(xlabel="Hz", ylabel="PSD, (N m)^2/Hz", title="nominal residual spectrum")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return save(fig, out, name)


def figures(res: dict, out) -> list:
    return [gap_bars(res, out), where(res, out), steps(res, out), spectrum(res, out)]


def section(res: dict, figs, title="Diagnosis: where model and data disagree, and why"):
    from .report import Section, Table

    g = res["gap"]
    nom = res.get("nominal", {})
    text = [f"Nominal model: {nom.get('kind', '?')} ({nom.get('source', '')}); rigid-body parameters "
            + ("held at it (a baseline of this robot: what differs is named as an effect)."
               if res["base_parameters"].get("held") else
               "re-identified first (their moves are rigid-body changes; an effect they can absorb is "
               "listed as what the change could also be, not as an effect)."),
            f"Data: {', '.join(map(str, res['data']))}. Gap ({g['metric']}): {g['before']:.4g} -> {g['after']:.4g}; "
            f"noise floor {g['noise_floor']:.4g} ({res['settings']['noise_floor']}); final / floor "
            f"{g['after_over_floor']:.3g}. Wall time {res['wall_time_s']:.2f} s."]
    for m in res["where"]["motors"]:
        c = max(m["correlation"], key=lambda k: abs(m["correlation"][k]))
        text.append(f"Motor {m['motor']}: nominal residual {m['rms_Nm']:.4g} N m rms, above 2 x floor "
                    f"{100 * m['fraction_above']:.0f} % of the time, most correlated with {c} "
                    f"({m['correlation'][c]:+.2f}); Ljung-Box p {m['ljung_box_p']:.2g}.")
    rows = []
    for e in res["effects"]:
        for n, v in e["parameters"].items():
            rows.append([e["id"], ",".join(map(str, e["joints"])) or "-", n, v, e["std"][n], e["units"][n],
                         e["evidence"]])
    if not res["effects"]:
        text.append("No effect named: the nominal model explains the data within its noise.")
    text += data_warnings(res.get("warnings", []))
    for s in res["steps"]:
        if "stop" in s:
            text.append(f"Stopped: {s['stop']}.")
    tables = [Table(["effect", "joints", "parameter", "value", "std", "unit", "evidence"], rows,
                    "effects in the order they were added")] if rows else []
    ch = res.get("rigid_body_changes", [])
    if ch:
        tables.append(Table(["rigid-body change", "nominal", "value", "std", "unit", "z", "could also be"],
                            [[c["name"], c["nominal"], c["value"], c["std"], c["unit"], c["z"],
                              ", ".join(c["could_also_be"]) or "-"] for c in ch],
                            "base parameters that moved significantly from the nominal model"))
    b = res["base_parameters"]
    if not b.get("held"):
        tables.append(Table(["base parameter", "nominal", "final", "std", "unit"],
                            [[it["name"], it["nominal"], it["value"], it["std"], it["unit"]] for it in b["items"]],
                            "rigid-body base parameters re-identified with the effects found"))
    return Section(title, text, tables, list(figs))


def write_diagnosis(res: dict, out, title: str = "deltabench diagnose") -> dict:
    """diagnosis.json, its figures and the report into ``out``."""
    from pathlib import Path

    from deltabench.files import atomic_write_json

    from .report import write_report

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"diagnosis": atomic_write_json(out / "diagnosis.json", res, "diagnosis")}
    figs = figures(res, out)
    paths.update(write_report(out, title, [section(res, figs)], {"diagnosis": res}))
    return paths
