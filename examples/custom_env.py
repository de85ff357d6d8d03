"""Bring your own env: a minimal gymnasium env, made a oneact-gym task, taken through the pipeline.

``PointCarryEnv`` is not one of ours and uses no simulator: a point "hand" with a two-finger
width carries a puck onto a goal on a table (z = 0 is the table top). It implements the
task-env protocol of ``oneact_gym.envs.protocol`` (see ``docs/custom_env.md``), is registered
with the public API (``register_task``), checked with ``check_task_env``, given one recorded
demonstration (``DemoRecorder``), augmented (``DemoAugmentationEnv``), trained on
(``ActionChunkPolicy``) and evaluated (``TemporalEnsembleWrapper`` + ``evaluate_success``)::

    python examples/custom_env.py --demos 30 --steps 600 --episodes 20

Importing the module registers the task, so the CLI takes it too (``--import`` with the
module's path; ``--save-demo`` writes the demonstration the commands need)::

    python examples/custom_env.py --save-demo point_carry.json --demos 0
    oneact-gym --import examples/custom_env.py run --task point_carry --demo point_carry.json

Units: metres, 0.04 s control steps.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np

from oneact_gym import TaskSpec, check_task_env, register_task
from oneact_gym.envs.controller import ProportionalController
from oneact_gym.envs.spaces import observation_space

OPEN_M, PUCK_Z_M = 0.08, 0.02


class PointCarryEnv(gym.Env):
    """A point hand (``[x, y, z]`` + finger width) carries a puck onto a goal.

    The hand moves ``0.05 * u`` metres per step for the controller's command ``u`` in
    ``[-1, 1]`` (like panda-gym); the fingers move ``0.04 * u_grip``. The puck is held while
    the fingers are closed (< 4.5 cm) within 2 cm of it, and drops onto the table when they
    open. Success: puck within the TaskSpec's threshold of the goal.
    """

    metadata = {"render_modes": []}
    # --- the task-env protocol (oneact_gym.envs.protocol.TaskEnv) ---
    obs_mode = "state"
    cameras: tuple[str, ...] = ()
    image_size = 0
    control_period_s = 0.04
    supports_worker_processes = True
    default_success_fn = None

    def __init__(
        self,
        task: str = "point_carry",
        obs_mode: str = "state",
        image_size: int = 0,
        k_pos: float = 15.0,
        k_grip: float = 3.0,
        terminate_on_success: bool = True,
    ) -> None:
        # the constructor contract (oneact_gym.envs.protocol.CONSTRUCTOR_KWARGS): the commands
        # pass obs_mode, image_size, terminate_on_success and k_pos; this env has no cameras
        if obs_mode != "state":
            raise ValueError(f"PointCarryEnv has no cameras: obs_mode must be 'state', got "
                             f"{obs_mode!r} (use --obs state)")  # fmt: skip
        from oneact_gym.tasks import get_task

        self.task_spec = get_task(task)
        self.controller = ProportionalController(k_pos=k_pos, k_grip=k_grip)
        self.terminate_on_success = terminate_on_success
        self.observation_space = observation_space(scene_dim=self.task_spec.scene_dim)
        low, high = np.array([-0.3, -0.3, 0.0, 0.0]), np.array([0.3, 0.3, 0.3, OPEN_M])
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32))
        self._ee = np.zeros(3)
        self._width = OPEN_M
        self._puck = np.zeros(3)
        self._goal = np.zeros(3)
        self._held = False

    # --- protocol methods ---
    def body_positions(self) -> dict[str, np.ndarray]:
        """Live ``[x, y, z]`` [m] of the hand ("ee"), the puck ("object") and the goal."""
        return {"ee": self._ee.copy(), "object": self._puck.copy(), "target": self._goal.copy()}

    def goal_distances(self) -> np.ndarray:
        """Puck-to-goal distance [m]."""
        return np.array([np.linalg.norm(self._puck - self._goal)])

    def finger_width(self) -> float:
        """Finger opening [m] (the recorder stores it)."""
        return float(self._width)

    # --- gymnasium ---
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)  # every draw below comes from self.np_random
        while True:
            puck, goal = (np.r_[self.np_random.uniform(-0.15, 0.15, 2), PUCK_Z_M] for _ in "ab")
            if np.linalg.norm(puck[:2] - goal[:2]) >= 0.08:
                break
        placed = self.task_spec.check_placement(options or {})
        self._puck, self._goal = placed.get("object", puck), placed.get("target", goal)
        self._ee, self._width, self._held = np.array([0.0, 0.0, 0.15]), OPEN_M, False
        return self._obs(), self._info()

    def step(self, action):
        target = np.clip(
            np.asarray(action, np.float64), self.action_space.low, self.action_space.high
        )
        u = self.controller.command(target, self._ee, self._width)
        self._ee = self._ee + 0.05 * u[:3]
        self._width = float(np.clip(self._width + 0.04 * u[3], 0.0, OPEN_M))
        if self._width < 0.045 and np.linalg.norm(self._ee - self._puck) < 0.02:
            self._held = True
        elif self._width > 0.05:
            self._held = False
        self._puck = self._ee.copy() if self._held else np.r_[self._puck[:2], PUCK_Z_M]
        info = self._info()
        terminated = info["is_success"] and self.terminate_on_success
        return self._obs(), 0.0 if info["is_success"] else -1.0, terminated, False, info

    def _obs(self):
        return {
            "state": np.r_[self._ee, self._width].astype(np.float32),
            "scene": self.task_spec.scene_vector(self.body_positions()),
        }

    def _info(self):
        return {"is_success": bool(self.goal_distances()[0] < self.task_spec.success_threshold_m)}


def register() -> TaskSpec:
    """Register the task (and its gymnasium id ``Example/PointCarry-v0``) with oneact-gym."""
    return register_task(
        TaskSpec(
            name="point_carry",
            env_id="Example/PointCarry-v0",
            entry_point=f"{PointCarryEnv.__module__}:PointCarryEnv",
            bodies=("object", "target"),
            objects=("object",),
            goals=("target",),
            success_threshold_m=0.03,
            record_steps=50,
            max_episode_steps=100,
            description="a point hand carries a puck onto a goal (examples/custom_env.py)",
        ),
        replace=True,
    )


SPEC = register()  # importing the module registers the task (what `oneact-gym --import` needs)


def record_demo(env: gym.Env, seed: int = 0):
    """One demonstration through ``DemoRecorder``: reach, grasp, carry, release."""
    from oneact_gym.demo.recording import DemoRecorder

    rec = DemoRecorder(env, source="examples/custom_env.py straight-line operator")
    rec.start(
        seed=seed, options={"object": [-0.08, 0.1, PUCK_Z_M], "target": [0.1, -0.06, PUCK_Z_M]}
    )
    base = env.unwrapped

    def go(goal, width, n):
        start = base.body_positions()["ee"]
        for tau in np.linspace(0, 1, n + 1)[1:]:
            rec.step(start + (np.asarray(goal) - start) * tau, width)

    puck, goal = base.body_positions()["object"], base.body_positions()["target"]
    go(puck + [0, 0, 0.06], OPEN_M, 30)
    go(puck, OPEN_M, 15)
    rec.mark_anchor("object")
    go(puck, 0.0, 10)
    go(goal + [0, 0, 0.05], 0.0, 40)
    go(goal, 0.0, 15)
    rec.mark_anchor("target")
    go(goal, OPEN_M, 10)
    return rec.finish()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--demos", type=int, default=30, help="augmented demos to keep")
    parser.add_argument("--steps", type=int, default=600, help="training steps")
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes")
    parser.add_argument("--out", default=None, help="work folder (default: a temporary one)")
    parser.add_argument("--save-demo", default=None, help="also write the demonstration here")
    args = parser.parse_args()

    from oneact_gym.wrappers import DemoAugmentationEnv, TemporalEnsembleWrapper

    from oneact_gym.evaluation import evaluate_success
    from oneact_gym.policies.action_chunk_policy import ActionChunkPolicy

    spec = SPEC
    env = gym.make(spec.env_id, terminate_on_success=False)
    # raises, naming each missing piece, if the env does not fit; deep=True also steps it
    # (same seed -> same trajectory, options place the bodies, info["is_success"])
    check_task_env(env, deep=True)
    demo = record_demo(env)
    if args.save_demo:
        print(f"demonstration: {demo.save(args.save_demo)}")
    if args.demos < 1:
        return
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        aug = DemoAugmentationEnv(env, demo)
        print(aug.generate(args.demos, out / "data", seed=0, progress_bar=False).summary())
        policy = ActionChunkPolicy.from_dataset(out / "data", preset="cpu", device="cpu")
        policy.learn(out / "data", total_steps=args.steps, progress_bar=False, tensorboard_log=None)
        for mode in ("none", "adaptive+reset"):
            wrapper = TemporalEnsembleWrapper(policy, mode=mode)
            result = evaluate_success(wrapper, spec.env_id, n_episodes=args.episodes, seed=200_000)
            lo, hi = result.ci95
            print(f"{mode:>15}: {100 * result.success_rate:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]")
        aug.close()


if __name__ == "__main__":
    main()
