"""Simulator backends, one module per simulator, each imported only when it is used.

A backend is a :class:`~simgen.backends.base.Backend` (``start``, ``step``, ``record``,
``agent_info``, ``close``) that takes plain arguments: it imports no configuration, noise or
dataset code (an import contract in ``pyproject.toml`` keeps it so).
"""
