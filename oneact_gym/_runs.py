"""Run folders under a TensorBoard root: ``runs/<name>_<n>`` (stable-baselines3's habit)."""

from __future__ import annotations

import os
import re
from pathlib import Path

__all__ = ["next_run_dir"]


def next_run_dir(root: str | os.PathLike, name: str) -> Path:
    """``root/<name>_<n>`` with ``n`` one more than the largest existing (SB3's habit)."""
    root = Path(root)
    pattern = re.compile(rf"^{re.escape(name)}_(\d+)$")
    n = 0
    if root.is_dir():
        for p in root.iterdir():
            m = pattern.match(p.name)
            if m and p.is_dir():
                n = max(n, int(m.group(1)))
    return root / f"{name}_{n + 1}"
