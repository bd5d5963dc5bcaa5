"""The static checks, as CI runs them (configured in pyproject.toml; installed with the test
extra): the linter over the whole tree (ruff: unused imports, undefined names, closures over
loop variables, lines past 120 characters) and the type checker (mypy) over the packages
pyproject.toml lists, resolved from the source tree through the links in deltabench/."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    p = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", str(ROOT)], capture_output=True,
                       text=True, cwd=ROOT)
    assert p.returncode == 0, (p.stdout + p.stderr)[-4000:]


def test_mypy_finds_nothing():
    p = subprocess.run([sys.executable, "-m", "mypy", "--no-incremental", "--cache-dir", "/dev/null"],
                       capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, (p.stdout + p.stderr)[-4000:]


def test_the_package_resolves_from_the_source_tree():
    """Static tools see what the interpreter imports: each folder of the layout is linked
    under deltabench/ (a copied folder would go stale, a missing link hides the package)."""
    for name in ("engines", "estimation", "cad", "benchmarks", "reports"):
        link = ROOT / "deltabench" / name
        assert link.is_symlink() and link.resolve() == (ROOT / name).resolve(), link


def test_compiled_cache_cleared_when_any_source_of_its_group_changes(tmp_path):
    """numba checks only a function's own file; the group stamp clears the group's cache
    when any of its sources (a module it calls into, layout.py) changes, and only then."""
    from deltabench.engines.model.compiled_cache import refresh

    a, b = tmp_path / "a.py", tmp_path / "layout.py"
    a.write_text("x = 1\n")
    b.write_text("N = 16\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()

    def cached():
        for name in ("a.f-3.py311.nbi", "a.f-3.py311.1.nbc", "other.g-1.py311.nbi"):
            (cache / name).write_text("")

    cached()
    refresh(tmp_path, "g", ["a"], [a, b])  # no stamp yet: cleared
    assert sorted(p.name for p in cache.glob("*.nb?")) == ["other.g-1.py311.nbi"]
    cached()
    refresh(tmp_path, "g", ["a"], [a, b])  # same sources: kept
    assert len(list(cache.glob("a.*"))) == 2
    b.write_text("N = 17\n")  # the module it calls into changed
    refresh(tmp_path, "g", ["a"], [a, b])
    assert not list(cache.glob("a.*"))


def test_the_kernels_package_exports_what_it_lists():
    from deltabench.engines.model import kernels

    assert [n for n in kernels.__all__ if not hasattr(kernels, n)] == []
