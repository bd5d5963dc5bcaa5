"""Engines by name, imported only when asked for (an engine's library may be absent)."""

from __future__ import annotations

import importlib

from .model.description import RobotDescription

ENGINES = {
    "reference": ("deltabench.engines.reference", "ReferenceDAE"),
    "fastpath": ("deltabench.engines.fastpath", "FastPath"),
    "exudyn": ("deltabench.engines.exudyn_engine", "ExudynEngine"),
    "pybullet": ("deltabench.engines.pybullet_engine", "PybulletEngine"),
}


def available() -> list[str]:
    return list(ENGINES)


def create(name: str, description: RobotDescription | None = None, **settings):
    if name not in ENGINES:
        raise ValueError(f"unknown engine {name!r}; available: {', '.join(ENGINES)}")
    module, cls = ENGINES[name]
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"engine {name} needs a package that is not installed: {exc}") from exc
    return getattr(mod, cls)(description or RobotDescription.default(), **settings)
