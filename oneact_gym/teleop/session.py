"""A live recording session: device events -> hand -> recorder -> check replay -> kept demo.

:class:`RecordSession` runs what ``oneact-gym record`` does, for any device and either kind of
driver:

1. **record**: each control tick it polls the device, applies the events to the operator's
   :class:`Hand` (velocity keys integrate at the current speed, a pose sets it, space toggles
   the gripper) and hands the sample to the driver -- :class:`TeleopDriver` commands the env
   through :class:`~oneact_gym.demo.recording.DemoRecorder` (keyboard, space mouse),
   :class:`~oneact_gym.teleop.kinesthetic.TeachingDriver` records an arm guided by hand.
   Anchors are marked by the ``anchor`` button or, when the operator does not mark them, at
   grasp (the next anchor is an object) and release (the next anchor is a goal);
2. **finish** (Enter) builds the demo, refusing one whose anchors are missing with the reason;
3. **check**: the demo is warped onto the same scene (same seed) and replayed once as
   augmentation would replay it; the operator is told whether it succeeded;
4. **review**: Enter keeps it (the demo is written atomically), Backspace discards it and
   starts again in the same scene, Q quits. Backspace while recording also starts again.

Every event the session receives is logged and written beside the demo
(:func:`~oneact_gym.teleop.events.events_path_for`), kept or not, so the ``events:FILE`` device
replays the session exactly.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from oneact_gym.demo.recording import DemoRecorder
from oneact_gym.demo.value import Demonstration
from oneact_gym.envs.spaces import WORKSPACE_HIGH, WORKSPACE_LOW
from oneact_gym.teleop.events import DeviceEvent, EventLog, events_path_for
from oneact_gym.teleop.keymap import keymap_text
from oneact_gym.teleop.windows import Window

__all__ = [
    "CLOSED_M",
    "DEFAULT_SPEED_INDEX",
    "GRIP_SPEED_M_S",
    "OPEN_M",
    "SPEEDS_M_S",
    "Device",
    "Hand",
    "RecordResult",
    "RecordSession",
    "TeleopDriver",
    "workspace_of",
]

#: hand speeds the +/- keys step through [m/s]
SPEEDS_M_S = (0.025, 0.05, 0.1, 0.2)
DEFAULT_SPEED_INDEX = 2
OPEN_M = 0.08
CLOSED_M = 0.0
#: how fast the recorded gripper command follows a toggle [m/s] (0.08 m in 0.4 s, like a
#: trigger squeezed by a hand: a step would make the replay's smoothing spline move the fingers
#: before the hand arrives)
GRIP_SPEED_M_S = 0.2


class Device(Protocol):
    """A teleop device: the events of each session tick (see :mod:`.events`).

    Attributes:
        name: how the device is named in logs and the events header.
        realtime: whether the session must pace its ticks on the wall clock (a person).
    """

    name: str
    realtime: bool

    def poll(self, tick: int) -> list[DeviceEvent]:
        """Events since the last poll, stamped ``tick``."""

    def close(self) -> None:
        """Release the device."""


@dataclass
class Hand:
    """The operator's hand: where the EE target is, the gripper command, the speed.

    Attributes:
        position: EE target ``[x, y, z]`` [m] (task frame).
        grip: the toggled gripper state [m] (:data:`OPEN_M` or :data:`CLOSED_M`).
        width: the gripper command [m], moving toward ``grip`` at :data:`GRIP_SPEED_M_S`.
        velocity: held move command, fractions of the speed per axis.
        speed_index: index into :data:`SPEEDS_M_S`.
    """

    position: np.ndarray
    grip: float = OPEN_M
    width: float = OPEN_M
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    speed_index: int = DEFAULT_SPEED_INDEX

    @property
    def speed(self) -> float:
        """Current hand speed [m/s]."""
        return SPEEDS_M_S[self.speed_index]

    def advance(self, dt: float, low: np.ndarray | None, high: np.ndarray | None) -> np.ndarray:
        """Move by ``velocity * speed * dt`` [m], clipped into the box ``low`` .. ``high``
        (``None``: not clipped, a hand on a guided arm); the new position."""
        self.position = self.position + self.velocity * self.speed * dt
        step = GRIP_SPEED_M_S * dt
        self.width = float(np.clip(self.grip, self.width - step, self.width + step))
        if low is not None and high is not None:
            self.position = np.clip(self.position, low, high)
        return self.position.copy()


class Driver(Protocol):
    """Turns hand samples into recorded samples (commanded, or measured on a guided arm)."""

    env: gym.Env
    recorder: DemoRecorder
    #: whether the hand is kept inside the workspace box (a commanded arm) or not (a guided
    #: arm, whose safety check must see where the hand really went)
    clips_hand: bool

    def start(self, seed: int) -> np.ndarray:
        """Start an attempt in the scene of ``seed``; the measured EE position [m]."""

    def sample(self, hand: Hand, tick: int) -> tuple[np.ndarray | None, str | None]:
        """Record one sample for ``hand``: ``(measured pose to log or None, stop reason)``."""

    def gripper(self, width: float) -> None:
        """The gripper command changed (a guided arm actuates it now)."""

    def idle(self) -> None:
        """Let one control period pass without recording (review phase)."""

    def end(self) -> None:
        """The recording phase of an attempt ended (teaching mode off...)."""


class TeleopDriver:
    """Commands the env toward each hand sample through the recorder (keyboard, space mouse,
    an events file on a sim task).

    Args:
        env: a sim task env (``terminate_on_success=False`` keeps it stepping after success).
        realtime: pace each tick on the wall clock (a person at the keys, or a visible replay).
    """

    clips_hand = True

    def __init__(self, env: gym.Env, realtime: bool) -> None:
        self.env = env
        self.recorder = DemoRecorder(env, source="")
        self.realtime = bool(realtime)
        self.period_s = float(env.unwrapped.control_period_s)
        self._next = time.monotonic()

    def start(self, seed: int) -> np.ndarray:
        """Reset the recorder (and the env) on ``seed``."""
        self.recorder.start(seed=seed)
        self._next = time.monotonic()
        return self.env.unwrapped.body_positions()["ee"]

    def sample(self, hand: Hand, tick: int) -> tuple[np.ndarray | None, str | None]:
        """One commanded step."""
        self.recorder.step(hand.position, hand.width)
        self._pace()
        return None, None

    def gripper(self, width: float) -> None:
        """The next step commands it."""

    def idle(self) -> None:
        """Sleep one period (realtime) so the window stays responsive."""
        self._pace()

    def end(self) -> None:
        """Nothing to switch off."""

    def _pace(self) -> None:
        if not self.realtime:
            return
        self._next += self.period_s
        delay = self._next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            self._next = time.monotonic()


class _Paced(gym.Wrapper):
    """Steps at most once per control period (so a person can watch the check replay)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._period = float(env.unwrapped.control_period_s)
        self._next = time.monotonic()

    def reset(self, **kwargs: Any):
        self._next = time.monotonic()
        return self.env.reset(**kwargs)

    def step(self, action):
        self._next += self._period
        delay = self._next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        return self.env.step(action)


