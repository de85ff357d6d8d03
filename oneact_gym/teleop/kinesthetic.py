"""Kinesthetic teaching: the operator guides the arm by hand, the session records it.

:class:`TeachingDriver` is the driver of :class:`~oneact_gym.teleop.session.RecordSession` for
``oneact-gym record --robot CONFIG --device kinesthetic`` on a
:class:`~oneact_gym.envs.franka.FrankaEnv`: after the env's reset (homing, scene) it switches
the robot into teaching mode (panda-py's gravity-compensated hand-guiding; the simulated
backend's stand-in), then each control tick, on the env's clock:

* reads the measured EE and records it through the same
  :class:`~oneact_gym.demo.recording.DemoRecorder` (:meth:`~oneact_gym.demo.recording.DemoRecorder.
  record_sample`), so the demo format is the one every device writes;
* applies the gripper toggles (a key) through the env's safety limits on the width;
* checks the hand's motion against the env's safety limits: an EE that leaves the safety box, or
  moves more than ``limits.max_step_m`` in one tick, ends the recording with the reason --
  teaching mode is switched off and the arm holds where it is.

On the simulated backend nothing pushes the arm by itself: the session's hand (an events
stream's ``pose`` / ``move`` events, or the keys) is applied as the operator's hand through
:meth:`~oneact_gym.envs.backends.simulated.SimulatedRobot.guide`. On a real arm the person
moves it and every measured pose is logged as a ``pose`` event, so a hand-guided recording can
be played back on the simulated backend with ``--device events:FILE``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from oneact_gym.demo.recording import DemoRecorder

__all__ = ["TeachingDriver", "supports_teaching"]


def supports_teaching(robot: Any) -> bool:
    """Whether a robot backend has a teaching mode (``set_teaching_mode``)."""
    return callable(getattr(robot, "set_teaching_mode", None))


class TeachingDriver:
    """Records a hand-guided :class:`~oneact_gym.envs.franka.FrankaEnv` (see the module doc).

    Args:
        env: the hardware env (real or simulated backend), built and not yet reset.
        guide: apply the session's hand as the operator's push (the simulated backend, or a
            events stream replayed on it); ``False`` on a real arm, where a person moves it.

    Raises:
        ValueError: the robot backend has no teaching mode, or ``guide`` on a real arm.
    """

    #: the hand is not clipped: the safety check sees where it took the arm
    clips_hand = False

    def __init__(self, env: Any, guide: bool) -> None:
        base = env.unwrapped
        robot = base.robot
        if not supports_teaching(robot):
            raise ValueError(
                f"robot {robot.name!r} has no teaching mode (set_teaching_mode): kinesthetic "
                "recording needs the panda_py or the simulated backend"
            )
        if guide and not callable(getattr(robot, "guide", None)):
            raise ValueError(
                f"robot {robot.name!r} is a real arm: it cannot follow a scripted hand; use a "
                'config with robot.backend = "simulated" to play an events file'
            )
        self.env = env
        self.robot = robot
        self.guide = bool(guide)
        self.recorder = DemoRecorder(env, source="")
        self.clock = base.clock
        self.period_s = float(base.control_period_s)
        self.limits = base.limits
        self._teaching = False
        self._prev: np.ndarray | None = None
        self._sched = 0.0
        self._width = 0.08

    def start(self, seed: int) -> np.ndarray:
        """Reset the env (home, scene) and switch teaching mode on; the measured EE [m]."""
        self.recorder.start(seed=seed)
        self._width = float(np.clip(self.robot.gripper_width(), 0.0, 0.08))
        self.robot.set_teaching_mode(True)
        self._teaching = True
        self._prev = np.asarray(self.robot.ee_position(), dtype=np.float64)
        self._sched = self.clock.now()
        return self._prev.copy()

    def gripper(self, width: float) -> None:
        """Command the gripper, within the safety limits on the width."""
        lim = self.limits
        self._width = float(np.clip(width, lim.gripper_min_m, lim.gripper_max_m))
        self.robot.set_gripper(self._width)

    def sample(self, hand: Any, tick: int) -> tuple[np.ndarray | None, str | None]:
        """One tick: (push the simulated arm,) wait for the tick, measure, check, record."""
        if self.guide:
            self.robot.guide(hand.position)
        self.robot.tick(self.period_s)
        self._sched += self.period_s
        self.clock.sleep_until(self._sched)
        ee = np.asarray(self.robot.ee_position(), dtype=np.float64)
        reason = self._check(ee)
        if reason is not None:
            self._hold()
            return None, reason
        self._prev = ee
        self.recorder.record_sample(ee, hand.width, success=self.env.unwrapped.is_success())
        return (None if self.guide else ee), None

    def _check(self, ee: np.ndarray) -> str | None:
        lim = self.limits
        if not np.all(np.isfinite(ee)):
            return f"the robot reports a non-finite EE position {ee.tolist()}"
        if not lim.contains(ee, tol=1e-3):
            return (
                f"the hand took the arm out of the safety box to {np.round(ee, 3).tolist()} m "
                f"(box {np.round(lim.low, 3).tolist()} .. {np.round(lim.high, 3).tolist()}); "
                "teaching mode is off and the arm holds"
            )
        step = float(np.linalg.norm(ee - self._prev)) if self._prev is not None else 0.0
        if step > lim.max_step_m + 1e-9:
            return (
                f"the arm moved {step * 1000:.0f} mm in one {self.period_s * 1000:.0f} ms tick, "
                f"faster than safety.max_step_m = {lim.max_step_m * 1000:.0f} mm; teaching "
                "mode is off and the arm holds: guide it more slowly"
            )
        return None

    def _hold(self) -> None:
        self.end()
        self.robot.stop()

    def idle(self) -> None:
        """One control period on the env's clock (the arm holds)."""
        self._sched = max(self._sched, self.clock.now()) + self.period_s
        self.clock.sleep_until(self._sched)

    def end(self) -> None:
        """Switch teaching mode off (the arm holds its pose)."""
        if self._teaching:
            self.robot.set_teaching_mode(False)
            self._teaching = False
