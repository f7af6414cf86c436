"""The replay read-ahead's worker process, ``python -m ost_env.replay_worker FD``: serves the
scenes of an :class:`ost_env.sources.ReplaySource` over socket ``FD`` (:mod:`ost_env.ahead`,
which starts it)."""

from __future__ import annotations

import sys
from multiprocessing.connection import Connection

from ost_env.ahead import serve
from ost_env.config import EnvConfig
from ost_env.sources import ReplaySource


def open_source(cfg: EnvConfig) -> ReplaySource:
    """The worker's own source of ``cfg`` (which starts no worker of its own)."""
    return ReplaySource(cfg, worker=False)


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    serve(Connection(int(args[0])), open_source)


if __name__ == "__main__":
    main()
