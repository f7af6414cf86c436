"""The model package's user-facing error: bad data, checkpoints or flags, in one sentence.

A subclass of :class:`simgen.errors.SimgenError`, so the CLIs print it as ``error: ...``
and exit 2 through :func:`simgen.errors.cli_errors`.
"""

from __future__ import annotations

from simgen.errors import SimgenError


class DataError(SimgenError):
    """Bad input (missing or malformed file, windows too short, wrong checkpoint)."""
