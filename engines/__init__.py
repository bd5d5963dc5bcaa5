"""Engines that simulate a :class:`~deltabench.engines.model.RobotDescription`.

Each engine module depends only on the ground floor ``deltabench.engines.model``;
engines are looked up by name through :func:`deltabench.engines.registry.create`.
"""
