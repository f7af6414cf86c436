"""Simulator backends, imported lazily so that one backend never loads another's library.

Each backend is a :class:`~simgen.backends.base.Backend`: ``start``, ``step``,
``record``, ``agent_info``, ``close``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from simgen.errors import SimgenError

if TYPE_CHECKING:
    from simgen.backends.base import Backend

BACKEND_MODULES = {
    "sumo": "simgen.backends.sumo:SumoBackend",
    "highway": "simgen.backends.highway:HighwayBackend",
}


def get_backend_class(name: str) -> type[Backend]:
    """The backend class for ``name`` (``sumo`` or ``highway``)."""
    import importlib

    try:
        target = BACKEND_MODULES[name]
    except KeyError:
        raise SimgenError(
            f"unknown backend {name!r}; use one of: {', '.join(BACKEND_MODULES)}"
        ) from None
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)