@dataclass
class RecordResult:
    """What a session ended with.

    Attributes:
        demo: the kept demonstration (``None``: quit without keeping one).
        path: where it was written (``None`` when not kept).
        events_path: the event stream of the whole session.
        replay_success: verdict of the last check replay (``None`` before any).
        replay_error_m: final object-goal distance of that replay [m] (NaN if unmeasured).
        attempts: recordings started (discards + 1).
    """

    demo: Demonstration | None
    path: Path | None
    events_path: Path | None
    replay_success: bool | None
    replay_error_m: float
    attempts: int


def workspace_of(env: Any) -> tuple[np.ndarray, np.ndarray]:
    """The box [m] the hand stays in: the hardware env's safety box, else the xyz part of the
    env's action space (each task env's own workspace), else the Panda tasks' workspace."""
    limits = getattr(env, "limits", None)
    if limits is not None:
        return limits.low, limits.high
    space = getattr(env, "action_space", None)
    if isinstance(space, gym.spaces.Box) and space.shape == (4,):
        return space.low[:3].astype(np.float64), space.high[:3].astype(np.float64)
    return WORKSPACE_LOW[:3].astype(np.float64), WORKSPACE_HIGH[:3].astype(np.float64)


def _print(text: str) -> None:
    print(text, flush=True)


class _Discard(Exception):
    """The operator discarded the attempt."""


class _Quit(Exception):
    """The operator quit."""


