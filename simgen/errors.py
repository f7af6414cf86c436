"""User-facing errors.

Every problem a user can cause (a bad flag, an impossible config, a missing or corrupt
file, a simulator that does not start) is raised as :class:`SimgenError` with one sentence
that names the problem and the fix. Command-line tools print it on one line and exit 2.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps
from typing import TypeVar

EXIT_USAGE = 2

F = TypeVar("F", bound=Callable[..., int | None])


class SimgenError(Exception):
    """A problem the user can fix; the message says what and how."""


def cli_errors(main: F) -> F:
    """Wrap a CLI ``main``: a :class:`SimgenError` becomes ``error: ...`` and exit code 2."""

    @wraps(main)
    def wrapper(*args, **kwargs):
        try:
            return main(*args, **kwargs)
        except SimgenError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt:
            print("interrupted: completed shards are kept; rerun with --resume", file=sys.stderr)
            return 130

    return wrapper  # type: ignore[return-value]
