"""Recording one demonstration: the path from a teleoperation device to a :class:`Demonstration`.

A teleop device (VR controller, space mouse, a scripted operator) produces a stream of hand
poses: an absolute EE target ``[x, y, z]`` and a gripper width, one per control step, plus
"I have reached this body" events (the trigger press of the published VR setup). The
:class:`DemoRecorder` sends each sample through the env's own controller, so the operator sees
the robot follow, and records what the operator commanded, as the published VR recordings do.
Anchors store the live position of the body at the moment they are marked.

A device that moves the robot itself -- a hand guiding the arm in teaching mode (kinesthetic
teaching) -- records through :meth:`DemoRecorder.record_sample` instead: nothing is commanded,
the measured pose is the sample. The live devices and the recording session are in
:mod:`oneact_gym.teleop`.

The recorder needs only the task-env protocol (:class:`oneact_gym.envs.protocol.TaskEnv`) plus
``finger_width()``: the task's anchors come from ``env.unwrapped.task_spec`` and the sample
period from ``env.unwrapped.control_period_s``, so it records the simulated and the hardware
env alike.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from oneact_gym.demo.value import Anchor, Demonstration
from oneact_gym.envs.protocol import check_task_env

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = ["DemoRecorder"]


class DemoRecorder:
    """Drive a OneAct env from teleop samples and record them as a demonstration.

    Args:
        env: a OneAct task env (``gym.make("OneAct/Push-v0")`` or its unwrapped env): its
            ``unwrapped`` implements :class:`~oneact_gym.envs.protocol.TaskEnv` and has
            ``finger_width()`` [m].
        source: free-text provenance stored in the demo ("VR operator", "scripted operator").

    Raises:
        TaskEnvError: (a TypeError) ``env`` misses part of the protocol; the message lists it.

    Usage::

        rec = DemoRecorder(env)
        rec.start(seed=0)
        for target, width in device:          # one sample per 0.04 s control step
            rec.step(target, width)
            if device.trigger_pressed:
                rec.mark_anchor("object")
        demo = rec.finish()
    """

    def __init__(self, env: gym.Env, source: str = "teleoperation") -> None:
        check_task_env(env)
        self.env = env.unwrapped
        if not callable(getattr(self.env, "finger_width", None)):
            raise TypeError(
                f"{type(self.env).__name__} has no method finger_width() -> gripper opening in"
                " metres; the recorder stores it as the first sample's width"
            )
        self.source = source
        self._targets: list[np.ndarray] = []
        self._widths: list[float] = []
        self._anchors: list[Anchor] = []
        self._started = False
        self._success = False

    @property
    def task(self) -> str:
        """Task name of the env being recorded (``env.unwrapped.task_spec.name``)."""
        return self.env.task_spec.name

    def start(
        self, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        """Reset the env (seeded, optionally placing bodies) and clear the recording.

        Returns the first observation.
        """
        obs, _ = self.env.reset(seed=seed, options=dict(options) if options else None)
        ee = self.env.body_positions()["ee"]
        self._targets = [ee.copy()]
        self._widths = [self.env.finger_width()]
        self._anchors = []
        self._started = True
        self._success = False
        return obs

    def step(self, target: np.ndarray, width: float) -> dict[str, Any]:
        """Command one hand sample (absolute EE target [m], gripper width [m]) and record it."""
        if not self._started:
            raise RuntimeError("call start() before step()")
        target = np.asarray(target, dtype=np.float64).reshape(3)
        action = np.concatenate([target, [float(width)]]).astype(np.float32)
        obs, _, _, _, info = self.env.step(action)
        self._targets.append(target.copy())
        self._widths.append(float(np.clip(width, 0.0, 0.08)))
        self._success = bool(info["is_success"])
        return obs

    def record_sample(
        self, position: np.ndarray, width: float, success: bool | None = None
    ) -> None:
        """Record a sample the operator produced by moving the robot by hand (teaching mode):
        the measured EE position [m] and the gripper width [m]; nothing is sent to the env.

        Args:
            success: the env's success verdict now, where something measures it.
        """
        if not self._started:
            raise RuntimeError("call start() before record_sample()")
        position = np.asarray(position, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(position)) or not np.isfinite(width):
            raise ValueError(f"record_sample: non-finite sample {position}, width {width}")
        self._targets.append(position.copy())
        self._widths.append(float(np.clip(width, 0.0, 0.08)))
        if success is not None:
            self._success = bool(success)

    @property
    def n_samples(self) -> int:
        """Samples recorded so far (the start pose included)."""
        return len(self._targets)

    @property
    def anchors(self) -> tuple[Anchor, ...]:
        """The anchors marked so far, in order."""
        return tuple(self._anchors)

    @property
    def next_anchor(self) -> str | None:
        """The body the next :meth:`mark_anchor` should name (``None``: all are marked)."""
        want = self.env.task_spec.anchors
        return want[len(self._anchors)] if len(self._anchors) < len(want) else None

    def missing_anchors(self) -> tuple[str, ...]:
        """The task's anchor bodies not marked yet, in order."""
        return tuple(self.env.task_spec.anchors[len(self._anchors) :])

    def mark_anchor(self, body: str) -> None:
        """Mark that the hand has reached ``body`` now (at the latest recorded sample).

        Raises:
            ValueError: ``body`` is not one of the task's anchors (``task_spec.anchors``).
        """
        if not self._started:
            raise RuntimeError("call start() before mark_anchor()")
        anchors = self.env.task_spec.anchors
        if body not in anchors:
            raise ValueError(
                f"mark_anchor: {body!r} is not an anchor of task {self.task!r}; mark the bodies"
                f" {anchors}, in that order"
            )
        if body != self.next_anchor:
            raise ValueError(
                f"mark_anchor: {body!r} out of order; the next anchor of task {self.task!r} is "
                f"{self.next_anchor!r} (order {anchors})"
            )
        position = self.env.body_positions()[body]
        self._anchors.append(Anchor(body=body, index=len(self._targets) - 1, position=position))

    @property
    def succeeded(self) -> bool:
        """Whether the env reported success after the latest sample."""
        return self._success

    def finish(self, end_wait_portion: float = 0.1, **metadata: Any) -> Demonstration:
        """The recording as a validated :class:`Demonstration`.

        Sample i is at ``i * control_period_s`` seconds; ``metadata`` gets the control period,
        whether the env reported success, and ``metadata``'s keyword arguments.

        Raises:
            ValueError: an anchor is missing (the warp needs every one); the message names it.
        """
        if not self._started:
            raise RuntimeError("nothing recorded: call start() and step() first")
        missing = self.missing_anchors()
        if missing:
            marked = [a.body for a in self._anchors]
            raise ValueError(
                f"the demo has no anchor for {list(missing)} (marked: {marked or 'none'}); the "
                f"warp needs one per body {list(self.env.task_spec.anchors)}: mark each when the "
                "hand reaches it (or grasp / release there for an automatic anchor)"
            )
        dt = float(self.env.control_period_s)
        n = len(self._targets)
        return Demonstration(
            task=self.task,
            ee_positions=np.asarray(self._targets),
            gripper_widths=np.asarray(self._widths),
            times=np.arange(n) * dt,
            anchors=tuple(self._anchors),
            end_wait_portion=end_wait_portion,
            source=self.source,
            metadata={"control_period_s": dt, "recorded_success": self._success, **metadata},
        )
