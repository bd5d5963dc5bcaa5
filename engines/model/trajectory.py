"""The one result type every engine returns, and its files (CSV + NPZ + JSON)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from deltabench.files import atomic_savez, atomic_write_json, atomic_write_text

from .geometry import BODY_NAMES

# Reaction quantities: which are determinate (docs/conventions.md) and comparable across engines.
DETERMINATE = ("tau", "motor_force", "base_wrench")
INDETERMINATE = ("motor_moment_normal",)


@dataclass
class Trajectory:
    """Samples of one run. Shapes: T samples, 16 bodies (geometry.BODY_NAMES).

    tau          (T, 3)   motor torque about u_i acting on arm i, N m
    motor_force  (T, 3, 3) force of the base on arm i at its motor joint, world axes, N
    base_wrench  (T, 6)   total wrench the moving bodies exert on the base: force (N) and
                          moment about the base origin (N m), motor reactions included
    motor_moment_normal (T, 3, 2) or None: moment of motor joint i about e_i and z
                          (statically indeterminate: depends on the solver's multiplier choice)
    """

    engine: str
    scenario: dict
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    platform: np.ndarray
    platform_velocity: np.ndarray
    qdd: np.ndarray | None = None
    body_position: np.ndarray | None = None
    body_rotation: np.ndarray | None = None
    body_velocity: np.ndarray | None = None
    body_angular_velocity: np.ndarray | None = None
    motor_force: np.ndarray | None = None
    base_wrench: np.ndarray | None = None
    motor_moment_normal: np.ndarray | None = None
    energy: np.ndarray | None = None
    diagnostics: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        T = len(self.t)
        for name in ("q", "qd", "tau", "platform", "platform_velocity"):
            a = getattr(self, name)
            if a.shape != (T, 3):
                raise ValueError(f"Trajectory({self.engine}).{name}: shape {a.shape}, expected ({T}, 3)")
        for name in ("q", "qd", "tau", "platform"):
            a = getattr(self, name)
            if not np.isfinite(a).all():
                n = int(np.argmax(~np.isfinite(a).all(axis=1)))
                raise FloatingPointError(
                    f"engine {self.engine}: non-finite {name} at t = {self.t[n]:.6g} s")

    def for_robot(self, geometry) -> "Trajectory":
        """NaN in the body slots the robot does not have (the rods of a robot without rods:
        the layout keeps 16 slots so that every engine's arrays line up); returns self."""
        absent = ~geometry.present
        if absent.any():
            # without rods no constraint is redundant: the motor moments normal to the axes are
            # determinate too (harness.compare compares them then)
            self.diagnostics["absent_bodies"] = [n for n, a in zip(BODY_NAMES, absent) if a]
            for name in ("body_position", "body_rotation", "body_velocity", "body_angular_velocity"):
                a = getattr(self, name)
                if a is not None:
                    a = a.astype(float, copy=True)
                    a[:, absent] = np.nan
                    setattr(self, name, a)
        return self

    @property
    def n(self) -> int:
        return len(self.t)

    def arrays(self) -> dict:
        out = {}
        for k, v in self.__dict__.items():
            if isinstance(v, np.ndarray):
                out[k] = v
        return out

    def slice(self, idx) -> "Trajectory":
        kw = {k: (v[idx] if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        return Trajectory(**kw)

    def save(self, out_dir, stem: str | None = None) -> dict:
        """Write ``stem.csv`` (docs/formats/measurement.md columns and more), ``stem.npz`` (all arrays)
        and ``stem.json`` (metadata). Returns the paths."""
        out = Path(out_dir)
        stem = stem or f"{self.scenario.get('name', 'run')}_{self.engine}"
        cols = {"t": self.t}
        for i in range(3):
            cols[f"q{i + 1}"] = self.q[:, i]
        for i in range(3):
            cols[f"qd{i + 1}"] = self.qd[:, i]
        for i in range(3):
            cols[f"tau{i + 1}"] = self.tau[:, i]
        for i, c in enumerate("xyz"):
            cols[c] = self.platform[:, i]
        if self.motor_force is not None:
            for i in range(3):
                for j, c in enumerate("xyz"):
                    cols[f"F{i + 1}{c}"] = self.motor_force[:, i, j]
        if self.base_wrench is not None:
            for j, c in enumerate(("Fx", "Fy", "Fz", "Mx", "My", "Mz")):
                cols[f"base_{c}"] = self.base_wrench[:, j]
        header = ",".join(cols)
        data = np.column_stack(list(cols.values()))
        lines = [f"# deltabench trajectory: engine {self.engine}, scenario {self.scenario.get('name')}",
                 header]
        lines += [",".join(f"{x:.17g}" for x in row) for row in data]
        paths = {
            "csv": atomic_write_text(out / f"{stem}.csv", "\n".join(lines) + "\n"),
            "npz": atomic_savez(out / f"{stem}.npz", **self.arrays()),
        }
        rodless = bool(self.diagnostics.get("absent_bodies"))
        meta = {"engine": self.engine, "scenario": self.scenario, "samples": self.n,
                "bodies": list(BODY_NAMES), "diagnostics": self.diagnostics,
                "determinate": list(DETERMINATE) + (["motor_moment_normal"] if rodless else []),
                "indeterminate": {} if rodless else
                {"motor_moment_normal": "moments of the motor revolutes about e_i and z: statically "
                                        "indeterminate under the paper's redundant joint set"}}
        paths["json"] = atomic_write_json(out / f"{stem}.json", meta, "trajectory")
        return paths

    @classmethod
    def load(cls, npz_path, json_path=None) -> "Trajectory":
        import json

        npz_path = Path(npz_path)
        json_path = Path(json_path) if json_path else npz_path.with_suffix(".json")
        from deltabench.formats import check_format

        meta = json.loads(json_path.read_text())
        check_format(meta, "trajectory", str(json_path), required=False)  # older files: no key
        with np.load(npz_path) as z:
            arrays = {k: z[k] for k in z.files}
        return cls(engine=meta["engine"], scenario=meta["scenario"],
                   diagnostics=meta.get("diagnostics", {}), **arrays)
