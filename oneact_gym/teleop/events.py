"""Device events: what a teleop device did, one control tick at a time, and their JSONL file.

Every device -- the keyboard, the space mouse, a hand guiding the arm -- is reduced to three
kinds of event, stamped with the control tick of the recording session they apply to:

* ``move``: the hand's velocity command, ``[vx, vy, vz]`` as fractions (-1 .. 1) of the
  session's current speed; it holds until the next ``move`` (a key held down);
* ``pose``: an absolute hand position ``[x, y, z]`` [m] (a hand guiding the arm, task frame);
* ``button``: one of :data:`BUTTONS` (the gripper toggle, an anchor, finish / keep, ...).

The session logs every event it receives, so a live recording can be played again exactly with
the ``events:FILE`` device: one line per event, after a header line::

    {"oneact_events": 1, "task": "push", "seed": 0, "device": "keyboard", "control_period_s": 0.04}
    {"tick": 10, "move": [1.0, 0.0, 0.0]}
    {"tick": 31, "button": "gripper"}
    {"tick": 55, "pose": [0.01, 0.02, 0.05]}

Ticks count the session's polls: one per recorded sample while recording, one per control
period while the session waits for keep / discard after the check replay.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from oneact_gym._inputs import read_text
from oneact_gym._io import atomic_write_text

__all__ = [
    "BUTTONS",
    "EVENTS_VERSION",
    "MAX_TICK",
    "MAX_WAIT_S",
    "DeviceEvent",
    "EventLog",
    "EventsDevice",
    "events_path_for",
    "read_events",
]

EVENTS_VERSION = 1

#: button name -> what it does (the session's meaning; the key map binds keys to them)
BUTTONS: dict[str, str] = {
    "gripper": "toggle the gripper (open <-> closed)",
    "anchor": "mark the next anchor: the hand has reached that body now",
    "finish": "end the recording and replay it / keep the replayed demo",
    "discard": "throw the recording away and start again",
    "faster": "hand speed up one step",
    "slower": "hand speed down one step",
    "quit": "leave without saving",
}
_KINDS = ("move", "pose", "button")
#: The longest a session waits for the next event of a stream [s]: a later event (a ``finish``
#: at tick 1e9) would keep the session recording or waiting for days, so it is refused.
MAX_WAIT_S = 3600.0
#: The largest tick an events file may hold (111 h at 25 Hz).
MAX_TICK = 10_000_000
#: The control period [s] assumed when the header has none (every bundled task's).
_DEFAULT_PERIOD_S = 0.04


@dataclass(frozen=True)
class DeviceEvent:
    """One device event.

    Attributes:
        tick: the session tick it applies to (>= 0).
        kind: "move", "pose" or "button".
        value: ``(vx, vy, vz)`` fractions of the speed (move), ``(x, y, z)`` [m] (pose), or a
            button name of :data:`BUTTONS`.
    """

    tick: int
    kind: str
    value: tuple[float, float, float] | str

    def __post_init__(self) -> None:
        if isinstance(self.tick, bool) or not isinstance(self.tick, (int, np.integer)):
            raise ValueError(f"event tick must be an integer, got {self.tick!r}")
        if self.tick < 0:
            raise ValueError(f"event tick must be >= 0, got {self.tick}")
        object.__setattr__(self, "tick", int(self.tick))
        if self.kind not in _KINDS:
            raise ValueError(f"event kind must be one of {_KINDS}, got {self.kind!r}")
        if self.kind == "button":
            if self.value not in BUTTONS:
                raise ValueError(f"unknown button {self.value!r}: use one of {sorted(BUTTONS)}")
            return
        vec = np.asarray(self.value, dtype=np.float64).reshape(-1)
        if vec.shape != (3,) or not np.all(np.isfinite(vec)):
            raise ValueError(f"a {self.kind} event needs three finite numbers, got {self.value!r}")
        if self.kind == "move":
            vec = np.clip(vec, -1.0, 1.0)
        object.__setattr__(self, "value", tuple(round(float(v), 6) for v in vec))

    def to_json(self) -> dict[str, Any]:
        """The event as one JSON object (a line of the events file)."""
        value = self.value if self.kind == "button" else list(self.value)
        return {"tick": self.tick, self.kind: value}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> DeviceEvent:
        """Parse one line's object (raises ``ValueError`` naming what is wrong)."""
        kinds = [k for k in _KINDS if k in data]
        if "tick" not in data or len(kinds) != 1:
            raise ValueError(f"an event needs 'tick' and one of {_KINDS}, got {dict(data)}")
        return cls(data["tick"], kinds[0], data[kinds[0]])


def events_path_for(demo_path: str | os.PathLike) -> Path:
    """Where a recording's event stream goes: ``demo.json`` -> ``demo.events.jsonl``."""
    path = Path(demo_path)
    return path.with_name(path.stem + ".events.jsonl")


