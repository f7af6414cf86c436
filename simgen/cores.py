"""The cores this process may use, and how much work already wants them (Linux reads
``/proc/loadavg``; elsewhere the load is taken as 0)."""

from __future__ import annotations

import os
from pathlib import Path


def usable_cores() -> int:
    """The cores this process may run on (its affinity where the system tells it)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def cpu_demand() -> float:
    """How many cores' worth of work wants to run: the larger of the load average of the last
    minute and the tasks running right now (``/proc/loadavg``, Linux; this one included),
    since the average lags a minute behind processes that just started (0 where neither is
    told)."""
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):
        load = 0.0
    try:
        running = int(Path("/proc/loadavg").read_text().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        running = 0
    return max(load, float(running))


def free_cores() -> int:
    """Usable cores not wanted by other work: this process's core and the idle ones, at
    least 1 and at most the usable ones (the demand counts this process itself)."""
    cores = usable_cores()
    return max(1, min(cores, cores - int(cpu_demand() + 0.5) + 1))
