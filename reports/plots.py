"""Figures drawn from Trajectory arrays alone (no physics is recomputed here).

The figure numbers refer to the paper: Fig. 9 platform path, Figs. 10-11 base reactions,
Figs. 12-13 motor angles and velocities. Several trajectories are overlaid (one per engine).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from deltabench.reports.figures import atomic_savefig  # noqa: E402

from . import render  # noqa: E402

STYLES = ["-", "--", ":", "-."]
CHAIN_COLORS = ["tab:blue", "tab:orange", "tab:green"]


def _label(tr):
    return tr.engine


def save(fig, out, name):
    path = Path(out) / name
    # the tight layout engine fits labels and titles in one draw; bbox_inches="tight" drew
    # every figure twice (a quarter of the main job's figure time, measured)
    if fig.get_layout_engine() is None:
        fig.set_layout_engine("tight")
    queue = render.current()
    if queue is not None:
        queue.submit(fig, path, dpi=110)
    else:
        atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return path


def platform_path(trajs, out, name="fig09_platform_path.png"):
    fig = plt.figure(figsize=(11, 4.2))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax = fig.add_subplot(1, 2, 2)
    for k, tr in enumerate(trajs):
        P = tr.platform * 1e3
        ax3.plot(P[:, 0], P[:, 1], P[:, 2], STYLES[k % 4], label=_label(tr))
        for c, comp in enumerate("xyz"):
            ax.plot(tr.t, P[:, c], STYLES[k % 4], color=CHAIN_COLORS[c],
                    label=f"{comp} ({_label(tr)})" if k == 0 or len(trajs) < 3 else None)
    ax3.set_xlabel("x mm")
    ax3.set_ylabel("y mm")
    ax3.set_zlabel("z mm")
    ax3.set_title("platform centre path")
    ax3.legend(fontsize=7)
    ax.set_xlabel("t s")
    ax.set_ylabel("platform centre, mm")
    ax.set_title("Fig. 9: platform position")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    return save(fig, out, name)


def _time_axes(axs, titles_units) -> None:
    """Title, unit, time axis and grid of each panel of a time-series figure."""
    for a, (title, unit) in zip(axs, titles_units):
        a.set_title(title)
        a.set_ylabel(unit)
        a.set_xlabel("t s")
        a.grid(alpha=0.3)


def motors(trajs, out, name="fig12_13_motors.png"):
    fig, axs = plt.subplots(1, 3, figsize=(14, 3.8))
    for k, tr in enumerate(trajs):
        for i in range(3):
            kw = dict(color=CHAIN_COLORS[i], ls=STYLES[k % 4])
            lab = f"motor {i + 1} ({_label(tr)})"
            axs[0].plot(tr.t, np.rad2deg(tr.q[:, i]), label=lab, **kw)
            axs[1].plot(tr.t, np.rad2deg(tr.qd[:, i]), **kw)
            axs[2].plot(tr.t, tr.tau[:, i], **kw)
    _time_axes(axs, [("Fig. 12: motor angles", "deg"), ("Fig. 13: motor velocities", "deg/s"),
                     ("motor torques (about u_i, on the arm)", "N m")])
    axs[0].legend(fontsize=7)
    return save(fig, out, name)


def reactions(trajs, out, name="fig10_11_base_reactions.png"):
    """Determinate reactions only: total base wrench and motor-revolute forces."""
    fig, axs = plt.subplots(1, 3, figsize=(14, 3.8))
    for k, tr in enumerate(trajs):
        if tr.base_wrench is None:
            continue
        for c in range(3):
            kw = dict(color=CHAIN_COLORS[c], ls=STYLES[k % 4])
            axs[0].plot(tr.t, tr.base_wrench[:, c], label=f"F{'xyz'[c]} ({_label(tr)})", **kw)
            axs[1].plot(tr.t, tr.base_wrench[:, 3 + c], label=f"M{'xyz'[c]} ({_label(tr)})", **kw)
        if tr.motor_force is not None:
            for i in range(3):
                axs[2].plot(tr.t, np.linalg.norm(tr.motor_force[:, i], axis=1), color=CHAIN_COLORS[i],
                            ls=STYLES[k % 4], label=f"|F| motor {i + 1} ({_label(tr)})")
    _time_axes(axs, [("Fig. 10: force of the moving bodies on the base", "N"),
                     ("Fig. 11: moment on the base (about its origin)", "N m"),
                     ("motor revolute reaction force magnitude", "N")])
    for a in axs:
        a.legend(fontsize=6)
    return save(fig, out, name)


def indeterminate(trajs, out, name="indeterminate_motor_moments.png"):
    """Moments of the motor revolutes normal to the motor axis: shown only with their label."""
    have = [tr for tr in trajs if tr.motor_moment_normal is not None]
    if not have:
        return None
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for k, tr in enumerate(have):
        for i in range(3):
            for c, comp in enumerate(("e_i", "z")):
                ax.plot(tr.t, tr.motor_moment_normal[:, i, c], color=CHAIN_COLORS[i],
                        ls=STYLES[(2 * k + c) % 4], label=f"motor {i + 1} about {comp} ({_label(tr)})")
    ax.set_title("STATICALLY INDETERMINATE: motor-revolute moments normal to the axis\n"
                 "(one valid multiplier choice of the solver; not comparable across engines)",
                 fontsize=9)
    ax.set_xlabel("t s")
    ax.set_ylabel("N m")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
    return save(fig, out, name)


def errors(ref, others, out, name="errors_vs_time.png"):
    """Error of each trajectory against the reference, per quantity, on a log scale."""
    fig, axs = plt.subplots(1, 3, figsize=(14, 3.8))
    for k, tr in enumerate(others):
        n = min(ref.n, tr.n)
        t = ref.t[:n]
        eP = np.linalg.norm(tr.platform[:n] - ref.platform[:n], axis=1)
        et = np.abs(tr.tau[:n] - ref.tau[:n]).max(axis=1)
        axs[0].semilogy(t, np.maximum(eP, 1e-18), STYLES[k % 4], label=_label(tr))
        axs[1].semilogy(t, np.maximum(et, 1e-18), STYLES[k % 4], label=_label(tr))
        if tr.motor_force is not None and ref.motor_force is not None:
            eF = np.abs(tr.motor_force[:n] - ref.motor_force[:n]).reshape(n, -1).max(axis=1)
            axs[2].semilogy(t, np.maximum(eF, 1e-18), STYLES[k % 4], label=_label(tr))
    for a, title in zip(axs, ("platform position error, m", "motor torque error, N m",
                              "motor revolute force error, N")):
        a.set_title(f"{title} (vs {ref.engine})", fontsize=9)
        a.set_xlabel("t s")
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=7)
    return save(fig, out, name)


def trajectory_figures(trajs, out) -> list[Path]:
    paths = [platform_path(trajs, out), motors(trajs, out), reactions(trajs, out)]
    ind = indeterminate(trajs, out)
    if ind is not None:
        paths.append(ind)
    if len(trajs) > 1:
        paths.append(errors(trajs[0], trajs[1:], out))
    return paths
