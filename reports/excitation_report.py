"""What `deltabench excite` writes: the trajectory a controller runs (CSV at its rate), its
record (excitation.json) and a figure of it against the limits."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from deltabench.files import atomic_write_json, atomic_write_text

from .plots import plt, save

COLUMNS = ("t", "qref1", "qref2", "qref3", "qdref1", "qdref2", "qdref3", "qddref1", "qddref2", "qddref3",
           "tau1", "tau2", "tau3")


def trajectory_csv(exc) -> str:
    """t, reference angles (rad), velocities (rad/s), accelerations (rad/s^2), and the torques
    (N m) the description's inverse dynamics predicts, one row per controller sample."""
    data = np.column_stack([exc.t, exc.q, exc.qd, exc.qdd, exc.tau])
    buf = io.StringIO()
    buf.write(",".join(COLUMNS) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.12g")
    return buf.getvalue()


def record(exc, verification: dict | None, description: dict, rate_hz: float) -> dict:
    return {"rate_hz": rate_hz, "duration_s": float(exc.t[-1]), "samples": int(exc.t.size),
            "motion": exc.motion.describe(), "limits": exc.limits.to_dict(), "peaks": exc.peaks,
            "condition_number": exc.condition_number, "expected_std": exc.expected_std,
            "optimisation": exc.optimisation, "verification": verification, "description": description,
            "columns": list(COLUMNS)}


def figure(exc, out: Path) -> Path:
    fig, axs = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    lim = exc.limits
    for ax, y, name, unit, bound in ((axs[0], exc.q - exc.q[0], "angle from home", "rad", lim.angle_rad),
                                     (axs[1], exc.qd, "velocity", "rad/s", lim.velocity_rad_s),
                                     (axs[2], exc.tau, "predicted torque", "N m", lim.torque_Nm)):
        for j in range(3):
            ax.plot(exc.t, y[:, j], lw=0.9, label=f"motor {j + 1}")
        for sign in (1, -1):
            ax.axhline(sign * bound, color="0.4", ls="--", lw=0.8)
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8, ncol=3)
    axs[0].set_title(f"excitation: condition number {exc.condition_number:.3g}; dashed: the limits", fontsize=10)
    axs[-1].set_xlabel("t [s]")
    return save(fig, out, "excitation.png")


def write_excitation(exc, verification: dict | None, description: dict, rate_hz: float, out) -> dict:
    out = Path(out)
    paths = {"csv": atomic_write_text(out / "excitation.csv", trajectory_csv(exc)),
             "json": atomic_write_json(out / "excitation.json", record(exc, verification, description, rate_hz),
                                       "excitation")}
    paths["figure"] = figure(exc, out)
    return paths
