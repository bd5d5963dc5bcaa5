"""The house rules, kept by reading the tree (AST and tokens, nothing imported but the
registry's engine names), so that a change that breaks one fails here with the file and line.

Each rule is a function over a set of modules ``{dotted name: source}``; the tree's modules
must pass every rule, and each rule is shown to fail on a module that breaks it on purpose
(a rule that cannot fail keeps nothing).

The rules:
- layer order: a module imports from its own layer or lower ones only (LAYERS); reports
  import no estimator;
- no engine names in code outside engines/ (callers ask the registry and the engines' traits);
- no private names across modules, tests included;
- no import cycles (imports inside functions count: a lazy import still couples the modules);
- no wall-time figures in comments or docstrings (they go stale: docs/performance.md keeps
  measured timings, keyed by commit);
- sizes: no module over MAX_MODULE_LINES lines, no function over MAX_FUNCTION_LINES lines
  unless its ``def`` line carries a ``# long: <reason>`` waiver, no compiled kernel with more
  than MAX_KERNEL_ARGS positional arguments.
"""

from __future__ import annotations

import ast
import functools
import io
import re
import tokenize
from pathlib import Path

import pytest

from deltabench.engines import registry

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "deltabench"
FOLDERS = ("engines", "cad", "estimation", "benchmarks", "reports")  # linked into deltabench/

# lowest first; a module's layer is that of the longest prefix of its name listed here
LAYERS = {
    "deltabench": 0,  # root utilities: files, interrupt, progress
    "deltabench.engines.model": 1,  # the ground floor
    "deltabench.engines": 2,  # engines, registry, harness
    "deltabench.reports": 3,
    "deltabench.cad": 3,
    "deltabench.estimation": 4,
    "deltabench.benchmarks": 5,
    "deltabench.app": 6,  # the command line and the main job
    "deltabench.__main__": 7,
}
TESTS_LAYER = 8

MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
MAX_KERNEL_ARGS = 12
WAIVER = re.compile(r"#\s*long:\s*\S")

# a wall time: a figure in s / ms / us / min next to a word of cost, or a before -> after pair
_U = r"(?:s|ms|us|µs|min|seconds?|minutes?)\b(?![\^/])"
_N = r"\d+(?:\.\d+)?(?:\s*-\s*\d+(?:\.\d+)?)?\s*"
_COST = (r"\b(?:took|takes?|taking|costs?|costing|cost the [\w ]{1,30}?|spent|spends?|spending|saves?|saved|"
         r"wall(?:\s+time)?|compiles?|compiling|compiled|ran in|runs in|finishes in|lasts?|waited|waits)\s+"
         r"(?:(?:~|about|only|under|over|nearly|almost|up to|at most|at least|its)\s*)*")
_PER = (r"(?:\s+(?:a|per|each)\s+(?:call|run|step|sample|figure|evaluation|rebuild|iteration|projection|solve)\b"
        r"|\s+(?:of|in)\s+(?:CPU|wall|compil\w*|start-?up|imports?)\b|\s+wall\b)")
WALL_TIME = re.compile(f"{_COST}~?{_N}{_U}|~?{_N}{_U}{_PER}|~{_N}{_U}\\s+each\\b|{_N}(?:{_U})?\\s*->\\s*{_N}{_U}"
                       f"|\\b{_N}(?:s|seconds?)\\b(?:\\s+\\w+){{0,3}}\\s+(?:against|vs\\.?)\\s+{_N}(?:s|seconds?)\\b",
                       re.I)


