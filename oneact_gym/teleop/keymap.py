"""The key map of ``oneact-gym record``, in the convention of robosuite's keyboard teleop.

W/S, A/D, R/F move the hand along the three axes while held, space toggles the gripper, Enter
finishes (and keeps), Backspace discards (N too: PyBullet's X11 window does not report
Backspace), +/- change the speed. As in robosuite's front view, the window looks at the robot
across the table: W moves the hand away from you (toward the robot base, -x), A to the left
of the screen (-y), R up (+z). M marks the next
anchor ("I have reached this body"), the published VR trigger; without it anchors are set at
grasp and release.

Key names are backend-neutral ("w", "space", "enter"...): a window
(:mod:`oneact_gym.teleop.windows`) translates its simulator's key codes into them.
"""

from __future__ import annotations

__all__ = ["BUTTON_KEYS", "MOVE_KEYS", "keymap_lines", "keymap_text"]

#: key -> hand direction while the key is held (task frame)
MOVE_KEYS: dict[str, tuple[float, float, float]] = {
    "w": (-1.0, 0.0, 0.0),
    "s": (1.0, 0.0, 0.0),
    "a": (0.0, -1.0, 0.0),
    "d": (0.0, 1.0, 0.0),
    "r": (0.0, 0.0, 1.0),
    "f": (0.0, 0.0, -1.0),
}

#: key -> button (see :data:`oneact_gym.teleop.events.BUTTONS`), on the press
BUTTON_KEYS: dict[str, str] = {
    "space": "gripper",
    "m": "anchor",
    "enter": "finish",
    "backspace": "discard",
    "n": "discard",
    "=": "faster",
    "+": "faster",
    "-": "slower",
    "q": "quit",
}

_ROWS = (
    ("W / S", "hand away from / toward you (-x toward the robot base / +x)"),
    ("A / D", "hand left / right on the screen (-y / +y)"),
    ("R / F", "hand up / down (+z / -z)"),
    ("space", "toggle the gripper (closing sets the next object anchor, opening the next goal)"),
    ("M", "mark the next anchor now (the hand has reached that body)"),
    ("Enter", "finish: stop, replay once in the same scene; after the replay: keep and save"),
    ("Backspace / N", "discard the recording and start again in the same scene"),
    ("+ / -", "hand speed up / down (0.025, 0.05, 0.1, 0.2 m/s)"),
    ("Q", "quit without saving (Esc closes the simulator's window: the same)"),
)


def keymap_lines() -> list[tuple[str, str]]:
    """``(keys, what they do)`` rows, as printed at start and in ``docs/recording.md``."""
    return list(_ROWS)


def keymap_text() -> str:
    """The key map as a block of text."""
    width = max(len(k) for k, _ in _ROWS)
    return "\n".join(f"  {k:<{width}}  {what}" for k, what in _ROWS)
