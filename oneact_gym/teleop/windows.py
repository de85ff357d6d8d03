"""The simulator's own window, as a teleop session sees it: keys in, one status line out.

A session needs two things from the live view of a sim env (``render_mode="human"``): the keys
pressed in it, and a place for one line of status. :class:`Window` writes that down;
:class:`PyBulletWindow` implements it for the Panda tasks (PyBullet's GUI, keys from
``getKeyboardEvents``), :class:`MuJoCoWindow` for the Fetch tasks (MuJoCo's viewer, a GLFW
window: :mod:`oneact_gym.envs.mujoco_viewer`). This is the only module of
:mod:`oneact_gym.teleop` that knows a simulator: another one adds its own class here and a
branch in :func:`window_for`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

__all__ = ["KeyState", "MuJoCoWindow", "PyBulletWindow", "Window", "window_for"]


@dataclass(frozen=True)
class KeyState:
    """What happened to one key since the last poll.

    Attributes:
        down: the key is held now.
        pressed: it went down since the last poll.
        released: it went up since the last poll (a quick tap may report only this).
    """

    down: bool
    pressed: bool
    released: bool = False


@runtime_checkable
class Window(Protocol):
    """A live view of the scene that reads keys and shows a status line."""

    def keys(self) -> dict[str, KeyState]:
        """Keys touched since the last call, by backend-neutral name (``"w"``, ``"space"``,
        ``"enter"``, ``"backspace"``, ``"-"``...)."""

    def show_status(self, text: str) -> None:
        """Show one line of status in the window."""

    def is_open(self) -> bool:
        """Whether the window still exists (closing it ends the session)."""


#: PyBullet's codes of the named keys (B3G_RETURN, B3G_BACKSPACE; Enter on the keypad). PyBullet's
#: X11 window reports BackSpace and Delete as code -1 (any unmapped key), so the key map binds
#: discard to N as well; Escape closes PyBullet's window, which ends the session.
_PYBULLET_NAMES = {65309: "enter", 13: "enter", 65305: "backspace", 8: "backspace", 32: "space"}


class PyBulletWindow:
    """:class:`Window` on a PyBullet GUI client (the Panda env with ``render_mode="human"``).

    Args:
        env: an env whose ``unwrapped.sim.physics_client`` is a PyBullet GUI client.
    """

    def __init__(self, env: Any) -> None:
        import pybullet as p

        self._p = p
        self._client = env.unwrapped.sim.physics_client
        self._text_id = -1
        self._last_text = None

    def keys(self) -> dict[str, KeyState]:
        """Keys from ``getKeyboardEvents`` (codes translated to names)."""
        p = self._p
        out: dict[str, KeyState] = {}
        for code, flags in self._client.getKeyboardEvents().items():
            name = _PYBULLET_NAMES.get(code)
            if name is None and 33 <= code < 127:
                name = chr(code).lower()
            if name is None:
                continue
            out[name] = KeyState(
                down=bool(flags & p.KEY_IS_DOWN),
                pressed=bool(flags & p.KEY_WAS_TRIGGERED),
                released=bool(flags & p.KEY_WAS_RELEASED),
            )
        return out

    def show_status(self, text: str) -> None:
        """Debug text above the table, replaced in place. Each change cost about 0.17 s in
        PyBullet's GUI under Xvfb on the shared 2-core dev VM, so unchanged text is not resent
        and callers change it rarely (whole seconds)."""
        if text == self._last_text:
            return
        self._last_text = text
        self._text_id = self._client.addUserDebugText(
            text,
            [-0.2, -0.42, 0.4],
            textColorRGB=[0.05, 0.05, 0.05],
            textSize=1.2,
            replaceItemUniqueId=self._text_id,
        )

    def is_open(self) -> bool:
        """Whether the GUI client is still connected."""
        return bool(self._client.isConnected())


def _glfw_names(glfw: Any) -> dict[int, str]:
    """GLFW key codes -> the key map's names (letters, digits, the named keys; ``=`` is the
    key that gives ``+`` with shift, and the keypad's + / - / Enter count too)."""
    names = {code: chr(code).lower() for code in range(glfw.KEY_A, glfw.KEY_Z + 1)}
    names.update({code: chr(code) for code in range(glfw.KEY_0, glfw.KEY_9 + 1)})
    names.update(
        {
            glfw.KEY_SPACE: "space",
            glfw.KEY_ENTER: "enter",
            glfw.KEY_KP_ENTER: "enter",
            glfw.KEY_BACKSPACE: "backspace",
            glfw.KEY_DELETE: "backspace",
            glfw.KEY_EQUAL: "=",
            glfw.KEY_KP_ADD: "+",
            glfw.KEY_MINUS: "-",
            glfw.KEY_KP_SUBTRACT: "-",
        }
    )
    return names


