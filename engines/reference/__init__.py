"""The reference engine: the paper's Lagrange multibody DAE (engine.py says what it solves).

Modules by what they hold, lowest first: workspaces (the named records the compiled functions
take), euler (Euler-parameter algebra), joints (Table 1, the row layout, the independent
rows), assembly (Phi, Phi_q, gamma, mass matrix and forces), tableau (scipy's DOP853 as data),
prescribed (a prescribed motion as a table), motors (motor angles, rates and friction), solve
(the augmented system), dop853 (the integrator), projection (post-stabilisation), outputs (what
a sample and a run record), engine (ReferenceDAE and its run loop).
"""

from pathlib import Path

from ..model.compiled_cache import refresh

# numba's cache=True checks only a function's own file: the compiled modules of this package
# (and the layout they read) are one group, whose cached machine code a change of any clears.
# This runs before any compiled function is first called (they are called only after this
# package has been imported).
COMPILED_MODULES = ("workspaces", "euler", "assembly", "tableau", "prescribed", "motors", "solve", "dop853",
                    "projection", "outputs")
_HERE = Path(__file__).parent
refresh(_HERE, "reference", COMPILED_MODULES,
        [_HERE / f"{m}.py" for m in COMPILED_MODULES] + [_HERE.parent / "model" / "layout.py"])

from .engine import ReferenceDAE  # noqa: E402 - after the cache refresh
from .workspaces import NQ  # noqa: E402

__all__ = ["NQ", "ReferenceDAE"]
