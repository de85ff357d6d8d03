"""Load triton's native library before mujoco can load Mesa's EGL (``MUJOCO_GL=egl``).

mujoco 2.3.x (the gymnasium 0.29 venv) opens its GL backend inside ``import mujoco``, which
gymnasium 0.29 runs inside ``import gymnasium`` (its plugin entry points). With
``MUJOCO_GL=egl`` on a machine without a GPU that loads Mesa's llvmpipe and the system LLVM;
triton (torch's kernel compiler, imported by ``torch.optim``) bundles another LLVM, and loaded
second it segfaults in its import (measured: ``oneact-gym run --task fetch_push`` with
``MUJOCO_GL=egl`` died with SIGSEGV in ``triton/knobs.py`` at the start of training). Loaded
first, both work. :mod:`oneact_gym` calls :func:`preload_triton_for_egl` before it imports
gymnasium, so every entry through the package (the CLI, its worker processes, ``import
oneact_gym``) gets the safe order. Without ``MUJOCO_GL=egl`` nothing is loaded: the Fetch
cameras then load triton themselves before their first EGL context
(:func:`oneact_gym.envs.mujoco_render._load_triton_before_gl`).
"""

from __future__ import annotations

import importlib.util
import os
import sys

__all__ = ["preload_triton_for_egl"]


def preload_triton_for_egl() -> bool:
    """Import ``triton._C.libtriton`` now if ``MUJOCO_GL`` is ``egl`` and mujoco is not yet
    imported; whether it was loaded (no triton, or another backend: ``False``, nothing done).

    Where mujoco is imported already (a program that imported gymnasium before oneact_gym),
    EGL's LLVM may be in and importing triton would crash at once, so nothing is done.
    """
    if os.environ.get("MUJOCO_GL", "").lower().strip() != "egl" or "mujoco" in sys.modules:
        return False
    try:
        if importlib.util.find_spec("triton") is None:
            return False
        import triton._C.libtriton  # noqa: F401
    except Exception:  # noqa: BLE001 - a broken triton: torch will not use it either
        return False
    return True