class MuJoCoWindow:
    """:class:`Window` on MuJoCo's viewer (the Fetch env with ``render_mode="human"``).

    Keys come from a GLFW key callback of our own, installed on the viewer's window in place of
    gymnasium's viewer shortcuts (space would pause the viewer inside ``step``, S / F / R / D
    would change its speed and colours): it receives every press and release, so a held key
    moves the hand until it is let go. The keys the key map does not use and that only change
    the view still reach the viewer (Tab: next camera, C: contact forces, E: frames, T: save a
    frame, 0-4: geom groups); Esc closes the window, which ends the session. The mouse moves the
    camera as in gymnasium's viewer. The status line is MuJoCo overlay text in the top-left
    corner.

    GLFW delivers events only while the window is polled: the env draws (and polls) a frame in
    every ``reset`` / ``step``, and :meth:`keys` draws one itself when no step came since the
    last call (the session's review phase), so the window stays live.

    Args:
        env: an env whose ``unwrapped.human_viewer`` is a
            :class:`~oneact_gym.envs.mujoco_viewer.HumanViewer`.
    """

    def __init__(self, env: Any) -> None:
        import glfw

        from oneact_gym.teleop.keymap import BUTTON_KEYS, MOVE_KEYS

        self._glfw = glfw
        self._viewer = env.unwrapped.human_viewer
        self._names = _glfw_names(glfw)
        ours = set(MOVE_KEYS) | set(BUTTON_KEYS)
        view_only = [glfw.KEY_TAB, glfw.KEY_C, glfw.KEY_E, glfw.KEY_T]
        view_only += list(range(glfw.KEY_0, glfw.KEY_4 + 1))
        self._view_keys = {k for k in view_only if self._names.get(k) not in ours}
        self._down: set[str] = set()
        self._pressed: set[str] = set()
        self._released: set[str] = set()
        self._frames = -1
        self._viewer.set_key_callback(self._on_key)

    def _on_key(self, key: int, action: int, mods: int) -> None:
        glfw = self._glfw
        if key == glfw.KEY_ESCAPE:
            self._viewer.request_close()
            return
        if key in self._view_keys:
            self._viewer.viewer_shortcut(key, action, mods)
            return
        name = self._names.get(key)
        if name is None:
            return
        if action == glfw.PRESS:
            self._down.add(name)
            self._pressed.add(name)
        elif action == glfw.RELEASE:
            self._down.discard(name)
            self._released.add(name)
        # glfw.REPEAT (auto-repeat of a held key): the key is down already

    def keys(self) -> dict[str, KeyState]:
        """Keys held now or pressed / released since the last call, by name."""
        if self._viewer.frames == self._frames:
            self._viewer.draw()  # no step since the last poll: keep the window live
        else:
            self._viewer.poll()
        self._frames = self._viewer.frames
        out = {
            name: KeyState(
                down=name in self._down,
                pressed=name in self._pressed,
                released=name in self._released,
            )
            for name in self._down | self._pressed | self._released
        }
        self._pressed.clear()
        self._released.clear()
        return out

    def show_status(self, text: str) -> None:
        """Overlay text in the window's top-left corner, drawn with the next frame."""
        self._viewer.set_status(text)

    def is_open(self) -> bool:
        """Whether the viewer window exists and no close was requested."""
        return bool(self._viewer.is_open())


def window_for(env: Any) -> Window:
    """The :class:`Window` of an env rendering with ``render_mode="human"``.

    Raises:
        ValueError: the env has no live window, or one this module cannot read.
    """
    base = env.unwrapped
    if getattr(base, "render_mode", None) != "human":
        raise ValueError(
            f"{type(base).__name__} has no live window: build it with render_mode='human'"
        )
    if hasattr(getattr(base, "sim", None), "physics_client"):
        return PyBulletWindow(env)
    if getattr(base, "human_viewer", None) is not None:
        return MuJoCoWindow(env)
    raise ValueError(
        f"no teleop window for {type(base).__name__}: add a Window class for its simulator in "
        "oneact_gym/teleop/windows.py"
    )
