"""The one demonstration: the value, its file formats and checks, the tools, the recorder.

* :mod:`~oneact_gym.demo.value` -- :class:`Demonstration` and :class:`Anchor`, a frozen,
  validated value; :func:`bundled_demo` (the demos shipped in ``bundled/``);
* :mod:`~oneact_gym.demo.formats` -- its files: our JSON and the published One ACT Play JSON;
* :mod:`~oneact_gym.demo.checks` -- the field checks both formats share
(:class:`DemonstrationError`);
* :mod:`~oneact_gym.demo.tools` -- ``oneact-gym demo show`` / ``trim``;
* :mod:`~oneact_gym.demo.recording` -- :class:`DemoRecorder`: teleop samples + anchors -> a demo
  (the devices and the live session are :mod:`oneact_gym.teleop`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from oneact_gym._lazy import lazy_exports

__all__ = [
    "Anchor",
    "DemoRecorder",
    "Demonstration",
    "DemonstrationError",
    "bundled_demo",
    "idle_ends",
    "trim_idle",
]

_WHERE = {
    "Anchor": "oneact_gym.demo.value",
    "Demonstration": "oneact_gym.demo.value",
    "DemonstrationError": "oneact_gym.demo.checks",
    "bundled_demo": "oneact_gym.demo.value",
    "DemoRecorder": "oneact_gym.demo.recording",
    "idle_ends": "oneact_gym.demo.tools",
    "trim_idle": "oneact_gym.demo.tools",
}

if TYPE_CHECKING:
    from oneact_gym.demo.checks import DemonstrationError
    from oneact_gym.demo.recording import DemoRecorder
    from oneact_gym.demo.tools import idle_ends, trim_idle
    from oneact_gym.demo.value import Anchor, Demonstration, bundled_demo

__getattr__, __dir__ = lazy_exports(__name__, _WHERE, __all__)