class RecordSession:
    """One ``oneact-gym record`` session (see the module docstring).

    Args:
        driver: :class:`TeleopDriver` or a teaching driver, holding the env and its recorder.
        device: the :class:`Device` to poll once per tick.
        seed: the scene (the same seed for the recording and its check replay).
        out: where the kept demo goes (``None``: keep in memory only); its events file goes
            beside it.
        window: the live window for the status line (``None``: headless).
        say: where messages go (default: printed, flushed).
        source: provenance stored in the demo.
        auto_anchors: set anchors at grasp / release when they are not marked by the button.
        max_attempts: stop after this many discarded attempts (a guard for scripted streams).
    """

    def __init__(
        self,
        driver: Driver,
        device: Device,
        *,
        seed: int = 0,
        out: str | os.PathLike | None = None,
        window: Window | None = None,
        say: Callable[[str], None] | None = None,
        source: str = "",
        auto_anchors: bool = True,
        max_attempts: int = 100,
    ) -> None:
        self.driver = driver
        self.device = device
        self.seed = int(seed)
        self.out = None if out is None else Path(out)
        self.window = window
        self.say = say if say is not None else _print
        self.auto_anchors = bool(auto_anchors)
        self.max_attempts = int(max_attempts)
        self.rec = driver.recorder
        self.rec.source = source or f"oneact-gym record --device {device.name}"
        base = driver.env.unwrapped
        self.task = base.task_spec
        self.period_s = float(base.control_period_s)
        self._low, self._high = workspace_of(base)
        self.log = EventLog(
            task=self.task.name,
            seed=self.seed,
            device=device.name,
            control_period_s=self.period_s,
            speeds_m_s=list(SPEEDS_M_S),
        )
        self.tick = 0
        self.rec_stopped: str | None = None
        self._replay: tuple[bool | None, float] = (None, float("nan"))

    # ------------------------------------------------------------------ the loop
    def run(self) -> RecordResult:
        """Record until a demo is kept or the operator quits; returns the outcome."""
        self.say(f"recording {self.task.name} (seed {self.seed}) with {self.device.name}; keys:")
        self.say(keymap_text())
        attempts, demo, path = 0, None, None
        try:
            while attempts < self.max_attempts:
                attempts += 1
                try:
                    demo = self._record_attempt()
                    self._check_replay(demo)
                    self._review()
                except _Discard:
                    self.say("discarded; starting again in the same scene")
                    demo = None
                    continue
                path = self._keep(demo)
                break
            else:
                self.say(f"stopped after {self.max_attempts} attempts; nothing saved")
        except _Quit:
            self.say("quit; no demo saved")
            demo = None
        finally:
            events_path = self._write_events()
        return RecordResult(demo, path, events_path, *self._replay, attempts)

    def _poll(self) -> list[DeviceEvent]:
        if self.window is not None and not self.window.is_open():
            raise _Quit()
        events = self.device.poll(self.tick)
        self.log.extend(events)
        return events

    def _record_attempt(self) -> Demonstration:
        ee = self.driver.start(self.seed)
        hand = Hand(position=np.asarray(ee, dtype=np.float64).copy())
        self.rec_stopped = None
        while True:
            for event in self._poll():
                demo = self._apply(event, hand)
                if demo is not None:
                    self.tick += 1
                    self.driver.end()
                    return demo
            if self.rec_stopped is None:
                if self.driver.clips_hand:
                    hand.advance(self.period_s, self._low, self._high)
                else:
                    hand.advance(self.period_s, None, None)
                try:
                    pose, stop = self.driver.sample(hand, self.tick)
                except Exception:
                    if self.window is not None and not self.window.is_open():
                        raise _Quit() from None  # the window was closed during the step
                    raise
                if pose is not None:
                    self.log.extend([DeviceEvent(self.tick, "pose", tuple(pose))])
                if stop is not None:
                    self.rec_stopped = stop
                    self.driver.end()
                    self.say(f"recording stopped: {stop}; Backspace (or N) starts again, Q quits")
            else:
                self.driver.idle()
            self._status(hand, "REC")
            self.tick += 1

    def _apply(self, event: DeviceEvent, hand: Hand) -> Demonstration | None:
        """Apply one event; the finished demo when it is a successful finish."""
        if event.kind == "move":
            hand.velocity = np.asarray(event.value, dtype=np.float64)
        elif event.kind == "pose":
            hand.position = np.asarray(event.value, dtype=np.float64)
            if self.driver.clips_hand:
                hand.position = np.clip(hand.position, self._low, self._high)
        elif event.value == "gripper":
            self._toggle_gripper(hand)
        elif event.value == "anchor":
            self._mark(self.rec.next_anchor, "marked")
        elif event.value in ("faster", "slower"):
            step = 1 if event.value == "faster" else -1
            hand.speed_index = int(np.clip(hand.speed_index + step, 0, len(SPEEDS_M_S) - 1))
            self.say(f"speed {hand.speed:g} m/s")
        elif event.value == "discard":
            self.driver.end()
            self.tick += 1  # the next attempt starts on the next tick
            raise _Discard()
        elif event.value == "quit":
            self.driver.end()
            raise _Quit()
        elif event.value == "finish":
            return self._finish()
        return None

    def _toggle_gripper(self, hand: Hand) -> None:
        closing = hand.grip > (OPEN_M + CLOSED_M) / 2
        hand.grip = CLOSED_M if closing else OPEN_M
        self.driver.gripper(hand.grip)
        nxt = self.rec.next_anchor
        if self.auto_anchors and nxt is not None:
            kind = self.task.objects if closing else self.task.goals
            if nxt in kind:
                self._mark(nxt, "at grasp" if closing else "at release")

    def _mark(self, body: str | None, how: str) -> None:
        if self.rec_stopped is not None:
            return
        if body is None:
            self.say("all anchors are marked already")
            return
        anchors = self.rec.anchors
        if self.rec.n_samples < 2 or (anchors and anchors[-1].index == self.rec.n_samples - 1):
            # an anchor needs a sample of its own (indices strictly increase)
            self.say(f"anchor {body!r} not marked: move the hand first")
            return
        self.rec.mark_anchor(body)
        self.say(f"anchor {body!r} {how} at sample {self.rec.n_samples - 1}")

    def _finish(self) -> Demonstration | None:
        if self.rec_stopped is not None:
            self.say(f"cannot finish: {self.rec_stopped}; Backspace (or N) starts again")
            return None
        try:
            return self.rec.finish(
                seed=self.seed, device=self.device.name, recording_tick=self.tick
            )
        except ValueError as exc:
            self.say(f"cannot finish yet: {exc}")
            return None

    # ------------------------------------------------------------------ after recording
    def _check_replay(self, demo: Demonstration) -> None:
        from oneact_gym.wrappers import DemoAugmentationEnv

        env = self.driver.env
        if getattr(self.driver, "realtime", False):
            env = _Paced(env)
        self.say(f"recorded {len(demo)} samples ({demo.duration:.1f} s); replaying once ...")
        aug = DemoAugmentationEnv(env, demo)
        success, error, _ = aug.replay(self.seed)
        self._replay = (bool(success), float(error))
        err = "" if np.isnan(error) else f", final error {error * 100:.1f} cm"
        verdict = "SUCCEEDS" if success else "FAILS"
        self.say(
            f"the replay in the same scene {verdict}{err} (augmentation keeps replays within "
            f"{aug.record_threshold * 100:g} cm); Enter keeps the demo, Backspace or N discards it"
        )

    def _review(self) -> None:
        text = "replay " + ("SUCCEEDS" if self._replay[0] else "FAILS") + ":  Enter keep   N redo"
        while True:
            for event in self._poll():
                if event.kind == "button" and event.value == "finish":
                    self.tick += 1
                    return
                if event.kind == "button" and event.value == "discard":
                    self.tick += 1
                    raise _Discard()
                if event.kind == "button" and event.value == "quit":
                    raise _Quit()
            if self.window is not None:
                self.window.show_status(text)
            self.driver.idle()
            self.tick += 1

    def _keep(self, demo: Demonstration) -> Path | None:
        if self.out is None:
            return None
        path = demo.save(self.out)
        self.say(f"saved {path}: {len(demo)} samples, anchors {[a.body for a in demo.anchors]}")
        return path

    def _write_events(self) -> Path | None:
        if self.out is None:
            return None
        return self.log.write(events_path_for(self.out))

    def _status(self, hand: Hand, phase: str) -> None:
        if self.window is None:
            return
        t = int(self.rec.n_samples * self.period_s)  # whole seconds: few window updates
        marked = len(self.rec.anchors)
        nxt = self.rec.next_anchor or "-"
        grip = "closed" if hand.grip < OPEN_M / 2 else "open"
        self.window.show_status(
            f"{phase} {t} s   gripper {grip}   anchors {marked}/{len(self.task.anchors)} "
            f"(next: {nxt})   {hand.speed:g} m/s"
        )
