"""The scripted operator that recorded the bundled demonstrations.

We have no human teleoperator here, so the bundled demos (``push.json``, ``pick_and_place.json``,
``stack.json``) were recorded by this script through the same :class:`~oneact_gym.demo.recording.
DemoRecorder` a VR or space-mouse driver would use. It moves like a person rather than like a
planner: minimum-jerk reaches between key poses, pauses (hesitations) before committing to a
grasp or release, a small overshoot at the end of long reaches followed by a correction, a hand
tremor (8-11 Hz, under a millimetre, plus a slow drift) and a grasp a few millimetres off the
block's centre. One recording per task, in one fixed scene; nothing is tuned to the scenes the
demo is later warped onto.

Re-record (deterministic) with::

    python -m oneact_gym.cli.scripted_demo --task push --out oneact_gym/demo/bundled/push.json
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

__all__ = ["RECORDING_SCENES", "HumanLikeOperator", "record_scripted_demo"]

DT = 0.04  # control period [s]
OPEN = 0.08  # gripper fully open [m]
CLOSED = 0.0  # commanded width when grasping [m] (the block stops the fingers at 4 cm)

#: The one scene per task in which the demo was recorded (reset options, metres).
RECORDING_SCENES: dict[str, dict[str, list[float]]] = {
    "push": {"object": [-0.04, 0.09, 0.02], "target": [0.09, -0.06, 0.02]},
    "pick_and_place": {"object": [-0.05, 0.08, 0.02], "target": [0.08, -0.05, 0.12]},
    "stack": {
        "object1": [-0.06, 0.10, 0.02],
        "object2": [-0.07, -0.10, 0.02],
        "target1": [0.09, 0.01, 0.02],
        "target2": [0.09, 0.01, 0.06],
    },
    # gymnasium-robotics Fetch world frame (table top at z = 0.40, block centre at 0.425)
    "fetch_push": {"object": [1.29, 0.85, 0.42489], "target": [1.45, 0.66, 0.42489]},
    "fetch_pick_and_place": {"object": [1.27, 0.84, 0.42489], "target": [1.42, 0.67, 0.58]},
}
#: Fetch push: the closed fingers' front is this far [m] behind the grip site along the push
#: (block half-size 0.025 m plus the finger), so the hand stops that far short of the goal.
FETCH_PUSH_CONTACT_M = 0.055


def _min_jerk(tau: np.ndarray) -> np.ndarray:
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


@dataclass
class HumanLikeOperator:
    """Generates hand samples (target xyz [m], width [m]) one control step at a time.

    Attributes:
        rng: randomness of the tremor, overshoot and hesitation lengths (seeded once).
        tremor_m: amplitude of the physiological tremor [m].
        drift_m: amplitude of the slow hand drift [m].
        overshoot_m: overshoot at the end of reaches longer than 10 cm [m].
    """

    rng: np.random.Generator
    tremor_m: float = 0.0007
    drift_m: float = 0.0012
    overshoot_m: float = 0.008

    def __post_init__(self) -> None:
        self.t = 0.0
        self.hand = np.zeros(3)
        self.width = OPEN
        self._freqs = self.rng.uniform(8.0, 11.0, size=3)
        self._phases = self.rng.uniform(0, 2 * np.pi, size=(2, 3))
        self._drift_f = self.rng.uniform(0.2, 0.5, size=3)

    def _noise(self) -> np.ndarray:
        tremor = self.tremor_m * np.sin(2 * np.pi * self._freqs * self.t + self._phases[0])
        drift = self.drift_m * np.sin(2 * np.pi * self._drift_f * self.t + self._phases[1])
        return tremor + drift

    def _sample(self) -> tuple[np.ndarray, float]:
        self.t += DT
        return self.hand + self._noise(), self.width

    def hold(self, seconds: float) -> Iterator[tuple[np.ndarray, float]]:
        """Keep the hand still (tremor only)."""
        for _ in range(max(1, round(seconds / DT))):
            yield self._sample()

    def hesitate(self) -> Iterator[tuple[np.ndarray, float]]:
        """A short, variable pause before committing to a grasp or a release."""
        yield from self.hold(float(self.rng.uniform(0.2, 0.45)))

    def reach(self, goal: np.ndarray, seconds: float) -> Iterator[tuple[np.ndarray, float]]:
        """Minimum-jerk reach to ``goal``, overshooting a little on long reaches."""
        goal = np.asarray(goal, dtype=np.float64)
        start = self.hand.copy()
        delta = goal - start
        dist = float(np.linalg.norm(delta))
        aim = goal
        if dist > 0.10:
            aim = goal + delta / dist * self.overshoot_m * float(self.rng.uniform(0.6, 1.2))
        n = max(2, round(seconds / DT))
        for tau in np.linspace(0, 1, n + 1)[1:]:
            self.hand = start + (aim - start) * _min_jerk(tau)
            yield self._sample()
        if aim is not goal:
            back = self.hand.copy()
            for tau in np.linspace(0, 1, 7)[1:]:
                self.hand = back + (goal - back) * _min_jerk(tau)
                yield self._sample()

    def grip(self, width: float, seconds: float) -> Iterator[tuple[np.ndarray, float]]:
        """Open or close the gripper smoothly to ``width`` [m]."""
        w0 = self.width
        n = max(2, round(seconds / DT))
        for tau in np.linspace(0, 1, n + 1)[1:]:
            self.width = w0 + (width - w0) * float(_min_jerk(tau))
            yield self._sample()


def _pick(op: HumanLikeOperator, obj: np.ndarray, offset: np.ndarray, rec, body: str):
    above = obj + np.array([0.0, 0.0, 0.07])
    yield from op.reach(above + offset, 1.3)
    yield from op.hesitate()
    yield from op.reach(obj + offset, 0.8)
    rec.mark_anchor(body)
    yield from op.grip(CLOSED, 0.5)
    yield from op.hold(0.2)


def _place(
    op: HumanLikeOperator,
    goal: np.ndarray,
    offset: np.ndarray,
    lift: float,
    rec,
    body,
    release=True,
):
    start = op.hand.copy()
    yield from op.reach(start + np.array([0.0, 0.0, lift]), 0.6)
    yield from op.reach(np.r_[goal[:2], max(goal[2], start[2]) + lift] + offset, 1.6)
    yield from op.hesitate()
    yield from op.reach(goal + offset + np.array([0.0, 0.0, 0.004]), 0.7)
    rec.mark_anchor(body)
    if not release:  # pick-and-place goals may be in the air: hold the block there
        yield from op.hold(0.8)
        return
    yield from op.grip(OPEN, 0.4)
    yield from op.hold(0.15)
    yield from op.reach(op.hand + np.array([0.0, 0.0, 0.06]), 0.6)


def _fetch_push(op: HumanLikeOperator, obj: np.ndarray, goal: np.ndarray, rec):
    """Push with Fetch's blocked (closed) gripper: over the block, back behind it, down, push.

    The object anchor is marked with the hand above the block's centre, so that everything
    that depends on the push direction (backing off, the push) lies in the object -> target
    segment and is turned with it by the warp.
    """
    direction = (goal - obj) / np.linalg.norm(goal - obj)
    above = 0.08
    yield from op.reach(op.hand + np.array([0.0, 0.0, 0.09]), 0.6)  # short: no overshoot
    yield from op.reach(obj + np.array([0.0, 0.0, above]), 1.0)
    rec.mark_anchor("object")
    yield from op.reach(obj - 0.10 * direction + np.array([0.0, 0.0, above]), 0.6)
    yield from op.reach(obj - 0.10 * direction, 0.7)
    yield from op.hesitate()
    yield from op.reach(goal - FETCH_PUSH_CONTACT_M * direction, 1.6)
    rec.mark_anchor("target")
    yield from op.hold(0.3)
    yield from op.reach(op.hand - 0.03 * direction, 0.4)


def record_scripted_demo(task: str, seed: int = 7):
    """Record the bundled demo of ``task`` with the scripted operator.

    Returns:
        ``(demo, success)``: the :class:`~oneact_gym.Demonstration` and whether the recording
        itself solved the task.
    """
    import gymnasium as gym

    from oneact_gym.demo.recording import DemoRecorder
    from oneact_gym.envs import ENV_IDS

    env = gym.make(ENV_IDS[task], terminate_on_success=False).unwrapped
    rec = DemoRecorder(
        # the module path the bundled demos were recorded under (before oneact_gym.teleop): kept
        # so that re-recording reproduces the bundled files byte for byte
        env, source="scripted human-like operator (oneact_gym.demos.scripted_operator)"
    )
    scene = {k: np.asarray(v) for k, v in RECORDING_SCENES[task].items()}
    rec.start(seed=seed, options=scene)
    rng = np.random.default_rng(seed)
    op = HumanLikeOperator(rng)
    op.hand = env.body_positions()["ee"].copy()
    op.width = env.finger_width()
    grasp_offset = np.array([0.004, -0.003, 0.003])  # an imperfect, off-centre grasp

    def run(samples):
        for target, width in samples:
            rec.step(target, width)

    run(op.hold(0.4))
    if task == "fetch_push":
        run(_fetch_push(op, scene["object"], scene["target"], rec))
    elif task == "fetch_pick_and_place":
        run(op.grip(OPEN, 0.5))  # Fetch starts with its fingers closed
        run(_pick(op, scene["object"], grasp_offset, rec, "object"))
        run(_place(op, scene["target"], grasp_offset, 0.05, rec, "target", release=False))
    elif task in ("push", "pick_and_place"):
        lift = 0.03 if task == "push" else 0.05
        run(_pick(op, scene["object"], grasp_offset, rec, "object"))
        release = task == "push"
        run(_place(op, scene["target"], grasp_offset, lift, rec, "target", release=release))
    else:
        run(_pick(op, scene["object1"], grasp_offset, rec, "object1"))
        run(_place(op, scene["target1"], grasp_offset, 0.06, rec, "target1"))
        run(_pick(op, scene["object2"], -grasp_offset * [1, -1, -1], rec, "object2"))
        run(_place(op, scene["target2"], grasp_offset * [-1, 1, 1], 0.05, rec, "target2"))
    run(op.hold(0.5))
    success = rec.succeeded and env.is_success(threshold=0.02)
    demo = rec.finish(end_wait_portion=0.1, recording_scene=RECORDING_SCENES[task], seed=seed)
    env.close()
    return demo, success
