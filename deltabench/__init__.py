"""deltabench: multibody models of the D3S-800 delta robot, cross-validated across engines.

The repository folders ``engines/``, ``estimation/``, ``cad/``, ``benchmarks/`` and
``reports/`` are the sub-packages ``deltabench.engines`` ... through the symbolic links of
this folder (``engines -> ../engines``, ...), so no generic top-level module lands in
site-packages and static tools resolve the package from the source tree. The application
(the command line and the main job) is ``deltabench.app``, a folder of this one, beside the
root utilities every layer may use (``files``, ``interrupt``, ``progress``).
"""

__version__ = "0.1.0"
