"""deltabench: multibody models of the D3S-800 delta robot, cross-validated across engines.

The repository folders ``engines/``, ``estimation/``, ``cad/``, ``benchmarks/`` and
``reports/`` are installed as the sub-packages ``deltabench.engines`` ... (see
pyproject.toml), so no generic top-level module lands in site-packages.
"""

__version__ = "0.1.0"
