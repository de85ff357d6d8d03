"""How many CPU cores this process may use (its affinity mask, else the machine's count)."""

from __future__ import annotations

import os

__all__ = ["usable_cpus"]


def usable_cpus() -> int:
    """Cores this process may run on: ``os.sched_getaffinity`` (Linux; honours ``taskset`` and
    cgroup cpusets), else ``os.cpu_count()``; at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)