def read_events(path: str | os.PathLike) -> tuple[dict[str, Any], list[DeviceEvent]]:
    """Read an events file: its header and its events, in tick order.

    Raises:
        ValueError: not an events file, or a bad line (its number is named).
    """
    path = Path(path)
    lines = read_text(path, "events file").splitlines()
    if not lines:
        raise ValueError(f"{path}: empty events file; record one with oneact-gym record")
    try:
        header = json.loads(lines[0])
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}:1: not JSON ({exc}); is it an events file?") from exc
    if not isinstance(header, dict) or header.get("oneact_events") != EVENTS_VERSION:
        raise ValueError(
            f"{path}:1: the first line must be the header "
            f'{{"oneact_events": {EVENTS_VERSION}, ...}}; is it an events file?'
        )
    period = _check_header(path, header)
    max_gap = math.ceil(MAX_WAIT_S / period)
    events: list[DeviceEvent] = []
    for i, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        try:
            event = DeviceEvent.from_json(json.loads(line))
        except (json.JSONDecodeError, ValueError, TypeError) as exc:
            raise ValueError(f"{path}:{i}: {exc}") from exc
        previous = events[-1].tick if events else 0
        if event.tick > MAX_TICK or event.tick - previous > max_gap:
            raise ValueError(
                f"{path}:{i}: tick {event.tick} comes {event.tick - previous} ticks after the "
                f"previous event; a session waits at most {MAX_WAIT_S:g} s ({max_gap} ticks of "
                f"{period:g} s) for the next one and ends by tick {MAX_TICK}: fix the tick"
            )
        events.append(event)
    ticks = [e.tick for e in events]
    if ticks != sorted(ticks):
        raise ValueError(f"{path}: events are not in tick order")
    return header, events


def _check_header(path: Path, header: dict[str, Any]) -> float:
    """Check the header's seed, task and control period (one line naming the file and the
    key); returns the control period [s]."""
    seed = header.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**64:
        raise ValueError(
            f"{path}:1: header seed must be an integer in [0, 2**64), got {seed!r}: fix the "
            "header"
        )
    task = header.get("task")
    if task is not None and not isinstance(task, str):
        raise ValueError(f"{path}:1: header task must be a task name, got {task!r}")
    period = header.get("control_period_s", _DEFAULT_PERIOD_S)
    if (
        isinstance(period, bool)
        or not isinstance(period, (int, float))
        or not (math.isfinite(period) and 0 < period <= 1)
    ):
        raise ValueError(
            f"{path}:1: header control_period_s must be a number in (0, 1] s, got {period!r}"
        )
    return float(period)


class EventLog:
    """Collects the events a session received and writes them as an events file.

    Args:
        header: the header's fields (task, seed, device, control period...).
    """

    def __init__(self, **header: Any) -> None:
        self.header = {"oneact_events": EVENTS_VERSION, **header}
        self.events: list[DeviceEvent] = []

    def extend(self, events: Iterable[DeviceEvent]) -> None:
        """Append events (in tick order)."""
        self.events.extend(events)

    def text(self) -> str:
        """The events file's content."""
        lines = [json.dumps(self.header)] + [json.dumps(e.to_json()) for e in self.events]
        return "\n".join(lines) + "\n"

    def write(self, path: str | os.PathLike) -> Path:
        """Write the file atomically; returns its path."""
        return atomic_write_text(path, self.text())


class EventsDevice:
    """The ``events:FILE`` device: plays a recorded event stream back, tick by tick.

    It drives the whole session without a window or a person, so a demo can be re-recorded,
    debugged, trimmed, and tests can run the recorder headless.

    Args:
        source: the events file, or ``(header, events)`` already in memory.
    """

    realtime = False

    def __init__(self, source: str | os.PathLike | tuple[Mapping[str, Any], Sequence[DeviceEvent]]):
        if isinstance(source, tuple):
            header, events = dict(source[0]), list(source[1])
            self.name = "events"
        else:
            header, events = read_events(source)
            self.name = f"events:{source}"
        self.header = header
        self._by_tick: dict[int, list[DeviceEvent]] = {}
        for e in events:
            self._by_tick.setdefault(e.tick, []).append(e)
        self.last_tick = max(self._by_tick, default=-1)

    def poll(self, tick: int) -> list[DeviceEvent]:
        """The events of ``tick``.

        Raises:
            ValueError: the stream has ended (``tick`` is past its last event) while the
                session still waits for something: the file lacks a finish / keep.
        """
        if tick > self.last_tick:
            raise ValueError(
                f"{self.name}: the event stream ended at tick {self.last_tick} and the session "
                f"is still waiting at tick {tick}: the file needs a 'finish' button to end the "
                "recording and another to keep it (or 'quit')"
            )
        return list(self._by_tick.get(tick, ()))

    def close(self) -> None:
        """Nothing to release."""