# -- the tree ---------------------------------------------------------------------------------
def tree_modules() -> dict[str, Path]:
    """Every module of the package and the tests, by dotted name (tests as ``tests.x``)."""
    mods: dict[str, Path] = {}

    def add(folder: Path, prefix: str):
        for p in sorted(folder.rglob("*.py")):
            rel = p.relative_to(folder).with_suffix("")
            if "__pycache__" in rel.parts:
                continue
            parts = [prefix, *rel.parts]
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = p

    for p in sorted((ROOT / PACKAGE).rglob("*.py")):
        rel = p.relative_to(ROOT / PACKAGE)
        if rel.parts[0] in FOLDERS or "__pycache__" in rel.parts:
            continue  # the layout's folders are read from the repository root, once
        parts = [PACKAGE, *rel.with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        mods[".".join(parts)] = p
    for f in FOLDERS:
        add(ROOT / f, f"{PACKAGE}.{f}")
    add(ROOT / "tests", "tests")
    return mods


def layer(name: str) -> int:
    if name == "tests" or name.startswith("tests."):
        return TESTS_LAYER
    best = max((k for k in LAYERS if name == k or name.startswith(k + ".")), key=len, default=None)
    return LAYERS[best] if best is not None else TESTS_LAYER


@functools.lru_cache(maxsize=None)
def parse(source: str) -> ast.Module:
    return ast.parse(source)


@functools.lru_cache(maxsize=8)
def packages(names: frozenset) -> frozenset:
    return frozenset(n.rpartition(".")[0] for n in names)


def is_package(name: str, sources: dict[str, str]) -> bool:
    return name in packages(frozenset(sources))


def imports(name: str, source: str, sources: dict[str, str]):
    """(line, imported module, imported name or None) for every import of ``name``, at any
    depth, resolved to the project's modules (third-party imports are left out)."""
    pkg = name if is_package(name, sources) else name.rpartition(".")[0]
    for node in ast.walk(parse(source)):
        if isinstance(node, ast.Import):
            for a in node.names:
                target = a.name
                while target and target not in sources:
                    target = target.rpartition(".")[0]
                if target:
                    yield node.lineno, target, None
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            if mod not in sources:
                continue
            for a in node.names:
                sub = f"{mod}.{a.name}"
                if sub in sources:
                    yield node.lineno, sub, None
                else:
                    yield node.lineno, mod, a.name


def is_private(attr: str) -> bool:
    return attr.startswith("_") and not (attr.startswith("__") and attr.endswith("__"))


# -- the rules --------------------------------------------------------------------------------
def layer_violations(sources: dict[str, str]) -> list[str]:
    out = []
    for name, src in sources.items():
        for line, target, _ in imports(name, src, sources):
            if layer(target) > layer(name):
                out.append(f"{name}:{line}: imports {target} (layer {layer(target)} above its own {layer(name)})")
            elif name.startswith("deltabench.reports") and target.startswith("deltabench.estimation"):
                out.append(f"{name}:{line}: reports import an estimator ({target})")
    return out


def engine_name_violations(sources: dict[str, str], names, modules) -> list[str]:
    """Outside engines/ (and the tests), an engine is named only through the registry: no
    string that is an engine's name, no import of an engine's module."""
    out = []
    for name, src in sources.items():
        if name.startswith("deltabench.engines") or layer(name) == TESTS_LAYER:
            continue
        tree = parse(src)
        docs = {id(n.body[0].value) for n in ast.walk(tree)
                if isinstance(n, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
                and n.body and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names \
                    and id(node) not in docs:
                out.append(f"{name}:{node.lineno}: names the engine {node.value!r}")
        for line, target, _ in imports(name, src, sources):
            if target in modules:
                out.append(f"{name}:{line}: imports the engine module {target}")
    return out


def private_violations(sources: dict[str, str]) -> list[str]:
    """No ``from m import _x`` and no ``m._x`` for another module ``m`` of the project."""
    out = []
    for name, src in sources.items():
        bound: dict[str, str] = {}  # local name -> project module it is bound to
        for line, target, what in imports(name, src, sources):
            if what is not None and is_private(what) and target != name:
                out.append(f"{name}:{line}: imports the private name {what} of {target}")
        for node in ast.walk(parse(src)):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in sources:
                        bound[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
            elif isinstance(node, ast.ImportFrom):
                for _, target, what in imports(name, ast.unparse(node), sources):
                    if what is None:
                        local = next(a.asname or a.name for a in node.names if target.endswith("." + a.name))
                        bound[local] = target
        for node in ast.walk(parse(src)):
            if isinstance(node, ast.Attribute) and is_private(node.attr):
                chain = []
                v: ast.expr = node.value
                while isinstance(v, ast.Attribute):
                    chain.append(v.attr)
                    v = v.value
                if isinstance(v, ast.Name) and v.id in bound:
                    mod = ".".join([bound[v.id], *reversed(chain)])
                    if mod in sources and mod != name:
                        out.append(f"{name}:{node.lineno}: uses the private name {node.attr} of {mod}")
    return out


def import_cycles(sources: dict[str, str]) -> list[str]:
    graph = {n: {t for _, t, _ in imports(n, s, sources) if t != n} for n, s in sources.items()}
    # a package's __init__ is reached through its submodules' imports of it: keep those edges
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles = []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append("import cycle: " + " -> ".join(sorted(comp)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def text_blocks(source: str):
    """(line, text) of each block of consecutive comment lines and of each docstring."""
    blocks, cur, last = [], [], -2
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            if tok.start[0] != last + 1 and cur:
                blocks.append(cur)
                cur = []
            cur.append((tok.start[0], tok.string.lstrip("#")))
            last = tok.start[0]
    if cur:
        blocks.append(cur)
    out = [(b[0][0], " ".join(s for _, s in b)) for b in blocks]
    for n in ast.walk(parse(source)):
        if isinstance(n, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and n.body \
                and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant) \
                and isinstance(n.body[0].value.value, str):
            out.append((n.body[0].lineno, n.body[0].value.value))
    return out


def wall_time_violations(sources: dict[str, str]) -> list[str]:
    out = []
    for name, src in sources.items():
        for line, text in text_blocks(src):
            for m in WALL_TIME.finditer(re.sub(r"\s+", " ", text)):
                out.append(f"{name}:{line}: wall-time figure in a comment: {m.group(0)!r}")
    return out


def is_kernel(fn: ast.FunctionDef) -> bool:
    for d in fn.decorator_list:
        f = d.func if isinstance(d, ast.Call) else d
        if (isinstance(f, ast.Name) and f.id in ("njit", "jit")) or \
                (isinstance(f, ast.Attribute) and f.attr in ("njit", "jit")):
            return True
    return False


def size_violations(sources: dict[str, str]) -> list[str]:
    out = []
    for name, src in sources.items():
        lines = src.splitlines()
        if len(lines) > MAX_MODULE_LINES:
            out.append(f"{name}: {len(lines)} lines (at most {MAX_MODULE_LINES})")
        for node in ast.walk(parse(src)):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            n = node.end_lineno - node.lineno + 1
            if n > MAX_FUNCTION_LINES and not WAIVER.search(lines[node.lineno - 1]):
                out.append(f"{name}:{node.lineno}: function {node.name} is {n} lines (at most "
                           f"{MAX_FUNCTION_LINES}, or a '# long: <reason>' waiver on its def line)")
            nargs = len(node.args.posonlyargs) + len(node.args.args)
            if isinstance(node, ast.FunctionDef) and is_kernel(node) and nargs > MAX_KERNEL_ARGS:
                out.append(f"{name}:{node.lineno}: kernel {node.name} takes {nargs} positional "
                           f"arguments (at most {MAX_KERNEL_ARGS})")
    return out


# -- on the tree ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sources():
    return {n: p.read_text() for n, p in tree_modules().items()}


def engine_modules() -> set[str]:
    return {module for module, _ in registry.ENGINES.values()}


def test_the_tree_is_read_whole(sources):
    """The rules below see the package through the repository's folders and the tests."""
    assert "deltabench.engines.model.geometry" in sources
    assert "deltabench.estimation.uncertainty" in sources
    assert "tests.test_architecture" in sources
    assert engine_modules() <= set(sources)


def test_layer_order(sources):
    assert layer_violations(sources) == []


def test_no_engine_names_outside_engines(sources):
    assert engine_name_violations(sources, set(registry.ENGINES), engine_modules()) == []


def test_no_private_names_across_modules(sources):
    assert private_violations(sources) == []


def test_no_import_cycles(sources):
    assert import_cycles(sources) == []


def test_no_wall_times_in_comments(sources):
    assert wall_time_violations(sources) == []


def test_sizes(sources):
    assert size_violations(sources) == []


# -- each rule fails on a module that breaks it -----------------------------------------------
def _tree(**extra):
    """A small tree in the project's names: the registry, the ground floor, an estimator."""
    base = {
        "deltabench": "",
        "deltabench.engines": "",
        "deltabench.engines.registry": "ENGINES = {'fast': ('deltabench.engines.fast', 'Fast')}\n",
        "deltabench.engines.fast": "class Fast:\n    pass\n",
        "deltabench.engines.model": "",
        "deltabench.engines.model.geometry": "R = 0.125\n_SECRET = 1\n",
        "deltabench.estimation": "",
        "deltabench.estimation.idim": "from deltabench.engines.model.geometry import R\n",
        "deltabench.reports": "",
        "deltabench.reports.plots": "from deltabench.engines.model import geometry\n",
    }
    base.update({k.replace("__", "."): v for k, v in extra.items()})
    return base


def test_a_small_clean_tree_passes_every_rule():
    t = _tree()
    assert layer_violations(t) == []
    assert engine_name_violations(t, {"fast"}, {"deltabench.engines.fast"}) == []
    assert private_violations(t) == []
    assert import_cycles(t) == []
    assert wall_time_violations(t) == []
    assert size_violations(t) == []


def test_layer_rule_fails_on_the_ground_floor_importing_an_engine():
    t = _tree(deltabench__engines__model__checks="from deltabench.engines import registry\n")
    assert any("deltabench.engines.model.checks:1" in v for v in layer_violations(t))
    t = _tree(deltabench__engines__model__checks="def f():\n    from ..fast import Fast\n")
    assert any("deltabench.engines.fast" in v for v in layer_violations(t))


def test_layer_rule_fails_on_reports_importing_an_estimator():
    t = _tree(deltabench__reports__page="from deltabench.estimation.idim import R\n")
    assert any("deltabench.reports.page:1" in v for v in layer_violations(t))


def test_engine_name_rule_fails_on_a_name_or_a_module_import():
    t = _tree(deltabench__estimation__fit="def fit(engine='fast'):\n    '''fast is fine here'''\n")
    v = engine_name_violations(t, {"fast"}, {"deltabench.engines.fast"})
    assert v == ["deltabench.estimation.fit:1: names the engine 'fast'"]
    t = _tree(deltabench__estimation__fit="from deltabench.engines.fast import Fast\n")
    assert engine_name_violations(t, {"fast"}, {"deltabench.engines.fast"}) != []
    t = _tree(tests__test_fast="ENGINE = 'fast'\n")  # the tests may name engines
    assert engine_name_violations(t, {"fast"}, {"deltabench.engines.fast"}) == []


def test_private_rule_fails_on_an_import_or_an_attribute():
    t = _tree(tests__test_geometry="from deltabench.engines.model.geometry import _SECRET\n")
    assert private_violations(t) == ["tests.test_geometry:1: imports the private name _SECRET of "
                                     "deltabench.engines.model.geometry"]
    t = _tree(deltabench__estimation__fit="from deltabench.engines.model import geometry as g\nx = g._SECRET\n")
    assert private_violations(t) == ["deltabench.estimation.fit:2: uses the private name _SECRET of "
                                     "deltabench.engines.model.geometry"]
    t = _tree(deltabench__estimation__fit="import deltabench.engines.model.geometry\n"
                                          "x = deltabench.engines.model.geometry._SECRET\n")
    assert len(private_violations(t)) == 1
    t = _tree(deltabench__estimation__fit="class A:\n    def f(self):\n        return self._x\n")
    assert private_violations(t) == []  # an object's own private state is its own business


def test_cycle_rule_fails_on_a_cycle_through_a_lazy_import():
    t = _tree(deltabench__estimation__a="from . import b\n",
              deltabench__estimation__b="def f():\n    from .a import x\n")
    assert import_cycles(t) == ["import cycle: deltabench.estimation.a -> deltabench.estimation.b"]


def test_wall_time_rule_fails_on_a_timing_comment_only():
    bad = ["# the quick run takes ~60 s", "# 3 s of the paper path: 4.7 -> 6.7 ms", "# 1.7 s against 4.4 s",
           "# 27.9-30.1 s with niceness 10 against 33.0 s",
           "x = 1  # 69 us a call", '"""Compiling costs\n    ~16 s."""', "# 6.3 s of CPU"]
    for src in bad:
        assert wall_time_violations({"deltabench.m": src}) != [], src
    good = ["# the 3 s paper path at h = 1 ms", "# IDIM on 8 s each", "# a 0.1 s quintic ramp",
            "# the drive's 1 kHz sampling: 1 ms steps",
            "# the platform drifts 2e-5 m in 0.5 s", "x = 'took 3 s'  # a message, not a comment"]
    for src in good:
        assert wall_time_violations({"deltabench.m": src}) == [], src


def test_size_rule_fails_on_a_long_function_a_long_module_and_a_wide_kernel():
    long_fn = "def f():\n" + "    x = 1\n" * MAX_FUNCTION_LINES
    assert size_violations({"deltabench.m": long_fn}) != []
    waived = "def f():  # long: one table of cases, read top to bottom\n" + "    x = 1\n" * MAX_FUNCTION_LINES
    assert size_violations({"deltabench.m": waived}) == []
    assert size_violations({"deltabench.m": "x = 1\n" * (MAX_MODULE_LINES + 1)}) != []
    args = ", ".join(f"a{i}" for i in range(MAX_KERNEL_ARGS + 1))
    wide = f"from numba import njit\n\n@njit(cache=True)\ndef k({args}):\n    return a0\n"
    assert size_violations({"deltabench.m": wide}) != []
    assert size_violations({"deltabench.m": wide.replace("@njit(cache=True)\n", "")}) == []
