"""MuJoCo's viewer window for the Fetch tasks (``render_mode="human"``).

The window is gymnasium's own ``WindowViewer`` (``gymnasium.envs.mujoco.mujoco_rendering``: a
GLFW window, the viewer gymnasium-robotics uses for its own ``"human"`` mode; it exists with the
same interface in gymnasium 0.29 and 1.x). :class:`HumanViewer` adds what a live session needs
and gymnasium's viewer does not do:

* a front view across the table (robosuite's front view, which the teleop key map assumes);
* a line of status drawn as MuJoCo overlay text (:meth:`HumanViewer.set_status`);
* a key callback of its own (:meth:`HumanViewer.set_key_callback`), so a teleop window gets
  every press, repeat and release and the viewer's shortcuts (space pauses the viewer, which
  would block ``step``) stay off;
* closing: Esc or the window's close button only *request* the close; the next frame frees the
  window (gymnasium's viewer destroys it during its own frame and then draws on it);
* OpenGL contexts: the env's cameras render through EGL (:mod:`oneact_gym.envs.mujoco_render`)
  and the window through GLX. With libglvnd (Mesa, NVIDIA) a thread cannot make a GLX context
  current while an EGL one is, and the reverse (X error ``BadAccess`` in ``glXMakeCurrent``,
  ``EGL_BAD_ACCESS`` in ``eglMakeCurrent``; measured under Xvfb with Mesa llvmpipe), so each
  frame releases the EGL context first and its own GLX context after.

Physics is untouched: a frame reads ``MjData`` and moves gymnasium-robotics' goal marker (a
site: no collision, no forward call). ``mujoco.viewer.launch_passive`` was not used: its
``key_callback`` is given one key code per press and no release (a held key could not move the
hand), and its own shortcuts cannot be switched off.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any

from oneact_gym.envs.mujoco_render import place_goal_marker, struct_vector

__all__ = ["FRONT_VIEW", "HumanViewer", "struct_vector"]

#: The window's free camera: lookat [m], distance [m], azimuth and elevation [deg]. It looks
#: across the table at the robot (azimuth 180: from +x toward the base at -x), so +y is to the
#: right of the screen, as the teleop key map assumes.
FRONT_VIEW = {"lookat": (1.30, 0.75, 0.42), "distance": 1.0, "azimuth": 180.0, "elevation": -45.0}
_HINT = "run it on a desktop, or under Xvfb (xvfb-run -a ...), or use render_mode=None"


def _release_egl() -> None:
    """Release this thread's EGL context, if :mod:`mujoco.egl` made one current."""
    if "mujoco.egl" not in sys.modules:  # no EGL context was ever made (nor libEGL loaded)
        return
    from OpenGL import EGL

    if not EGL.eglGetCurrentContext():
        return
    display = EGL.eglGetCurrentDisplay()
    EGL.eglMakeCurrent(display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)


def _no_menu() -> None:
    """Stands in for gymnasium's menu of viewer shortcuts (off while a session shows status)."""


def _llvm_loaded() -> bool:
    """Whether a libLLVM is mapped into this process already (Linux; elsewhere ``False``)."""
    try:
        with open("/proc/self/maps") as maps:
            return "libLLVM" in maps.read()
    except OSError:
        return False


def _check_display() -> None:
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise RuntimeError(
            f"render_mode='human' opens MuJoCo's viewer window but DISPLAY is not set: {_HINT}"
        )


