"""Figures of an estimation, drawn from its results JSON alone (rebuildable from saved files).

Paper Figs. 14-15: parameter values per iteration; also the fit overlay (measured, initial
and final model), residuals, the correlation matrix and the identifiability spectrum.
"""

from __future__ import annotations

import numpy as np

from .plots import CHAIN_COLORS, _save, plt


def convergence(est: dict, out, name="fig14_15_parameter_convergence.png"):
    hist = est.get("history") or []
    names = list(est["parameters"])
    if not hist:
        return None
    vals = np.array([h["values"] for h in hist])
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for k, n in enumerate(names):
        axes[0].plot(np.arange(len(vals)), vals[:, k], "o-", label=n)
        init = est["parameters"][n]["initial"]
        axes[1].plot(np.arange(len(vals)), vals[:, k] / init if init else vals[:, k], "o-", label=n)
    axes[0].set(xlabel="iteration", ylabel="value (SI)", title=f"{est['method']} on {est['engine']}")
    axes[1].set(xlabel="iteration", ylabel="value / initial", title="relative to the initial values")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, out, name)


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
        ax.plot(t, meas[:, i], color="0.6", lw=0.8, label="measured" + (" (low-passed)" if key_meas.endswith("filtered") else ""))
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
    return _save(fig, out, name)


def correlation(est: dict, out, name="correlation.png"):
    ident = est.get("identifiability") or {}
    C = np.asarray(ident.get("corr") or [])
    if C.size == 0:
        return None
    names = list(est["parameters"])
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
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
    return _save(fig, out, name)


def estimate_figures(est: dict, out) -> list:
    return [p for p in (fit_overlay(est, out), convergence(est, out), correlation(est, out)) if p is not None]
