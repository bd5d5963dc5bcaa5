"""Engines by name, imported only when asked for (an engine's library may be absent)."""

from __future__ import annotations

import importlib

from .model.description import RobotDescription
from .model.engine import TRAITS, Warmable

ENGINES = {
    "reference": ("deltabench.engines.reference", "ReferenceDAE"),
    "fastpath": ("deltabench.engines.fastpath", "FastPath"),
    "exudyn": ("deltabench.engines.exudyn_engine", "ExudynEngine"),
    "pybullet": ("deltabench.engines.pybullet_engine", "PybulletEngine"),
    "mujoco": ("deltabench.engines.mujoco_engine", "MujocoEngine"),
    "pinocchio": ("deltabench.engines.pinocchio_engine", "PinocchioEngine"),
}
# model file format -> the engine built from it (that engine's model_format trait; a test checks
# both agree): known without importing the engine, which the command line's parser must not do
MODEL_FORMATS = {"mjcf": "mujoco", "urdf": "pybullet"}
# the distributions an engine needs beyond the project's own dependencies (the reports' provenance
# names their versions without importing the engines)
LIBRARIES = {"exudyn": ("exudyn",), "pybullet": ("pybullet",), "mujoco": ("mujoco",), "pinocchio": ("pin",)}


def available() -> list[str]:
    return list(ENGINES)


def engine_class(name: str):
    if name not in ENGINES:
        raise ValueError(f"unknown engine {name!r}; available: {', '.join(ENGINES)}")
    module, cls = ENGINES[name]
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"engine {name} needs a package that is not installed: {exc}") from exc
    return getattr(mod, cls)


def create(name: str, description: RobotDescription | None = None, **settings):
    return engine_class(name)(description or RobotDescription.default(), **settings)


def warm(engine, uses=None) -> None:
    """A fresh engine's first runs (compiled kernels, caches), for a caller that times the runs
    after it as steady state: 10 ms of the paper path and of the PD drive, then the engine's
    own warm_up() where it has one (engine.Warmable), restricted to ``uses`` (its WARM_USES;
    None: all of them)."""
    from .model.compiled_cache import mark_warm
    from .model.scenario import paper_pd_scenario, paper_scenario

    g = engine.description.geometry
    engine.run(paper_scenario(0.01, geometry=g))
    engine.run(paper_pd_scenario(0.01, geometry=g))
    if isinstance(engine, Warmable):
        engine.warm_up() if uses is None else engine.warm_up(uses=uses)
    cache = getattr(engine, "kernel_cache", None)
    if cache is not None and uses is None:  # every compiled path has run: all of it is on disk
        mark_warm(*cache)


def libraries() -> tuple[str, ...]:
    """Every engine's own distributions (LIBRARIES), in the registry's order."""
    return tuple(lib for n in ENGINES for lib in LIBRARIES.get(n, ()))


def installed(names=None) -> list[str]:
    """The engines (of ``names``, default all) whose libraries import here."""
    out = []
    for n in ENGINES if names is None else names:
        try:
            engine_class(n)
        except ImportError:
            continue
        out.append(n)
    return out


def trait(name: str, key: str):
    """What engine ``name`` says of itself (engine.TRAITS: the keys and their defaults)."""
    return getattr(engine_class(name), key, TRAITS[key])


def is_exact(name: str) -> bool:
    """Whether ``name`` is the exact engine (False for one that is not installed)."""
    try:
        return bool(trait(name, "exact"))
    except ImportError:
        return False


def exact_engine() -> str:
    """The engine the others are measured against."""
    return next(n for n in ENGINES if is_exact(n))


def estimation_engine() -> str:
    """The estimators' default engine: the exact one (it has a regressor and is the fastest)."""
    return exact_engine()


def virtual_data_engine() -> str:
    """The preferred source of virtual data of all installed engines."""
    return data_engine(available())


def data_engine(names) -> str:
    """Of ``names``, the preferred source of virtual data (virtual_data_rank); the exact engine
    when none of them is ranked above it (or none is given)."""
    ranked = [n for n in installed(list(names)) if trait(n, "virtual_data_rank") > 0]
    return max(ranked, key=lambda n: trait(n, "virtual_data_rank")) if ranked else exact_engine()


def model_formats() -> dict[str, str]:
    """Model file format -> the engine that is built from it and writes it (its trait
    model_format), without importing any engine (the command line's parser asks)."""
    return dict(MODEL_FORMATS)


def estimation_settings(name: str, method: str) -> dict:
    return dict(trait(name, "estimation_settings").get(method, {}))