class HumanViewer:
    """A visible MuJoCo viewer of one gymnasium-robotics env (see the module docstring).

    Args:
        robot_env: the gymnasium-robotics ``MujocoRobotEnv`` (its ``model``, ``data`` and
            ``goal``, shown by the ``target0`` marker site).
        title: the window title.

    Raises:
        RuntimeError: no display, or GLFW cannot open a window (one line, with the fix).
    """

    def __init__(self, robot_env: Any, title: str = "oneact-gym") -> None:
        _check_display()
        import glfw
        from gymnasium.envs.mujoco.mujoco_rendering import WindowViewer

        from oneact_gym.envs.mujoco_render import _load_triton_before_gl

        # the window is a GL context too: on llvmpipe it loads the system LLVM, after which
        # triton's import (torch.optim) segfaults (measured: a pixel env with a window). Where
        # LLVM is in already (MUJOCO_GL=egl with mujoco 2.3.x), importing triton now would
        # crash at once, so it is left alone.
        if not _llvm_loaded():
            _load_triton_before_gl()
        self._glfw = glfw
        self._env = robot_env
        if not glfw.init():
            raise RuntimeError(f"render_mode='human': GLFW cannot open a window here: {_HINT}")
        _release_egl()
        try:
            self.viewer = WindowViewer(robot_env.model, robot_env.data)
        except Exception as exc:  # noqa: BLE001 - glfw / OpenGL errors have many types
            raise RuntimeError(
                f"render_mode='human' cannot open MuJoCo's viewer window ({exc}): {_HINT}"
            ) from exc
        if not self.viewer.window:
            raise RuntimeError(f"render_mode='human': GLFW made no window: {_HINT}")
        self.window = self.viewer.window
        glfw.set_window_title(self.window, title)
        cam = self.viewer.cam
        struct_vector(cam.lookat)[:] = FRONT_VIEW["lookat"]
        cam.distance = FRONT_VIEW["distance"]
        cam.azimuth = FRONT_VIEW["azimuth"]
        cam.elevation = FRONT_VIEW["elevation"]
        self.frames = 0
        self._status: str | None = None
        self._shortcuts = self.viewer._key_callback
        glfw.set_key_callback(self.window, self._default_keys)
        glfw.make_context_current(None)

    # ------------------------------------------------------------------ state
    def is_open(self) -> bool:
        """Whether the window exists and no close was requested (Esc, the close button)."""
        if self.window is None:
            return False
        return not self._glfw.window_should_close(self.window)

    def request_close(self) -> None:
        """Ask for the window to close; the next frame frees it."""
        if self.window is not None:
            self._glfw.set_window_should_close(self.window, True)

    # ------------------------------------------------------------------ input / overlay
    def set_key_callback(self, callback: Callable[[int, int, int], None]) -> None:
        """Send every key event to ``callback(key, action, mods)`` (GLFW key codes and
        actions) instead of the viewer's shortcuts; :meth:`viewer_shortcut` still reaches them."""
        if self.window is not None:
            self._glfw.set_key_callback(
                self.window, lambda _w, key, _scan, action, mods: callback(key, action, mods)
            )

    def viewer_shortcut(self, key: int, action: int, mods: int = 0) -> None:
        """Pass one key event to gymnasium's viewer shortcuts (Tab: camera, C: contacts...)."""
        if self.window is not None:
            self._shortcuts(self.window, key, 0, action, mods)

    def _default_keys(self, window, key: int, scancode: int, action: int, mods: int) -> None:
        if key == self._glfw.KEY_ESCAPE:
            self.request_close()  # gymnasium's Esc destroys the window mid-frame
            return
        self._shortcuts(window, key, scancode, action, mods)

    def set_status(self, text: str | None) -> None:
        """Draw ``text`` in the top-left corner from the next frame on, in place of gymnasium's
        menu of shortcuts (``None``: the menu again)."""
        self._status = text

    def poll(self) -> None:
        """Process pending window events (keys, mouse, close) without drawing."""
        if self.window is not None:
            self._glfw.poll_events()

    # ------------------------------------------------------------------ drawing
    def draw(self) -> None:
        """Draw one frame of the current state (and process window events); frees the window
        if a close was requested."""
        if self.window is None:
            return
        glfw = self._glfw
        if glfw.window_should_close(self.window):
            self.close()
            return
        _release_egl()
        self.viewer.make_context_current()
        self._place_goal_marker()
        if self._status is None:
            self.viewer.__dict__.pop("_create_overlay", None)  # gymnasium's menu
        else:
            import mujoco

            self.viewer._create_overlay = _no_menu  # our status instead of its menu
            self.viewer.add_overlay(mujoco.mjtGridPos.mjGRID_TOPLEFT, self._status, "")
        self.viewer.render()
        glfw.make_context_current(None)
        self.frames += 1

    def _place_goal_marker(self) -> None:
        place_goal_marker(self._env)

    def close(self) -> None:
        """Destroy the window (idempotent). GLFW itself stays initialised: terminating it would
        end every other GLFW window and context of the process (``MUJOCO_GL=glfw`` cameras)."""
        if self.window is None:
            return
        self.viewer.free()
        self.window = None
