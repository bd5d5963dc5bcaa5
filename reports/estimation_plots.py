"""Figures of an estimation, drawn from its results JSON alone (rebuildable from saved files).

Paper Figs. 14-15: parameter values per iteration; also the fit overlay (measured, initial
and final model), residuals, the correlation matrix and the identifiability spectrum.
"""

from __future__ import annotations

import numpy as np

from .plots import CHAIN_COLORS, plt, save


def fitted_names(est: dict) -> list[str]:
    """Labels of the fitted values, in the order of the history: the base parameters'
    representatives, or the named parameters."""
    if est.get("mode") == "base_parameters":
        return [it["representative"] for it in est["base_parameters"]["items"]]
    return list(est["parameters"])


def _initials(est: dict) -> list:
    if est.get("mode") == "base_parameters":
        return [it["initial"] for it in est["base_parameters"]["items"]]
    return [est["parameters"][n]["initial"] for n in est["parameters"]]


def convergence(est: dict, out, name="fig14_15_parameter_convergence.png"):
    hist = [h for h in (est.get("history") or []) if h and h.get("values") is not None]
    names = fitted_names(est)
    if not hist:
        return None
    vals = np.array([h["values"] for h in hist])
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    # relative to the initial value where it is not zero, else to the final value's size
    ref = [v if abs(v) > 1e-12 else (abs(vals[-1, k]) or 1.0) for k, v in enumerate(_initials(est))]
    for k, n in enumerate(names):
        axes[0].plot(np.arange(len(vals)), vals[:, k], "o-", label=n)
        axes[1].plot(np.arange(len(vals)), vals[:, k] / ref[k], "o-", label=n)
    axes[0].set(xlabel="iteration", ylabel="value (SI)", title=f"{est['method']} on {est['engine']}")
    axes[1].set(xlabel="iteration", ylabel="value / initial", title="relative to the initial values")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=1 + len(names) // 8)
    return save(fig, out, name)


def fit_overlay(est: dict, out, name="fit_overlay.png"):
    s = est.get("series") or {}
    if "t" not in s:
        return None
    t = np.asarray(s["t"])
    key_meas = "tau_measured" if "tau_measured" in s else "tau_measured_filtered"
    meas, fin, ini = (np.asarray(s[k]) for k in (key_meas, "tau_model_final", "tau_model_initial"))
    fig, axes = plt.subplots(2, 3, figsize=(13, 5.5), sharex=True)
    for i in range(3):
        ax = axes[0, i]
        ax.plot(t, meas[:, i], color="0.6", lw=0.8,
                label="measured" + (" (low-passed)" if key_meas.endswith("filtered") else ""))
        ax.plot(t, ini[:, i], "--", color="tab:red", lw=1, label="initial model")
        ax.plot(t, fin[:, i], color=CHAIN_COLORS[i], lw=1, label="estimated model")
        ax.set(title=f"motor {i + 1}", ylabel="torque, N m")
        ax.grid(alpha=0.3)
        r = axes[1, i]
        r.plot(t, meas[:, i] - ini[:, i], color="tab:red", lw=0.7, label="initial")
        r.plot(t, meas[:, i] - fin[:, i], color=CHAIN_COLORS[i], lw=0.7, label="estimated")
        r.set(xlabel="t, s", ylabel="residual, N m")
        r.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle(f"{est['method']} on {est['engine']}: fit {est['fit'].get('initial', 0):.3g} -> "
                 f"{est['fit'].get('final', 0):.3g} ({est['fit'].get('metric', '')})")
    return save(fig, out, name)


def correlation(est: dict, out, name="correlation.png"):
    ident = est.get("identifiability") or {}
    C = np.asarray(ident.get("corr") or [])
    if C.size == 0:
        return None
    names = fitted_names(est)
    fig, axes = plt.subplots(1, 2, figsize=(10 + 0.25 * max(0, len(names) - 6), 4))
    im = axes[0].imshow(C, vmin=-1, vmax=1, cmap="RdBu_r")
    axes[0].set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
    axes[0].set_yticks(range(len(names)), names, fontsize=8)
    for a in range(len(names)):
        for b in range(len(names)):
            axes[0].text(b, a, f"{C[a, b]:.2f}", ha="center", va="center", fontsize=7)
    fig.colorbar(im, ax=axes[0], shrink=0.8)
    axes[0].set_title("parameter correlation")
    sv = np.asarray(ident.get("singular_values_normalised") or [])
    if sv.size:
        axes[1].semilogy(np.arange(1, sv.size + 1), sv / sv[0], "o-")
        axes[1].set(xlabel="index", ylabel="singular value / largest",
                    title=f"identifiability (cond {ident.get('condition_number') or float('nan'):.3g})")
        axes[1].grid(alpha=0.3, which="both")
    return save(fig, out, name)


def derived(est: dict, out, name="derived_parameters.png"):
    """Each derived value against its prior, with the std split into the data's part and
    the prior's: what the data moved and what rests on the assumption."""
    if est.get("mode") != "base_parameters" or not est.get("parameters"):
        return None
    names = list(est["parameters"])
    P = est["parameters"]
    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(names), 3.6))
    x = np.arange(len(names))
    rel = lambda n, v: v / P[n]["initial"] if P[n]["initial"] else v  # noqa: E731
    ax.errorbar(x - 0.1, [rel(n, P[n]["initial"]) for n in names],
                yerr=[P[n]["prior_std"] / abs(P[n]["initial"] or 1) for n in names], fmt="s", color="0.5",
                capsize=3, label="prior +- 1 sigma")
    ax.errorbar(x + 0.1, [rel(n, P[n]["value"]) for n in names],
                yerr=[P[n]["std"] / abs(P[n]["initial"] or 1) for n in names], fmt="o", color="tab:blue",
                capsize=3, label="estimate +- 1 sigma (data and prior)")
    ax.errorbar(x + 0.1, [rel(n, P[n]["value"]) for n in names],
                yerr=[P[n]["std_data"] / abs(P[n]["initial"] or 1) for n in names], fmt="none", color="tab:red",
                capsize=6, lw=2.5, label="the data's part of it")
    ax.set_xticks(x, names, rotation=20, ha="right")
    ax.set(ylabel="value / prior value", title="derived values: what the data moved, what rests on the prior")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return save(fig, out, name)


def estimate_figures(est: dict, out) -> list:
    return [p for p in (fit_overlay(est, out), convergence(est, out), correlation(est, out), derived(est, out))
            if p is not None]
