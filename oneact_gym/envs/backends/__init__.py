"""Backends of the hardware env: robot, cameras, safety, and a simulated stand-in for all three.

Nothing here imports ``panda_py`` or ``pyrealsense2`` at import time; they are loaded when a
real backend connects, through :func:`require`, which turns a missing package into an install
hint.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from oneact_gym.envs.backends.protocols import (
    CameraBackend,
    Clock,
    FakeClock,
    Frame,
    MonotonicClock,
    RobotBackend,
    RobotError,
    SceneSource,
)
from oneact_gym.envs.backends.safety import (
    SafetyLayer,
    SafetyLimits,
    SafetyViolation,
    UnsafeActionError,
)

__all__ = [
    "CameraBackend",
    "Clock",
    "FakeClock",
    "Frame",
    "MonotonicClock",
    "RobotBackend",
    "RobotError",
    "SafetyLayer",
    "SafetyLimits",
    "SafetyViolation",
    "SceneSource",
    "UnsafeActionError",
    "require",
]

_HINTS = {
    "panda_py": "panda-python",
    "pyrealsense2": "pyrealsense2",
}


def require(module: str, what: str) -> ModuleType:
    """Import an optional hardware package or raise ``ImportError`` with the install command.

    Args:
        module: import name ("panda_py", "pyrealsense2").
        what: what needs it, for the message ("the Panda robot backend").
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        package = _HINTS.get(module, module)
        raise ImportError(
            f"{what} needs the {package!r} package, which is not installed: "
            f'pip install "oneact-gym[franka]" (or pip install {package})'
        ) from exc
