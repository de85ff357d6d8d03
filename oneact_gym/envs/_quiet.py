"""Silence PyBullet's C-level banners ("pybullet build time", "argv[0]=...")."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

__all__ = ["quiet_c_output", "pybullet"]


@contextlib.contextmanager
def quiet_c_output() -> Iterator[None]:
    """Redirect the process's stdout and stderr file descriptors to /dev/null for a moment."""
    saved: list[tuple[int, int]] = []
    try:
        for stream in (sys.stdout, sys.stderr):
            try:
                fd = stream.fileno()
            except (AttributeError, OSError, ValueError):
                continue
            stream.flush()
            saved.append((fd, os.dup(fd)))
        with open(os.devnull, "w") as devnull:
            for fd, _ in saved:
                os.dup2(devnull.fileno(), fd)
            yield
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


with quiet_c_output():
    import pybullet  # noqa: E402
