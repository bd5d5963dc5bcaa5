"""engines.compile: kernels compiled ahead, in worker processes that share the on-disk cache."""

import math

import pytest

from deltabench.engines import registry
from deltabench.engines.compile import compiles, precompile


def test_precompile_warms_each_engine_in_its_own_process():
    took = precompile(["fastpath", "pybullet", "fastpath"], workers=2)
    assert list(took) == ["fastpath", "pybullet"]  # each engine once, in the order given
    assert all(math.isfinite(s) and s > 0 for s in took.values())


def test_precompile_in_process_and_restricted_to_uses():
    took = precompile(["fastpath"], workers=1, uses=["inverse_dynamics", "regressor"])
    assert math.isfinite(took["fastpath"])


def test_a_failing_engine_is_left_to_the_callers_warm_up():
    assert math.isnan(precompile(["fastpath"], workers=1, uses=["no such use"])["fastpath"])


def test_warm_up_names_its_uses(fastpath):
    with pytest.raises(ValueError, match="unknown warm-up uses"):
        fastpath.warm_up(uses=["everything"])
    fastpath.warm_up(uses=["model"])


def test_only_engines_that_compile_are_worth_a_precompile():
    assert "fastpath" in compiles(registry.available())
    assert "pybullet" not in compiles(registry.available())
